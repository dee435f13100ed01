"""The GLA: Boltzmann probabilities, jax.grad against the closed form and finite
differences, eq. (5) by hand, the K term, and learning direction under feedback."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twoobserve_jax.learners import gla
from twoobserve_jax.learners.features import make_feature_map
from helpers import tables_of

jax.config.update("jax_enable_x64", False)


def closed_form_grad(u, x, a):
    """d ln g(x, a, u) / du_i = -x (1[i = a] - g_i) for the Boltzmann g with exp(-x.u)."""
    p = np.exp(-(u @ x)) / np.exp(-(u @ x)).sum()
    grad = np.zeros_like(u)
    for i in range(u.shape[0]):
        grad[i] = -x * ((i == a) - p[i])
    return grad


@pytest.mark.parametrize("seed", range(5))
def test_grad_equals_closed_form_and_finite_difference(seed):
    key = jax.random.PRNGKey(seed)
    u = np.asarray(jax.random.uniform(key, (2, 2), minval=-3, maxval=3), np.float64)
    x = np.array([1.0 + seed, 1.0])
    for a in range(2):
        grad = np.asarray(gla.grad_log_prob(jnp.asarray(u, jnp.float32), jnp.asarray(x, jnp.float32),
                                            a))
        np.testing.assert_allclose(grad, closed_form_grad(u, x, a), rtol=1e-4, atol=1e-5)
        eps = 1e-3
        numeric = np.zeros_like(u)
        for idx in np.ndindex(u.shape):
            up, down = u.copy(), u.copy()
            up[idx] += eps
            down[idx] -= eps
            lp = lambda v: float(gla.log_prob(jnp.asarray(v, jnp.float32), jnp.asarray(x, jnp.float32), a))  # noqa: E731
            numeric[idx] = (lp(up) - lp(down)) / (2 * eps)
        np.testing.assert_allclose(grad, numeric, rtol=1e-2, atol=2e-3)


def test_probabilities_use_the_minus_sign():
    u = jnp.asarray([[0.0, 0.0], [1.0, 0.0]])
    p = np.asarray(gla.probabilities(u, jnp.asarray([2.0, 1.0])))
    np.testing.assert_allclose(p, [1 / (1 + np.exp(-2.0)), np.exp(-2.0) / (1 + np.exp(-2.0))],
                               rtol=1e-6)
    assert abs(p.sum() - 1) < 1e-6


def test_one_update_equals_eq5_by_hand():
    u = np.array([[0.3, -0.2], [-0.7, 0.9]], np.float32)
    x = np.array([3.0, 1.0], np.float32)
    lam, K, L, beta, a = 0.01, 1.0, 5.0, -1.0, 1
    expected = u + lam * beta * closed_form_grad(u.astype(np.float64), x, a)  # inside: h(u) = u
    got = np.asarray(gla.update(jnp.asarray(u), jnp.asarray(x), a, beta, lam, K, L))
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-7)


def test_k_term_pulls_back_only_outside_the_bounds():
    u = np.array([[7.0, 0.5], [-6.0, -5.0]], np.float32)
    x = np.zeros(2, np.float32)  # no gradient: only the K term acts
    lam, K, L = 0.1, 2.0, 5.0
    got = np.asarray(gla.update(jnp.asarray(u), jnp.asarray(x), 0, 1.0, lam, K, L))
    expected = u + lam * K * (np.clip(u, -L, L) - u)
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert got[0, 0] < 7.0 and got[1, 0] > -6.0
    assert got[0, 1] == 0.5 and got[1, 1] == -5.0  # inside (and on) the bounds: untouched


def test_gradient_is_taken_at_the_clipped_parameters():
    u = np.array([[9.0, 0.0], [0.0, 0.0]], np.float32)
    x = np.array([1.0, 1.0], np.float32)
    got = np.asarray(gla.update(jnp.asarray(u), jnp.asarray(x), 1, 1.0, 0.01, 0.0, 5.0))
    h = np.clip(u, -5, 5).astype(np.float64)
    np.testing.assert_allclose(got, u + 0.01 * closed_form_grad(h, x, 1), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("action, beta, direction", [
    (gla.COORDINATE, 1.0, +1), (gla.COORDINATE, -1.0, -1),
    (gla.DONT_COORDINATE, 1.0, -1), (gla.DONT_COORDINATE, -1.0, +1)])
def test_p_coordinate_moves_with_feedback(action, beta, direction):
    u = jnp.asarray([[0.2, -0.1], [0.4, 0.3]])
    x = jnp.asarray([2.0, 1.0])
    before = float(gla.probabilities(u, x)[gla.COORDINATE])
    after = float(gla.probabilities(gla.update(u, x, action, beta, 0.05, 1.0, 5.0), x)[gla.COORDINATE])
    assert np.sign(after - before) == direction


def test_sampling_follows_the_probabilities():
    u = jnp.asarray([[0.0, 0.0], [0.8, 0.0]])
    x = jnp.asarray([1.0, 1.0])
    uniforms = jax.random.uniform(jax.random.PRNGKey(0), (40_000,))
    draws = np.asarray(jax.vmap(lambda v: gla.sample(u, x, v))(uniforms))
    p1 = float(gla.probabilities(u, x)[1])
    assert abs(draws.mean() - p1) < 4 * np.sqrt(p1 * (1 - p1) / len(draws))


def test_feature_maps():
    _, tables = tables_of("tunnel_to_goal")
    distance = make_feature_map("distance", tables)
    onehot = make_feature_map("onehot", tables)
    assert distance.dim == 2 and onehot.dim == 9  # distances 0..8 on a 5 x 5 grid
    x = np.asarray(distance.fn(tables, 0, 24))
    assert list(x) == [8.0, 1.0]
    assert np.asarray(onehot.fn(tables, 0, 24)).argmax() == 8
    with pytest.raises(ValueError, match="unknown feature map"):
        make_feature_map("nope", tables)


def test_optax_default_equals_eq5_over_many_steps():
    import optax

    key = jax.random.PRNGKey(7)
    lam, K, L = 0.01, 1.0, 5.0
    transform = gla.bounded_reinforce(lam, K, L)
    u_hand = u_optax = jax.random.uniform(key, (2, 2), minval=-7, maxval=7)
    state = transform.init(u_optax)
    for step in range(300):
        key, k1, k2, k3 = jax.random.split(key, 4)
        x = jnp.stack([jax.random.randint(k1, (), 1, 9).astype(jnp.float32), 1.0])
        action = jax.random.randint(k2, (), 0, 2)
        beta = jnp.where(jax.random.bernoulli(k3), 1.0, -1.0)
        u_hand = gla.update(u_hand, x, action, beta, lam, K, L)
        grads = gla.reinforce_grad(u_optax, x, action, beta, L)
        updates, state = transform.update(grads, state, u_optax)
        u_optax = optax.apply_updates(u_optax, updates)
    np.testing.assert_allclose(np.asarray(u_optax), np.asarray(u_hand), rtol=1e-6, atol=1e-6)


def test_optax_chain_variant_runs_and_keeps_bounds_pressure():
    import optax

    chained = optax.chain(optax.scale_by_adam(), gla.bounded_reinforce(0.05, 1.0, 5.0))
    u = jnp.full((2, 2), 8.0)
    state = chained.init(u)
    grads = gla.reinforce_grad(u, jnp.asarray([0.0, 0.0]), 0, 1.0, 5.0)  # zero gradient
    updates, state = chained.update(grads, state, u)
    assert (np.asarray(optax.apply_updates(u, updates)) < 8.0).all()
