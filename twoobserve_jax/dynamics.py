"""The rules of a joint step that need no JAX: the collision rule (array-agnostic: env's
jitted step and NumPy searches share it), a map's move tables, and the joint optimum by a
NumPy breadth-first search, so that listing maps compiles nothing.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from twoobserve_jax.gridmap import ACTION_OFFSETS, GridMap

N_ACTIONS = 4


def pair_collides(is_goal, pos_i, pos_j, prop_i, prop_j, active_i, active_j):
    """[...] bool: agents i and j, both active, collide (the rule of docs/rules.md on proposed cells):
    the same proposed cell that is no goal, or a swap of two cells neither of which is a goal."""
    return goal_flags_collide(pos_i, pos_j, prop_i, prop_j, is_goal[prop_i], is_goal[pos_i],
                              is_goal[pos_j], active_i, active_j)


def goal_flags_collide(pos_i, pos_j, prop_i, prop_j, goal_prop_i, goal_pos_i, goal_pos_j,
                       active_i, active_j):
    """``pair_collides`` with the goal flags of i's proposed cell and of both own cells given."""
    same_cell = (prop_i == prop_j) & ~goal_prop_i
    swap = (prop_i == pos_j) & (prop_j == pos_i) & ~goal_pos_i & ~goal_pos_j
    return active_i & active_j & (same_cell | swap)


class Motion(NamedTuple):
    """How agents move on a map (NumPy): what ``joint_optimum`` needs, without the sight and
    danger tables that ``build_tables`` adds."""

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


# The joint optimum's search stops after visiting this many joint states: on large maps it is
# unknown (None), and the single-agent lower bound stands in for it.
JOINT_SEARCH_STATES = 250_000


def joint_optimum(tables, max_depth: int = 10_000,
                  max_states: int = JOINT_SEARCH_STATES) -> int | None:
    """Fewest joint steps until every agent is at its goal (-1 if never), from a map's
    ``EnvTables`` or its ``Motion``; None where the search would visit more than
    ``max_states`` joint states (its time and memory grow with them).

    A breadth-first search over joint states in NumPy, layer by layer over all 4**n joint
    actions, with ``step``'s rules: proposed cells, ``pair_collides`` (colliding agents
    stay), and absorption at the goal. Nothing compiles."""
    next_cell, is_goal = np.asarray(tables.next_cell), np.asarray(tables.is_goal)
    goal = np.asarray(tables.goal)
    n, n_cells = len(goal), len(next_cell)
    joint = np.stack(np.meshgrid(*[np.arange(N_ACTIONS)] * n, indexing="ij"), -1).reshape(-1, n)
    weights = n_cells ** np.arange(n, dtype=np.int64)

    def encode(pos, active):
        return (pos.astype(np.int64) @ weights) * 2**n + active.astype(np.int64) @ (2 ** np.arange(n))

    pos = np.asarray(tables.start, np.int64)[None]
    active = np.ones((1, n), bool)
    seen = encode(pos, active)
    for depth in range(1, max_depth + 1):
        if len(seen) + pos.shape[0] * len(joint) > max_states:
            return None
        here, alive = np.repeat(pos, len(joint), 0), np.repeat(active, len(joint), 0)
        actions = np.tile(joint, (pos.shape[0], 1))
        prop = np.where(alive, next_cell[here, actions], here)
        collided = np.zeros_like(alive)
        for i in range(n):
            for j in range(i + 1, n):
                pair = pair_collides(is_goal, here[:, i], here[:, j], prop[:, i], prop[:, j],
                                     alive[:, i], alive[:, j])
                collided[:, i] |= pair
                collided[:, j] |= pair
        new_pos = np.where(collided, here, prop)
        new_active = alive & ~(~collided & (new_pos == goal))
        if (~new_active).all(1).any():
            return depth
        codes, first = np.unique(encode(new_pos, new_active), return_index=True)
        fresh = ~np.isin(codes, seen)
        if not fresh.any():
            return -1
        seen = np.concatenate([seen, codes[fresh]])
        pos, active = new_pos[first[fresh]], new_active[first[fresh]]
    return -1
