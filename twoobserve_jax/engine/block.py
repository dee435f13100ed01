"""One experiment's compiled work as pure functions: the initial lane state, one step of
every lane, a block of ``BLOCK_STEPS`` steps, and the two kinds of chunk that call blocks.

``make_blocks(learner, tables, max_steps)`` closes over the learner and the map's tables
and returns ``Blocks``: ``init(seeds, hp, init_learner)`` and, per chunk size, a wide
chunk's or a serial chunk's call ``(state, block_index, limits, blocks) -> (state,
BlockOutput)``. Nothing here jits, compiles, or touches the host: ``engine.program`` does.

Each lane runs its own stream of episodes: when its episode ends it writes that episode's
metrics to the call's output rows and resets, so short and long episodes of different lanes
never wait for each other. A block is a ``lax.scan`` over its steps; no ``while_loop`` or
``cond`` runs on traced values under a batch (finished lanes are masked arithmetically).

- A wide chunk runs its B lanes together, a few blocks a call (a ``while_loop`` that stops
  once none is live): the shape a GPU wants.
- A serial chunk runs its lanes one after another in one call, each as a one-lane chunk of
  several blocks, and skips a finished lane (``lax.cond``): on XLA:CPU a lane alone costs
  about what it costs in a wide batch, and a finished lane costs nothing.

``limits`` ([2] int64: episodes per lane, step cap or 0) are inputs, not constants, so runs
that differ only in them share one executable.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from twoobserve_jax.engine.lanes import (BLOCK_STEPS, COUNTER_DTYPE, STEPS, BlockOutput,
                                         LaneState, episode_rows_per_block, n_metrics)
from twoobserve_jax.learners import Learner
from twoobserve_jax.learners.base import Decision
from twoobserve_jax.primitives import rng, writes
from twoobserve_jax.world import env as environment


class Blocks(NamedTuple):
    """The pure functions of one experiment (see the module docstring).

    init: (seeds [N] uint32, hp [N] leaves, init_learner or None) -> LaneState of N lanes.
    wide: (size, blocks a call) -> a wide chunk's call.
    serial: (size, blocks a call) -> a serial chunk's call.
    rows_per_block: how many episodes a lane can end in one block.
    """

    init: Callable
    wide: Callable
    serial: Callable
    rows_per_block: int


def make_blocks(learner: Learner, tables: environment.EnvTables,
                max_steps: int | None) -> Blocks:
    """The pure functions of ``learner`` on ``tables`` (device arrays); ``max_steps``: whether
    episodes are capped (None: unbounded; the cap's value is an input, ``limits[1]``)."""
    rows_per_block = episode_rows_per_block(tables, max_steps)
    n_agents = tables.n_agents
    n_columns = n_metrics(learner.name, n_agents)

    def encode_choice(actions, decision):
        return jnp.concatenate([actions, decision.coordinated.astype(jnp.int32)[:, None]], -1)

    def init(seeds, hp, init_learner):
        n_lanes = seeds.shape[0]
        stream, init_keys = rng.split_lane_keys(seeds)
        learner_state = (learner.init(init_keys, tables, hp) if init_learner is None
                         else init_learner)
        start = environment.reset(tables, (n_lanes,))
        learner_state = learner.sync(learner_state, tables, start)
        # Block 0's first step, chosen from that step's words (block_words(key, 0, 1)[0]).
        actions, decision = learner.act(learner_state, tables, start,
                                        rng.block_words(stream, 0, 1, learner.n_words)[0], hp)
        return LaneState(lane=jnp.arange(n_lanes, dtype=jnp.int32), key=stream, hp=hp,
                         learner=learner_state, env=start,
                         episode=jnp.zeros((n_lanes,), jnp.int32),
                         counters=jnp.zeros((n_lanes, 4 + n_agents), COUNTER_DTYPE),
                         choice=encode_choice(actions, decision), extra=decision.extra)

    # Inside a block, positions, active flags, the episode index and the next step's chosen
    # actions and coordination flag travel as one int32 array [B, 3n + 2] (one carried array:
    # one update instead of five).
    def pack(state):
        ints = jnp.concatenate([state.env.pos, state.env.active.astype(jnp.int32),
                                state.episode[:, None], state.choice], -1)
        return state._replace(env=None, episode=None, choice=None, extra=None), ints, state.extra

    def unpack(state, ints, extra):
        n = n_agents
        return state._replace(env=environment.EnvState(pos=ints[:, :n],
                                                       active=ints[:, n:2 * n] != 0),
                              episode=ints[:, 2 * n], choice=ints[:, 2 * n + 1:], extra=extra)

    def lane_step(first, limits, carry, next_words):
        """One step of every lane. The step's actions were chosen at the end of the step before
        (carried): XLA:CPU otherwise fuses the choice into each of its consumers and computes
        it again in each, per element of their outputs."""
        state, ints, extra, rows = carry
        state = unpack(state, ints, extra)
        actions = state.choice[:, :n_agents]
        decision = Decision(state.choice[:, n_agents] != 0, state.extra)
        live = state.episode < limits[0]
        next_env, result = environment.step(tables, state.env, actions)
        bumps = sum(result.bumped[:, i].astype(COUNTER_DTYPE) for i in range(n_agents))
        counters = state.counters + jnp.concatenate(
            [jnp.stack([jnp.ones_like(bumps), result.collisions.astype(COUNTER_DTYPE), bumps,
                        decision.coordinated.astype(COUNTER_DTYPE)], -1),
             result.reward.astype(COUNTER_DTYPE)], -1)
        steps = counters[:, STEPS]
        truncated = (jnp.zeros_like(result.done) if max_steps is None
                     else ~result.done & (steps >= limits[1]))
        ended = (result.done | truncated) & live
        learner_state = learner.update(state.learner, tables, state.env, actions, decision,
                                       next_env, result, state.hp, live, ended)
        counts = ([] if learner.episode_counts is None
                  else [learner.episode_counts(learner_state).astype(COUNTER_DTYPE)])
        row = jnp.concatenate([counters[:, :4], truncated.astype(COUNTER_DTYPE)[:, None],
                               counters[:, 4:], *counts], -1)
        # Lanes whose episode goes on write the spare row past the call's rows.
        slot = jnp.where(ended, state.episode - first, rows.shape[1] - 1)
        rows = writes.set_rows(rows, slot, row)
        keep = ~ended
        fresh = environment.reset(tables, ended.shape)
        env_state = environment.EnvState(pos=jnp.where(ended[:, None], fresh.pos, next_env.pos),
                                         active=jnp.where(ended[:, None], fresh.active,
                                                          next_env.active))
        next_actions, next_decision = learner.act(learner_state, tables, env_state, next_words,
                                                  state.hp)
        state = state._replace(learner=learner_state, env=env_state,
                               episode=state.episode + ended, counters=counters * keep[:, None],
                               choice=encode_choice(next_actions, next_decision),
                               extra=next_decision.extra)
        return (*pack(state), rows), None

    def block_steps(part, rows, first, block_index, limits):
        """Block ``block_index``'s BLOCK_STEPS steps of the lanes ``part``, the episodes they
        end written into ``rows`` (a lane's episode e at row e - first)."""
        # Step t chooses step t + 1's actions from that step's words; the last step chooses the
        # next block's first from its words (block_words(key, b + 1, 1)[0]).
        next_words = jnp.concatenate(
            [rng.block_words(part.key, block_index, BLOCK_STEPS - 1, learner.n_words,
                             first_step=1),
             rng.block_words(part.key, block_index + 1, 1, learner.n_words)], 0)
        step = functools.partial(lane_step, first, limits)
        (part, ints, extra, rows), _ = jax.lax.scan(step, (*pack(part), rows), next_words)
        return unpack(part, ints, extra), rows

    def chunk_blocks(part, block_index, limits, blocks, capacity):
        """Blocks ``block_index``, ... of the lanes ``part`` (at most ``blocks``, at most
        ``capacity``; none after one that leaves no lane live): (part, rows [B, capacity *
        rows_per_block + 1, M], blocks run, episodes at the start)."""
        first = part.episode
        rows = jnp.zeros((first.shape[0], capacity * rows_per_block + 1, n_columns),
                         COUNTER_DTYPE)
        none = jnp.zeros((), jnp.int32)
        if capacity == 1:
            part, rows = block_steps(part, rows, first, block_index, limits)
            return part, rows, none + 1, first

        def more(carry):
            ran, part, _ = carry
            return (ran < blocks) & (part.episode < limits[0]).any()

        def one_block(carry):
            ran, part, rows = carry
            return (ran + 1, *block_steps(part, rows, first, block_index + ran, limits))

        ran, part, rows = jax.lax.while_loop(more, one_block, (none, part, rows))
        return part, rows, ran, first

    def output(state, rows, first, limits, blocks):
        running = state.episode < limits[0]
        longest = jnp.where(running, state.steps, 0).max()
        return BlockOutput(rows=rows[:, :-1], lane=state.lane, first=first,
                           ended=state.episode - first, live=running.sum()[None],
                           episodes_done=state.episode.sum()[None], longest=longest[None],
                           blocks=blocks)

    def wide(size, per_call):
        del size  # the chunk's state has it

        def call(state, block_index, limits, blocks):
            state, rows, ran, first = chunk_blocks(state, block_index, limits, blocks, per_call)
            return state, output(state, rows, first, limits, ran[None])
        return call

    def serial(size, per_call):
        def call(state, block_index, limits, blocks):
            first = state.episode
            rows = jnp.zeros((size, per_call * rows_per_block + 1, n_columns), COUNTER_DTYPE)
            ran = jnp.zeros((size,), jnp.int32)

            def run_lane(i, carry):
                state, rows, ran = carry
                lane = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, i, 1), state)
                lane, lane_rows, lane_ran, _ = chunk_blocks(lane, block_index, limits, blocks,
                                                            per_call)
                state = jax.tree.map(
                    lambda full, p: jax.lax.dynamic_update_slice_in_dim(full, p, i, 0),
                    state, lane)
                return (state, jax.lax.dynamic_update_slice_in_dim(rows, lane_rows, i, 0),
                        jax.lax.dynamic_update_slice_in_dim(ran, lane_ran[None], i, 0))

            def one_lane(i, carry):
                # A finished lane is not copied out and back (a trapped lane's chunk is
                # mostly those).
                return jax.lax.cond(carry[0].episode[i] < limits[0], run_lane,
                                    lambda i, c: c, i, carry)

            state, rows, ran = jax.lax.fori_loop(0, size, one_lane, (state, rows, ran))
            return state, output(state, rows, first, limits, ran)
        return call

    return Blocks(init=init, wide=wide, serial=serial, rows_per_block=rows_per_block)

