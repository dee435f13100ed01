"""The Python API: run an experiment grid and get its metrics as arrays.

    result = run_experiment("tunnel_to_goal", "2observe", seeds=10, episodes=10_000,
                            grid={"alpha": [0.05, 0.1]})
    result.metrics["steps"]        # [G, S, E] int32

Grid points that share their static options (danger, features) run as one
compiled program; points with other static options run as further programs,
one after another; the result keeps the grid's row-major order.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax import config as cfg
from twoobserve_jax import memory
from twoobserve_jax import rng
from twoobserve_jax.env import build_tables
from twoobserve_jax.gridmap import GridMap, load_map
from twoobserve_jax.learners import HPARAM_SPECS, HParams, make_learner
from twoobserve_jax.learners.qlearning import CACHE_FIELDS
from twoobserve_jax.runner import (DEFAULT_MAX_STEPS, METRIC_NAMES, BlockExchange, LaneTransfers,
                                   Progress, execute, make_program)


@dataclasses.dataclass
class ProgramStats:
    """One compiled program's figures: its static options and lanes, and how it ran."""

    static: dict
    lanes: int
    wall_seconds: float
    compile_seconds: float
    useful_steps: int
    executed_lane_steps: int
    utilisation: float
    blocks: int
    first_compile_seconds: float = 0.0  # the first bucket's compile: the wait before step one
    background_compile_seconds: float = 0.0  # compiled ahead while the run stepped
    lanes_handed_off: int = 0  # live lanes another worker ran to their end (LaneTransfers)


@dataclasses.dataclass
class ExperimentResult:
    """Metrics of a grid run. ``metrics[name]`` is [G, S, E] (``returns``: [G, S, E, n]).

    ``final_state`` (with ``save_tables``) maps each learner-state field (``q``, ``u``) to an
    array [G, S, ...]."""

    map: GridMap
    learner: str
    seeds: list[int]
    episodes: int
    max_steps: int | None
    grid: dict[str, list]
    points: list[dict]
    metrics: dict[str, np.ndarray]
    programs: list[ProgramStats]
    wall_seconds: float
    final_state: dict[str, np.ndarray] | None = None
    shard: tuple[int, int] | None = None
    lane_mask: np.ndarray | None = None  # [G, S] bool: the lanes this (partial) run ran
    dtype: str = cfg.DEFAULT_DTYPE
    memory: Any = None  # memory.MemoryEstimate: what the run was estimated to need

    @property
    def compile_seconds(self) -> float:
        return sum(p.compile_seconds for p in self.programs)

    @property
    def useful_steps(self) -> int:
        return sum(p.useful_steps for p in self.programs)

    @property
    def executed_lane_steps(self) -> int:
        return sum(p.executed_lane_steps for p in self.programs)

    @property
    def utilisation(self) -> float:
        return self.useful_steps / max(self.executed_lane_steps, 1)


def _seed_list(seeds: int | Sequence[int]) -> list[int]:
    if isinstance(seeds, (int, np.integer)):
        if int(seeds) < 1:
            raise cfg.ConfigError(f"seeds must be >= 1, got {seeds}")
        return list(range(int(seeds)))
    return [int(s) for s in seeds]


def prepare(map_or_path, learner: str, seeds: int | Sequence[int] = 10, episodes: int = 10_000,
            params: Mapping[str, Any] | None = None,
            grid: Mapping[str, Sequence[Any]] | None = None,
            max_steps: int | None = DEFAULT_MAX_STEPS, dtype: str = cfg.DEFAULT_DTYPE):
    """Validate everything and resolve the grid, before any compile. Returns
    (GridMap, seeds list, grid points, grid axes)."""
    cfg.check_learner(learner)
    cfg.check_dtype(dtype)
    seed_list = _seed_list(seeds)
    cfg.check_counts(seed_list, episodes, max_steps)
    grid_map = load_map(map_or_path)
    points = cfg.resolve_points(learner, params, grid)
    cfg.check_episodes_end(points, max_steps)
    axes = {name: list(dict.fromkeys(p[name] for p in points)) for name in (grid or {})}
    if learner == "2observe" and grid_map.n_agents != 2:
        raise cfg.ConfigError(f"2observe needs two agents; {grid_map.name} has {grid_map.n_agents}")
    return grid_map, seed_list, points, axes


