"""The gridworld as static tables and a pure, batched step function.

``build_tables`` turns a :class:`~twoobserve_jax.gridmap.GridMap` into an
:class:`EnvTables` pytree once per map (NumPy); ``step`` then advances any
batch of independent lanes with table look-ups and arithmetic only, so it
jits, vmaps and runs unchanged on CPU or GPU.

Shapes: F free cells, n agents, ``...`` any leading batch (lane) shape.
Positions are cell numbers (row-major over free cells, as the map numbers
them). The dynamics are docs/rules.md's, with the collision rule applied to every
pair of active agents:

- a move into a blocked cell, across a wall or off the grid is a wall bump
  (-1) and the agent stays;
- two active agents collide if their proposed cells are equal and that cell
  is no agent's goal, or if they swap cells and neither cell is a goal; both
  get -10 per collision and stay where they were;
- an agent that reaches its goal gets +20, is absorbed and leaves the grid.

For more than two agents the pairwise rule is applied once to the proposed
cells; a bounced agent does not bounce others in turn (no cascade).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from twoobserve_jax.dynamics import (N_ACTIONS, Motion, goal_flags_collide,  # noqa: F401
                                     joint_optimum, motion, pair_collides)
from twoobserve_jax.gridmap import ACTION_OFFSETS, GridMap

REWARD_GOAL = 20
REWARD_COLLISION = -10
REWARD_WALL = -1

# Bit fields of EnvTables.move (cell numbers fit in 16 bits).
MOVE_CELL_MASK = 0xFFFF
MOVE_BUMP, MOVE_GOAL_NEXT, MOVE_GOAL_OWN = 1 << 16, 1 << 17, 1 << 18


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


class EnvTables(NamedTuple):
    """Per-map constants (F free cells, n agents).

    next_cell: [F, 4] int32, the cell a move leads to (own cell after a bump).
    bump: [F, 4] bool, the move is a wall bump.
    distance: [F, F] int32, Manhattan distance between cells.
    sight: [F, F] bool, line of sight (the rules: Bresenham, symmetric).
    collision_possible: [F, F] bool, some joint action of two active agents
      on these cells collides this step.
    is_goal: [F] bool, the cell is some agent's goal.
    start: [n] int32, each agent's start cell.
    goal: [n] int32, each agent's goal cell.
    coords: [F, 2] int32, (row, column) of each cell.
    move: [F, 4] int32, next_cell, bump and both cells' is_goal packed in one word
      (``MOVE_*``), so that a step reads one table once per agent.
    """

    next_cell: jnp.ndarray
    bump: jnp.ndarray
    distance: jnp.ndarray
    sight: jnp.ndarray
    collision_possible: jnp.ndarray
    is_goal: jnp.ndarray
    start: jnp.ndarray
    goal: jnp.ndarray
    coords: jnp.ndarray
    move: jnp.ndarray

    @property
    def n_cells(self) -> int:
        return self.next_cell.shape[0]

    @property
    def n_agents(self) -> int:
        return self.start.shape[0]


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


def would_collide(tables: EnvTables, state: EnvState, actions: jnp.ndarray) -> jnp.ndarray:
    """[...] bool: the joint action would make some pair of active agents collide."""
    prop, _, goal_prop, goal_pos = proposed_moves(tables, state, actions)
    pairs = collision_pairs(state.pos, prop, goal_prop, goal_pos, state.active)
    out = jnp.zeros(state.pos.shape[:-1], bool)
    for collides in pairs.values():
        out = out | collides
    return out


# --- building the tables (NumPy, once per map) ---------------------------------------


def line_of_sight(grid: GridMap, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """The rules' line of sight between two free cells.

    A Bresenham line, drawn from the cell with the lower number to the
    higher so the relation is symmetric, that passes no blocked cell and
    crosses no wall edge. A diagonal step of the line is blocked only if both
    two-edge paths around it are blocked.
    """
    if grid.cell_number(a) > grid.cell_number(b):
        a, b = b, a
    cells = bresenham(a, b)
    for (r0, c0), (r1, c1) in zip(cells, cells[1:]):
        if grid.blocked[r1, c1]:
            return False
        if r0 == r1 or c0 == c1:
            if _edge_blocked(grid, (r0, c0), (r1, c1)):
                return False
        else:
            via_row = _path_blocked(grid, (r0, c0), (r1, c0), (r1, c1))
            via_col = _path_blocked(grid, (r0, c0), (r0, c1), (r1, c1))
            if via_row and via_col:
                return False
    return True


def bresenham(a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]]:
    """The 8-connected Bresenham line of (row, column) cells from a to b, both included."""
    (r0, c0), (r1, c1) = a, b
    dc, dr = abs(c1 - c0), -abs(r1 - r0)
    sc, sr = (1 if c0 < c1 else -1), (1 if r0 < r1 else -1)
    err, cells = dc + dr, []
    while True:
        cells.append((r0, c0))
        if (r0, c0) == (r1, c1):
            return cells
        e2 = 2 * err
        if e2 >= dr:
            err += dr
            c0 += sc
        if e2 <= dc:
            err += dc
            r0 += sr


def _edge_blocked(grid: GridMap, a: tuple[int, int], b: tuple[int, int]) -> bool:
    action = ACTION_OFFSETS.index((b[0] - a[0], b[1] - a[1]))
    return grid.is_wall(a, action)


def _path_blocked(grid: GridMap, a, mid, b) -> bool:
    return grid.blocked[mid] or _edge_blocked(grid, a, mid) or _edge_blocked(grid, mid, b)


def build_tables(grid: GridMap) -> EnvTables:
    """The static tables of one map, as NumPy arrays (a pytree that jit takes as it is)."""
    cells = grid.free_cells
    n_cells = len(cells)
    if n_cells > MOVE_CELL_MASK:
        raise ValueError(f"{grid.name}: {n_cells} free cells; at most {MOVE_CELL_MASK} fit the "
                         f"move table's cell field")
    next_cell, bump, is_goal, start, goal = motion(grid)
    coords = np.array(cells, np.int32)
    distance = np.abs(coords[:, None, :] - coords[None, :, :]).sum(-1).astype(np.int32)
    sight = np.array([[line_of_sight(grid, a, b) for b in cells] for a in cells], bool)

    # Two active agents on (c1, c2): does any of the 16 joint actions collide?
    c1, c2, a1, a2 = np.meshgrid(np.arange(n_cells), np.arange(n_cells), np.arange(4), np.arange(4),
                                 indexing="ij")
    pos = np.stack([c1, c2], -1)
    prop = next_cell[pos, np.stack([a1, a2], -1)]
    collides = pair_collides(is_goal, pos[..., 0], pos[..., 1], prop[..., 0], prop[..., 1],
                             True, True)
    collision_possible = np.asarray(collides).any((-1, -2))
    move = (next_cell | bump * MOVE_BUMP | is_goal[next_cell] * MOVE_GOAL_NEXT
            | is_goal[:, None] * MOVE_GOAL_OWN).astype(np.int32)
    return EnvTables(next_cell=next_cell, bump=bump, distance=distance, sight=sight,
                     collision_possible=collision_possible, is_goal=is_goal, start=start,
                     goal=goal, coords=coords, move=move)


def fewest_steps(tables: EnvTables) -> int:
    """A lower bound on any episode's length: the longest of the agents' single-agent shortest
    paths from start to goal (an episode ends only when every agent is at its goal). -1 if
    some agent cannot reach its goal."""
    next_cell, bump = np.asarray(tables.next_cell), np.asarray(tables.bump)
    longest = 0
    for start, goal in zip(np.asarray(tables.start), np.asarray(tables.goal)):
        distance = {int(start): 0}
        frontier = [int(start)]
        while frontier and int(goal) not in distance:
            layer = []
            for cell in frontier:
                for nxt in next_cell[cell][~bump[cell]]:
                    if int(nxt) not in distance:
                        distance[int(nxt)] = distance[cell] + 1
                        layer.append(int(nxt))
            frontier = layer
        if int(goal) not in distance:
            return -1
        longest = max(longest, distance[int(goal)])
    return longest
