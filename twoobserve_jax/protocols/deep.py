"""``twoobserve deep``: a deep learner's seeds, trained in one program per grid point and written
as a result directory that ``report`` and ``plot`` read, as a tabular run's.

    plan = plan_deep("vdn", "isr", "sight", seeds=10, timesteps=3_000_000)
    run_deep(plan, "runs/vdn_isr")

A deep result's "episodes" axis is its learning curve: the greedy evaluations (the tabular
protocol, ``marl.evaluation``) before training and every ``eval_every`` environment steps,
at the environment steps of ``config.json``'s ``env_steps``. ``metrics.npz`` holds, per grid
point, seed and checkpoint [G, S, C + 1]: ``steps``, ``collisions`` and ``returns`` of the
greedy episode (a greedy policy's episodes repeat), ``truncated`` (some agent never arrived),
``coordinations`` (0: no deep learner has a coordinate action), and the sampled episodes'
mean ``sampled_steps`` and ``sampled_arrived``; ``training_returns`` [G, S, updates], the
mean return of the training episodes that ended in each rollout. ``evaluation.npz`` is the
last checkpoint's evaluation, [G, S, V] (``own_steps`` [G, S, V, n]), greedy, then
``sampled_*``.
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from twoobserve_jax.files.outputs import check_result_dir, write_directory
from twoobserve_jax.files.results import savez, versions
from twoobserve_jax.marl.config import BOOKKEEPING, checkpoints
from twoobserve_jax.marl.learners import LEARNERS, learner
from twoobserve_jax.marl.training import first_evaluation, make_chunk
from twoobserve_jax.options import ConfigError
from twoobserve_jax.run.memory import InsufficientMemory, available_host_bytes, human

# The checkpoints of a learning curve unless told: this many after the untrained one.
CHECKPOINTS = 30
# The training program's working set, in copies of its state and outputs (the carry, a
# scan's input and output, the host's copy).
STATE_COPIES = 4
# The config keys that the command's own flags set (so --grid may not).
FLAG_KEYS = {"ENV_NAME": "--map", "ENV_KWARGS": "--observation/--max-steps",
             "TOTAL_TIMESTEPS": "--timesteps", "TEST_INTERVAL": "--eval-every"}


class DeepPlan(NamedTuple):
    learner: str
    map_name: str
    observation: str
    seeds: int
    grid: dict  # key -> [values]
    configs: list  # one configured config per grid point, the grid's order
    points: list  # each point's grid values


def parse_value(text: str):
    """A --grid value: an int, a float, true/false, else the text."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def plan_deep(name: str, map_name: str, observation: str = "sight", seeds: int = 10,
              timesteps: int = 1_000_000, grid: dict | None = None, max_steps: int = 200,
              eval_every: int | None = None) -> DeepPlan:
    """Every grid point's config, checked, and the memory the run needs against what the
    machine has: a ConfigError naming the flag before anything compiles."""
    module = learner_or_error(name)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"--seeds {seeds}: use a whole number >= 1")
    grid = dict(grid or {})
    for key in grid:
        if key in FLAG_KEYS or key in BOOKKEEPING:
            why = f"set it with {FLAG_KEYS[key]}" if key in FLAG_KEYS else \
                "JaxMARL's bookkeeping, which this command sets itself"
            raise ConfigError(f"--grid {key}: {why}")
    points = [dict(zip(grid, values)) for values in itertools.product(*grid.values())]
    configs = [configure_point(module, map_name, observation, timesteps, max_steps,
                               eval_every, point) for point in points]
    plan = DeepPlan(name, map_name, observation, seeds, grid, configs, points)
    check_memory(plan)
    return plan


def learner_or_error(name: str):
    try:
        return learner(name)
    except ValueError as error:
        raise ConfigError(f"--learner {name}: {error}") from None


