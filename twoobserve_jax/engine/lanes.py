"""What a lane carries between steps and what a block gives back: the engine's data types.

A lane is one (grid point, seed) pair running its own stream of episodes. Its state is a
pytree of arrays with a leading lane axis; a block advances a set of lanes ``BLOCK_STEPS``
steps and returns the rows of the episodes they ended.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax.options import episode_metrics
from twoobserve_jax.world import env as environment
from twoobserve_jax.world import search

# Steps per block. Part of the random stream's definition: block b's words are drawn from
# fold_in(lane key, b), so changing it changes every result.
BLOCK_STEPS = 512
# Per-episode counters and metrics are 64-bit: one episode can pass 2**31 steps (a float32
# trap, unbounded), and so can its summed penalties.
COUNTER_DTYPE = jnp.int64
METRIC_NAMES = ("steps", "collisions", "wall_bumps", "coordinations", "truncated")
STEPS = 0  # LaneState.counters' first column


def n_metrics(learner: str, n_agents: int) -> int:
    """An episode's metrics row: METRIC_NAMES, each agent's return, then the learner's
    per-agent counts (``options.EPISODE_METRICS``)."""
    return len(METRIC_NAMES) + n_agents * (1 + len(episode_metrics(learner)))


class LaneState(NamedTuple):
    """Everything a set of B lanes carries (leading axis B on every leaf).

    lane: [B] int32, the lane's index in its program (-1 for a padding lane).
    key: [B, 2] uint32, the lane's random stream.
    hp: HParams of [B] leaves.
    learner: the learner's state.
    env: EnvState of [B, n] leaves.
    episode: [B] int32, the current episode's index (== E once the lane is done).
    counters: [B, 4 + n] int64, the current episode so far: steps, collisions, wall bumps,
      coordinations, then each agent's return. One array updated in one expression: XLA:CPU
      gives every carried array its own work, so five arrays cost five times one.
    choice: [B, n + 1] int32, the next step's actions and whether it coordinates, and
    extra: that choice's ``Decision.extra``: chosen at the end of the step before (for a
      block's first step, at the end of the block before; for the run's first, by ``init``),
      so a block compiles the learner's ``act`` once, in its loop.
    """

    lane: jnp.ndarray
    key: jnp.ndarray
    hp: Any
    learner: Any
    env: environment.EnvState
    episode: jnp.ndarray
    counters: jnp.ndarray
    choice: jnp.ndarray
    extra: Any

    @property
    def steps(self) -> jnp.ndarray:
        return self.counters[:, STEPS]


class BlockOutput(NamedTuple):
    """What one call of a chunk's block returns besides the lane state, for its B lanes.

    rows: [B, K, M] int64, the metrics of the episodes each lane ended in the call, in order;
      row k is episode first + k.
    lane: [B] int32, each lane's index in its program (-1: padding).
    first: [B] int32, each lane's episode index when the call started.
    ended: [B] int32, how many episodes each lane ended (its rows 0..ended-1 are filled).
    live, episodes_done, longest: [1], lanes still running, episodes ended so far, and the
      longest current episode.
    blocks: the blocks run: [1] for a wide chunk (its lanes run together), [B] per lane for
      a serial chunk.
    """

    rows: jnp.ndarray
    lane: jnp.ndarray
    first: jnp.ndarray
    ended: jnp.ndarray
    live: jnp.ndarray
    episodes_done: jnp.ndarray
    longest: jnp.ndarray
    blocks: jnp.ndarray


def episode_rows_per_block(tables: environment.EnvTables, max_steps: int | None,
                           fewest_steps: int | None = None) -> int:
    """How many episodes one lane can end in one block: the one under way when the block
    starts, then at most one per shortest possible episode (the cap if shorter).
    ``fewest_steps``: the map's (``world.facts``), searched from ``tables`` when not given."""
    if fewest_steps is None:
        fewest_steps = search.fewest_steps(tables)
    shortest = max(1, fewest_steps)
    if max_steps is not None:
        shortest = min(shortest, max_steps)
    return 1 + (BLOCK_STEPS - 1) // shortest


def check_x64() -> None:
    """The engine's counters are 64-bit: it must run with 64-bit JAX types enabled."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError("the engine needs 64-bit JAX types: build and execute programs "
                           "inside `with jax.enable_x64(True):` (api.run_experiment does this "
                           "itself, and restores the setting afterwards)")


class Position(NamedTuple):
    """Where a run stands between calls: enough, with the lane state, to go on from there
    (block b's random words depend on the lane keys and b alone)."""

    block_index: int = 0
    executed_lane_steps: int = 0
    useful_steps: int = 0
    elapsed: float = 0.0
