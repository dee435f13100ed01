"""The breadth-first searches of a map, over its move tables (``dynamics.motion`` or its
``EnvTables``): each agent's shortest path, the fewest steps of any episode, and the joint
optimum. NumPy only: listing maps compiles nothing.
"""

from __future__ import annotations

import numpy as np

from twoobserve_jax.world.dynamics import N_ACTIONS, pair_collides

# The joint optimum's search stops after visiting this many joint states: on large maps it is
# unknown (None), and the single-agent lower bound stands in for it.
JOINT_SEARCH_STATES = 250_000


def distances(tables, source: int) -> np.ndarray:
    """[F] int64: the fewest moves from cell ``source`` to every cell for one agent alone
    (-1 where it cannot get), layer by layer over all the frontier's moves at once."""
    next_cell, bump = np.asarray(tables.next_cell), np.asarray(tables.bump)
    distance = np.full(len(next_cell), -1, np.int64)
    distance[source] = 0
    frontier, depth = np.asarray([source]), 0
    while frontier.size:
        depth += 1
        reached = next_cell[frontier][~bump[frontier]]
        frontier = np.unique(reached[distance[reached] < 0])
        distance[frontier] = depth
    return distance


def shortest_paths(tables) -> list[int]:
    """Each agent's single-agent shortest path from its start to its goal (-1 if none)."""
    return [int(distances(tables, int(start))[int(goal)])
            for start, goal in zip(np.asarray(tables.start), np.asarray(tables.goal))]


def fewest_steps(tables) -> int:
    """A lower bound on any episode's length: the longest of the agents' shortest paths (an
    episode ends only when every agent is at its goal); -1 if some agent cannot reach its
    goal."""
    paths = shortest_paths(tables)
    return -1 if min(paths) < 0 else max(paths)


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
        return ((pos.astype(np.int64) @ weights) * 2**n
                + active.astype(np.int64) @ (2 ** np.arange(n)))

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