def configure_point(module, map_name, observation, timesteps, max_steps, eval_every, point):
    """One grid point's configured config, its evaluations every ``eval_every`` steps
    (rounded down to whole rollouts; default: ``CHECKPOINTS`` along the budget)."""
    base = {"ENV_NAME": map_name, "ENV_KWARGS": {"observation": observation,
                                                 "max_steps": max_steps},
            "TOTAL_TIMESTEPS": timesteps, **point}
    config = checked(module.configure, base)
    rollout = config["NUM_ENVS"] * config["NUM_STEPS"]
    every = config["TOTAL_TIMESTEPS"] // CHECKPOINTS if eval_every is None else eval_every
    if isinstance(every, bool) or not isinstance(every, int) or every < 1 \
            or (eval_every is not None and eval_every > timesteps):
        raise ConfigError(f"--eval-every {eval_every}: use a whole number of steps from 1 "
                          f"to --timesteps ({timesteps:,})")
    updates = max(1, every // rollout)
    return checked(module.configure, {**base, "TEST_INTERVAL": updates / config["NUM_UPDATES"]})


def checked(configure, config: dict) -> dict:
    """``configure(config)``, its ValueError as a ConfigError that names the flag."""
    try:
        return configure(config)
    except ValueError as error:
        text = str(error)
        for key, flag in FLAG_KEYS.items():
            text = text.replace(f"{key}=", f"{flag} (the config's {key})=", 1) \
                if f": {key}=" in text else text
        raise ConfigError(f"twoobserve deep: {text}") from None


def check_memory(plan: DeepPlan) -> None:
    """The largest grid point's training program (its state and outputs, from the traced
    shapes, nothing compiled), ``STATE_COPIES`` times, against the memory available."""
    import jax

    module = learner(plan.learner)
    keys = jax.ShapeDtypeStruct((plan.seeds, 2), jax.numpy.uint32)
    need = 0
    for config in plan.configs:
        shapes = jax.eval_shape(jax.vmap(module.make_train(config)), keys)
        need = max(need, sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(shapes)))
    need *= STATE_COPIES
    available = available_host_bytes()
    if need > available:
        raise InsufficientMemory(
            f"--seeds {plan.seeds}: the training program needs about {human(need)} (its "
            f"state and outputs: {plan.learner}'s buffers and rollouts), more than the "
            f"{human(available)} available; use fewer --seeds or a smaller BUFFER_SIZE or "
            f"NUM_ENVS (--grid)", human(need))


def train_point(plan: DeepPlan, index: int, quiet: bool) -> tuple[dict, float, float]:
    """One grid point's seeds, vmapped: its start, then one call per checkpoint of the
    chunk before it (``marl.training``), so that progress shows and Ctrl-C stops it between
    two checkpoints. Returns (its metrics as NumPy, [S, ...] leaves; compile s; train s).
    Seed s trains from key ``PRNGKey(s)``."""
    import jax

    config = plan.configs[index]
    label = f"{plan.learner} on {plan.map_name} [{index + 1}/{len(plan.configs)}]"
    n_checkpoints, _ = checkpoints(config)
    parts = learner(plan.learner).make_parts(config)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(plan.seeds))
    begin = time.perf_counter()
    if not quiet:
        print(f"{label}: compiling ({plan.seeds} seeds x {config['TOTAL_TIMESTEPS']:,} "
              f"steps)", file=sys.stderr)
    start = jax.jit(jax.vmap(parts.start)).lower(keys).compile()
    runner_state, eval_keys = start(keys)
    first = jax.jit(jax.vmap(lambda state, key: first_evaluation(parts, state, key))).lower(
        runner_state, eval_keys).compile()
    chunk = jax.jit(jax.vmap(make_chunk(parts, config), in_axes=(0, 0, None))).lower(
        runner_state, eval_keys, 1).compile()
    compile_seconds = time.perf_counter() - begin
    begin = time.perf_counter()
    evaluations, updates = [first(runner_state, eval_keys)], []
    for checkpoint in range(1, n_checkpoints + 1):
        runner_state, metrics, evaluation = chunk(runner_state, eval_keys, checkpoint)
        updates.append(jax.tree.map(np.asarray, metrics))
        evaluations.append(jax.tree.map(np.asarray, evaluation))
        if not quiet:
            print(f"\r{label} checkpoint {checkpoint}/{n_checkpoints}  "
                  f"{time.perf_counter() - begin:.0f}s", end="", file=sys.stderr, flush=True)
    wall = time.perf_counter() - begin
    if not quiet:
        print(f"\r{label} done in {wall:.1f}s{' ' * 20}", file=sys.stderr)
    stack = lambda *leaves: np.stack([np.asarray(v) for v in leaves], 1)  # noqa: E731
    metrics = jax.tree.map(lambda *v: np.concatenate(v, 1), *updates)
    return ({**metrics, "evaluation": jax.tree.map(stack, *evaluations)}, compile_seconds,
            wall)


