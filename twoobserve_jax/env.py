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

import jax.numpy as jnp
import numpy as np

from twoobserve_jax.dynamics import (N_ACTIONS, Motion, goal_flags_collide,  # noqa: F401
                                     joint_optimum, motion, pair_collides)
from twoobserve_jax.gridmap import MAX_FREE_CELLS, GridMap

REWARD_GOAL = 20
REWARD_COLLISION = -10
REWARD_WALL = -1

# Bit fields of EnvTables.move: the cell number's field holds every cell of a map.
MOVE_CELL_MASK = MAX_FREE_CELLS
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


# Pairs of cells a sight or danger computation handles at once (bounds its working memory).
PAIR_CHUNK = 1 << 20


def _row_chunks(n_cells: int):
    """Ranges of rows [begin, end) of an [F, F] pair table, each of about PAIR_CHUNK pairs."""
    rows = max(1, PAIR_CHUNK // max(n_cells, 1))
    return [(begin, min(begin + rows, n_cells)) for begin in range(0, n_cells, rows)]


def sight_table(grid: GridMap) -> np.ndarray:
    """[F, F] bool: the rules' line of sight between every two free cells.

    A Bresenham line, drawn from the cell with the lower number to the higher so the
    relation is symmetric, that passes no blocked cell and crosses no wall edge; a diagonal
    step of the line is blocked only if both two-edge paths around it are blocked. All pairs
    are drawn at once, step by step, each pair dropped when it ends or is blocked."""
    coords = np.asarray(grid.free_cells, np.int64).reshape(-1, 2)
    n_cells = len(coords)
    sight = np.eye(n_cells, dtype=bool)
    for begin, end in _row_chunks(n_cells):
        a, b = np.nonzero(np.arange(begin, end)[:, None] < np.arange(n_cells)[None, :])
        a = a + begin
        visible = _lines_clear(grid, coords[a], coords[b])
        sight[a[visible], b[visible]] = True
    sight |= sight.T
    return sight


def _lines_clear(grid: GridMap, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """[P] bool: the Bresenham lines from start [P, 2] to end [P, 2] are clear."""
    walls, blocked = grid.walls, grid.blocked
    (r1, c1), (r, c) = end.T, start.T.copy()
    dc, dr = np.abs(c1 - c), -np.abs(r1 - r)
    sc, sr = np.where(c < c1, 1, -1), np.where(r < r1, 1, -1)
    vertical, horizontal = np.where(sr > 0, 2, 0), np.where(sc > 0, 1, 3)  # S/N, E/W
    err = dc + dr
    clear = np.ones(len(start), bool)
    live = np.flatnonzero((r != r1) | (c != c1))
    while live.size:
        e2 = 2 * err[live]
        step_c, step_r = e2 >= dr[live], e2 <= dc[live]
        r0, c0 = r[live], c[live]
        nr, nc = r0 + sr[live] * step_r, c0 + sc[live] * step_c
        err[live] += dr[live] * step_c + dc[live] * step_r
        v, h = vertical[live], horizontal[live]
        straight_wall = np.where(step_r, walls[r0, c0, v], walls[r0, c0, h])
        via_row = blocked[nr, c0] | walls[r0, c0, v] | walls[nr, c0, h]
        via_col = blocked[r0, nc] | walls[r0, c0, h] | walls[r0, nc, v]
        diagonal = step_r & step_c
        fail = blocked[nr, nc] | np.where(diagonal, via_row & via_col, straight_wall)
        clear[live[fail]] = False
        r[live], c[live] = nr, nc
        live = live[~fail & ((nr != r1[live]) | (nc != c1[live]))]
    return clear


def danger_table(next_cell: np.ndarray, is_goal: np.ndarray) -> np.ndarray:
    """[F, F] bool: two active agents on these cells collide under some joint action."""
    n_cells = len(next_cell)
    cells = np.arange(n_cells)
    possible = np.zeros((n_cells, n_cells), bool)
    for begin, end in _row_chunks(n_cells):
        own = cells[begin:end, None]
        for a1 in range(N_ACTIONS):
            for a2 in range(N_ACTIONS):
                possible[begin:end] |= pair_collides(is_goal, own, cells[None, :],
                                                     next_cell[begin:end, a1][:, None],
                                                     next_cell[None, :, a2], True, True)
    return possible


def pair_table_bytes(n_cells: int) -> int:
    """What the [F, F] tables (distance int32, sight and danger bool) take."""
    return 6 * n_cells * n_cells


# ``sight_table`` costs about this per pair of cells and step of the line between them.
SIGHT_STEP_SECONDS = 1e-7


def sight_table_seconds(grid: GridMap) -> float:
    """About how long ``sight_table`` takes on ``grid``: its pairs times their mean line
    length (about a third of the map's height plus width)."""
    return grid.n_free ** 2 / 2 * (grid.height + grid.width) / 3 * SIGHT_STEP_SECONDS


def build_tables(grid: GridMap, pairs: bool = True) -> EnvTables:
    """The static tables of one map, as NumPy arrays (a pytree that jit takes as it is).

    pairs: build the [F, F] tables (distance, sight, collision_possible) that 2observe and
      loc read; without them those fields are empty [0, 0] arrays, so learners that never
      read them start at once on any map (``options.PAIR_TABLE_LEARNERS``)."""
    next_cell, bump, is_goal, start, goal = motion(grid)
    coords = np.array(grid.free_cells, np.int32).reshape(-1, 2)
    if pairs:
        distance = (np.abs(coords[:, None, 0] - coords[None, :, 0])
                    + np.abs(coords[:, None, 1] - coords[None, :, 1])).astype(np.int32)
        sight, collision_possible = sight_table(grid), danger_table(next_cell, is_goal)
    else:
        distance = np.zeros((0, 0), np.int32)
        sight = collision_possible = np.zeros((0, 0), bool)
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
