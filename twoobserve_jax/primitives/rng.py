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


def fold_in(keys: jax.Array, data: jax.Array) -> jax.Array:
    """[L, 2] uint32: each key folded with the scalar ``data``, bit for bit
    ``jax.random.fold_in`` (Threefry of the counter (0, data)), in the unrolled hash."""
    data = jnp.asarray(data).astype(jnp.uint32)
    high, low = threefry2x32(keys[:, 0], keys[:, 1], jnp.zeros_like(data), data)
    return jnp.stack([high, low], -1)


def threefry2x32(key1, key2, x1, x2):
    """The Threefry-2x32 hash (20 rounds; Salmon et al. 2011), as JAX computes it, written out
    round by round: elementwise code that XLA fuses into one kernel (JAX's own CPU lowering
    runs it as a five-trip loop that copies its arrays on every trip: slower, docs/speed.md). All
    arguments uint32, broadcast together; returns the two output words."""
    rotations = ((13, 15, 26, 6), (17, 29, 16, 24))
    ks = (key1, key2, key1 ^ key2 ^ jnp.uint32(0x1BD11BDA))
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in rotations[i % 2]:
            x1 = x1 + x2
            x2 = (x2 << jnp.uint32(r)) | (x2 >> jnp.uint32(32 - r))
            x2 = x1 ^ x2
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x1, x2


def block_words(keys: jax.Array, block: jax.Array, steps: int, words: int,
                first_step: int = 0) -> jax.Array:
    """[steps, lanes, words] uint32: lane l's words for steps ``first_step`` ..
    ``first_step + steps - 1`` of block ``block`` of its run; with ``first_step`` 0 bit for bit
    ``jax.random.bits(jax.random.fold_in(key, block), (steps, words), jnp.uint32)`` (the
    partitionable Threefry: word i hashes the counter (0, i)).

    A lane's words depend on its key and the block number only, never on
    the batch it ran in."""
    # Hashed once per lane: fused into the words' loop, XLA would recompute it for every word.
    folded = jax.lax.optimization_barrier(fold_in(keys, block))  # [lanes, 2]
    # Hashed in [lanes, steps * words], the counter innermost, a loop that XLA:CPU vectorises
    # (in [steps, lanes, words] one lane's innermost loop has `words` trips and runs scalar).
    counter = jnp.arange(first_step * words, (first_step + steps) * words,
                         dtype=jnp.uint32)[None, :]
    high, low = threefry2x32(folded[:, 0, None], folded[:, 1, None], jnp.zeros_like(counter),
                             counter)
    return (high ^ low).reshape(-1, steps, words).transpose(1, 0, 2)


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
