"""The GLA layer's extensions: learning rules by configuration (optax), networks of GLA
units, gradients with respect to parameters and features, and delayed (return) feedback."""

import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from helpers import GAMMA, hparams, one_lane_state, tables_of, transition
from twoobserve_jax.api import load_gla, run_experiment
from twoobserve_jax.cli.parser import main
from twoobserve_jax.files.results import result_config
from twoobserve_jax.learners import gla, glanet, make_learner
from twoobserve_jax.learners.base import Decision
from twoobserve_jax.learners.features import make_feature_map
from twoobserve_jax.learners.delayed import MAX_STEP_REWARD
from twoobserve_jax.learners.twoobserve import GlaStep
from twoobserve_jax.options import ConfigError
from twoobserve_jax.primitives import rng
from twoobserve_jax.run.config import resolve_points

LIVE = jnp.ones(1, bool)


def finite_difference(f, value, eps=1e-3):
    value = np.asarray(value, np.float64)
    out = np.zeros_like(value)
    for idx in np.ndindex(value.shape):
        up, down = value.copy(), value.copy()
        up[idx] += eps
        down[idx] -= eps
        out[idx] = (f(jnp.asarray(up, jnp.float32)) - f(jnp.asarray(down, jnp.float32))) / (2 * eps)
    return out


def check_gradients(model, params, x, record):
    """jax.grad of ln P(record) in params and in x: finite, equal to finite differences."""
    grad_u, grad_x = jax.grad(model.log_prob, argnums=(0, 1))(params, x, record)
    for leaf in jax.tree.leaves((grad_u, grad_x)):
        assert np.isfinite(np.asarray(leaf)).all()
    np.testing.assert_allclose(
        np.asarray(grad_x),
        finite_difference(lambda v: float(model.log_prob(params, v, record)), x),
        rtol=2e-2, atol=2e-3)
    leaves, tree = jax.tree.flatten(params)
    for i, leaf in enumerate(leaves):
        def with_leaf(v, i=i):
            return float(model.log_prob(jax.tree.unflatten(tree, [*leaves[:i], v,
                                                                  *leaves[i + 1:]]), x, record))
        np.testing.assert_allclose(np.asarray(jax.tree.leaves(grad_u)[i]),
                                   finite_difference(with_leaf, leaf), rtol=2e-2, atol=2e-3)


@pytest.mark.parametrize("features", ["distance", "onehot"])
def test_grad_in_parameters_and_features_for_each_feature_map(features):
    grid, tables = tables_of("isr")
    feature_map = make_feature_map(features, tables)
    model = glanet.single_gla(feature_map.dim)
    for k, (own, other) in enumerate([(0, 5), (3, 4), (10, 30)]):
        x = feature_map.fn(tables, jnp.int32(own), jnp.int32(other))
        params = jax.random.uniform(jax.random.PRNGKey(k), (2, feature_map.dim), minval=-2,
                                    maxval=2)
        for decision in (0, 1):
            check_gradients(model, params, x, jnp.asarray([decision]))


@pytest.mark.parametrize("widths", [(1,), (3, 1), (2, 2, 1)])
def test_grad_in_parameters_and_features_for_networks(widths):
    model = glanet.gla_network(widths, 2)
    params = model.init(jax.random.PRNGKey(sum(widths)))
    x = jnp.asarray([3.0, 1.0])
    for record in itertools.islice(itertools.product((0, 1), repeat=model.n_units), 6):
        check_gradients(model, params, x, jnp.asarray(record, jnp.int32))


def test_network_probabilities_sum_to_one_and_sampling_follows_them():
    model = glanet.gla_network((2, 1), 2)
    params = model.init(jax.random.PRNGKey(3))
    x = jnp.asarray([2.0, 1.0])
    records = list(itertools.product((0, 1), repeat=3))
    p = np.array([float(jnp.exp(model.log_prob(params, x, jnp.asarray(r)))) for r in records])
    assert abs(p.sum() - 1) < 1e-5
    marginal = sum(q for q, r in zip(p, records) if r[0] == 1)
    assert abs(float(glanet.p_coordinate(model, params, x)) - marginal) < 1e-6
    fields = rng.low16(jax.random.bits(jax.random.PRNGKey(4), (40000, 3), jnp.uint32))
    drawn = np.asarray(jax.vmap(model.sample, (None, None, 0))(params, x, fields))
    counts = np.array([(drawn == r).all(1).sum() for r in records])
    chi2 = ((counts - 40000 * p) ** 2 / (40000 * p)).sum()
    assert chi2 < 24.3  # chi-square, 7 dof, p = 0.001


