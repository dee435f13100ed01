"""One experiment's compiled work as pure functions: the initial lane state, one step of
every lane, a block of ``BLOCK_STEPS`` steps, and the two kinds of chunk that call blocks.

``make_blocks(learner, tables, max_steps)`` closes over the learner and the map's tables
and returns ``Blocks``: ``init(seeds, hp, init_learner)`` and, per chunk size, a wide
chunk's or a serial chunk's call ``(state, block_index, limits, blocks) -> (state,
BlockOutput)``. It is built from named pieces, bottom up: ``make_lane_step`` (one step of
every lane), ``make_chunk_blocks`` (a chunk's blocks, each a scan of steps), and
``make_wide`` and ``make_serial`` (the two kinds of call). Nothing here jits, compiles, or
touches the host: ``engine.program`` does.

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


def encode_choice(actions: jnp.ndarray, decision: Decision) -> jnp.ndarray:
    """[B, n + 1] int32: the next step's actions and its coordination flag."""
    return jnp.concatenate([actions, decision.coordinated.astype(jnp.int32)[:, None]], -1)


def make_init(learner: Learner, tables: environment.EnvTables) -> Callable:
    """init(seeds [N], hp, init_learner or None) -> the LaneState of N lanes, each at its
    first episode's start with its first step's actions chosen."""
    n_agents = tables.n_agents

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
    return init


# Inside a block, positions, active flags, the episode index and the next step's chosen
# actions and coordination flag travel as one int32 array [B, 3n + 2] (one carried array:
# one update instead of five).
def pack(state: LaneState):
    """(state without those fields, their int32 array, the decision's extra)."""
    ints = jnp.concatenate([state.env.pos, state.env.active.astype(jnp.int32),
                            state.episode[:, None], state.choice], -1)
    return state._replace(env=None, episode=None, choice=None, extra=None), ints, state.extra


def unpack(state: LaneState, ints: jnp.ndarray, extra, n_agents: int) -> LaneState:
    """``pack``'s inverse."""
    n = n_agents
    return state._replace(env=environment.EnvState(pos=ints[:, :n],
                                                   active=ints[:, n:2 * n] != 0),
                          episode=ints[:, 2 * n], choice=ints[:, 2 * n + 1:], extra=extra)


def counted(counters: jnp.ndarray, result, decision: Decision, n_agents: int) -> jnp.ndarray:
    """The episode's counters [B, 4 + n] (steps, collisions, bumps, coordinations, each
    agent's reward) after one more step."""
    bumps = sum(result.bumped[:, i].astype(COUNTER_DTYPE) for i in range(n_agents))
    return counters + jnp.concatenate(
        [jnp.stack([jnp.ones_like(bumps), result.collisions.astype(COUNTER_DTYPE), bumps,
                    decision.coordinated.astype(COUNTER_DTYPE)], -1),
         result.reward.astype(COUNTER_DTYPE)], -1)


def episode_row(counters, truncated, learner: Learner, learner_state) -> jnp.ndarray:
    """[B, M]: the metrics row an ending episode writes (the columns of ``lanes.n_metrics``)."""
    counts = ([] if learner.episode_counts is None
              else [learner.episode_counts(learner_state).astype(COUNTER_DTYPE)])
    return jnp.concatenate([counters[:, :4], truncated.astype(COUNTER_DTYPE)[:, None],
                            counters[:, 4:], *counts], -1)


def restarted(tables, ended: jnp.ndarray, next_env) -> environment.EnvState:
    """The lanes' next environment state: the start where their episode ``ended``."""
    fresh = environment.reset(tables, ended.shape)
    return environment.EnvState(pos=jnp.where(ended[:, None], fresh.pos, next_env.pos),
                                active=jnp.where(ended[:, None], fresh.active, next_env.active))


def make_lane_step(learner: Learner, tables: environment.EnvTables,
                   max_steps: int | None) -> Callable:
    """lane_step(first, limits, carry, next_words): one step of every lane, a ``lax.scan``
    body over the packed carry (state, ints, extra, rows)."""
    n_agents = tables.n_agents

    def lane_step(first, limits, carry, next_words):
        """One step of every lane. The step's actions were chosen at the end of the step before
        (carried): XLA:CPU otherwise fuses the choice into each of its consumers and computes
        it again in each, per element of their outputs."""
        state, ints, extra, rows = carry
        state = unpack(state, ints, extra, n_agents)
        actions = state.choice[:, :n_agents]
        decision = Decision(state.choice[:, n_agents] != 0, state.extra)
        live = state.episode < limits[0]
        next_env, result = environment.step(tables, state.env, actions)
        counters = counted(state.counters, result, decision, n_agents)
        steps = counters[:, STEPS]
        truncated = (jnp.zeros_like(result.done) if max_steps is None
                     else ~result.done & (steps >= limits[1]))
        ended = (result.done | truncated) & live
        learner_state = learner.update(state.learner, tables, state.env, actions, decision,
                                       next_env, result, state.hp, live, ended)
        row = episode_row(counters, truncated, learner, learner_state)
        # Lanes whose episode goes on write the spare row past the call's rows.
        slot = jnp.where(ended, state.episode - first, rows.shape[1] - 1)
        rows = writes.set_rows(rows, slot, row)
        keep = ~ended
        env_state = restarted(tables, ended, next_env)
        next_actions, next_decision = learner.act(learner_state, tables, env_state, next_words,
                                                  state.hp)
        state = state._replace(learner=learner_state, env=env_state,
                               episode=state.episode + ended, counters=counters * keep[:, None],
                               choice=encode_choice(next_actions, next_decision),
                               extra=next_decision.extra)
        return (*pack(state), rows), None
    return lane_step


