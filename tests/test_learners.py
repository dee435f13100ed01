"""The learners: hand-computed updates, epsilon-greedy statistics, the coordination
mechanism and the GLA's consultation rule."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import hparams, one_lane_state, tables_of, td, transition
from twoobserve_jax.learners import make_learner, sizes
from twoobserve_jax.learners.qlearning import argmax_random_ties, epsilon_greedy
from twoobserve_jax.learners.tabular import QState, joint_index, no_coordination
from twoobserve_jax.learners import pairs
from twoobserve_jax.world.env import EnvState, would_collide

N, E, S, W = range(4)
LIVE = jnp.ones(1, bool)


def q_with(shape, entries):
    q = np.zeros(shape, np.float32)
    for index, value in entries.items():
        q[index] = value
    return q


def il_update(grid, tables, q, cells, actions, active=(True, True)):
    learner = make_learner("il", tables, dtype="float32")
    state = one_lane_state(grid, cells, active)
    acts, nxt, result = transition(tables, state, actions)
    new = learner.update(learner.sync(QState(q=jnp.asarray(q)[None]), tables, state), tables, state, acts,
                         no_coordination(1), nxt, result, hparams(), LIVE)
    return np.asarray(new.q[0]), result


def test_il_wall_bump_bootstraps_on_own_cell():
    grid, tables = tables_of("tunnel_to_goal")
    s1, s2 = grid.cell_number((0, 0)), grid.cell_number((4, 0))
    q = q_with((2, 25, 4), {(0, s1, W): 0.5, (0, s1, S): 2.0, (1, s2, E): 1.0})
    new, result = il_update(grid, tables, q, [(0, 0), (4, 0)], [W, S])
    assert list(np.asarray(result.reward[0])) == [-1, -1]
    assert new[0, s1, W] == td(0.5, -1, 2.0, False)       # bounced: s' = s, max Q(s) = 2
    assert new[1, s2, S] == td(0.0, -1, 1.0, False)
    changed = np.argwhere(new != q)
    assert {tuple(c) for c in changed} == {(0, s1, W), (1, s2, S)}


def test_il_reward_zero_move_and_collision():
    grid, tables = tables_of("tunnel_to_goal")
    a, b = grid.cell_number((0, 1)), grid.cell_number((0, 2))
    q = q_with((2, 25, 4), {(0, a, E): 3.0, (0, b, N): 4.0, (1, b, W): -2.0, (1, a, S): 6.0})
    # Agent 1 on (0, 1) moves E, agent 2 on (0, 2) moves W: a swap, both bounced with -10.
    new, result = il_update(grid, tables, q, [(0, 1), (0, 2)], [E, W])
    assert list(np.asarray(result.reward[0])) == [-10, -10] and int(result.collisions[0]) == 1
    assert new[0, a, E] == td(3.0, -10, 3.0, False)
    assert new[1, b, W] == td(-2.0, -10, 0.0, False)  # agent 2's row at (0, 2): max is 0
    # A plain move: reward 0, bootstrap from the new cell.
    new, result = il_update(grid, tables, q, [(0, 1), (4, 4)], [E, N])
    assert new[0, a, E] == td(3.0, 0, 4.0, False)


def test_il_terminal_step_has_no_bootstrap():
    grid, tables = tables_of("tunnel_to_goal")
    near = grid.cell_number((2, 1))
    goal = grid.cell_number((2, 0))
    q = q_with((2, 25, 4), {(0, near, W): 1.0, (0, goal, E): 50.0})
    new, result = il_update(grid, tables, q, [(2, 1), (4, 4)], [W, N])
    assert bool(result.reached[0, 0]) and int(result.reward[0, 0]) == 20
    assert new[0, near, W] == td(1.0, 20, 50.0, True)


def test_il_absorbed_agent_is_not_updated():
    grid, tables = tables_of("tunnel_to_goal")
    q = np.ones((2, 25, 4), np.float32)
    new, _ = il_update(grid, tables, q, [(2, 0), (4, 4)], [E, N], active=(False, True))
    assert (new[0] == q[0]).all() and (new[1] != q[1]).any()


def test_js_update_uses_joint_state():
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("js", tables, dtype="float32")
    cells = [(0, 0), (4, 0)]
    state = one_lane_state(grid, cells)
    c1, c2 = (grid.cell_number(c) for c in cells)
    s = c1 * 25 + c2
    n1 = grid.cell_number((0, 1))
    s_next = n1 * 25 + c2  # agent 1 moves E, agent 2 bumps S
    q = q_with((2, 625, 4), {(0, s, E): 1.5, (0, s_next, N): 2.5, (1, s, S): -1.0,
                             (1, s_next, W): 7.0})
    acts, nxt, result = transition(tables, state, [E, S])
    new = np.asarray(learner.update(learner.sync(QState(q=jnp.asarray(q)[None]), tables, state), tables, state, acts,
                                    no_coordination(1), nxt, result, hparams(), LIVE).q[0])
    assert int(joint_index(nxt.pos, 25)[0]) == s_next
    assert new[0, s, E] == td(1.5, 0, 2.5, False)
    assert new[1, s, S] == td(-1.0, -1, 7.0, False)


def test_mmdp_sums_rewards_and_terminates_when_all_done():
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("mmdp", tables, dtype="float32")
    # Agent 1 is absorbed at the goal; agent 2 steps into it: the joint transition is terminal.
    state = one_lane_state(grid, [(2, 0), (2, 1)], active=(False, True))
    s = joint_index(state.pos, 25)[0]
    q = q_with((1, 625, 16), {(0, int(s), 2 * 4 + W): 4.0})
    acts, nxt, result = transition(tables, state, [S, W])
    new = np.asarray(learner.update(learner.sync(QState(q=jnp.asarray(q)[None]), tables, state), tables, state, acts,
                                    no_coordination(1), nxt, result, hparams(), LIVE).q[0])
    assert bool(result.done[0])
    assert new[0, int(s), 2 * 4 + W] == td(4.0, 20, 0.0, True)
    # Both active, agent 1 bumps and agent 2 moves: summed reward -1, bootstrap.
    state = one_lane_state(grid, [(0, 0), (4, 0)])
    s = int(joint_index(state.pos, 25)[0])
    acts, nxt, result = transition(tables, state, [N, E])
    s2 = int(joint_index(nxt.pos, 25)[0])
    q = q_with((1, 625, 16), {(0, s, N * 4 + E): 1.0, (0, s2, 5): 3.0})
    new = np.asarray(learner.update(learner.sync(QState(q=jnp.asarray(q)[None]), tables, state), tables, state, acts,
                                    no_coordination(1), nxt, result, hparams(), LIVE).q[0])
    assert new[0, s, N * 4 + E] == td(1.0, -1, 3.0, False)


def test_mmdp_action_decoding():
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("mmdp", tables, dtype="float32")
    state = one_lane_state(grid, [(0, 0), (4, 0)])
    s = int(joint_index(state.pos, 25)[0])
    q = q_with((1, 625, 16), {(0, s, 2 * 4 + 1): 1.0})  # (S, E)
    actions, _ = learner.act(learner.sync(QState(q=jnp.asarray(q)[None]), tables, state), tables, state,
                             jnp.full((1, 1), 0xFFFF_FFFF, jnp.uint32), hparams(epsilon=0.0))
    assert list(np.asarray(actions[0])) == [S, E]


def test_tie_breaking_is_uniform():
    values = jnp.asarray([[1.0, 3.0, 3.0, 3.0]])
    fields = jax.random.randint(jax.random.PRNGKey(0), (30_000, 1), 0, 65536).astype(jnp.uint32)
    picks = np.asarray(jax.vmap(lambda f: argmax_random_ties(values, f))(fields))[:, 0]
    counts = np.bincount(picks, minlength=4)
    assert counts[0] == 0
    expected = len(picks) / 3
    chi2 = ((counts[1:] - expected) ** 2 / expected).sum()
    assert chi2 < 13.8  # chi-square, 2 degrees of freedom, p = 0.001


def test_tie_breaking_respects_allowed_and_all_ties():
    fields = jax.random.randint(jax.random.PRNGKey(1), (20_000,), 0, 65536).astype(jnp.uint32)
    zeros = jnp.zeros((20_000, 4))
    counts = np.bincount(np.asarray(argmax_random_ties(zeros, fields)), minlength=4)
    chi2 = ((counts - 5000) ** 2 / 5000).sum()
    assert chi2 < 16.3  # 3 degrees of freedom, p = 0.001
    allowed = jnp.asarray([False, True, False, True])
    picks = np.asarray(argmax_random_ties(zeros, fields, allowed=allowed))
    assert set(np.unique(picks)) == {1, 3}


@pytest.mark.parametrize("epsilon", [0.0, 0.1, 0.5, 1.0])
def test_epsilon_greedy_explores_at_rate_epsilon(epsilon):
    n = 40_000
    words = jax.random.bits(jax.random.PRNGKey(2), (n,), jnp.uint32)
    q = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 5.0, 0.0]), (n, 4))
    actions = np.asarray(epsilon_greedy(q, jnp.float32(epsilon), words))
    off_greedy = (actions != 2).mean()
    expected = epsilon * 3 / 4  # a random action is the greedy one a quarter of the time
    assert abs(off_greedy - expected) < 4 * np.sqrt(max(expected * (1 - expected), 1e-9) / n) + 1e-9
    if epsilon == 1.0:
        counts = np.bincount(actions, minlength=4)
        assert ((counts - n / 4) ** 2 / (n / 4)).sum() < 16.3


def coordinate(q_rows, tables, state, preferred, keeper_field, tie_field, fallback="swap"):
    """The coordination mechanism for two coordinating agents, the fields read as the two-agent
    rule reads them: keeper_field's lowest bit is the agent that keeps, tie_field breaks ties."""
    keeper = (keeper_field & 1).astype(jnp.int32)
    order = jnp.stack([keeper, 1 - keeper], -1)
    ties = jnp.stack([tie_field, tie_field], -1)
    both = jnp.broadcast_to(~jnp.eye(2, dtype=bool), (preferred.shape[0], 2, 2))
    return pairs.coordinate(tables, state, preferred, q_rows, both, order, ties, fallback)


