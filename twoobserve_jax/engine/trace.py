"""Where the agents go: a lane's next steps as the engine runs them, with every agent's cell
after each step. The same lane step and the same random words as a block (``engine.block``),
so a traced lane continues exactly as the run would: what a trapped lane does while it
stays trapped (``scripts/trap_figures.py``).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from twoobserve_jax.engine.block import make_lane_step, next_step_words, pack, unpack
from twoobserve_jax.engine.lanes import COUNTER_DTYPE, LaneState, episode_rows_per_block, n_metrics
from twoobserve_jax.learners import Learner
from twoobserve_jax.world import env as environment


def make_trace(learner: Learner, tables: environment.EnvTables,
               max_steps: int | None) -> Callable:
    """trace(state, block_index, limits, blocks) -> (state after ``blocks`` blocks, cells
    [blocks * BLOCK_STEPS, B, n] int32): the lanes ``state`` run blocks ``block_index``, ...
    and each agent's cell after every step. Jit it with ``blocks`` static."""
    lane_step = make_lane_step(learner, tables, max_steps)
    n_agents = tables.n_agents
    rows_per_block = episode_rows_per_block(tables, max_steps)
    n_columns = n_metrics(learner.name, n_agents)

    def step(first, limits, carry, words):
        carry, _ = lane_step(first, limits, carry, words)
        return carry, carry[1][:, :n_agents]  # the packed ints start with the positions

    def one_block(carry, block_index, limits):
        part = carry
        first = part.episode
        rows = jnp.zeros((first.shape[0], rows_per_block + 1, n_columns), COUNTER_DTYPE)
        next_words = next_step_words(part.key, block_index, learner.n_words)
        (part, ints, extra, _), cells = jax.lax.scan(
            lambda c, w: step(first, limits, c, w), (*pack(part), rows), next_words)
        return unpack(part, ints, extra, n_agents), cells

    def trace(state: LaneState, block_index, limits, blocks: int):
        def body(part, offset):
            return one_block(part, block_index + offset, limits)
        state, cells = jax.lax.scan(body, state, jnp.arange(blocks))
        return state, cells.reshape(-1, *cells.shape[2:])
    return trace
