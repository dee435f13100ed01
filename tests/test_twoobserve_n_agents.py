"""2observe on n agents: the coordination mechanism against the rule written out in plain
Python (and, for two agents, against the two-agent rule), and one hand-computed GLA step on
three agents."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import hparams, transition

from twoobserve_jax.learners import gla, make_learner, pairs
from twoobserve_jax.learners.twoobserve import GlaStep
from twoobserve_jax.learners.base import Decision
from twoobserve_jax.world.env import EnvState
from twoobserve_jax.world.mapfile import load_map, parse_map
from twoobserve_jax.world.tables import EnvTables, build_tables

N, E, S, W = range(4)
LIVE = jnp.ones(1, bool)


def collide(tables, pos, k, action_k, j, action_j):
    """The pair rule for active agents k and j taking these actions."""
    goal = tables.is_goal
    ck, cj = tables.next_cell[pos[k], action_k], tables.next_cell[pos[j], action_j]
    return bool((ck == cj and not goal[ck])
                or (ck == pos[j] and cj == pos[k] and not goal[pos[k]] and not goal[pos[j]]))


def best_safe(tables, pos, actions, q, tie, k, partners):
    """Agent k's highest-Q action colliding with none of ``partners`` (ties: the tie field's
    pick among them in action order); None if none is safe."""
    safe = [a for a in range(4) if not any(collide(tables, pos, k, a, j, actions[j])
                                           for j in partners)]
    if not safe:
        return None
    best = max(q[k][a] for a in safe)
    tied = [a for a in safe if q[k][a] == best]
    return tied[(int(tie[k]) * len(tied)) >> 16]


def reference_coordinate(tables, pos, preferred, q, coordinating, order, tie, fallback):
    """docs/rules.md, "n agents", 2observe's resolution, one lane."""
    actions, fixed = list(preferred), []
    for k in order:
        if not coordinating[k].any():
            continue
        partners = [j for j in fixed if coordinating[k, j]]
        if any(collide(tables, pos, k, actions[k], j, actions[j]) for j in partners):
            best = best_safe(tables, pos, actions, q, tie, k, partners)
            if best is not None:
                actions[k] = best
            elif fallback == "swap":
                fixed_now = fixed + [k]
                for j in partners:  # in visit order
                    if collide(tables, pos, k, actions[k], j, actions[j]):
                        theirs = [m for m in fixed_now if coordinating[j, m]]
                        best = best_safe(tables, pos, actions, q, tie, j, theirs)
                        if best is not None:
                            actions[j] = best
        fixed.append(k)
    return actions


def two_agent_rule(tables, pos, preferred, q, keeper, tie, fallback):
    """The two-agent rule (docs/rules.md, "Learners", 4): the keeper keeps, the other takes
    its best safe action; with none safe, ``swap`` lets the keeper take its best safe one."""
    other = 1 - keeper
    actions = list(preferred)
    if not collide(tables, pos, 0, actions[0], 1, actions[1]):
        return actions
    ties = [tie, tie]
    best = best_safe(tables, pos, actions, q, ties, other, [keeper])
    if best is not None:
        actions[other] = best
    elif fallback == "swap":
        best = best_safe(tables, pos, actions, q, ties, keeper, [other])
        if best is not None:
            actions[keeper] = best
    return actions


def random_lanes(tables, n, lanes, seed):
    """Crowded lanes: each agent starts next to one placed before it, so that moves clash."""
    rng = np.random.default_rng(seed)
    pos = np.zeros((lanes, n), np.int32)
    for lane in range(lanes):
        cells = [int(rng.integers(tables.n_cells))]
        while len(cells) < n:
            near = int(tables.next_cell[rng.choice(cells), rng.integers(4)])
            if near not in cells:
                cells.append(near)
        pos[lane] = cells
    preferred = rng.integers(0, 4, (lanes, n)).astype(np.int32)
    q = (rng.integers(0, 3, (lanes, n, 4)) * 0.5).astype(np.float32)  # with many ties
    upper = np.triu(rng.random((lanes, n, n)) < 0.7, 1)
    coordinating = upper | upper.transpose(0, 2, 1)
    order = np.argsort(rng.random((lanes, n)), -1).astype(np.int32)
    tie = rng.integers(0, 2**16, (lanes, n)).astype(np.uint32)
    return pos, preferred, q, coordinating, order, tie


