"""The bulk random words: the unrolled Threefry is JAX's own, bit for bit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twoobserve_jax.primitives import rng


def reference_words(keys, block, steps, words):
    one = lambda key: jax.random.bits(jax.random.fold_in(key, block), (steps, words),  # noqa: E731
                                      jnp.uint32)
    return np.swapaxes(np.asarray(jax.vmap(one)(keys)), 0, 1)


@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("steps,words", [(512, 2), (512, 6), (7, 3), (1, 1)])
def test_block_words_are_jax_random_bits(x64, steps, words):
    with jax.enable_x64(x64):
        keys = rng.lane_keys(np.arange(37))
        for block in (0, 1, 2**31 - 1):
            ours = np.asarray(rng.block_words(keys, jnp.int32(block), steps, words))
            assert ours.shape == (steps, 37, words)
            np.testing.assert_array_equal(ours, reference_words(keys, block, steps, words))


@pytest.mark.parametrize("x64", [False, True])
def test_fold_in_is_jax_random_fold_in(x64):
    with jax.enable_x64(x64):
        keys = rng.lane_keys(np.arange(9))
        for data in (0, 1, 511, 2**31 - 1):
            expected = jax.vmap(jax.random.fold_in, (0, None))(keys, data)
            np.testing.assert_array_equal(np.asarray(rng.fold_in(keys, jnp.int32(data))),
                                          np.asarray(expected))


def test_first_step_selects_the_rows_of_the_block():
    keys = rng.lane_keys(np.arange(5))
    whole = np.asarray(rng.block_words(keys, jnp.int32(3), 16, 2))
    np.testing.assert_array_equal(np.asarray(rng.block_words(keys, jnp.int32(3), 15, 2,
                                                             first_step=1)), whole[1:])
    np.testing.assert_array_equal(np.asarray(rng.block_words(keys, jnp.int32(3), 1, 2))[0],
                                  whole[0])


def test_threefry_matches_the_published_known_answer():
    # Random123's known-answer vector for threefry2x32_20 (key and counter all ones).
    ones = jnp.uint32(0xFFFFFFFF)
    out = rng.threefry2x32(ones, ones, ones, ones)
    assert [int(x) for x in out] == [0x1CB996FC, 0xBB002BE7]
