"""An experiment's lanes run in this process: grid points grouped into programs by their
static options, each program's lanes executed by the host loop, the metrics streamed into
one array and the final tables gathered per grid point.

``run_lanes(experiment, ...)`` is what one process does, alone or as one worker of a split
run (``processes.split``); ``ExperimentResult`` is what it returns.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.engine import METRIC_NAMES, make_program
from twoobserve_jax.engine.evaluation import EVALUATION_NAMES
from twoobserve_jax import shards
from twoobserve_jax.files.sink import new_sink
from twoobserve_jax.learners import HPARAM_SPECS, HParams, make_learner
from twoobserve_jax.learners.qlearning import CACHE_FIELDS
from twoobserve_jax.options import DEFAULT_DTYPE, PAIR_TABLE_LEARNERS, ConfigError, episode_metrics
from twoobserve_jax.primitives import rng
from twoobserve_jax.run import config as cfg
from twoobserve_jax.run import memory
from twoobserve_jax.run.experiment import Experiment
from twoobserve_jax.run.host import ProgramStats, execute
from twoobserve_jax.world.gridmap import GridMap
from twoobserve_jax.world.facts import map_facts
from twoobserve_jax.world.tables import build_tables


@dataclasses.dataclass
class ExperimentResult:
    """Metrics of a grid run. ``metrics[name]`` is [G, S, E] int64 (``returns``: [G, S, E, n]).

    ``learned`` (with ``save_tables``), the learned state: each learner-state array by name
    (``q``, ``u``, ``learned_arrays``) as an array [G, S, ...], or as a list over grid points
    where their shapes differ; ``tables.npz`` holds it."""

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
    learned: dict[str, Any] | None = None
    shard: tuple[int, int] | None = None
    lane_mask: np.ndarray | None = None  # [G, S] bool: the lanes this (partial) run ran
    dtype: str = DEFAULT_DTYPE
    memory: Any = None  # memory.MemoryEstimate: what the run was estimated to need
    # The greedy evaluation (engine.evaluation): name -> [G, S, V] int64 (``own_steps``
    # [G, S, V, n]); None when it was off.
    evaluation: dict[str, np.ndarray] | None = None

    @property
    def compile_seconds(self) -> float:
        return sum(p.compile_seconds for p in self.programs)

    @property
    def final_state(self):
        raise AttributeError("ExperimentResult.final_state is now ExperimentResult.learned "
                             "(the learned state: Q tables, GLA parameters)")

    @property
    def useful_steps(self) -> int:
        return sum(p.useful_steps for p in self.programs)

    @property
    def executed_lane_steps(self) -> int:
        return sum(p.executed_lane_steps for p in self.programs)

    @property
    def utilisation(self) -> float:
        return self.useful_steps / max(self.executed_lane_steps, 1)


def metrics_by_name(flat: np.ndarray, n_points: int, n_seeds: int,
                    learner: str) -> dict[str, np.ndarray]:
    """The flat [G * S, E, M] metrics as named [G, S, E] views (``returns`` and the learner's
    per-agent counts, ``options.EPISODE_METRICS``: [G, S, E, n])."""
    grid = flat.reshape(n_points, n_seeds, *flat.shape[1:])
    out = {name: grid[..., i] for i, name in enumerate(METRIC_NAMES)}
    per_agent = ("returns", *episode_metrics(learner))
    n_agents = (flat.shape[-1] - len(METRIC_NAMES)) // len(per_agent)
    for k, name in enumerate(per_agent):
        first = len(METRIC_NAMES) + k * n_agents
        out[name] = grid[..., first:first + n_agents]
    return out


def program_name(static: dict) -> str:
    """A program's name, the same in every worker of a run: its static options' digest."""
    import hashlib
    import json

    text = json.dumps({k: str(v) for k, v in sorted(static.items())})
    return "program-" + hashlib.sha256(text.encode()).hexdigest()[:12]


def plan_programs(experiment: Experiment, mask: np.ndarray):
    """[(static options, Program, lanes [(point, seed)])] for the lanes ``mask`` [G, S]
    selects, one program per static options; nothing is compiled."""
    tables = build_tables(experiment.map, pairs=experiment.learner in PAIR_TABLE_LEARNERS)
    facts = map_facts(experiment.map)
    float_dtype = jnp.dtype(experiment.dtype)
    n_seeds = len(experiment.seeds)
    groups: dict[tuple, list[int]] = {}
    for index, point in enumerate(experiment.points):
        groups.setdefault(cfg.static_key(experiment.learner, point), []).append(index)
    planned = []
    for key, indices in groups.items():
        lanes = [(i, k) for i in indices for k in range(n_seeds) if mask[i, k]]
        if not lanes:
            continue
        static = dict(key)
        learner = make_learner(experiment.learner, tables, dtype=float_dtype, **static)
        memory.check_learned_values(learner, len(lanes), float_dtype.itemsize, jax.devices()[0])
        # A hyperparameter the learner does not read keeps its default (the same program).
        hp = HParams(**{name: jnp.asarray([experiment.points[i].get(name, spec[0])
                                           for i, _ in lanes], float_dtype)
                        for name, spec in HPARAM_SPECS.items()})
        seeds = np.asarray([experiment.seeds[k] for _, k in lanes], np.uint32)
        init_learner = None
        if experiment.init_state is not None:
            init_learner = initial_learner_state(learner, tables, hp, seeds,
                                                 experiment.init_state,
                                                 [k for _, k in lanes], n_seeds)
        planned.append((static, make_program(learner, tables, hp, seeds, experiment.episodes,
                                             experiment.max_steps, init_learner=init_learner,
                                             fewest_steps=facts.fewest_steps),
                        lanes))
    return planned


class CompiledEvaluations:
    """Compiled greedy evaluations by what defines one (``Program.evaluate``'s cache), the
    most recently used last, at most ``kept``: runs in one process that repeat a
    configuration compile it once."""

    def __init__(self, kept: int = 16):
        self.kept, self.entries = kept, {}

    def get(self, key):
        value = self.entries.pop(key, None)
        if value is not None:
            self.entries[key] = value
        return value

    def put(self, key, compiled) -> None:
        self.entries[key] = compiled
        while len(self.entries) > self.kept:
            self.entries.pop(next(iter(self.entries)))


EVALUATIONS = CompiledEvaluations()


def checked_plan(experiment: Experiment, mask: np.ndarray, sink_given: bool = False):
    """The programs of the lanes in ``mask`` and the memory they need, refused (a ConfigError
    with the figure) before anything compiles where they do not fit. A split run checks the
    whole run this way before it starts its workers, which then run side by side."""
    planned = plan_programs(experiment, mask)
    need = memory.estimate([p for _, p, _ in planned], experiment.metrics_shape,
                           experiment.save_tables, sink_given=sink_given)
    memory.check(need, jax.devices()[0])
    return planned, need


def check_whole_run(experiment: Experiment):
    """``checked_plan`` over every lane of the run, in 64-bit types: the memory a run needs
    when all its lanes run side by side (a split run's workers), its MemoryEstimate. The
    workers then run their shares of that plan without estimating again (``run_lanes``'s
    ``checked``)."""
    with jax.enable_x64(True):
        return checked_plan(experiment, shards.lane_mask(len(experiment.points),
                                                         len(experiment.seeds), None))[1]


def run_lanes(experiment: Experiment, shard: tuple[int, int] | None = None,
              sink: np.ndarray | None = None,
              progress: Callable[[int, int, dict, Any], None] | None = None,
              checkpoint: Any = None,
              compiler_for: Callable[[str], Any] | None = None,
              runner: Any = None, time_budget: float | None = None,
              checked: Any = None) -> ExperimentResult:
    """Run the lanes of ``shard`` (all lanes for None) in this process.

    sink: the flat metrics [G * S, E, M] to write into (a worker's: the run's shared file);
      default a new array, or a memory map where the metrics would not fit in memory.
    progress: called after every round of calls with (program index, program count, static
      options, host.Progress).
    checkpoint: a ``checkpoint.ShardCheckpoint``; its program i keeps program i's state.
    compiler_for: program name -> its ``Program.compiler`` (``processes.claims``: the
      workers of one run).
    runner: how each program runs, ``execute(name, program, progress, sink, sink_lanes,
      checkpoint)``, and what follows the last, ``finished(programs by name, sink)``
      (``processes.handoff.SharingRunner``: the workers of one run); default the host loop.
    time_budget: each program's seconds of running before it stops (``host.TimeBudgetSpent``);
      without a ``runner`` only.
    checked: the MemoryEstimate of the whole run these lanes are a shard of, made by
      ``check_whole_run`` before the workers started: their programs are built without a
      second estimate.
    Call it inside ``jax.enable_x64(True)``."""
    if time_budget is not None and runner is not None:
        raise ValueError("a time budget stops the host loop of one process: give no runner")
    start = time.perf_counter()
    n_points, n_seeds = len(experiment.points), len(experiment.seeds)
    mask = shards.lane_mask(n_points, n_seeds, shard)
    if checked is None:
        planned, need = checked_plan(experiment, mask, sink_given=sink is not None)
    else:
        planned, need = plan_programs(experiment, mask), checked
    shape = experiment.metrics_shape
    if sink is None:
        sink = new_sink(shape, streamed=need.streamed)
    learned_pieces, evaluated, programs = [], [], []
    for number, (static, program, lanes) in enumerate(planned):
        report = None if progress is None else (
            lambda p, number=number, static=static: progress(number, len(planned), static, p))
        if compiler_for is not None:
            program.compiler = compiler_for(program_name(static))
        flat_lanes = np.asarray([i * n_seeds + k for i, k in lanes])
        saves = checkpoint and checkpoint.program(number)
        if runner is None:
            state, _, stats = execute(program, report, sink, flat_lanes, saves, time_budget)
        else:
            state, _, stats = runner.execute(program_name(static), program, report, sink,
                                             flat_lanes, saves)
        if experiment.evaluation_episodes:
            begin = time.perf_counter()
            rows = program.evaluate(state, [experiment.seeds[k] for _, k in lanes],
                                    experiment.evaluation_episodes, EVALUATIONS)
            # The program's time includes its evaluation: the compile and the run.
            stats = dataclasses.replace(stats, compile_seconds=program.compile_seconds,
                                        wall_seconds=stats.wall_seconds
                                        + time.perf_counter() - begin)
            evaluated.append((flat_lanes, evaluation_columns(rows)))
        programs.append(dataclasses.replace(stats, static=static))
        if experiment.save_tables:
            learned_pieces.append((flat_lanes, learned_arrays(state.learner)))
    if runner is not None:
        runner.finished({program_name(static): program for static, program, _ in planned},
                        sink)
    return ExperimentResult(
        map=experiment.map, learner=experiment.learner, seeds=list(experiment.seeds),
        episodes=experiment.episodes, max_steps=experiment.max_steps, grid=experiment.grid,
        points=list(experiment.points),
        metrics=metrics_by_name(sink, n_points, n_seeds, experiment.learner),
        programs=programs, wall_seconds=time.perf_counter() - start,
        learned=(shards.merge_lanes(learned_pieces, n_points, n_seeds)
                     if experiment.save_tables else None),
        shard=None if shard is None else tuple(shard), lane_mask=mask, dtype=experiment.dtype,
        memory=need, evaluation=(shards.merge_lanes(evaluated, n_points, n_seeds, whole=True)
                                 if experiment.evaluation_episodes else None))


def evaluation_columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """One program's evaluation rows [N, V, K] by name: [N, V] each, ``own_steps`` [N, V, n]."""
    columns = {name: rows[..., i] for i, name in enumerate(EVALUATION_NAMES)}
    columns["own_steps"] = rows[..., len(EVALUATION_NAMES):]
    return columns


def learned_arrays(state) -> dict[str, np.ndarray]:
    """The learned state of a learner state: its arrays by name, [N, ...] each, a field that
    is one array by its name (``q``, ``u``), the leaves of a nested field by path (a network's
    ``u[0]``, ``u[1]``; an optimizer's ``opt[1][0].mu``); empty fields and caches are left out."""
    out = {}
    for field, value in state._asdict().items():
        if field in CACHE_FIELDS:  # derived from the tables
            continue
        for path, leaf in jax.tree_util.tree_flatten_with_path(value)[0]:
            out[field + jax.tree_util.keystr(path)] = np.asarray(leaf)
    return out


def initial_learner_state(learner, tables, hp, lane_seeds, init_state, seed_index, n_seeds):
    """The learner's own initial state with the given fields replaced: a lane-shaped value is
    broadcast to every lane, a value with a leading seed axis goes to each lane by its seed."""
    _, keys = rng.split_lane_keys(lane_seeds)
    state = learner.init(keys, jax.tree.map(jnp.asarray, tables), hp)
    fields = state._asdict()
    for name, value in init_state.items():
        if name not in fields:
            raise ConfigError(f"the {learner.name} state has no field {name!r}; "
                                  f"it has {', '.join(fields)}")
        ours = jax.tree_util.tree_structure(fields[name])
        if not isinstance(value, (tuple, list)):
            value = jax.tree_util.tree_unflatten(ours, [value]) if ours.num_leaves == 1 else value
        leaves = jax.tree_util.tree_leaves(value)
        if len(leaves) != ours.num_leaves:
            raise ConfigError(f"initial {name} has {len(leaves)} arrays; this run's has "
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
    raise ConfigError(f"initial {name} has shape {tuple(value.shape)}; this run needs "
                          f"{tuple(lane_shape)} (one lane) or {(n_seeds, *lane_shape)} "
                          f"(one per seed)")
