"""Lane arithmetic: which lanes a shard runs, and the one merge of per-lane arrays (NumPy
only, no files).

Shard (I, N) runs the lanes (g, s) with (g + s) % N == I: a deterministic 1/N of the grid,
dealt along diagonals so that each shard gets a share of every seed and of every grid point
(a seed's lanes are alike across grid points: its random stream is the same, and so are its
traps). The workers of one run are its shards, and so are ``twoobserve run --shard I/N``
processes (a job array). A lane's index is g * S + s.

``merge_lanes`` is the one merge: it lays pieces of per-lane arrays, each with its lane
indices, into whole-grid arrays. It joins a process's programs (evaluations and final learner
state), a split run's shards, and the partial results ``twoobserve merge`` reads (metrics,
evaluations, learner state). A merged field is one array [G, S, ...] when every grid point
has it with one shape, else one array per grid point [S, ...] (a grid over GLA networks or
feature maps; None for a point no piece has).
"""

from __future__ import annotations

import numpy as np

from twoobserve_jax.options import ConfigError


def check_shard(shard) -> tuple[int, int]:
    """(I, N) with 0 <= I < N, or a ConfigError naming --shard."""
    try:
        index, count = (int(x) for x in shard)
    except (TypeError, ValueError):
        raise ConfigError(f"shard={shard!r}: a shard is (I, N) with integers, e.g. "
                          f"(0, 4)") from None
    if count < 1 or not 0 <= index < count:
        raise ConfigError(f"shard=({index}, {count}): need N >= 1 and 0 <= I < N")
    return index, count


# Which shard a lane belongs to, as a checkpoint of a sharded run records it.
SHARD_RULE = "(g + s) % N"


def lane_mask(n_points: int, n_seeds: int, shard: tuple[int, int] | None) -> np.ndarray:
    """[G, S] bool: the lanes shard ``shard`` runs (all of them for None): ``SHARD_RULE``."""
    if shard is None:
        return np.ones((n_points, n_seeds), bool)
    index, count = check_shard(shard)
    return (np.arange(n_points)[:, None] + np.arange(n_seeds)[None, :]) % count == index


def merge_lanes(pieces, n_points: int, n_seeds: int, whole: bool = False) -> dict:
    """Whole-grid arrays from ``pieces``, each ``(lanes, arrays)``: flat lane indices [K]
    (g * S + s) and name -> [K, ...] values of those lanes. A grid point a piece gives some
    lanes of gets an array [S, ...] (zero for the lanes no piece gives); the pieces of one
    point must agree in shape and dtype. ``whole``: every field is one array [G, S, ...],
    zero for the points no piece gives (all pieces of a field must then agree)."""
    by_name: dict[str, list] = {}
    for lanes, arrays in pieces:
        for name, value in arrays.items():
            by_name.setdefault(name, []).append((np.asarray(lanes, np.int64), np.asarray(value)))
    return {name: _merge_field(name, parts, n_points, n_seeds, whole)
            for name, parts in by_name.items()}


def _merge_field(name: str, parts: list, n_points: int, n_seeds: int, whole: bool):
    """One field of ``merge_lanes``: written into one [G * S, ...] array where every piece has
    one shape and dtype (no copy more), else point by point."""
    kinds = {(value.shape[1:], value.dtype) for _, value in parts}
    if len(kinds) == 1:
        grid = np.zeros((n_points * n_seeds, *parts[0][1].shape[1:]), parts[0][1].dtype)
        covered = np.zeros(n_points, bool)
        for lanes, value in parts:
            grid[lanes] = value
            covered[lanes // n_seeds] = True
        grid = grid.reshape(n_points, n_seeds, *grid.shape[1:])
        return grid if whole or covered.all() else [grid[g] if covered[g] else None
                                                    for g in range(n_points)]
    if whole:
        raise ConfigError(f"the pieces of {name} differ: {sorted(map(str, kinds))}")
    per_point: list = [None] * n_points
    for lanes, value in parts:
        point_of, seed_of = np.divmod(lanes, n_seeds)
        for g in np.unique(point_of):
            piece = value[point_of == g]
            if per_point[g] is None:
                per_point[g] = np.zeros((n_seeds, *piece.shape[1:]), piece.dtype)
            if (per_point[g].shape[1:], per_point[g].dtype) != (piece.shape[1:], piece.dtype):
                raise ConfigError(f"the pieces of {name} for grid point {g} differ: "
                                  f"{piece.shape[1:]} {piece.dtype} against "
                                  f"{per_point[g].shape[1:]} {per_point[g].dtype}")
            per_point[g][seed_of[point_of == g]] = piece
    return stack_points(per_point)


def point_pieces(fields: dict, mask: np.ndarray) -> list:
    """``merge_lanes``'s pieces of whole-grid fields (as ``merge_lanes`` returns them) for the
    lanes ``mask`` [G, S] selects: one piece per field and grid point."""
    n_seeds = mask.shape[1]
    pieces = []
    for name, value in fields.items():
        for g, point in enumerate(list(value)):
            seeds = np.flatnonzero(mask[g])
            if point is not None and seeds.size:
                pieces.append((g * n_seeds + seeds, {name: np.asarray(point)[seeds]}))
    return pieces


def stack_points(per_point: list):
    """One array [G, ...] when every grid point has the field with one shape, else the list
    over grid points (None where a point has no such field)."""
    if all(v is not None for v in per_point) and len({v.shape for v in per_point}) == 1:
        return np.stack(per_point)
    return per_point
