"""A map's static tables: ``build_tables(grid)`` turns a GridMap into its ``EnvTables``, NumPy
arrays built once per map by array operations (a pytree that jit takes as it is).

Shapes: F free cells, n agents. Cells are numbered row-major over free cells, as the map
numbers them. The [F, F] tables (distance, sight, danger) are built only for the learners
that read them (``options.PAIR_TABLE_LEARNERS``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from twoobserve_jax.world.dynamics import N_ACTIONS, pair_collides
from twoobserve_jax.world.facts import map_facts
from twoobserve_jax.world.gridmap import MAX_FREE_CELLS, GridMap

# Bit fields of EnvTables.move: the cell number's field holds every cell of a map.
MOVE_CELL_MASK = MAX_FREE_CELLS
MOVE_BUMP, MOVE_GOAL_NEXT, MOVE_GOAL_OWN = 1 << 16, 1 << 17, 1 << 18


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

    next_cell: Any
    bump: Any
    distance: Any
    sight: Any
    collision_possible: Any
    is_goal: Any
    start: Any
    goal: Any
    coords: Any
    move: Any

    @property
    def n_cells(self) -> int:
        return self.next_cell.shape[0]

    @property
    def n_agents(self) -> int:
        return self.start.shape[0]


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
    next_cell, bump, is_goal, start, goal = map_facts(grid).motion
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
