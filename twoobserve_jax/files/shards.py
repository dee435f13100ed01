"""Shards of an experiment's lanes and the one merge of their results.

Shard (I, N) runs lanes g * S + s with (g * S + s) % N == I: a deterministic 1/N of the grid.
The workers of one run are its shards, and so are ``twoobserve run --shard I/N`` processes
(a job array); both merge here: metrics by lane, final tables by grid point.

A final-table field is one array [G, S, ...] when every grid point has it with one shape,
else one array per grid point [S, ...] (a grid over GLA networks or feature maps; a shard
that did not run a point has none for it).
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


def lane_mask(n_points: int, n_seeds: int, shard: tuple[int, int] | None) -> np.ndarray:
    """[G, S] bool: the lanes shard ``shard`` runs (all of them for None)."""
    if shard is None:
        return np.ones((n_points, n_seeds), bool)
    index, count = check_shard(shard)
    return (np.arange(n_points * n_seeds) % count == index).reshape(n_points, n_seeds)


def stack_points(per_point: list):
    """One array [G, ...] when every grid point has the field with one shape, else the list
    over grid points (None where a point has no such field)."""
    if all(v is not None for v in per_point) and len({v.shape for v in per_point}) == 1:
        return np.stack(per_point)
    return per_point


def merge_tables(parts: list[tuple[dict, np.ndarray]], n_points: int) -> dict:
    """The final tables of the whole grid from shards' ``(tables, mask [G, S])``: each shard
    gives the seeds it ran of every field; a field every point has with one shape is one
    array again."""
    merged: dict[str, list] = {}
    for tables, mask in parts:
        for name, value in tables.items():
            points = merged.setdefault(name, [None] * n_points)
            for g, piece in enumerate(list(value)):
                if piece is None or not mask[g].any():
                    continue
                if points[g] is None:
                    points[g] = np.zeros_like(piece)
                if points[g].shape != piece.shape:
                    raise ConfigError(f"the shards' {name} of grid point {g} differ in shape: "
                                      f"{piece.shape} against {points[g].shape}")
                points[g][mask[g]] = piece[mask[g]]
    return {name: stack_points(points) for name, points in merged.items()}


def tables_to_files(tables: dict) -> dict[str, np.ndarray]:
    """Final tables as the arrays of ``tables.npz``: a stacked field by its name, a field per
    grid point as ``NAME_g``."""
    files = {}
    for name, value in tables.items():
        if isinstance(value, list):
            files.update({f"{name}_{g}": v for g, v in enumerate(value) if v is not None})
        else:
            files[name] = value
    return files


def tables_from_files(arrays: dict, n_points: int, n_seeds: int) -> dict:
    """``tables_to_files``'s inverse."""
    import re

    tables: dict = {}
    for name, value in arrays.items():
        # A learner's field names never end in _digits: those are per-point arrays.
        match = re.fullmatch(r"(.+)_(\d+)", name)
        if match and value.shape[:1] == (n_seeds,) and int(match.group(2)) < n_points:
            points = tables.setdefault(match.group(1), [None] * n_points)
            points[int(match.group(2))] = value
        elif not match and value.shape[:2] == (n_points, n_seeds):
            tables[name] = value
        else:
            raise ConfigError(f"tables: {name} has shape {value.shape}, not [G, S, ...] or a "
                              f"grid point's [S, ...]")
    return tables