def next_step_words(keys, block_index, n_words: int) -> jnp.ndarray:
    """[BLOCK_STEPS, B, n_words]: the words each step of block ``block_index`` chooses the
    next step's actions from. Step t chooses step t + 1's from that step's words; the last
    step chooses the next block's first from its words (block_words(key, b + 1, 1)[0])."""
    return jnp.concatenate(
        [rng.block_words(keys, block_index, BLOCK_STEPS - 1, n_words, first_step=1),
         rng.block_words(keys, block_index + 1, 1, n_words)], 0)


def make_chunk_blocks(lane_step: Callable, n_words: int, n_agents: int, rows_per_block: int,
                      n_columns: int) -> Callable:
    """chunk_blocks(part, block_index, limits, blocks, capacity): blocks ``block_index``, ...
    of the lanes ``part`` (at most ``blocks``, at most ``capacity``; none after one that leaves
    no lane live) -> (part, rows [B, capacity * rows_per_block + 1, M], blocks run, episodes at
    the start)."""

    def block_steps(part, rows, first, block_index, limits):
        """Block ``block_index``'s BLOCK_STEPS steps of the lanes ``part``, the episodes they
        end written into ``rows`` (a lane's episode e at row e - first)."""
        # The words first, then the packed carry: the order the program was written in.
        next_words = next_step_words(part.key, block_index, n_words)
        step = functools.partial(lane_step, first, limits)
        (part, ints, extra, rows), _ = jax.lax.scan(step, (*pack(part), rows), next_words)
        return unpack(part, ints, extra, n_agents), rows

    def chunk_blocks(part, block_index, limits, blocks, capacity):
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
    return chunk_blocks


def block_output(state: LaneState, rows, first, limits, blocks) -> BlockOutput:
    """What a call returns to the host besides the state (``lanes.BlockOutput``)."""
    running = state.episode < limits[0]
    longest = jnp.where(running, state.steps, 0).max()
    return BlockOutput(rows=rows[:, :-1], lane=state.lane, first=first,
                       ended=state.episode - first, live=running.sum()[None],
                       episodes_done=state.episode.sum()[None], longest=longest[None],
                       blocks=blocks)


def make_wide(chunk_blocks: Callable) -> Callable:
    """wide(size, blocks a call) -> the call of a wide chunk: its lanes together."""
    def wide(size, per_call):
        del size  # the chunk's state has it

        def call(state, block_index, limits, blocks):
            state, rows, ran, first = chunk_blocks(state, block_index, limits, blocks, per_call)
            return state, block_output(state, rows, first, limits, ran[None])
        return call
    return wide


def make_serial(chunk_blocks: Callable, rows_per_block: int, n_columns: int) -> Callable:
    """serial(size, blocks a call) -> the call of a serial chunk: its lanes one after
    another, each a one-lane chunk, a finished lane skipped."""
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
            return state, block_output(state, rows, first, limits, ran)
        return call
    return serial


def make_blocks(learner: Learner, tables: environment.EnvTables,
                max_steps: int | None, fewest_steps: int | None = None) -> Blocks:
    """The pure functions of ``learner`` on ``tables`` (device arrays); ``max_steps``: whether
    episodes are capped (None: unbounded; the cap's value is an input, ``limits[1]``);
    ``fewest_steps``: the map's shortest episode (``episode_rows_per_block``)."""
    rows_per_block = episode_rows_per_block(tables, max_steps, fewest_steps)
    n_columns = n_metrics(learner.name, tables.n_agents)
    chunk_blocks = make_chunk_blocks(make_lane_step(learner, tables, max_steps),
                                     learner.n_words, tables.n_agents, rows_per_block,
                                     n_columns)
    return Blocks(init=make_init(learner, tables), wide=make_wide(chunk_blocks),
                  serial=make_serial(chunk_blocks, rows_per_block, n_columns),
                  rows_per_block=rows_per_block)