def run_experiment(map_or_path, learner: str, seeds: int | Sequence[int] = 10,
                   episodes: int = 10_000, params: Mapping[str, Any] | None = None,
                   grid: Mapping[str, Sequence[Any]] | None = None,
                   max_steps: int | None = DEFAULT_MAX_STEPS, save_tables: bool = False,
                   progress: Callable[[int, int, dict, Progress], None] | None = None,
                   init_state: Mapping[str, np.ndarray] | None = None,
                   shard: tuple[int, int] | None = None,
                   devices: int | str | None = None,
                   dtype: str = cfg.DEFAULT_DTYPE,
                   workers: int | str = 1,
                   checkpoint: "Checkpointing | None" = None,
                   _metrics_file: str | None = None,
                   _exchange_dir: str | None = None) -> ExperimentResult:
    """Run every (grid point, seed) lane of an experiment.

    The run enables 64-bit JAX types for its own duration only (``jax.enable_x64(True)`` as a
    context: its counters are 64-bit, and ``dtype='float64'`` needs it); a caller's setting is
    restored when it returns, so importing or calling this changes nothing global.

    Args:
      map_or_path: a bundled map name, a map file path or a GridMap.
      learner: 'il', 'js', 'mmdp' or '2observe'.
      seeds: a count (seeds 0..S-1) or the seeds themselves.
      episodes: episodes per lane.
      params: fixed hyperparameters (alpha, epsilon, gamma, lam, K, L, danger, features).
      grid: name -> values; the Cartesian product, row-major in the order given.
      max_steps: the per-episode step cap (capped episodes count as truncated); None (the
        default, as in the paper) for unbounded episodes. Epsilon = 0 without a cap can loop
        forever and is refused.
      dtype: 'float64' (default) or 'float32', the arithmetic of the Q tables, the GLA and the
        hyperparameters.
      workers: split the lanes over this many processes, each pinned to a core of its own
        ('auto': one per core for runs of at least AUTO_LANES_PER_WORKER lanes each); the
        results equal the one-process run bit for bit (each worker runs a shard). XLA:CPU runs
        a program on one thread, so this is how a run uses several cores. A worker reports
        progress with its own line; ``progress`` callbacks stay in this process otherwise.
      save_tables: keep the final learner state (Q tables, GLA parameters) per lane.
      progress: called after every block with (program index, program count, static
        options, Progress).
      init_state: learner-state fields to start from instead of the learner's own
        initialisation, e.g. {"u": GLA parameters}: one lane's shape ([n, 2, dim]),
        broadcast to every lane, or with a leading seed axis ([S, n, 2, dim]): seed k of every
        grid point starts from entry k.
      shard: (I, N) runs only lanes g * S + s with (g * S + s) % N == I, a deterministic
        1/N of the grid (merge the N partial results with ``merge_results``). Lanes not run
        stay zero and ``lane_mask`` marks the ones that ran.
      devices: split the lanes over this many local devices ('auto': all of them); the
        results equal the one-device run bit for bit.
      checkpoint: a ``Checkpointing(directory, every_seconds, resume)``: save the run's state
        there every so often (its metrics stream into a memory map there), or, with
        ``resume=True``, go on from the checkpoint there; the result is bit-identical to an
        uninterrupted run. Each worker keeps its own checkpoint in a subdirectory.

    Before anything compiles the run's memory is estimated (``memory.estimate``); a run that
    does not fit is refused with a ConfigError that gives the figure and the limit.
    """
    grid_map, seed_list, points, axes = prepare(map_or_path, learner, seeds, episodes, params,
                                                grid, max_steps, dtype)
    memory.check_metrics(len(points) * len(seed_list) * episodes
                         * (len(METRIC_NAMES) + grid_map.n_agents) * 8)
    count = resolve_workers(workers, len(points) * len(seed_list), shard, devices, params, grid,
                            init_state)
    if count > 1:
        return _run_in_workers(count, dict(
            map_or_path=grid_map, learner=learner, seeds=seed_list, episodes=episodes,
            params=params, grid=grid, max_steps=max_steps, save_tables=save_tables,
            init_state=init_state, dtype=dtype), progress is not None, checkpoint)
    with jax.enable_x64(True):
        return _run(grid_map, learner, seed_list, points, axes, episodes, max_steps, save_tables,
                    progress, init_state, shard, devices, dtype, checkpoint, _metrics_file,
                    _exchange_dir)


