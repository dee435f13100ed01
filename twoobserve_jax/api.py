"""The Python API: run an experiment grid and get its metrics as arrays.

    result = run_experiment("tunnel_to_goal", "2observe", seeds=10, episodes=10_000,
                            grid={"alpha": [0.05, 0.1]})
    result.metrics["steps"]        # [G, S, E] int64

Grid points that share their static options (danger, features, ...) run as one compiled
program; points with other static options run as further programs, one after another; the
result keeps the grid's row-major order.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from twoobserve_jax.files.checkpoint import Checkpointing, RunCheckpoint
from twoobserve_jax.files.reading import read_arrays
from twoobserve_jax.options import (DEFAULT_DTYPE, DEFAULT_EPISODES, DEFAULT_EVALUATION_EPISODES,
                                    DEFAULT_SEEDS, ConfigError)
from twoobserve_jax.run.execution import ExperimentResult, check_whole_run, run_lanes
from twoobserve_jax.run.experiment import Experiment, prepare
from twoobserve_jax.run.config import check_time_budget
from twoobserve_jax.run.host import Progress, TimeBudgetSpent

__all__ = ["Checkpointing", "ExperimentResult", "Experiment", "Progress", "TimeBudgetSpent",
           "load_gla", "prepare", "resolve_workers", "run_experiment"]


def run_experiment(map_or_path, learner: str, seeds: int | Sequence[int] = DEFAULT_SEEDS,
                   episodes: int = DEFAULT_EPISODES, params: Mapping[str, Any] | None = None,
                   grid: Mapping[str, Sequence[Any]] | None = None,
                   max_steps: int | None = None, save_tables: bool = False,
                   progress: Callable[[int, int, dict, Progress], None] | None = None,
                   init_state: Mapping[str, np.ndarray] | None = None,
                   shard: tuple[int, int] | None = None,
                   dtype: str = DEFAULT_DTYPE,
                   workers: int | str = 1,
                   checkpoint: Checkpointing | None = None,
                   evaluation_episodes: int = DEFAULT_EVALUATION_EPISODES,
                   time_budget: float | None = None) -> ExperimentResult:
    """Run every (grid point, seed) lane of an experiment.

    The run enables 64-bit JAX types for its own duration only (``jax.enable_x64(True)`` as a
    context: its counters are 64-bit, and ``dtype='float64'`` needs it); a caller's setting is
    restored when it returns, so importing or calling this changes nothing global.

    Args:
      map_or_path: a bundled map name, a map file path or a GridMap.
      learner: 'il', 'js', 'mmdp', '2observe', 'cq' or 'loc'.
      seeds: a count (seeds 0..S-1) or the seeds themselves.
      episodes: episodes per lane.
      params: fixed hyperparameters (``twoobserve params LEARNER`` lists a learner's).
      grid: name -> values; the Cartesian product, row-major in the order given.
      max_steps: the per-episode step cap (capped episodes count as truncated); None (the
        default, as in the paper) for unbounded episodes. Epsilon = 0 without a cap can loop
        forever and is refused.
      save_tables: keep the final learner state (Q tables, GLA parameters) per lane.
      progress: called after every round of calls with (program index, program count, static
        options, Progress); with workers, each worker prints its own line instead.
      init_state: learner-state fields to start from instead of the learner's own
        initialisation, e.g. {"u": GLA parameters}: one lane's shape ([n, 2, dim]),
        broadcast to every lane, or with a leading seed axis ([S, n, 2, dim]): seed k of every
        grid point starts from entry k.
      shard: (I, N) runs only the lanes (g, s) with (g + s) % N == I, a deterministic
        1/N of the grid (merge the N saved results with ``twoobserve merge``). Lanes not
        run stay zero and ``lane_mask`` marks the ones that ran.
      dtype: 'float64' (default) or 'float32', the arithmetic of the Q tables, the GLA and
        the hyperparameters.
      workers: split the lanes over this many processes, each pinned to a core of its own
        ('auto': see ``resolve_workers``); the results equal the one-process run bit for
        bit. XLA:CPU runs a program on one thread, so this is how a run uses several cores.
        The workers are separate Python processes that never import the caller's
        ``__main__``: a script needs no main guard.
      checkpoint: a ``Checkpointing(directory, every_seconds, resume)``: save the run's state
        there every so often (its metrics stream into a memory map there), or, with
        ``resume=True``, go on from the checkpoint there; the result is bit-identical to an
        uninterrupted run. The directory is locked while the run uses it.
      evaluation_episodes: greedy episodes per lane after training (epsilon 0, nothing
        learns, each capped at ``options.EVAL_STEP_CAP`` steps, on a random stream
        of their own); the result's ``evaluation`` holds them. 0: none.
      time_budget: stop each program once it has run this many seconds (compiles excluded;
        a resumed run's earlier seconds included), raising ``TimeBudgetSpent`` with where it
        stood, after saving the checkpoint if there is one: a pilot that a later call with a
        larger budget resumes. One worker only. None (the default): no limit.

    Before anything compiles the run's memory is estimated (``memory.estimate``); a run that
    does not fit is refused with a ConfigError that gives the figure and the limit.
    """
    experiment = prepare(map_or_path, learner, seeds, episodes, params, grid, max_steps, dtype,
                         save_tables, init_state, evaluation_episodes)
    count = resolve_workers(workers, experiment, shard)
    return run_prepared(experiment, count, shard, progress, checkpoint, time_budget)


def run_prepared(experiment: Experiment, workers: int = 1, shard=None, progress=None,
                 checkpoint: Checkpointing | None = None,
                 time_budget: float | None = None) -> ExperimentResult:
    """``run_experiment`` for an experiment ``prepare`` validated and a worker count."""
    time_budget = check_time_budget(time_budget)
    if time_budget is not None and workers > 1:
        raise ConfigError(f"time_budget={time_budget:g} with workers={workers}: a time "
                          f"budget stops one process's programs; use workers=1")
    run_checkpoint = None
    if checkpoint is not None:
        run_checkpoint = RunCheckpoint(checkpoint, experiment.identity(shard, workers),
                                       experiment.metrics_shape)
    try:
        if workers > 1:
            from twoobserve_jax.processes.split import run_split
            # The workers run side by side: the whole run must fit, checked once here.
            need = check_whole_run(experiment)
            return run_split(experiment, workers, progress is not None, run_checkpoint, need)
        with jax.enable_x64(True):
            if run_checkpoint is None:
                return run_lanes(experiment, shard, None, progress, time_budget=time_budget)
            return run_lanes(experiment, shard, run_checkpoint.metrics, progress,
                             run_checkpoint.shard(0, 1, run_checkpoint.metrics),
                             time_budget=time_budget)
    finally:
        if run_checkpoint is not None:
            run_checkpoint.close()


# workers='auto' starts one worker per core when a run must take at least this many steps
# (``Experiment.fewest_steps``, a lower bound): a worker costs its start and
# its share of the compiles, which a smaller run does not win back.
AUTO_MIN_STEPS = 2_000_000


def resolve_workers(workers, experiment: Experiment, shard=None) -> int:
    """How many worker processes a run uses: 1 for a shard (a job of its own) or options
    that cannot be sent to another process (a user's FeatureMap or optax rule built from a
    closure); else ``workers`` (a count, or 'auto': ``auto_workers``), at most one per lane
    and one per core (each worker is pinned to a core of its own: more would share them and
    run slower, for the same results)."""
    if workers == "auto":
        count = auto_workers(experiment)[0]
    else:
        try:
            count = int(workers)
        except (TypeError, ValueError):
            raise ConfigError(f"workers={workers!r}: use 'auto' or a count >= 1") from None
        if count < 1:
            raise ConfigError(f"workers={count}: use 'auto' or a count >= 1")
    if shard is not None or count == 1 or not experiment.picklable():
        return 1
    from twoobserve_jax.processes import cores
    return max(1, min(count, experiment.n_lanes, cores.count()))


def auto_workers(experiment: Experiment) -> tuple[int, str]:
    """(what workers='auto' chooses, why): one per core when the run must take at least
    AUTO_MIN_STEPS steps (lanes x episodes x joint optimum), else one."""
    from twoobserve_jax.processes import cores

    fewest = experiment.fewest_steps
    if fewest >= AUTO_MIN_STEPS and experiment.n_lanes > 1:
        count = min(cores.count(), experiment.n_lanes)
        return count, (f"{count}, one per core: the run takes at least {fewest:,} steps "
                       f"(lanes x episodes x joint optimum), at least {AUTO_MIN_STEPS:,}")
    return 1, (f"1: the run takes at least {fewest:,} steps (lanes x episodes x joint "
               f"optimum), under the {AUTO_MIN_STEPS:,} that pay for worker processes")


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
        raise ConfigError(f"--init-gla {path}: no saved GLA parameters there (run with "
                              f"--save-tables)")
    data = read_arrays(path)
    # u or u[layer], stacked over grid points, or per point with the suffix _point
    found = {}
    for name in data:
        match = re.fullmatch(r"u(?:\[(\d+)\])?(?:_(\d+))?", name)
        if match:
            layer, point = match.groups()
            key = -1 if point is None else int(point)
            found.setdefault(key, {})[None if layer is None else int(layer)] = name
    if not found:
        raise ConfigError(f"--init-gla {path}: it holds no GLA parameters 'u' (a "
                              f"2observe run's tables)")
    point = min(found)
    names = found[point]
    take = (lambda name: data[name][0]) if point == -1 else (lambda name: data[name])
    if None in names:
        return take(names[None])
    return tuple(take(names[layer]) for layer in sorted(names))