@pytest.mark.parametrize("n, name", [(2, "isr"), (3, "tunnel_to_goal_4"),
                                     (4, "tunnel_to_goal_4")])
def test_the_coordination_mechanism_is_the_rule(n, name):
    """Random crowded states (ISR's dead-end alcoves; tunnel_to_goal_4's tunnels and shared
    goals): the mechanism gives the rule's actions in every lane, under both fallbacks."""
    grid = load_map(name)
    numpy_tables = build_tables(grid)
    tables = EnvTables(*map(jnp.asarray, numpy_tables))
    lanes = 1500
    pos, preferred, q, coordinating, order, tie = random_lanes(numpy_tables, n, lanes, n)
    state = EnvState(jnp.asarray(pos), jnp.ones(pos.shape, bool))
    # The general mechanism, for any n; ``pairs.coordinate`` takes its two-agent form for two.
    mechanism = jax.jit(pairs.visiting_in_order, static_argnums=7)
    two_agent_form = jax.jit(pairs.coordinate, static_argnums=7)
    moved_aside, by_fallback = 0, []
    for fallback in ("swap", "keep"):
        got = np.asarray(mechanism(tables, state, jnp.asarray(preferred), jnp.asarray(q),
                                   jnp.asarray(coordinating), jnp.asarray(order),
                                   jnp.asarray(tie), fallback))
        for lane in range(lanes):
            expected = reference_coordinate(numpy_tables, pos[lane], preferred[lane], q[lane],
                                            coordinating[lane], order[lane], tie[lane],
                                            fallback)
            assert list(got[lane]) == expected, (fallback, lane)
        moved_aside += int((got != preferred).any(-1).sum())
        by_fallback.append(got)
        if n == 2:  # the two-agent rule, the keeper first and agent 1's field for the ties:
            # the general mechanism and the two-agent form both give it
            both = np.ones((lanes, 2, 2), bool) & ~np.eye(2, dtype=bool)
            args = (tables, state, jnp.asarray(preferred), jnp.asarray(q), jnp.asarray(both),
                    jnp.asarray(order), jnp.asarray(np.repeat(tie[:, 1:], 2, 1)), fallback)
            general, two_agent = np.asarray(mechanism(*args)), np.asarray(two_agent_form(*args))
            for lane in range(lanes):
                rule = two_agent_rule(numpy_tables, pos[lane], preferred[lane], q[lane],
                                      order[lane, 0], tie[lane, 1], fallback)
                assert list(general[lane]) == rule, (fallback, lane)
                # the two-agent form runs only where the preferred actions clash
                if collide(numpy_tables, pos[lane], 0, preferred[lane][0], 1,
                           preferred[lane][1]):
                    assert list(two_agent[lane]) == rule, (fallback, lane)
    assert moved_aside > lanes // 4  # the rule is exercised, its fallbacks too
    differ = np.flatnonzero((by_fallback[0] != by_fallback[1]).any(-1))
    assert differ.size > 10
    # One lane alone, as a serial chunk runs it (swap's fallback a branch, skipped where no
    # agent is stuck): the batch's actions, where the fallbacks differ and elsewhere.
    for lane in [*differ[:30], *range(30)]:
        one = slice(lane, lane + 1)
        alone = mechanism(tables, EnvState(state.pos[one], state.active[one]),
                          *(jnp.asarray(a[one]) for a in (preferred, q, coordinating, order,
                                                          tie)), "swap")
        assert list(np.asarray(alone)[0]) == list(by_fallback[0][lane]), lane


# Agent 1 at the corner sees agents 2 and 3; the blocked centre hides 2 and 3 from each other.
CORNER = """
+---+---+---+
| 1   .   2 |
+   +   +   +
| c  ###  . |
+   +   +   +
| 3   b   a |
+---+---+---+
"""