def _run(grid_map, learner, seed_list, points, axes, episodes, max_steps, save_tables, progress,
         init_state, shard, devices, dtype, checkpoint=None,
         metrics_file=None, exchange_dir=None) -> ExperimentResult:
    float_dtype = jnp.dtype(dtype)
    device_list = resolve_devices(devices)
    n_points, n_seeds = len(points), len(seed_list)
    lane_mask = np.ones((n_points, n_seeds), bool)
    if shard is not None:
        index, count = check_shard(shard)
        lane_mask = (np.arange(n_points * n_seeds) % count == index).reshape(n_points, n_seeds)
    start = time.perf_counter()
    tables = build_tables(grid_map)
    groups: dict[tuple, list[int]] = {}
    for index, point in enumerate(points):
        groups.setdefault(cfg.static_key(learner, point), []).append(index)
    groups = {key: idx for key, idx in groups.items() if lane_mask[idx].any()}

    planned = []  # (static options, program, lanes [(point, seed)]); nothing compiled yet
    for key, indices in groups.items():
        static = dict(key)
        learner_obj = make_learner(learner, tables, dtype=float_dtype, **static)
        lanes = [(i, k) for i in indices for k in range(n_seeds) if lane_mask[i, k]]
        hp = HParams(**{name: jnp.asarray([points[i][name] for i, _ in lanes], float_dtype)
                        for name in HPARAM_SPECS})
        lane_seeds = np.asarray([seed_list[k] for _, k in lanes], np.uint32)
        init_learner = None
        if init_state is not None:
            init_learner = _initial_state(learner_obj, tables, hp, lane_seeds, init_state,
                                          [k for _, k in lanes], n_seeds)
        planned.append((static, make_program(learner_obj, tables, hp, lane_seeds, episodes,
                                             max_steps, init_learner=init_learner,
                                             devices=device_list), lanes))

    shape = (n_points * n_seeds, episodes, len(METRIC_NAMES) + grid_map.n_agents)
    need = memory.estimate([p for _, p, _ in planned], shape, save_tables,
                           streamed=True if checkpoint is not None else None)
    memory.check(need, device_list[0], disk_path=checkpoint and checkpoint.directory)
    run_checkpoint = None
    if checkpoint is not None:
        run_checkpoint = checkpoint.open(run_identity(
            grid_map, learner, seed_list, points, episodes, max_steps, dtype, save_tables,
            init_state, shard, len(device_list)), shape)
        flat_metrics = run_checkpoint.metrics
    elif metrics_file is not None:  # a worker: its lanes' rows of the parent's memory map
        flat_metrics = np.load(metrics_file, mmap_mode="r+")
    elif need.streamed:
        flat_metrics = _temporary_memmap(shape)
    else:
        flat_metrics = np.zeros(shape, np.int64)
    metrics = flat_metrics.reshape(n_points, n_seeds, *shape[1:])

    final: dict[str, np.ndarray] = {}
    programs = []
    # A run's workers hand live lanes to one that has run out (runner.LaneTransfers); their
    # metrics go straight to the shared metrics file, which a checkpoint's run does not have.
    transfers = None
    if exchange_dir is not None and run_checkpoint is None and metrics_file is not None \
            and len(device_list) == 1:
        transfers = LaneTransfers(exchange_dir, *check_shard(shard))
    for number, (static, program, lanes) in enumerate(planned):
        report = None if progress is None else (
            lambda p, number=number, static=static: progress(number, len(planned), static, p))
        lane_rows = np.asarray([i * n_seeds + k for i, k in lanes])
        # A run's worker processes share their compiled blocks through a directory of the
        # run's (runner.BlockExchange); shards run apart each compile their share of the
        # buckets, the others come from the shared compilation cache (runner.next_to_compile).
        exchange = (BlockExchange(exchange_dir, program_name(static))
                    if exchange_dir is not None else None)
        state, _, stats = execute(program, report, sink=flat_metrics, lane_rows=lane_rows,
                                  checkpoint=run_checkpoint and run_checkpoint.program(number),
                                  compile_share=(0, 1) if shard is None else check_shard(shard),
                                  exchange=exchange, transfers=transfers)
        programs.append(ProgramStats(static=static, lanes=program.n_lanes,
                                     wall_seconds=stats.wall_seconds,
                                     compile_seconds=stats.compile_seconds,
                                     useful_steps=stats.useful_steps,
                                     executed_lane_steps=stats.executed_lane_steps,
                                     utilisation=stats.utilisation, blocks=stats.blocks,
                                     first_compile_seconds=stats.first_compile_seconds,
                                     background_compile_seconds=stats.background_compile_seconds,
                                     lanes_handed_off=stats.lanes_handed_off))
        if save_tables:
            for field, value in learner_arrays(state.learner).items():
                per_point = final.setdefault(field, [None] * n_points)
                for j, (i, k) in enumerate(lanes):
                    if per_point[i] is None:
                        per_point[i] = np.zeros((n_seeds, *value.shape[1:]), value.dtype)
                    per_point[i][k] = value[j]
    if transfers is not None:  # nothing of its own left: run other workers' lanes
        transfers.finished()
        transfers.serve({program_name(static): program for static, program, _ in planned},
                        flat_metrics)
    out = {name: metrics[..., i] for i, name in enumerate(METRIC_NAMES)}
    out["returns"] = metrics[..., len(METRIC_NAMES):]
    return ExperimentResult(map=grid_map, learner=learner, seeds=seed_list, episodes=episodes,
                            max_steps=max_steps, grid=axes, points=points, metrics=out,
                            programs=programs, wall_seconds=time.perf_counter() - start,
                            final_state=({k: _stack(v) for k, v in final.items()}
                                         if save_tables else None),
                            shard=None if shard is None else tuple(shard), lane_mask=lane_mask,
                            dtype=dtype, memory=need)


