"""cq: its single-agent prior, its t-test, and detection on hand-built maps."""

from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from twoobserve_jax.api import run_experiment
from twoobserve_jax.learners import make_learner
from twoobserve_jax.learners.cq import t_test_rejects
from twoobserve_jax.learners.single_agent import critical_values, prior_q, prior_reward
from twoobserve_jax.world.env import EnvState, step
from twoobserve_jax.world.mapfile import load_map, parse_map
from twoobserve_jax.world.tables import EnvTables, build_tables

from helpers import hparams

GAMMA = 0.9


def bfs_q(tables, agent: int, gamma: float) -> np.ndarray:
    """The optimal single-agent Q from breadth-first distances to the goal: moving into the
    goal gives 20, a move to a cell d steps from it gamma * 20 gamma**(d - 1), a bump -1 plus
    gamma times the own cell's value."""
    next_cell, bump = np.asarray(tables.next_cell), np.asarray(tables.bump)
    goal = int(tables.goal[agent])
    distance = {goal: 0}
    frontier = deque([goal])
    while frontier:  # the moves are reversible: search backwards from the goal
        cell = frontier.popleft()
        for other in range(len(next_cell)):
            if other not in distance and cell in next_cell[other][~bump[other]]:
                distance[other] = distance[cell] + 1
                frontier.append(other)
    value = {c: (20.0 * gamma ** (d - 1) if d > 0 else 0.0) for c, d in distance.items()}
    q = np.zeros(next_cell.shape)
    for s in range(len(next_cell)):
        for a in range(4):
            if s == goal:
                continue
            nxt = int(next_cell[s, a])
            if nxt == goal:
                q[s, a] = 20.0
            else:
                q[s, a] = (-1.0 if bump[s, a] else 0.0) + gamma * value[nxt]
    return q


@pytest.mark.parametrize("name", ["tunnel_to_goal", "isr"])
def test_value_iteration_prior_equals_the_bfs_q(name):
    tables = build_tables(load_map(name))
    prior = prior_q(tables, GAMMA)
    for agent in range(tables.n_agents):
        np.testing.assert_allclose(prior[agent], bfs_q(tables, agent, GAMMA), rtol=1e-12,
                                   atol=1e-12)
    reward = prior_reward(tables)
    assert set(np.unique(reward)) <= {-1.0, 0.0, 20.0}


def _rejects(window, fill, bound, significance=0.01, min_samples=10):
    with jax.enable_x64(True):
        critical = jnp.asarray(critical_values(window.shape[-1], significance))
        return np.asarray(t_test_rejects(jnp.asarray(window), jnp.asarray(fill),
                                         jnp.asarray(bound), critical, min_samples))


def test_t_test_agrees_with_scipy_on_random_windows():
    rng = np.random.default_rng(0)
    size, cases = 20, 4000
    fill = rng.integers(10, size + 1, cases)
    bound = rng.choice([-1.0, 0.0, 20.0], cases)
    window = bound[:, None] + rng.normal(-0.8, 2.0, (cases, size))
    rounded = rng.random(cases) < 0.3  # reward-like values, with ties
    window[rounded] = np.round(window[rounded])
    window = np.where(np.arange(size) < fill[:, None], window, 123.0)  # beyond the fill: ignored
    ours = _rejects(window, fill, bound)
    p = np.array([stats.ttest_1samp(w[:f], b, alternative="less").pvalue
                  for w, f, b in zip(window, fill, bound)])
    assert np.array_equal(ours, p < 0.01)
    assert 0.05 < ours.mean() < 0.95  # both outcomes occur


def test_t_test_on_equal_samples_and_short_windows():
    size = 20
    cases = [([-10.0] * 10, 0.0, True),   # all below: rejects
             ([0.0] * 15, 0.0, False),    # equal to the bound: does not
             ([20.0] * 12, 0.0, False),   # above: does not
             ([-1.0] * 20, -1.0, False),
             ([-11.0] * 20, -1.0, True),
             ([-10.0] * 9, 0.0, False)]   # fewer than min_samples: no test
    for samples, bound, expected in cases:
        window = np.zeros(size)
        window[:len(samples)] = samples
        assert _rejects(window[None], np.array([len(samples)]),
                        np.array([bound]))[0] == expected, (samples, bound)


CORRIDOR = """\
+---+---+---+---+
| 1   .   .   a |
+---+---+---+---+
| b   .   .   2 |
+---+---+---+---+
"""


def test_repeated_collisions_augment_a_state_after_the_expected_samples():
    """Agent 1 moves east into the cell where agent 2 stays (a bump north): both collide.
    Stage one flags (cell, east) at its 10th sample (10 equal rewards below R = 0); that
    sample is stage two's first for the context 'agent 2 on that cell', and its 10th, the
    19th collision, augments the state."""
    grid = parse_map(CORRIDOR.replace("+---+---+---+---+\n| b", "+   +   +   +   +\n| b"),
                     "open")
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    with jax.enable_x64(True):
        learner = make_learner("cq", tables, dtype="float64")
        hp = hparams(dtype="float64")
        state = learner.init(jnp.zeros((1, 2), jnp.uint32), tables, hp)
        cell = lambda rc: grid.cell_number(rc)  # noqa: E731
        env = EnvState(pos=jnp.asarray([[cell((0, 1)), cell((0, 2))]], jnp.int32),
                       active=jnp.ones((1, 2), bool))
        actions = jnp.asarray([[1, 0]], jnp.int32)  # east into the other; north into the wall
        words = jnp.zeros((1, learner.n_words), jnp.uint32)
        update = jax.jit(learner.update)
        for collision in range(1, 20):
            _, decision = learner.act(state, tables, env, words, hp)
            nxt, result = step(tables, env, actions)
            assert int(result.collisions[0]) == 1 and nxt.pos.tolist() == env.pos.tolist()
            state = update(state, tables, env, actions, decision, nxt, result, hp,
                           jnp.ones((1,), bool), None)
            rows = int(state.n_augmented[0, 0])
            assert rows == (1 if collision >= 19 else 0), collision
            assert int(state.n_flagged[0, 0]) == (1 if collision >= 10 else 0), collision
        row = int(state.row_of[0, 0, cell((0, 1)), cell((0, 2))])
        assert row == 0
        np.testing.assert_array_equal(state.augmented[0, 0, 0], state.q[0, 0, cell((0, 1))])
        # The agent now acts on the augmented row, and that step is a coordination.
        _, decision = learner.act(state, tables, env, words, hp)
        assert bool(decision.coordinated[0]) and int(decision.extra[0][0, 0]) == 0
        assert int(state.overflow.sum()) == 0


def test_agents_that_never_meet_augment_nothing():
    grid = parse_map(CORRIDOR, "apart")  # a wall between the two corridors
    result = run_experiment(grid, "cq", seeds=3, episodes=300, save_tables=True)
    assert result.metrics["augmented"].max() == 0
    assert result.metrics["collisions"].max() == 0
    assert result.learned["n_flagged"].max() == 0
    assert result.metrics["coordinations"].max() == 0
    assert result.metrics["wall_bumps"].sum() > 0  # it explored: bumps match the prior
