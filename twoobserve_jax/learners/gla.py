"""Generalized Learning Automata (GLA) with a Boltzmann generating function.

Usable on its own: parameters u are [r, D], one row per action, features x [D].

    g(x, a_i, u) = exp(-x.u_i) / sum_j exp(-x.u_j)              (eq. 4, mind the minus)
    u <- u + lam * beta * d ln g(x, a, h(u)) / du + lam * K * (h(u) - u)     (eq. 5)

h clips each parameter to [-L, L]. Eq. (6) prints 0 for |u| <= L; it is read as
the identity (the standard GLA rule, docs/rules.md), so the K term acts only outside
the bounds. The gradient is taken with ``jax.grad`` of ``log_prob``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

DONT_COORDINATE, COORDINATE = 0, 1


def init(key: jax.Array, n_actions: int, dim: int) -> jnp.ndarray:
    """Parameters [n_actions, dim], uniform in [-1, 1]."""
    return jax.random.uniform(key, (n_actions, dim), jnp.float32, -1.0, 1.0)


def _sum(terms):
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def logits(u: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """[r] Boltzmann logits -x.u_i.

    The dot product, the softmax below and their gradients are unrolled over the few
    actions and features: elementwise code that XLA fuses into the step's kernels instead
    of launching a matrix-product or reduction kernel per decision."""
    return -_sum([u[:, d] * x[d] for d in range(u.shape[1])])


def _log_normaliser(z: jnp.ndarray) -> jnp.ndarray:
    top = z[0]
    for i in range(1, z.shape[0]):
        top = jnp.maximum(top, z[i])
    top = jax.lax.stop_gradient(top)
    return top + jnp.log(_sum([jnp.exp(z[i] - top) for i in range(z.shape[0])]))


def probabilities(u: jnp.ndarray, x: jnp.ndarray) -> jnp.ndarray:
    """[r] g(x, a_i, u) for every action."""
    z = logits(u, x)
    return jnp.exp(z - _log_normaliser(z))


def log_prob(u: jnp.ndarray, x: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    """ln g(x, action, u), a scalar."""
    z = logits(u, x)
    chosen = _sum([jnp.where(action == i, z[i], 0.0) for i in range(z.shape[0])])
    return chosen - _log_normaliser(z)


def sample(u: jnp.ndarray, x: jnp.ndarray, uniform: jnp.ndarray) -> jnp.ndarray:
    """An action drawn from g(x, ., u) by inverting its CDF at ``uniform`` in [0, 1)."""
    p = probabilities(u, x)
    action, cdf = jnp.int32(0), p[0]
    for i in range(1, u.shape[0]):
        action = action + (uniform >= cdf).astype(jnp.int32)
        cdf = cdf + p[i]
    return action


def clip(u: jnp.ndarray, L: jnp.ndarray) -> jnp.ndarray:
    """h(u): each parameter clipped to [-L, L]."""
    return jnp.clip(u, -L, L)


grad_log_prob = jax.grad(log_prob)
"""d ln g(x, a, u) / du, [r, D]."""


def update(u, x, action, beta, lam, K, L) -> jnp.ndarray:
    """One eq. (5) step for feedback beta (+1 reward, -1 penalty)."""
    return eq5_step(u, beta * grad_log_prob(clip(u, L), x, action), lam, K, L)


def bounded_reinforce(lam, K, L):
    """Eq. (5) as an optax ``GradientTransformation``.

    Feed it the gradient of the REINFORCE loss -beta * ln g(x, a, h(u)) taken at the clipped
    parameters h(u) (``reinforce_grad``); it returns the update
    -lam * grad + lam * K * (h(u) - u), so that ``optax.apply_updates(u, update)`` is exactly
    :func:`update`. It needs ``params``. Chain a transformation before it to change the
    learning rule (``optax.chain(optax.scale_by_adam(), bounded_reinforce(lam, K, L))``); the
    bound-restoring K term stays last."""
    import optax

    def init(params):
        return optax.EmptyState()

    def update_fn(grads, state, params=None):
        if params is None:
            raise ValueError("bounded_reinforce needs params (the GLA parameters)")
        step = jax.tree.map(lambda g, u: -lam * g + lam * K * (clip(u, L) - u), grads, params)
        return step, state

    return optax.GradientTransformation(init, update_fn)


def reinforce_grad(u, x, action, beta, L):
    """d/du of the REINFORCE loss -beta * ln g(x, action, u), evaluated at h(u)."""
    return -beta * grad_log_prob(clip(u, L), x, action)


# The learning rules a run may select (``gla_optimizer``): what is chained before eq. (5)'s
# bounded step, so that lam stays the step size and the K term keeps the bounds.
def _optimizer_prefixes():
    import optax

    return {
        "momentum": lambda: optax.trace(decay=0.9),
        "nesterov": lambda: optax.trace(decay=0.9, nesterov=True),
        "adam": optax.scale_by_adam,
        "rmsprop": optax.scale_by_rms,
        # lam_t = lam / (1 + t / 1000): a harmonic schedule over the GLA's own updates
        "decay": lambda: optax.scale_by_schedule(lambda count: 1.0 / (1.0 + count / 1000.0)),
    }


OPTIMIZERS = ("eq5", "momentum", "nesterov", "adam", "rmsprop", "decay")


def make_optimizer(spec, lam, K, L):
    """The GLA's learning rule as an optax ``GradientTransformation`` for the REINFORCE
    gradient (``reinforce_grad``): ``spec`` a name in OPTIMIZERS, or a user's optax
    transformation, chained before :func:`bounded_reinforce`. ``eq5`` is eq. (5) itself."""
    import optax

    if isinstance(spec, str):
        if spec not in OPTIMIZERS:
            raise ValueError(f"unknown gla_optimizer {spec!r}: use one of {', '.join(OPTIMIZERS)}"
                             f" or an optax GradientTransformation")
        if spec == "eq5":
            return bounded_reinforce(lam, K, L)
        prefix = _optimizer_prefixes()[spec]()
    elif isinstance(spec, optax.GradientTransformation):
        prefix = spec
    else:
        raise ValueError(f"gla_optimizer must be a name ({', '.join(OPTIMIZERS)}) or an optax "
                         f"GradientTransformation, got {type(spec).__name__}")
    return optax.chain(prefix, bounded_reinforce(lam, K, L))


def check_optimizer(spec):
    """``spec`` itself if :func:`make_optimizer` accepts it, else its ValueError."""
    make_optimizer(spec, 0.01, 1.0, 5.0)
    return spec


def eq5_step(u, direction, lam, K, L):
    """Eq. (5) given the ascent direction (beta * d ln g / du at h(u), or a sum of such
    terms): u + lam * direction + lam * K * (h(u) - u). The same arithmetic as :func:`update`."""
    h = clip(u, L)
    return u + lam * direction + lam * K * (h - u)