@pytest.mark.parametrize("name", ["tunnel_to_goal", "two_robot", "isr"])
def test_coordinated_step_never_collides(name):
    grid, tables = tables_of(name)
    n_cells = tables.n_cells
    pairs = [(a, b) for a in range(n_cells) for b in range(n_cells) if a != b]
    joint = list(itertools.product(range(4), repeat=2))
    pos = np.array([p for p in pairs for _ in joint for _ in range(2)], np.int32)
    preferred = np.array([j for _ in pairs for j in joint for _ in range(2)], np.int32)
    keeper = np.array([k for _ in pairs for _ in joint for k in range(2)], np.uint32)
    state = EnvState(pos=jnp.asarray(pos), active=jnp.ones(pos.shape, bool))
    q_rows = jax.random.normal(jax.random.PRNGKey(3), (len(pos), 2, 4))
    ties = jax.random.randint(jax.random.PRNGKey(4), (len(pos),), 0, 65536).astype(jnp.uint32)
    actions = jax.jit(coordinate)(q_rows, tables, state, jnp.asarray(preferred),
                                  jnp.asarray(keeper), ties)
    assert not bool(would_collide(tables, state, actions).any())
    # Whenever the other agent has a safe action, the keeper keeps its own.
    actions = np.asarray(actions)
    keeper_index = keeper & 1
    kept = actions[np.arange(len(pos)), keeper_index] == preferred[np.arange(len(pos)), keeper_index]
    swapped = ~kept
    if name != "isr":
        assert kept.all()
    # The rules' literal fallback collides exactly where the keeper walks into a dead end.
    literal = np.asarray(jax.jit(coordinate, static_argnums=6)(
        q_rows, tables, state, jnp.asarray(preferred), jnp.asarray(keeper), ties, "keep"))
    collides = np.asarray(would_collide(tables, state, jnp.asarray(literal)))
    assert (collides == swapped).all()
    if name == "isr":
        assert swapped.any()  # the alcoves


