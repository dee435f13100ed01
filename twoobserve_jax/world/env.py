"""The pure, batched step of the gridworld over a map's static tables (``world.tables``).

``step`` advances any batch of independent lanes with table look-ups and arithmetic only, so
it jits, vmaps and runs unchanged on CPU or GPU. Shapes: n agents, ``...`` any leading batch
(lane) shape; positions are cell numbers. The rules are docs/rules.md's, the collision rule
(``world.dynamics``) applied to every pair of active agents:

- a move into a blocked cell, across a wall or off the grid is a wall bump
  (-1) and the agent stays;
- two active agents collide if their proposed cells are equal and that cell
  is no agent's goal, or if they swap cells and neither cell is a goal; both
  get -10 per colliding pair and stay where they were;
- an agent that reaches its goal gets +20, is absorbed and leaves the grid.

Collisions cascade to a fixed point: an agent sent back proposes its own cell, so an agent
that proposed that cell collides with it in the next round. With n agents n - 1 rounds
reach the fixed point (each round after the first sends back at least one more mover), so
two agents take one round, today's rule, and no two active agents ever end a step in one
non-goal cell. A pair counts once per step, whichever round it collided in.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp

from twoobserve_jax.world.dynamics import (REWARD_COLLISION, REWARD_GOAL, REWARD_WALL,
                                           goal_flags_collide)
from twoobserve_jax.world.tables import (MOVE_BUMP, MOVE_CELL_MASK, MOVE_GOAL_NEXT,
                                         MOVE_GOAL_OWN, EnvTables)


class Move(NamedTuple):
    """A decoded ``EnvTables.move`` word ([...] each): the cell the move leads to, whether it
    bumps, whether that cell and the own cell are goals."""

    cell: jnp.ndarray
    bump: jnp.ndarray
    goal_next: jnp.ndarray
    goal_own: jnp.ndarray


def decode_move(code: jnp.ndarray) -> Move:
    return Move(code & MOVE_CELL_MASK, (code & MOVE_BUMP) != 0, (code & MOVE_GOAL_NEXT) != 0,
                (code & MOVE_GOAL_OWN) != 0)


class EnvState(NamedTuple):
    """pos: [..., n] int32 cell numbers; active: [..., n] bool (not yet at its goal)."""

    pos: jnp.ndarray
    active: jnp.ndarray


class StepResult(NamedTuple):
    """What one joint step did, per lane.

    reward: [..., n] int32 (0 for absorbed agents).
    collided: [..., n] bool, the agent was in an agent-agent collision.
    collisions: [...] int32, the number of colliding pairs.
    bumped: [..., n] bool, wall bumps.
    reached: [..., n] bool, the agent reached its goal this step.
    done: [...] bool, every agent is at its goal (the episode terminates).
    """

    reward: jnp.ndarray
    collided: jnp.ndarray
    collisions: jnp.ndarray
    bumped: jnp.ndarray
    reached: jnp.ndarray
    done: jnp.ndarray


def reset(tables: EnvTables, batch_shape: tuple[int, ...] = ()) -> EnvState:
    """Every agent at its start, active."""
    pos = jnp.broadcast_to(tables.start, (*batch_shape, tables.n_agents)).astype(jnp.int32)
    return EnvState(pos=pos, active=jnp.ones(pos.shape, bool))


def proposed_moves(tables: EnvTables, state: EnvState, actions: jnp.ndarray):
    """Each agent's proposed cell ([..., n]), its wall bump, and whether its proposed and own
    cells are goals, from one read of the move table; absorbed agents stay, never bump."""
    move = decode_move(tables.move[state.pos, actions])
    prop = jnp.where(state.active, move.cell, state.pos)
    return prop, move.bump & state.active, move.goal_next, move.goal_own


def collision_pairs(pos, prop, goal_prop, goal_pos, active) -> dict[tuple[int, int], jnp.ndarray]:
    """{(i, j): [...] bool} for every pair i < j of agents ([..., n] inputs; goal_prop and
    goal_pos: whether each agent's proposed and own cell is a goal).

    Written as a Python loop over pairs rather than [n, n] reductions: the
    agent axis is tiny, and elementwise code fuses into one kernel."""
    n = pos.shape[-1]
    return {(i, j): goal_flags_collide(pos[..., i], pos[..., j], prop[..., i], prop[..., j],
                                       goal_prop[..., i], goal_pos[..., i], goal_pos[..., j],
                                       active[..., i], active[..., j])
            for i in range(n) for j in range(i + 1, n)}


def step(tables: EnvTables, state: EnvState, actions: jnp.ndarray) -> tuple[EnvState, StepResult]:
    """Advance every lane one joint step. actions: [..., n] int32 in 0..3 (N, E, S, W)."""
    n = tables.n_agents
    prop, bumped, goal_prop, goal_pos = proposed_moves(tables, state, actions)
    pairs = collision_pairs(state.pos, prop, goal_prop, goal_pos, state.active)
    for _ in range(n - 2):  # the cascade's later rounds (none for two agents)
        back = sent_back(pairs, n)
        later = collision_pairs(state.pos, jnp.where(back, state.pos, prop),
                                jnp.where(back, goal_pos, goal_prop), goal_pos, state.active)
        pairs = {pair: pairs[pair] | later[pair] for pair in pairs}
    hits = [sum((pairs[tuple(sorted((i, j)))].astype(jnp.int32) for j in range(n) if j != i),
                jnp.zeros(state.pos.shape[:-1], jnp.int32)) for i in range(n)]
    hits = jnp.stack(hits, -1)
    collided = hits > 0
    pos = jnp.where(collided, state.pos, prop)
    reached = state.active & ~collided & (pos == tables.goal)
    reward = REWARD_WALL * bumped + REWARD_COLLISION * hits + REWARD_GOAL * reached
    active = state.active & ~reached
    done = ~active[..., 0]
    for i in range(1, n):
        done = done & ~active[..., i]
    collisions = sum((c.astype(jnp.int32) for c in pairs.values()),
                     jnp.zeros(state.pos.shape[:-1], jnp.int32))
    result = StepResult(reward=reward.astype(jnp.int32), collided=collided,
                        collisions=collisions, bumped=bumped, reached=reached, done=done)
    return EnvState(pos=pos.astype(jnp.int32), active=active), result


def sent_back(pairs: dict, n: int) -> jnp.ndarray:
    """[..., n] bool: the agents in some colliding pair of ``pairs``."""
    return jnp.stack([functools.reduce(jnp.logical_or, [pairs[tuple(sorted((i, j)))]
                                                        for j in range(n) if j != i])
                      for i in range(n)], -1)


def would_collide(tables: EnvTables, state: EnvState, actions: jnp.ndarray) -> jnp.ndarray:
    """[...] bool: the joint action would make some pair of active agents collide (the
    cascade's first round: a later round's collision needs one in the first)."""
    prop, _, goal_prop, goal_pos = proposed_moves(tables, state, actions)
    pairs = collision_pairs(state.pos, prop, goal_prop, goal_pos, state.active)
    out = jnp.zeros(state.pos.shape[:-1], bool)
    for collides in pairs.values():
        out = out | collides
    return out
