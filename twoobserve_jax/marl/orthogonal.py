"""Orthogonal weight initialisation without LAPACK, for networks initialised inside a training
program.

flax's ``orthogonal`` initializer takes the QR factorisation of a Gaussian matrix with LAPACK's
``geqrf``. Under ``vmap`` over seeds that is a batched LAPACK custom call, and jaxlib 0.10.2
runs a batched LAPACK call by splitting the batch into tasks on XLA:CPU's intra-op thread pool
and waiting for them. When XLA runs two such calls at once, one on each pool thread (the
layers' initialisations are independent), both threads wait for tasks that no thread is left
to run: the program hangs with every thread idle (docs/marl.md has the stacks). Here the
orthogonal columns come from Gram-Schmidt, orthogonalised twice, in plain JAX operations:
the same distribution (Haar, the R factor's diagonal positive), no custom call.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def orthonormal_columns(a: jnp.ndarray) -> jnp.ndarray:
    """Q [m, n] (m >= n) with orthonormal columns and A = Q R, R upper triangular with a
    positive diagonal: classical Gram-Schmidt, each column orthogonalised twice (which keeps
    Q^T Q = I to the arithmetic's precision)."""
    n = a.shape[1]
    earlier = jnp.arange(n)

    def column(j, q):
        v = a[:, j]
        for _ in range(2):
            v = v - q @ jnp.where(earlier < j, q.T @ v, 0.0)
        return q.at[:, j].set(v / jnp.sqrt(v @ v))

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(a))


def orthogonal(scale: float = 1.0):
    """An initializer like ``flax.linen.initializers.orthogonal(scale)`` (columns on the last
    axis), computed without LAPACK."""

    def init(key, shape, dtype=jnp.float32):
        rows, cols = math.prod(shape[:-1]), shape[-1]
        a = jax.random.normal(key, (max(rows, cols), min(rows, cols)), jnp.float32)
        q = orthonormal_columns(a)
        return (scale * (q if rows >= cols else q.T)).reshape(shape).astype(dtype)

    return init