def test_coordination_picks_the_best_safe_action():
    grid, tables = tables_of("tunnel_to_goal")
    state = one_lane_state(grid, [(0, 1), (0, 2)])
    # Agent 0 keeps E (into agent 1's cell); agent 1 prefers W, a swap. Its Q row ranks
    # W > S > N > E: W collides, S is the best safe action.
    q_rows = jnp.asarray([[[0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 2.0, 3.0]]])
    keep_agent_0 = jnp.asarray([0], jnp.uint32)
    actions = coordinate(q_rows, tables, state, jnp.asarray([[E, W]]), keep_agent_0,
                         jnp.asarray([0], jnp.uint32))
    assert list(np.asarray(actions[0])) == [E, S]
    # With agent 1 the keeper, agent 0 (row all zeros) must leave its cell without a swap:
    # N bumps (it would stay and be run into), E swaps; S and W tie.
    actions = coordinate(q_rows, tables, state, jnp.asarray([[E, W]]), 1 - keep_agent_0,
                         jnp.asarray([0], jnp.uint32))
    assert int(actions[0, 1]) == W and int(actions[0, 0]) in (S, W)


def test_gla_is_consulted_only_in_sight_and_while_both_active():
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("2observe", tables, dtype="float32")
    state0 = learner.init(jax.random.split(jax.random.PRNGKey(0), 1), tables, hparams())
    cases = [
        ([(0, 0), (0, 3)], (True, True), True),     # same room, in sight
        ([(1, 1), (2, 1)], (True, True), False),    # thin wall between: out of sight
        ([(1, 4), (2, 3)], (True, True), True),
        ([(2, 0), (2, 1)], (False, True), False),   # agent 1 absorbed
    ]
    for cells, active, expect in cases:
        state = one_lane_state(grid, cells, active)
        words = jax.random.bits(jax.random.PRNGKey(1), (1, 4), jnp.uint32)
        actions, decision = learner.act(state0, tables, state, words, hparams())
        assert (np.asarray(decision.extra.consulted[0]) == expect).all(), cells  # [n, 1]
        nxt, result = transition(tables, state, list(np.asarray(actions[0])))[1:]
        new = learner.update(state0, tables, state, actions, decision, nxt, result, hparams(), LIVE)
        assert bool((new.u != state0.u).any()) == expect, cells
        if not expect:
            assert not bool(decision.coordinated[0])


