"""Random numbers drawn in bulk and sliced into the few bits each decision needs.

Every lane owns a key derived from its seed alone. For block ``b`` of the run,
``block_words`` draws all the 32-bit words the lane needs for that block's
steps at once; a step then reads bit fields of its words instead of calling
the generator. 16 bits give a probability resolution of 2**-16, which is
below what any experiment here can resolve; the bias of choosing among k
ties with 16 bits is under 2**-16 per option.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def lane_keys(seeds) -> jax.Array:
    """[S] raw threefry keys, one per seed (uint32 [S, 2])."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))


def split_lane_keys(seeds) -> tuple[jax.Array, jax.Array]:
    """(stream keys, learner-initialisation keys), [S, 2] each, both derived from the seeds
    alone: the stream feeds ``block_words``, the other the learner's ``init``."""
    split = jax.vmap(jax.random.split)(lane_keys(seeds))  # [S, 2, 2]
    return split[:, 0], split[:, 1]


def block_words(keys: jax.Array, block: jax.Array, steps: int, words: int) -> jax.Array:
    """[steps, lanes, words] uint32: lane l's words for block ``block`` of its run.

    A lane's words depend on its key and the block number only, never on
    the batch it ran in."""
    def one(key):
        return jax.random.bits(jax.random.fold_in(key, block), (steps, words), jnp.uint32)
    return jnp.swapaxes(jax.vmap(one)(keys), 0, 1)


def low16(word: jax.Array) -> jax.Array:
    return word & jnp.uint32(0xFFFF)


def high16(word: jax.Array) -> jax.Array:
    return word >> jnp.uint32(16)


def below(field16: jax.Array, probability: jax.Array) -> jax.Array:
    """True with the given probability for a uniform 16-bit field (p = 1 is always True)."""
    return field16.astype(jnp.int32) < jnp.round(probability * 65536.0).astype(jnp.int32)


def choose(field16: jax.Array, count: jax.Array) -> jax.Array:
    """A uniform integer in [0, count) from a 16-bit field (count <= 2**16)."""
    return ((field16.astype(jnp.int32) * count.astype(jnp.int32)) >> 16).astype(jnp.int32)


def to_unit(field16: jax.Array) -> jax.Array:
    """A 16-bit field as a float in [0, 1)."""
    return field16.astype(jnp.float32) * (1.0 / 65536.0)