def program_name(static: dict) -> str:
    """A name for a program of a run that every worker of the run gives it: its static
    options' digest (a worker's programs are those of the static options its lanes have)."""
    import hashlib
    import json

    text = json.dumps({k: str(v) for k, v in sorted(static.items())})
    return "program-" + hashlib.sha256(text.encode()).hexdigest()[:12]


def _temporary_memmap(shape, keep_file: bool = False) -> np.ndarray:
    """A zeroed int64 memory map in the temporary directory, its file already unlinked (the
    mapping lives on; the disk space is freed when the arrays are), or, with ``keep_file``,
    still there for other processes to open (the caller unlinks it)."""
    import os
    import tempfile

    handle, path = tempfile.mkstemp(prefix="twoobserve-metrics-", suffix=".npy")
    os.close(handle)
    try:
        return np.lib.format.open_memmap(path, mode="w+", dtype=np.int64, shape=shape)
    finally:
        if not keep_file:
            os.unlink(path)


@dataclasses.dataclass
class Checkpointing:
    """Where and how often a run saves its checkpoint; ``resume``: go on from the one there."""

    directory: Any
    every_seconds: float = 60.0
    resume: bool = False

    def open(self, identity: dict, shape):
        from twoobserve_jax.checkpoint import RunCheckpoint
        return RunCheckpoint(self.directory, identity, shape, self.every_seconds, self.resume)

    def for_worker(self, index: int, count: int) -> "Checkpointing":
        from pathlib import Path
        return dataclasses.replace(self, directory=Path(self.directory) / f"worker_{index}_of_{count}")