def test_sizes_equal_the_papers():
    expected = {"tunnel_to_goal": 25, "two_robot": 36, "isr": 43}
    for name, f in expected.items():
        table = sizes(name)
        assert table["il"]["total"] == 2 * f * 4
        assert table["js"]["total"] == 2 * f * f * 4
        assert table["mmdp"]["total"] == f * f * 16
        assert table["2observe"] == {"q": 2 * f * 4, "gla": 2 * 2 * 2, "total": 2 * f * 4 + 8}


@pytest.mark.parametrize("name", ["il", "js", "mmdp", "2observe"])
def test_cached_q_rows_stay_exact(name):
    """The rows a learner caches (current and start state) equal its tables' rows after every
    step of a run with collisions, goals and resets, so reading the cache is reading Q."""
    from twoobserve_jax.learners.qlearning import q_rows
    from twoobserve_jax.learners.tabular import joint_index
    from twoobserve_jax.world import env as environment

    grid, tables = tables_of("isr")
    learner = make_learner(name, tables, dtype="float32")
    batch = 8
    hp = hparams(batch, epsilon=0.5, alpha=0.5)
    state = learner.init(jax.random.split(jax.random.PRNGKey(0), batch), tables, hp)
    env_state = environment.reset(tables, (batch,))
    state = learner.sync(state, tables, env_state)
    live = jnp.ones(batch, bool)

    def states(pos):
        if name in ("il", "2observe"):
            return pos
        joint = joint_index(pos, tables.n_cells)
        return jnp.broadcast_to(joint[:, None], (batch, 1 if name == "mmdp" else 2))

    @jax.jit
    def one(state, env_state, key):
        words = jax.random.bits(key, (batch, learner.n_words), jnp.uint32)
        actions, decision = learner.act(state, tables, env_state, words, hp)
        nxt, result = environment.step(tables, env_state, actions)
        ended = result.done | (jax.random.uniform(key, (batch,)) < 0.02)
        state = learner.update(state, tables, env_state, actions, decision, nxt, result, hp,
                               live, ended)
        fresh = environment.reset(tables, (batch,))
        nxt = environment.EnvState(pos=jnp.where(ended[:, None], fresh.pos, nxt.pos),
                                   active=jnp.where(ended[:, None], fresh.active, nxt.active))
        return state, nxt

    changed = False
    for key in jax.random.split(jax.random.PRNGKey(1), 300):
        state, env_state = one(state, env_state, key)
        assert np.array_equal(state.rows, q_rows(state.q, states(env_state.pos)))
        assert np.array_equal(state.start_rows, q_rows(state.q, states(environment.reset(
            tables, (batch,)).pos)))
        changed = changed or bool(np.any(state.start_rows != 0))
    assert changed
