"""The environment: the jitted batched step against a plain-Python restatement of the rules,
breadth-first optima, and line of sight."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twoobserve_jax import load_map
from twoobserve_jax.world.gridmap import TWO_AGENT_MAPS
from twoobserve_jax.world.dynamics import motion
from twoobserve_jax.world.env import EnvState, step
from twoobserve_jax.world.search import joint_optimum, shortest_paths
from twoobserve_jax.world.tables import build_tables

MAPS = list(TWO_AGENT_MAPS)  # two agents each: test_n_agents.py has the others
OFFSETS = [(-1, 0), (0, 1), (1, 0), (0, -1)]


def reference_move(grid, cell, action):
    """The rules' single-agent move, straight from the wall and blocked arrays."""
    r, c = cell
    dr, dc = OFFSETS[action]
    nr, nc = r + dr, c + dc
    if not (0 <= nr < grid.height and 0 <= nc < grid.width) or grid.blocked[nr, nc]:
        return cell, True
    crossing = {(1, 0): grid.wall_south[r, c], (-1, 0): grid.wall_south[nr, nc],
                (0, 1): grid.wall_east[r, c], (0, -1): grid.wall_east[nr, nc]}[(dr, dc)]
    return ((r, c), True) if crossing else ((nr, nc), False)


def reference_step(grid, pos, active, actions):
    """The rules' joint step for n agents, pairwise, in plain Python on (row, column) cells."""
    n = len(pos)
    goals = set(grid.goals)
    prop, bumps = [], []
    for i in range(n):
        if active[i]:
            cell, bumped = reference_move(grid, pos[i], actions[i])
        else:
            cell, bumped = pos[i], False
        prop.append(cell)
        bumps.append(bumped)
    hits = [0] * n
    for i, j in itertools.combinations(range(n), 2):
        if not (active[i] and active[j]):
            continue
        same = prop[i] == prop[j] and prop[i] not in goals
        swap = (prop[i] == pos[j] and prop[j] == pos[i] and pos[i] not in goals
                and pos[j] not in goals)
        if same or swap:
            hits[i] += 1
            hits[j] += 1
    new_pos, rewards, reached = [], [], []
    for i in range(n):
        cell = pos[i] if hits[i] else prop[i]
        got = active[i] and not hits[i] and cell == grid.goals[i]
        new_pos.append(cell)
        reached.append(got)
        rewards.append(-1 * bumps[i] - 10 * hits[i] + 20 * got)
    collisions = sum(hits) // 2
    return new_pos, rewards, bumps, reached, collisions


@pytest.mark.parametrize("name", MAPS)
def test_step_matches_reference_exhaustively(name):
    grid = load_map(name)
    tables = build_tables(grid)
    cells = grid.free_cells
    goal = [grid.cell_number(g) for g in grid.goals]
    states = [((a, b), (True, True)) for a in range(len(cells)) for b in range(len(cells))]
    states += [((goal[0], b), (False, True)) for b in range(len(cells))]
    states += [((a, goal[1]), (True, False)) for a in range(len(cells))]
    joint = list(itertools.product(range(4), repeat=2))
    pos = np.array([s[0] for s in states for _ in joint], np.int32)
    active = np.array([s[1] for s in states for _ in joint], bool)
    actions = np.array([a for _ in states for a in joint], np.int32)
    jitted = jax.jit(step)
    nxt, result = jitted(jax.tree.map(jnp.asarray, tables), EnvState(jnp.asarray(pos),
                                                                       jnp.asarray(active)),
                         jnp.asarray(actions))
    nxt_pos, nxt_active = np.asarray(nxt.pos), np.asarray(nxt.active)
    reward, bumped = np.asarray(result.reward), np.asarray(result.bumped)
    reached, collisions = np.asarray(result.reached), np.asarray(result.collisions)
    done = np.asarray(result.done)
    for k in range(len(pos)):
        p = [cells[i] for i in pos[k]]
        ref_pos, ref_rew, ref_bump, ref_reached, ref_coll = reference_step(
            grid, p, list(active[k]), list(actions[k]))
        assert [cells[i] for i in nxt_pos[k]] == ref_pos, (p, actions[k], active[k])
        assert list(reward[k]) == ref_rew, (p, actions[k], active[k])
        assert list(bumped[k]) == ref_bump and list(reached[k]) == ref_reached
        assert collisions[k] == ref_coll
        assert list(nxt_active[k]) == [a and not r for a, r in zip(active[k], ref_reached)]
        assert done[k] == (not any(nxt_active[k]))


@pytest.mark.parametrize("name, optimum, shortest", [
    ("tunnel_to_goal", 11, [10, 10]), ("two_robot", 10, [10, 10]), ("isr", 6, [4, 4]),
    # The rules' table of the sparse-interaction benchmark maps
    ("mit", 18, [18, 18]), ("pentagon", 7, [4, 4]), ("cit", 13, [10, 10]),
    ("suny", 10, [10, 10]), ("cmu", 33, [31, 31])])
def test_breadth_first_optima(name, optimum, shortest):
    grid = load_map(name)
    assert joint_optimum(build_tables(grid)) == optimum
    assert shortest_paths(motion(grid)) == shortest


@pytest.mark.parametrize("name", MAPS)
def test_line_of_sight_is_symmetric(name):
    sight = build_tables(load_map(name)).sight
    assert (sight == sight.T).all() and sight.diagonal().all()


def line_of_sight(grid, a, b):
    """The map's sight table between two cells given as (row, column)."""
    return bool(build_tables(grid).sight[grid.cell_number(a), grid.cell_number(b)])


def test_thin_walls_block_sight_in_the_tunnel():
    grid = load_map("tunnel_to_goal")
    # The upper room and the tunnel are separated by a thin wall at columns 0-3.
    assert not line_of_sight(grid, (1, 0), (2, 0))
    assert not line_of_sight(grid, (0, 0), (2, 0))
    assert not line_of_sight(grid, (1, 1), (3, 1))
    # At column 4 the rooms and the tunnel are open to each other.
    assert line_of_sight(grid, (1, 4), (2, 4)) and line_of_sight(grid, (1, 4), (3, 4))
    # Inside one room everything is visible.
    assert line_of_sight(grid, (0, 0), (1, 4))


def test_blocked_cells_block_sight_in_isr():
    grid = load_map("isr")
    # Row 4 columns 2-6 are blocked: the corridor cells left and right cannot see each other.
    assert not line_of_sight(grid, (5, 1), (5, 7))
    assert not line_of_sight(grid, (3, 1), (3, 7))
    # Along the open row 1 they can.
    assert line_of_sight(grid, (1, 0), (1, 8))
    # Agent 1's alcove (6, 3) sees straight down into the bottom corridor.
    assert line_of_sight(grid, (6, 3), (7, 3))
    assert not line_of_sight(grid, (6, 3), (6, 1))