def test_a_three_agent_gla_step_adds_one_term_per_consulted_pair():
    """Agent 0 consults its GLA about agents 1 and 2, each of them about agent 0 only. Eq. (5)
    with lam = 1, beta per pair: u_k <- u_k + sum_j beta_kj d ln g(x_kj, a_kj, u_k) / du_k (u
    inside the bounds, so the K term is 0); the Q tables change at the executed (cell, action)
    entries only."""
    grid = parse_map(CORNER, "corner")
    tables = EnvTables(*map(jnp.asarray, build_tables(grid)))
    learner = make_learner("2observe", tables, dtype="float32")
    hp = hparams(lam=1.0)
    state = learner.init(jax.random.split(jax.random.PRNGKey(2), 1), tables, hp)
    cells = [grid.cell_number(c) for c in ((0, 0), (0, 2), (2, 0))]
    env_state = EnvState(jnp.asarray([cells], jnp.int32), jnp.ones((1, 3), bool))
    words = jax.random.bits(jax.random.PRNGKey(3), (1, learner.n_words), jnp.uint32)
    actions, decision = learner.act(state, tables, env_state, words, hp)
    step = decision.extra
    # pair p of agent k is agent (k + p + 1) % 3
    np.testing.assert_array_equal(np.asarray(step.consulted[0]),
                                  [[True, True], [False, True], [True, False]])
    distances = np.asarray(step.x[0, ..., 0])
    assert distances[0].tolist() == [2.0, 2.0] and distances[1, 1] == 2.0
    # Feedback given by hand: agent 0's two samples get +1 and -1.
    record = jnp.asarray([[[[1], [0]], [[0], [1]], [[1], [0]]]], jnp.int32) \
        * step.consulted[..., None]
    beta = jnp.asarray([[[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]], jnp.float32)
    given = GlaStep(consulted=step.consulted, record=record, beta=beta, x=step.x)
    actions, nxt, result = transition(tables, env_state, [S, S, E])
    new = learner.update(state, tables, env_state, actions,
                         Decision(coordinated=decision.coordinated, extra=given), nxt, result,
                         hp, LIVE)
    u = np.asarray(state.u[0])
    for k in range(3):
        expected = u[k].astype(np.float64)
        for p in range(2):
            if bool(step.consulted[0, k, p]):
                expected = expected + float(beta[0, k, p]) * np.asarray(gla.grad_log_prob(
                    jnp.asarray(u[k]), step.x[0, k, p], int(record[0, k, p, 0])))
        np.testing.assert_allclose(np.asarray(new.u[0, k]), expected, rtol=1e-5, atol=1e-6)
    changed = np.argwhere(np.asarray(new.q[0] != state.q[0]))
    executed = {(k, cells[k], int(actions[0, k])) for k in range(3)}
    assert {tuple(map(int, c)) for c in changed} <= executed


def test_2observe_learns_on_three_and_four_agents():
    from twoobserve_jax.api import run_experiment

    for name in ("tunnel_to_goal_3", "tunnel_to_goal_4"):
        result = run_experiment(name, "2observe", seeds=2, episodes=40, max_steps=3_000,
                                evaluation_episodes=1, save_tables=True)
        steps = result.metrics["steps"][0]
        assert steps[:, -10:].mean() < steps[:, :10].mean(), name
        assert result.metrics["coordinations"].sum() > 0
        n = load_map(name).n_agents
        assert result.learned["u"].shape[:3] == (1, 2, n)
        assert result.evaluation["own_steps"].shape == (1, 2, 1, n)


def test_the_visit_order_is_a_uniform_permutation_by_the_order_fields():
    from twoobserve_jax.learners.twoobserve import field_layout, resolution_fields

    for n in (3, 4):
        layout = field_layout(n, 1)
        fields = jnp.asarray(np.random.default_rng(n).integers(0, 2**16, (20_000, n, 8)),
                             jnp.uint32)
        order, ties = map(np.asarray, resolution_fields(fields, layout))
        keys = np.asarray(fields[..., layout.order]).astype(np.int64) * n + np.arange(n)
        np.testing.assert_array_equal(order, np.argsort(keys, -1))
        np.testing.assert_array_equal(ties, np.asarray(fields[..., 1]))
        first = np.bincount(order[:, 0], minlength=n) / len(order)
        assert np.abs(first - 1 / n).max() < 0.02  # each agent first about 1/n of the time