def run_identity(grid_map, learner, seed_list, points, episodes, max_steps, dtype, save_tables,
                 init_state, shard, n_devices) -> dict:
    """What a run is, as a checkpoint records it: a resume must match it exactly."""
    import hashlib

    from twoobserve_jax import __version__
    from twoobserve_jax.runner import BLOCK_STEPS

    initial = None
    if init_state is not None:
        digest = hashlib.sha256()
        for name in sorted(init_state):
            for leaf in jax.tree.leaves(init_state[name]):
                digest.update(name.encode() + np.ascontiguousarray(leaf).tobytes())
        initial = digest.hexdigest()
    return {"learner": learner, "map": grid_map.text, "seeds": seed_list, "episodes": episodes,
            "max_steps": max_steps, "dtype": dtype,
            "points": [{k: cfg.describe(v) for k, v in p.items()} for p in points],
            "save_tables": bool(save_tables), "init_state": initial,
            "shard": None if shard is None else list(shard), "devices": n_devices,
            "block_steps": BLOCK_STEPS, "version": __version__}


def learner_arrays(state) -> dict[str, np.ndarray]:
    """A learner state's arrays by name, [N, ...] each: a field that is one array by its name
    (``q``, ``u``), the leaves of a nested field by path (a network's ``u[0]``, ``u[1]``;
    an optimizer's ``opt[1][0].mu``); empty fields are left out."""
    out = {}
    for field, value in state._asdict().items():
        if field in CACHE_FIELDS:  # derived from the tables
            continue
        for path, leaf in jax.tree_util.tree_flatten_with_path(value)[0]:
            out[field + jax.tree_util.keystr(path)] = np.asarray(leaf)
    return out


# workers='auto' gives each worker at least this many lanes: below it a step costs about the
# same for fewer lanes, and a worker process costs its start-up and its own compile.
AUTO_LANES_PER_WORKER = 64


