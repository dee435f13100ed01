"""The batched runner: a whole grid of (grid point, seed) lanes as one compiled program.

Each lane runs its own stream of episodes: when its episode ends it writes
that episode's metrics at the episode's index and resets, so short and long
episodes of different lanes never wait for each other. The compiled program
advances a batch of lanes ``BLOCK_STEPS`` steps (a ``lax.scan``; no
``while_loop`` or ``cond`` under ``vmap``: finished lanes are masked
arithmetically). Between blocks the Python driver reports progress, and when
the live lanes fit a smaller bucket the program first moves them to the front
and then runs only that many (a ``lax.switch`` on the bucket, outside any
vmap), so work follows the live lanes.

Random numbers: lane (g, s) owns a key derived from seed s alone; block b's
words are drawn in bulk from fold_in(key, b), so a seed's results never
depend on which other seeds or grid points ran beside it, nor on the bucket
it ran in. ``BLOCK_STEPS`` is part of that stream's definition.

Data flow: tables (env) + learner -> LaneState -> metrics [lanes, E, M].
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax import env as environment
from twoobserve_jax import rng
from twoobserve_jax.learners import HParams, Learner

BLOCK_STEPS = 512
# No step cap: the paper does not bound episodes ("to allow agents to find the goal without
# time limit"), and a cap changes results (SPEC, Dynamics). A cap is for sweeps.
DEFAULT_MAX_STEPS = None
# Per-episode counters and metrics: one episode can pass 2**31 steps (a float32 trap, unbounded),
# and so can its summed penalties, so they are 64-bit (the runner runs under jax.enable_x64).
COUNTER_DTYPE = jnp.int64
BUCKET_RATIO = 2
# Halving stops here; below it the tail buckets are TAIL_BUCKETS. A step of one lane costs a
# quarter of a 16-lane step (pinned, 2observe: 3.7 against 13.7 us), and an unbounded run's
# wall time is often one trapped lane's 10^7-10^8-step episode, so the last lane runs alone
# (one more branch: about 0.5 s more compile for il).
MIN_BUCKET = 16
TAIL_BUCKETS = (1,)
METRIC_NAMES = ("steps", "collisions", "wall_bumps", "coordinations", "truncated")


class LaneState(NamedTuple):
    """Everything one batch of B lanes carries (leading axis B on every leaf).

    lane: [B] int32, the lane's row in the metrics buffer.
    key: [B, 2] uint32, the lane's random stream.
    hp: HParams of [B] leaves.
    learner: the learner's state.
    env: EnvState of [B, n] leaves.
    episode: [B] int32, the current episode's index (== E once the lane is done).
    steps, collisions, wall_bumps, coordinations: [B] int64, the current episode so far.
    returns: [B, n] int64, the current episode's return per agent so far.
    """

    lane: jnp.ndarray
    key: jnp.ndarray
    hp: HParams
    learner: Any
    env: environment.EnvState
    episode: jnp.ndarray
    steps: jnp.ndarray
    collisions: jnp.ndarray
    wall_bumps: jnp.ndarray
    coordinations: jnp.ndarray
    returns: jnp.ndarray


def bucket_sizes(n_lanes: int, ratio: int = BUCKET_RATIO, smallest: int = MIN_BUCKET,
                 tail: tuple[int, ...] = TAIL_BUCKETS) -> tuple[int, ...]:
    """Batch sizes the live lanes are moved between, largest first: n, n/ratio, ... while
    above ``smallest``, then the ``tail`` sizes below the last."""
    sizes = [n_lanes]
    while sizes[-1] > smallest:
        sizes.append(-(-sizes[-1] // ratio))
    sizes += [size for size in tail if size < sizes[-1]]
    return tuple(sizes)


def bucket_for(live: int, sizes: Sequence[int]) -> int:
    """The index of the smallest bucket that holds ``live`` lanes."""
    return max(i for i, size in enumerate(sizes) if size >= live)


@dataclasses.dataclass
class Program:
    """One compiled experiment program and its inputs.

    ``init()`` gives the first lane state and metrics buffer; ``block(...)`` runs one
    block on every device; ``sizes`` are the buckets of one device's ``lanes_per_device``
    lanes (the last device's tail is padded with lanes that start finished)."""

    learner: Learner
    tables: environment.EnvTables
    n_lanes: int
    episodes: int
    max_steps: int | None
    sizes: tuple[int, ...]
    init: Callable
    block: Callable
    n_devices: int = 1
    lanes_per_device: int = 0
    lane_sharding: Any = None

    def per_device(self, values: np.ndarray):
        """One value per device as the program's input (a lane-sharded global array)."""
        if self.lane_sharding is None:
            return values
        return jax.make_array_from_callback(values.shape, self.lane_sharding,
                                            lambda index: values[index])


def to_host(x) -> np.ndarray:
    """A (possibly multi-process, sharded) array as one NumPy array on every process."""
    if jax.process_count() > 1 and not getattr(x, "is_fully_addressable", True):
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def check_x64() -> None:
    """The runner's counters are 64-bit: it must run with 64-bit JAX types enabled."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError("the runner needs 64-bit JAX types: build and execute programs "
                           "inside `with jax.enable_x64(True):` (api.run_experiment does this "
                           "itself, and restores the setting afterwards)")


def make_program(learner: Learner, tables: environment.EnvTables, hp: HParams, seeds: np.ndarray,
                 episodes: int, max_steps: int | None = DEFAULT_MAX_STEPS,
                 init_learner: Any = None, devices: Sequence[Any] | None = None) -> Program:
    """Build the program for lanes with per-lane hyperparameters ``hp`` ([N] leaves) and seeds
    ``seeds`` ([N] ints). ``max_steps``: the per-episode step cap, None for unbounded episodes.
    ``init_learner``, if given, replaces the learner's initial state (a pytree with leading
    axis N). With several ``devices`` the lane axis is split over them (``shard_map``): each
    device runs its own lanes, buckets and compaction. Call it, and ``execute``, inside
    ``jax.enable_x64(True)``."""
    check_x64()
    tables = environment.EnvTables(*map(jnp.asarray, tables))
    n_lanes = int(np.asarray(seeds).shape[0])
    n_agents = tables.n_agents
    devices = list(devices) if devices else [jax.devices()[0]]
    n_devices = len(devices)
    per_device = -(-n_lanes // n_devices)
    padded = per_device * n_devices
    sizes = bucket_sizes(per_device)
    n_metrics = len(METRIC_NAMES) + n_agents

    def pad(x):
        x = jnp.asarray(x)
        return jnp.concatenate([x, jnp.repeat(x[-1:], padded - n_lanes, 0)]) \
            if padded > n_lanes else x

    def init():
        stream, init_keys = rng.split_lane_keys(pad(seeds))
        lane_hp = jax.tree.map(pad, hp)
        learner_state = (learner.init(init_keys, tables, lane_hp) if init_learner is None
                         else jax.tree.map(pad, init_learner))
        start = environment.reset(tables, (padded,))
        learner_state = learner.sync(learner_state, tables, start)
        zeros = jnp.zeros(padded, COUNTER_DTYPE)
        # Padding lanes start with every episode done: they never act or write.
        episode = jnp.where(jnp.arange(padded) < n_lanes, 0, episodes).astype(jnp.int32)
        local_lane = jnp.tile(jnp.arange(per_device, dtype=jnp.int32), n_devices)
        state = LaneState(lane=local_lane, key=stream, hp=lane_hp,
                          learner=learner_state, env=start,
                          episode=episode, steps=zeros, collisions=zeros, wall_bumps=zeros,
                          coordinations=zeros,
                          returns=jnp.zeros((padded, n_agents), COUNTER_DTYPE))
        metrics = jnp.zeros((padded, episodes, n_metrics), COUNTER_DTYPE)
        return state, metrics

    def lane_step(carry, words):
        state, metrics = carry
        live = state.episode < episodes
        actions, decision = learner.act(state.learner, tables, state.env, words, state.hp)
        next_env, result = environment.step(tables, state.env, actions)
        steps = state.steps + 1
        truncated = (jnp.zeros_like(result.done) if max_steps is None
                     else ~result.done & (steps >= max_steps))
        ended = (result.done | truncated) & live
        learner_state = learner.update(state.learner, tables, state.env, actions, decision,
                                       next_env, result, state.hp, live, ended)
        collisions = state.collisions + result.collisions
        wall_bumps = state.wall_bumps + sum(result.bumped[:, i].astype(COUNTER_DTYPE)
                                             for i in range(n_agents))
        coordinations = state.coordinations + decision.coordinated.astype(COUNTER_DTYPE)
        returns = state.returns + result.reward
        row = jnp.concatenate([jnp.stack([steps, collisions, wall_bumps, coordinations,
                                          truncated.astype(COUNTER_DTYPE)], -1), returns], -1)
        # Lanes whose episode goes on write to index E, which mode="drop" discards.
        metrics = metrics.at[state.lane, jnp.where(ended, state.episode, episodes)].set(
            row, mode="drop")
        keep = ~ended
        fresh = environment.reset(tables, ended.shape)
        env_state = environment.EnvState(pos=jnp.where(ended[:, None], fresh.pos, next_env.pos),
                                         active=jnp.where(ended[:, None], fresh.active,
                                                          next_env.active))
        state = state._replace(
            learner=learner_state, env=env_state, episode=state.episode + ended,
            steps=steps * keep, collisions=collisions * keep, wall_bumps=wall_bumps * keep,
            coordinations=coordinations * keep, returns=returns * keep[:, None])
        return (state, metrics), None

    def run_bucket(size, state, metrics, block_index):
        part = jax.tree.map(lambda x: x[:size], state)
        words = rng.block_words(part.key, block_index, BLOCK_STEPS, learner.n_words)
        (part, metrics), _ = jax.lax.scan(lane_step, (part, metrics), words)
        state = jax.tree.map(lambda full, p: jax.lax.dynamic_update_slice_in_dim(full, p, 0, 0),
                             state, part)
        return state, metrics

    def live_first(state):
        order = jnp.argsort(state.episode >= episodes, stable=True)
        return jax.tree.map(lambda x: x[order], state)

    branches = [lambda s, m, b, size=size: run_bucket(size, s, m, b) for size in sizes]

    def device_block(state, metrics, block_index, bucket, compact):
        """One device's block; bucket and compact are this device's, shape [1]."""
        state = jax.lax.cond(compact[0], live_first, lambda s: s, state)
        state, metrics = jax.lax.switch(bucket[0], branches, state, metrics, block_index)
        running = state.episode < episodes
        live = running.sum()[None]
        longest = jnp.where(running, state.steps, 0).max()[None]
        return state, metrics, live, state.episode.sum()[None], longest

    lane_sharding = None
    if n_devices == 1:
        block = device_block
        init_fn = jax.jit(init)
    else:
        lanes = jax.sharding.PartitionSpec("lanes")
        mesh = jax.sharding.Mesh(np.asarray(devices), ("lanes",))
        lane_sharding = jax.sharding.NamedSharding(mesh, lanes)
        block = jax.shard_map(device_block, mesh=mesh,
                              in_specs=(lanes, lanes, jax.sharding.PartitionSpec(), lanes, lanes),
                              out_specs=(lanes, lanes, lanes, lanes, lanes))
        # Each process builds only its own devices' lanes.
        init_fn = jax.jit(init, out_shardings=lane_sharding)
    # Donated: the lane state and the metrics buffer are updated in place, not copied per block.
    block = jax.jit(block, donate_argnums=(0, 1))
    return Program(learner=learner, tables=tables, n_lanes=n_lanes, episodes=episodes,
                   max_steps=max_steps, sizes=sizes, init=init_fn, block=block,
                   n_devices=n_devices, lanes_per_device=per_device, lane_sharding=lane_sharding)


class RunStats(NamedTuple):
    wall_seconds: float
    compile_seconds: float
    useful_steps: int
    executed_lane_steps: int
    blocks: int

    @property
    def utilisation(self) -> float:
        return self.useful_steps / max(self.executed_lane_steps, 1)


class Progress(NamedTuple):
    """What the driver reports after each block (elapsed: seconds since compiling ended).

    longest_episode: the most steps any live lane's current episode has taken so far;
    sequential_steps: steps every live lane has advanced (blocks x BLOCK_STEPS), the
    distance a lane in one long episode has covered."""

    episodes_done: int
    episodes_total: int
    executed_lane_steps: int
    live_lanes: int
    elapsed: float
    longest_episode: int = 0
    sequential_steps: int = 0


def execute(program: Program, progress: Callable[[Progress], None] | None = None):
    """Run a program to the end. Returns (final LaneState in lane order, metrics [N, E, M]
    as NumPy, RunStats). KeyboardInterrupt propagates after the current block."""
    start = time.perf_counter()
    state, metrics = program.init()
    devices = program.n_devices
    bucket = np.zeros(devices, np.int32)
    no_compact = np.zeros(devices, bool)
    compiled = program.block.lower(state, metrics, jnp.int32(0), program.per_device(bucket),
                                   program.per_device(no_compact)).compile()
    compile_seconds = time.perf_counter() - start
    running = time.perf_counter()
    sizes, total = program.sizes, program.n_lanes * program.episodes
    per_device = program.lanes_per_device
    # Real lanes fill the devices in order; the padding may span several trailing devices.
    live = np.clip(program.n_lanes - np.arange(devices) * per_device, 0, per_device)
    padding_done = (devices * per_device - program.n_lanes) * program.episodes
    executed, block_index = 0, 0
    while live.sum() > 0:
        wanted = np.array([bucket_for(max(int(n), 1), sizes) for n in live], np.int32)
        compact = wanted != bucket
        bucket = wanted
        state, metrics, live_arr, done_arr, longest_arr = compiled(
            state, metrics, jnp.int32(block_index), program.per_device(bucket),
            program.per_device(compact))
        executed += sum(sizes[b] for b in bucket) * BLOCK_STEPS
        block_index += 1
        live = to_host(live_arr)
        if progress is not None:
            progress(Progress(int(to_host(done_arr).sum()) - padding_done, total, executed,
                              int(live.sum()), time.perf_counter() - running,
                              int(to_host(longest_arr).max()), block_index * BLOCK_STEPS))
    # Rows of the metrics buffer and the lane ids are per device; back to global lane order.
    offsets = np.repeat(np.arange(devices) * program.lanes_per_device, program.lanes_per_device)
    order = np.argsort(to_host(state.lane) + offsets)[:program.n_lanes]
    state = jax.tree.map(lambda x: to_host(x)[order], state)
    metrics = to_host(metrics)[:program.n_lanes]
    stats = RunStats(wall_seconds=time.perf_counter() - start, compile_seconds=compile_seconds,
                     useful_steps=int(metrics[..., 0].sum(dtype=np.int64)),
                     executed_lane_steps=executed, blocks=block_index)
    return state, metrics, stats


# Instructions of a compiled loop body that launch no kernel of their own.
_FREE_OPS = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant"}


def step_kernels(program: Program) -> dict[str, int]:
    """The kernels one step of ``program`` launches, by kind ({"fusion": 20, "copy": 10, ...}),
    read from the compiled text: the body of its largest while loop (the scan over a block's
    steps; every bucket's scan compiles to the same body). On XLA:CPU each costs about 0.1 us whatever
    the batch, so at small batches their count is the step's cost. Deterministic: a measure
    for tests, where a time is not."""
    import re
    from collections import Counter

    state, metrics = jax.eval_shape(program.init)
    devices = program.n_devices
    text = program.block.lower(state, metrics, jnp.int32(0),
                               program.per_device(np.zeros(devices, np.int32)),
                               program.per_device(np.zeros(devices, bool))).compile().as_text()
    bodies, name, lines = {}, None, []
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) \(.*\{$", line)
        if head:
            name, lines = head.group(1), []
        elif line.startswith("}"):
            if name:
                bodies[name] = lines
            name = None
        elif name:
            lines.append(line)
    best: Counter = Counter()
    for body in set(re.findall(r"while\(.*?body=%?([\w.\-]+)", text)):
        ops = Counter(m.group(1) for m in (
            re.match(r"\s*(?:ROOT )?%?[\w.\-]+ = .*? ([a-z][\w\-]*)\(", line)
            for line in bodies.get(body, [])) if m and m.group(1) not in _FREE_OPS)
        if sum(ops.values()) > sum(best.values()):
            best = ops
    return dict(best)
