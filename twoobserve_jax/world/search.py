"""The breadth-first searches of a map, over its move tables (``dynamics.motion`` or its
``EnvTables``): each agent's shortest path, the fewest steps of any episode, and the joint
optimum. NumPy only: listing maps compiles nothing.

The joint optimum of a map with three or four agents takes the search minutes; it is searched
once, exactly (``scripts/joint_optima.py``), and kept here by the map's layout
(``KNOWN_JOINT_OPTIMA``), so ``joint_optimum_of`` answers at once for the bundled maps.
"""

from __future__ import annotations

import hashlib

import numpy as np

from twoobserve_jax.world.dynamics import N_ACTIONS, motion, pair_collides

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


def sent_back(is_goal, here: np.ndarray, prop: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """[K, n] bool: the agents the collision rule sends back, to its fixed point (n - 1
    rounds: an agent sent back proposes its own cell), as ``env.step`` does."""
    n = here.shape[1]
    collided = np.zeros_like(alive)
    for _ in range(max(n - 1, 1)):
        prop = np.where(collided, here, prop)
        for i in range(n):
            for j in range(i + 1, n):
                pair = pair_collides(is_goal, here[:, i], here[:, j], prop[:, i], prop[:, j],
                                     alive[:, i], alive[:, j])
                collided[:, i] |= pair
                collided[:, j] |= pair
    return collided


def joint_optimum(tables, max_depth: int = 10_000, max_states: int = JOINT_SEARCH_STATES,
                  chunk_states: int = 4096) -> int | None:
    """Fewest joint steps until every agent is at its goal (-1 if never), from a map's
    ``EnvTables`` or its ``Motion``; None where the search would visit more than
    ``max_states`` joint states (its time and memory grow with them).

    A breadth-first search over joint states in NumPy, layer by layer over all 4**n joint
    actions of ``chunk_states`` states at a time (its memory: the states seen, and a chunk's
    expansion), with ``step``'s rules: proposed cells, ``pair_collides`` to its fixed point
    (colliding agents stay, ``sent_back``), and absorption at the goal. Nothing compiles."""
    next_cell, is_goal = np.asarray(tables.next_cell), np.asarray(tables.is_goal)
    goal = np.asarray(tables.goal)
    n, n_cells = len(goal), len(next_cell)
    joint = np.stack(np.meshgrid(*[np.arange(N_ACTIONS)] * n, indexing="ij"), -1).reshape(-1, n)
    weights = n_cells ** np.arange(n, dtype=np.int64)
    bits = 2 ** np.arange(n, dtype=np.int64)

    def encode(pos, active):
        return (pos.astype(np.int64) @ weights) * 2**n + active.astype(np.int64) @ bits

    def decode(codes):
        return (codes[:, None] >> n) // weights % n_cells, (codes[:, None] & bits) != 0

    pos = np.asarray(tables.start, np.int64)[None]
    active = np.ones((1, n), bool)
    seen = encode(pos, active)  # sorted
    for depth in range(1, max_depth + 1):
        if len(seen) + pos.shape[0] * len(joint) > max_states:
            return None
        reached = []
        for begin in range(0, len(pos), chunk_states):
            here = np.repeat(pos[begin:begin + chunk_states], len(joint), 0)
            alive = np.repeat(active[begin:begin + chunk_states], len(joint), 0)
            actions = np.tile(joint, (len(here) // len(joint), 1))
            prop = np.where(alive, next_cell[here, actions], here)
            collided = sent_back(is_goal, here, prop, alive)
            new_pos = np.where(collided, here, prop)
            new_active = alive & ~(~collided & (new_pos == goal))
            if (~new_active).all(1).any():
                return depth
            reached.append(np.unique(encode(new_pos, new_active)))
        codes = np.unique(np.concatenate(reached))
        fresh = codes[~np.isin(codes, seen, assume_unique=True)]
        if not fresh.size:
            return -1
        seen = np.union1d(seen, fresh)
        pos, active = decode(fresh)
    return -1


def fewest_own_steps(tables) -> float:
    """The fewest own steps, as the mean over the agents, that any joint policy needs: Dijkstra
    over joint states (cells and active flags), a step costing one per active agent, with
    ``step``'s rules (the collision cascade, ``sent_back``; absorption at the goal). From a
    map's ``EnvTables`` or its ``Motion``; NaN if some agent can never arrive."""
    import heapq

    next_cell, is_goal = np.asarray(tables.next_cell), np.asarray(tables.is_goal)
    goal = np.asarray(tables.goal)
    n = len(goal)
    joint = np.stack(np.meshgrid(*[np.arange(N_ACTIONS)] * n, indexing="ij"), -1).reshape(-1, n)
    start = (tuple(int(c) for c in tables.start), (True,) * n)
    best, queue = {start: 0}, [(0, start)]
    while queue:
        cost, state = heapq.heappop(queue)
        if cost > best[state]:
            continue
        pos, active = state
        if not any(active):
            return cost / n
        here = np.repeat(np.asarray(pos)[None], len(joint), 0)
        alive = np.repeat(np.asarray(active)[None], len(joint), 0)
        prop = np.where(alive, next_cell[here, joint], here)
        collided = sent_back(is_goal, here, prop, alive)
        new_pos = np.where(collided, here, prop)
        new_active = alive & ~(~collided & (new_pos == goal))
        new_cost = cost + sum(active)
        for cells, flags in zip(new_pos.tolist(), new_active.tolist()):
            reached = (tuple(cells), tuple(flags))
            if new_cost < best.get(reached, 1 << 62):
                best[reached] = new_cost
                heapq.heappush(queue, (new_cost, reached))
    return float("nan")


# Joint optima searched without the state bound (scripts/joint_optima.py), by layout_digest.
KNOWN_JOINT_OPTIMA: dict[str, int] = {
    "b200c28af2e11b29cfe7121ba5697193414605a69db7f74886d2e3df372734f8": 12,  # tunnel_to_goal_3
    "52d298993ec6d7fdc7577754d2bbb00859909636004687d6194352ff3d9e6b52": 11,  # tunnel_to_goal_4
    "9f793bb7032e05487761801a2efe7a33744c084803accc82562672f93270645e": 10,  # four_robot
}


def layout_digest(grid) -> str:
    """What the joint optimum depends on: the cells, walls, starts and goals (not the name or
    the comments), as a SHA-256 digest."""
    digest = hashlib.sha256()
    for array in (grid.blocked, grid.wall_east, grid.wall_south):
        digest.update(np.ascontiguousarray(array, np.uint8).tobytes())
    digest.update(repr((grid.height, grid.width, grid.starts, grid.goals)).encode())
    return digest.hexdigest()


def joint_optimum_of(grid, moves=None) -> int | None:
    """A map's joint optimum: the kept one, or the bounded search's (None past its bound)
    over ``moves``, the map's ``motion`` if the caller has it already."""
    known = KNOWN_JOINT_OPTIMA.get(layout_digest(grid))
    if known is not None:
        return known
    return joint_optimum(motion(grid) if moves is None else moves)