def resolve_workers(workers, lanes: int, shard=None, devices=None, params=None, grid=None,
                    init_state=None) -> int:
    """How many worker processes a run uses: 1 for a shard, a multi-device or multi-process
    run, or options that cannot be sent to another process (a user's FeatureMap or optax
    rule); else ``workers`` (a count, or 'auto'), at most one per lane."""
    import pickle

    from twoobserve_jax import cores

    if workers == "auto":
        count = min(cores.count(), max(1, lanes // AUTO_LANES_PER_WORKER))
    else:
        try:
            count = int(workers)
        except (TypeError, ValueError):
            raise cfg.ConfigError(f"workers must be 'auto' or a count, got {workers!r}") from None
        if count < 1:
            raise cfg.ConfigError(f"workers must be >= 1, got {count}")
    if shard is not None or devices not in (None, 1, "1") or jax.process_count() > 1:
        return 1
    try:
        pickle.dumps((params, grid, init_state))
    except Exception:  # a lambda or closure: it cannot reach a worker process
        return 1
    return max(1, min(count, lanes))


def _worker_run(kwargs: dict, shard: tuple[int, int], show_progress: bool,
                checkpoint, metrics_file, exchange_dir=None) -> ExperimentResult:
    """One worker's shard. Without a checkpoint its metrics go straight into the parent's
    memory map ``metrics_file`` and the result comes back without them (nothing big is
    pickled); with one they live in the worker's checkpoint and come back with the result."""
    progress = None
    if show_progress:
        from twoobserve_jax.progress import ProgressPrinter
        progress = ProgressPrinter(f"worker {shard[0] + 1}/{shard[1]}", tty=False)
    result = run_experiment(**kwargs, shard=shard, progress=progress, checkpoint=checkpoint,
                            _metrics_file=None if checkpoint else metrics_file,
                            _exchange_dir=exchange_dir)
    if checkpoint is None:
        result.metrics = None
    return result


def _run_in_workers(count: int, kwargs: dict, show_progress: bool,
                    checkpoint: "Checkpointing | None" = None) -> ExperimentResult:
    """The run split into ``count`` shards, shard 0 in this process and each other in a worker
    process, each pinned to a core of its own, joined into the result of one process."""
    from twoobserve_jax.cores import PinnedPool

    start = time.perf_counter()
    grid_map = kwargs["map_or_path"]
    n_lanes = len(cfg.resolve_points(kwargs["learner"], kwargs["params"], kwargs["grid"])) \
        * len(kwargs["seeds"])
    shape = (n_lanes, kwargs["episodes"], len(METRIC_NAMES) + grid_map.n_agents)
    flat = _temporary_memmap(shape, keep_file=True)
    exchange_dir = tempfile.mkdtemp(prefix="twoobserve-blocks-")
    try:
        jobs = [(kwargs, (i, count), show_progress, checkpoint and checkpoint.for_worker(i, count),
                 flat.filename, exchange_dir) for i in range(count)]
        # Shard 0 runs here, on core 0: it starts while the workers start and import.
        parts = PinnedPool(count - 1, first_core=1).run(_worker_run, jobs[1:], here=jobs[0])
    finally:
        import os
        os.unlink(flat.filename)  # the mapping lives on; the space goes with the arrays
        shutil.rmtree(exchange_dir, ignore_errors=True)
    first = parts[0]
    n_points, n_seeds = first.lane_mask.shape
    merged = flat.reshape(n_points, n_seeds, *shape[1:])
    metrics = {name: merged[..., i] for i, name in enumerate(METRIC_NAMES)}
    metrics["returns"] = merged[..., len(METRIC_NAMES):]
    final = None if first.final_state is None else {}
    for part in parts:
        mask = part.lane_mask
        for name, value in (part.metrics or {}).items():  # a worker with a checkpoint
            metrics[name][mask] = value[mask]
        for field, value in (part.final_state or {}).items():
            final[field] = _merge_field(final.get(field), value, mask)
    if final is not None:  # as one process would give it: one array where the shapes agree
        final = {k: _stack(v) if isinstance(v, list) else v for k, v in final.items()}
    return dataclasses.replace(
        first, metrics=metrics, final_state=final, shard=None,
        lane_mask=np.ones_like(first.lane_mask), wall_seconds=time.perf_counter() - start,
        programs=[p for part in parts for p in part.programs])


def _merge_field(merged, value, mask):
    """One final-state field of a shard ([G, S, ...], or per point [S, ...] / None) laid into
    the merged field at the lanes the shard ran (mask [G, S])."""
    if not isinstance(value, list):
        merged = np.zeros_like(value) if merged is None else merged
        merged[mask] = value[mask]
        return merged
    merged = [None] * len(value) if merged is None else merged
    for g, per_point in enumerate(value):
        if per_point is None:
            continue
        if merged[g] is None:
            merged[g] = np.zeros_like(per_point)
        merged[g][mask[g]] = per_point[mask[g]]
    return merged


def resolve_devices(devices: int | str | None) -> list:
    """The devices to split lanes over: None or 1 -> the first, 'auto' -> all, N -> N.
    In a multi-process run (jax.distributed) every process's devices are used."""
    available = jax.devices()
    if jax.process_count() > 1:
        return available
    if devices in (None, 1, "1"):
        return available[:1]
    if devices == "auto":
        return available
    try:
        count = int(devices)
    except (TypeError, ValueError):
        raise cfg.ConfigError(f"devices must be 'auto' or a count, got {devices!r}") from None
    if not 1 <= count <= len(available):
        raise cfg.ConfigError(f"devices={count}: this process sees {len(available)} device(s)")
    return available[:count]


def check_shard(shard) -> tuple[int, int]:
    """(I, N) with 0 <= I < N, or a ConfigError."""
    try:
        index, count = (int(x) for x in shard)
    except (TypeError, ValueError):
        raise cfg.ConfigError(f"a shard is I/N with integers, got {shard!r}") from None
    if count < 1 or not 0 <= index < count:
        raise cfg.ConfigError(f"shard {index}/{count}: need 0 <= I < N")
    return index, count


def _initial_state(learner_obj, tables, hp, lane_seeds, init_state, seed_index, n_seeds):
    """The learner's own initial state with the given fields replaced: a lane-shaped value is
    broadcast to every lane, a value with a leading seed axis goes to each lane by its seed."""
    _, keys = rng.split_lane_keys(lane_seeds)
    state = learner_obj.init(keys, jax.tree.map(jnp.asarray, tables), hp)
    fields = state._asdict()
    for name, value in init_state.items():
        if name not in fields:
            raise cfg.ConfigError(f"the {learner_obj.name} state has no field {name!r}; "
                                  f"it has {', '.join(fields)}")
        ours = jax.tree_util.tree_structure(fields[name])
        if not isinstance(value, (tuple, list)):
            value = jax.tree_util.tree_unflatten(ours, [value]) if ours.num_leaves == 1 else value
        leaves = jax.tree_util.tree_leaves(value)
        if len(leaves) != ours.num_leaves:
            raise cfg.ConfigError(f"initial {name} has {len(leaves)} arrays; this run's has "
                                  f"{ours.num_leaves} (a different GLA network?)")
        fields[name] = jax.tree_util.tree_unflatten(ours, [
            _lane_values(name, jnp.asarray(v, current.dtype), current, seed_index, n_seeds)
            for v, current in zip(leaves, jax.tree_util.tree_leaves(fields[name]))])
    return type(state)(**fields)


def _lane_values(name, value, current, seed_index, n_seeds):
    """One lane's value broadcast to every lane, or per-seed values [S, ...] sent to each
    lane by its seed."""
    lane_shape = current.shape[1:]
    if value.shape == lane_shape:
        return jnp.broadcast_to(value, current.shape)
    if value.shape == (n_seeds, *lane_shape):
        return value[jnp.asarray(seed_index)]
    raise cfg.ConfigError(f"initial {name} has shape {tuple(value.shape)}; this run needs "
                          f"{tuple(lane_shape)} (one lane) or {(n_seeds, *lane_shape)} "
                          f"(one per seed)")


def load_gla(path):
    """GLA parameters saved by a run with save_tables: a result directory or its tables.npz.
    Returns the first grid point's u that has them, one entry per seed: [S, n, 2, dim] for the
    single GLA, a tuple of [S, n, width, 2, inputs] per layer for a network."""
    import re
    from pathlib import Path

    path = Path(path)
    if path.is_dir():
        path = path / "tables.npz"
    if not path.exists():
        raise cfg.ConfigError(f"no saved GLA parameters at {path} (run with --save-tables)")
    with np.load(path) as data:
        # u or u[layer], stacked over grid points, or per point with the suffix _point
        found = {}
        for name in data.files:
            match = re.fullmatch(r"u(?:\[(\d+)\])?(?:_(\d+))?", name)
            if match:
                layer, point = match.groups()
                key = -1 if point is None else int(point)
                found.setdefault(key, {})[None if layer is None else int(layer)] = name
        if not found:
            raise cfg.ConfigError(f"{path} holds no GLA parameters 'u' (a 2observe run's "
                                  f"tables)")
        point = min(found)
        names = found[point]
        take = (lambda name: data[name][0]) if point == -1 else (lambda name: data[name])
        if None in names:
            return take(names[None])
        return tuple(take(names[layer]) for layer in sorted(names))


def _stack(per_point: list):
    """One array [G, ...] when every grid point has the field with one shape, else the list
    over grid points, None where a point has no such field (a grid over GLA networks, a
    shard that did not run the point) or shapes differ (a grid over feature maps)."""
    if all(v is not None for v in per_point) and len({v.shape for v in per_point}) == 1:
        return np.stack(per_point)
    return per_point
