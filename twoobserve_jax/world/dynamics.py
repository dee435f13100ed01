"""The rules of a joint step that need no JAX: the actions, the rewards, the collision rule
(array-agnostic: the jitted step and the NumPy searches share it) and a map's move tables.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from twoobserve_jax.world.gridmap import ACTION_OFFSETS, GridMap

N_ACTIONS = 4  # north, east, south, west (gridmap.ACTION_OFFSETS)
# The rewards of a step: an agent reaching its goal, each collision it is in, a wall bump.
REWARD_GOAL = 20
REWARD_COLLISION = -10
REWARD_WALL = -1


def others_by_offset(n: int) -> np.ndarray:
    """[n, n - 1] int32: row k lists agent k's others, (k + 1) % n, (k + 2) % n, ...: the
    order in which a learner's pairs and an observation's others are taken."""
    return ((np.arange(n)[:, None] + np.arange(1, n)[None, :]) % n).astype(np.int32)


def pair_collides(is_goal, pos_i, pos_j, prop_i, prop_j, active_i, active_j):
    """[...] bool: agents i and j, both active, collide (the rule of docs/rules.md on proposed
    cells): the same proposed cell that is no goal, or a swap of two cells neither of which is a
    goal."""
    return goal_flags_collide(pos_i, pos_j, prop_i, prop_j, is_goal[prop_i], is_goal[pos_i],
                              is_goal[pos_j], active_i, active_j)


def goal_flags_collide(pos_i, pos_j, prop_i, prop_j, goal_prop_i, goal_pos_i, goal_pos_j,
                       active_i, active_j):
    """``pair_collides`` with the goal flags of i's proposed cell and of both own cells given."""
    same_cell = (prop_i == prop_j) & ~goal_prop_i
    swap = (prop_i == pos_j) & (prop_j == pos_i) & ~goal_pos_i & ~goal_pos_j
    return active_i & active_j & (same_cell | swap)


class Motion(NamedTuple):
    """How agents move on a map (NumPy): what the searches (``world.search``) need, without the
    sight and danger tables that ``build_tables`` adds."""

    next_cell: np.ndarray
    bump: np.ndarray
    is_goal: np.ndarray
    start: np.ndarray
    goal: np.ndarray


def motion(grid: GridMap) -> Motion:
    """The move tables of one map: next cell and wall bump per (cell, action), goals, starts
    (array operations over all cells at once)."""
    rows, cols = (np.asarray(axis) for axis in np.nonzero(~grid.blocked))
    offsets = np.asarray(ACTION_OFFSETS)
    walled = grid.walls[rows, cols]  # [F, 4]
    target_r = np.clip(rows[:, None] + offsets[:, 0], 0, grid.height - 1)
    target_c = np.clip(cols[:, None] + offsets[:, 1], 0, grid.width - 1)
    bump = walled | grid.blocked[target_r, target_c]
    own = np.arange(len(rows), dtype=np.int32)[:, None]
    next_cell = np.where(bump, own, grid.numbers[target_r, target_c]).astype(np.int32)
    is_goal = np.zeros(len(rows), bool)
    goal = np.array([grid.cell_number(g) for g in grid.goals], np.int32)
    is_goal[goal] = True
    start = np.array([grid.cell_number(s) for s in grid.starts], np.int32)
    return Motion(next_cell, bump, is_goal, start, goal)