def test_a_one_unit_network_is_the_single_gla():
    single, network = glanet.single_gla(2), glanet.gla_network((1,), 2)
    key = jax.random.PRNGKey(7)
    u, params = single.init(key), network.init(key)
    np.testing.assert_array_equal(np.asarray(params[0][0]), np.asarray(u))
    fields = rng.low16(jax.random.bits(key, (500, 1), jnp.uint32))
    for d in (0.0, 2.0, 5.0):
        x = jnp.asarray([d, 1.0])
        a = jax.vmap(single.sample, (None, None, 0))(u, x, fields)
        b = jax.vmap(network.sample, (None, None, 0))(params, x, fields)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        for r in (0, 1):
            record = jnp.asarray([r])
            assert float(single.log_prob(u, x, record)) == float(network.log_prob(params, x,
                                                                                record))
        assert abs(float(glanet.p_coordinate(single, u, x))
                   - float(gla.probabilities(u, x)[gla.COORDINATE])) < 1e-6
    # Through the learner and runner: the same metrics and parameters, bit for bit.
    one = run_experiment("tunnel_to_goal", "2observe", seeds=2, episodes=120,
                         params={"gla_network": "1"}, save_tables=True)
    ref = run_experiment("tunnel_to_goal", "2observe", seeds=2, episodes=120, save_tables=True)
    for name in ref.metrics:
        np.testing.assert_array_equal(one.metrics[name], ref.metrics[name])
    np.testing.assert_array_equal(one.learned["u[0]"][:, :, :, 0], ref.learned["u"])
    assert ref.metrics["coordinations"].sum() > 0