def checkpoint_steps(config: dict) -> list[int]:
    """The environment steps a seed has taken at each evaluation, 0 first."""
    n_checkpoints, interval = checkpoints(config)
    rollout = config["NUM_ENVS"] * config["NUM_STEPS"]
    return [k * interval * rollout for k in range(n_checkpoints + 1)]


def result_arrays(metrics: list[dict]) -> tuple[dict, dict]:
    """(metrics.npz, evaluation.npz) arrays from each grid point's metrics."""
    def stack(get):
        return np.stack([get(m) for m in metrics])
    greedy = lambda m: m["evaluation"]["greedy"]  # noqa: E731
    sampled = lambda m: m["evaluation"]["sampled"]  # noqa: E731
    arrays = {"steps": stack(lambda m: greedy(m)["steps"][..., 0]).astype(np.int32),
              "collisions": stack(lambda m: greedy(m)["collisions"][..., 0]).astype(np.int32),
              "returns": stack(lambda m: greedy(m)["return"][..., 0]),
              "truncated": ~stack(lambda m: greedy(m)["arrived"][..., 0]),
              "sampled_steps": stack(lambda m: sampled(m)["steps"].mean(-1)),
              "sampled_arrived": stack(lambda m: sampled(m)["arrived"].mean(-1)),
              "training_returns": stack(lambda m: m["returns"])}
    arrays["coordinations"] = np.zeros_like(arrays["steps"])
    evaluation = {}
    for prefix, part in (("", greedy), ("sampled_", sampled)):
        final = {k: stack(lambda m: part(m)[k][:, -1]) for k in
                 ("steps", "collisions", "arrived", "own_steps")}
        evaluation.update({prefix + k: v for k, v in final.items()})
    evaluation["coordinations"] = np.zeros_like(evaluation["steps"])
    return arrays, evaluation


def run_deep(plan: DeepPlan, out, force: bool = False, quiet: bool = False,
             command: list[str] | None = None) -> Path:
    """Train every grid point and write the result directory ``out`` (checked first; on an
    interruption nothing is written)."""
    from twoobserve_jax.world.mapfile import load_map

    check_result_dir(out, force)
    begin = time.perf_counter()
    metrics, compile_seconds = [], 0.0
    for index in range(len(plan.configs)):
        point_metrics, compile_s, _ = train_point(plan, index, quiet)
        metrics.append(point_metrics)
        compile_seconds += compile_s
    arrays, evaluation = result_arrays(metrics)
    grid_map = load_map(plan.map_name)
    first = plan.configs[0]
    config = {
        "kind": "deep", "learner": plan.learner, "observation": plan.observation,
        "map": {"name": grid_map.name, "text": grid_map.text}, "seeds": plan.seeds,
        "episodes": int(arrays["steps"].shape[-1]), "checkpoints": int(arrays["steps"].shape[-1]),
        "env_steps": checkpoint_steps(first), "max_steps": first["ENV_KWARGS"]["max_steps"],
        "grid": {k: list(v) for k, v in plan.grid.items()}, "points": plan.points,
        "metrics_shape": list(arrays["steps"].shape), "configs": plan.configs,
        "wall_seconds": time.perf_counter() - begin, "compile_seconds": compile_seconds,
        "useful_steps": int(checkpoint_steps(first)[-1]) * plan.seeds * len(plan.configs),
        "versions": versions(), "command": command}
    files = {"metrics.npz": lambda p: savez(p, arrays),
             "evaluation.npz": lambda p: savez(p, evaluation),
             "config.json": lambda p: p.write_text(json.dumps(config, indent=2))}
    return write_directory(out, files, force)


__all__ = ["LEARNERS", "DeepPlan", "parse_value", "plan_deep", "run_deep"]