def test_a_network_learns_and_its_parameters_transfer(tmp_path):
    out = tmp_path / "net"
    assert main(["run", "--map", "tunnel_to_goal", "--learner", "2observe", "--seeds", "3",
                 "--episodes", "400", "--set", "gla_network=3-1", "--save-tables", "--quiet",
                 "--no-cache", "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["points"][0]["gla_network"] == "3-1"
    with np.load(out / "metrics.npz") as data:
        steps, collisions = data["steps"][0], data["collisions"][0]
    assert steps[:, -100:].mean() < 0.25 * steps[:, :10].mean()
    assert collisions[:, -100:].mean() < 0.05
    u = load_gla(out)
    assert [a.shape for a in u] == [(3, 2, 3, 2, 2), (3, 2, 1, 2, 4)]
    # Agents start out of sight: one capped step leaves the GLAs as they started.
    start = run_experiment("tunnel_to_goal", "2observe", seeds=3, episodes=1, max_steps=1,
                           params={"gla_network": "3-1"}, save_tables=True,
                           init_state={"u": u})
    for i in range(2):
        np.testing.assert_array_equal(start.learned[f"u[{i}]"][0], u[i])
    with pytest.raises(ConfigError, match="arrays"):
        run_experiment("tunnel_to_goal", "2observe", seeds=3, episodes=1, max_steps=1,
                       init_state={"u": u})  # a single GLA cannot start from a network


def test_bad_gla_options_fail_before_compute():
    for params, message in [({"gla_network": "4-2"}, "decision, one unit"),
                            ({"gla_network": "a-1"}, "layer widths"),
                            ({"gla_network": "0-1"}, "at least one unit"),
                            ({"gla_optimizer": "sgd9"}, "unknown gla_optimizer"),
                            ({"gla_feedback": "later"}, "use one of danger, return"),
                            ({"gla_feedback": "return", "gamma": 1.0}, "gamma < 1")]:
        with pytest.raises(ConfigError, match=message):
            resolve_points("2observe", params)
    assert resolve_points("2observe", {"gla_network": (4, 1)})[0]["gla_network"] == "4-1"


def one_decision_step(learner, tables, grid, state, cells, record, beta, actions):
    """A hand-built consulted step: the GLAs' samples and feedback given, not drawn."""
    env_state = one_lane_state(grid, cells)
    pos = env_state.pos
    fm = make_feature_map("distance", tables)
    x = jnp.stack([fm.fn(tables, pos[0, 0], pos[0, 1]), fm.fn(tables, pos[0, 1], pos[0, 0])])
    # One pair per agent (two agents): [B, n, 1, ...]
    step = GlaStep(consulted=jnp.ones((1, 2, 1), bool),
                   record=jnp.asarray([record], jnp.int32)[:, :, None, None],
                   beta=jnp.asarray([beta], jnp.float32)[:, :, None], x=x[None, :, None])
    acts, nxt, result = transition(tables, env_state, actions)
    return env_state, acts, Decision(coordinated=jnp.asarray([False]), extra=step), nxt, result


def test_the_optimizer_is_selected_by_configuration():
    """Adam's first step moves every parameter by lam * sign(beta * d ln g / du)."""
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("2observe", tables, gla_optimizer="adam", dtype="float32")
    hp = hparams(lam=0.05)
    state = learner.init(jax.random.split(jax.random.PRNGKey(0), 1), tables, hp)
    args = one_decision_step(learner, tables, grid, state, [(0, 0), (0, 2)], [1, 0],
                             [1.0, -1.0], [2, 2])
    new = learner.update(state, tables, *args, hp, LIVE)
    u = np.asarray(state.u[0])
    for agent, (choice, beta) in enumerate([(1, 1.0), (0, -1.0)]):
        e = np.asarray(gla.grad_log_prob(jnp.asarray(u[agent]), args[2].extra.x[0, agent, 0],
                                         choice))
        np.testing.assert_allclose(np.asarray(new.u[0, agent]),
                                   u[agent] + 0.05 * np.sign(beta * e), atol=1e-6)
    assert int(np.asarray(new.opt[0].count)[0, 0]) == 1
    # and a user's optax transformation through the API, recorded by name
    result = run_experiment("tunnel_to_goal", "2observe", seeds=1, episodes=20,
                            params={"gla_optimizer": optax.scale_by_rms()})
    config = result_config(result)
    described = config["points"][0]["gla_optimizer"]
    assert described.startswith("optax:") and "scale_by_rms" in described and "0x" not in described


def test_the_fused_default_equals_its_optax_form():
    """The learner's eq. (5) step and the same rule through optax (identity chained before
    bounded_reinforce) give the same run."""
    ref = run_experiment("isr", "2observe", seeds=2, episodes=40, save_tables=True)
    via = run_experiment("isr", "2observe", seeds=2, episodes=40, save_tables=True,
                         params={"gla_optimizer": optax.identity()})
    np.testing.assert_allclose(via.learned["u"], ref.learned["u"], rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_array_equal(via.metrics["steps"], ref.metrics["steps"])


def test_return_feedback_on_a_hand_built_two_step_episode():
    """Two consulted steps, then the episode ends: decision 0 gets (r0 + gamma r1) * s,
    decision 1 gets r1 * s, s = (1 - gamma) / 20, and the GLA updates once, at the end.

    Agent 0 (at (0, 0)) bumps the wall north (-1), then steps east while agent 1 steps west
    twice: both propose (0, 1) and collide (-10 each). Their distance goes from 3 to 2, so the
    two decisions' gradients are independent and the feedback of each is read back from the
    update by least squares."""
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("2observe", tables, gla_feedback="return", dtype="float32")
    hp = hparams(lam=1.0)  # a large step, so that float32 resolves the update well
    state = learner.init(jax.random.split(jax.random.PRNGKey(5), 1), tables, hp)
    u0 = state.u
    N, E, W = 0, 1, 3
    steps = [([(0, 0), (0, 3)], [1, 0], [N, W]), ([(0, 0), (0, 2)], [0, 1], [E, W])]
    rewards, xs, records = [], [], []
    for t, (cells, record, actions) in enumerate(steps):
        env_state, acts, decision, nxt, result = one_decision_step(
            learner, tables, grid, state, cells, record, [1.0, 1.0], actions)
        ended = jnp.asarray([t == 1])  # the step cap ends the episode after step 1
        state = learner.update(state, tables, env_state, acts, decision, nxt, result, hp,
                               LIVE, ended)
        if t == 0:  # the span is open: no update yet
            np.testing.assert_array_equal(np.asarray(state.u), np.asarray(u0))
        rewards.append(np.asarray(result.reward[0], np.float64))
        xs.append(decision.extra.x[0, :, 0])  # [n, dim]: the one pair of each agent
        records.append(record)
    assert list(rewards[0]) == [-1, 0] and list(rewards[1]) == [-10, -10]
    scale = (1 - GAMMA) / MAX_STEP_REWARD
    for agent in range(2):
        by_hand = [scale * (rewards[0][agent] + GAMMA * rewards[1][agent]),
                   scale * rewards[1][agent]]
        e = [np.asarray(gla.grad_log_prob(u0[0, agent], xs[t][agent], records[t][agent]))
             for t in range(2)]
        delta = (np.asarray(state.u[0, agent]) - np.asarray(u0[0, agent]))  # / lam = 1
        feedback, *_ = np.linalg.lstsq(np.stack([e[0].ravel(), e[1].ravel()], 1),
                                       delta.ravel(), rcond=None)
        np.testing.assert_allclose(feedback, by_hand, rtol=1e-4, atol=1e-7)
    # The span closed: trace and gain are reset.
    assert not np.asarray(state.trace).any() and not np.asarray(state.gain).any()


def test_return_feedback_closes_when_the_agents_lose_sight():
    """A consulted step after which the agents are out of sight updates at once."""
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("2observe", tables, gla_feedback="return", dtype="float32")
    hp = hparams()
    state = learner.init(jax.random.split(jax.random.PRNGKey(6), 1), tables, hp)
    # (1, 4) sees (0, 0); agent 0 steps south into the tunnel, out of sight, while agent 1
    # bumps the north wall (-1): only agent 1's GLA gets a nonzero return.
    env_state, acts, decision, nxt, result = one_decision_step(
        learner, tables, grid, state, [(1, 4), (0, 0)], [1, 1], [1.0, 1.0], [2, 0])
    assert not bool(tables.sight[nxt.pos[0, 0], nxt.pos[0, 1]])
    new = learner.update(state, tables, env_state, acts, decision, nxt, result, hp, LIVE,
                         jnp.asarray([False]))
    moved = np.asarray(new.u != state.u).any(axis=(2, 3))[0]
    assert list(np.asarray(result.reward[0])) == [0, -1]
    assert list(moved) == [False, True]


def test_return_feedback_with_a_baseline():
    """The same two-step episode with a baseline b already learned from 3 decisions: each
    decision gets its scaled return minus b, and b becomes the mean over all 5 decisions."""
    grid, tables = tables_of("tunnel_to_goal")
    learner = make_learner("2observe", tables, gla_feedback="return_baseline", dtype="float32")
    hp = hparams(lam=1.0)
    state = learner.init(jax.random.split(jax.random.PRNGKey(5), 1), tables, hp)
    b0 = np.array([[-0.02, 0.01]], np.float32)
    state = state._replace(baseline=state.baseline._replace(value=jnp.asarray(b0),
                                                            seen=jnp.full((1, 2), 3.0)))
    u0 = state.u
    steps = [([(0, 0), (0, 3)], [1, 0], [0, 3]), ([(0, 0), (0, 2)], [0, 1], [1, 3])]
    rewards, xs = [], []
    for t, (cells, record, actions) in enumerate(steps):
        env_state, acts, decision, nxt, result = one_decision_step(
            learner, tables, grid, state, cells, record, [1.0, 1.0], actions)
        state = learner.update(state, tables, env_state, acts, decision, nxt, result, hp,
                               LIVE, jnp.asarray([t == 1]))
        rewards.append(np.asarray(result.reward[0], np.float64))
        xs.append(decision.extra.x[0, :, 0])  # [n, dim]: the one pair of each agent
    scale = (1 - GAMMA) / MAX_STEP_REWARD
    for agent in range(2):
        returns = [scale * (rewards[0][agent] + GAMMA * rewards[1][agent]),
                   scale * rewards[1][agent]]
        e = [np.asarray(gla.grad_log_prob(u0[0, agent], xs[t][agent], steps[t][1][agent]))
             for t in range(2)]
        delta = np.asarray(state.u[0, agent]) - np.asarray(u0[0, agent])
        feedback, *_ = np.linalg.lstsq(np.stack([e[0].ravel(), e[1].ravel()], 1),
                                       delta.ravel(), rcond=None)
        np.testing.assert_allclose(feedback, np.array(returns) - b0[0, agent], rtol=1e-4,
                                   atol=1e-7)
        np.testing.assert_allclose(float(state.baseline.value[0, agent]),
                                   (3 * b0[0, agent] + sum(returns)) / 5, rtol=1e-5)
    assert np.asarray(state.baseline.seen).tolist() == [[5.0, 5.0]]
    assert not np.asarray(state.baseline.decisions).any()


def test_a_grid_over_networks_keeps_each_points_parameters(tmp_path):
    from twoobserve_jax.files.results import save_result

    result = run_experiment("isr", "2observe", seeds=2, episodes=20,
                            grid={"gla_network": ["2-1", "single"]}, save_tables=True)
    u, layer0 = result.learned["u"], result.learned["u[0]"]
    assert u[0] is None and u[1].shape == (2, 2, 2, 2)
    assert layer0[0].shape == (2, 2, 2, 2, 2) and layer0[1] is None
    path = save_result(result, tmp_path / "grid")
    with np.load(path / "tables.npz") as data:
        assert sorted(f for f in data.files if f.startswith("u")) == ["u[0]_0", "u[1]_0", "u_1"]
    loaded = load_gla(path)  # the first grid point: the network
    np.testing.assert_array_equal(loaded[0], layer0[0])
    np.testing.assert_array_equal(loaded[1], result.learned["u[1]"][0])
