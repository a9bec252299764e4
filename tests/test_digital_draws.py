"""The digital loop's random draws: its own Threefry hash gives exactly the bits of ``jax.random``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phrikit.digital.core import period_uniforms


def _jax_random_uniforms(key, k, m):
    bits = jax.random.bits(jax.random.fold_in(key, k), (m + 2,), dtype=jnp.uint32)
    return (bits.astype(jnp.float64) + 0.5) * 2.0**-32


@pytest.mark.parametrize("m", [1, 2, 3, 6])
def test_period_uniforms_are_the_bits_of_jax_random_fold_in(m):
    keys = jax.random.split(jax.random.key(2026), 8)
    periods = jnp.asarray([0, 1, 2, 999, 2**20 + 3, 2**31, 2**32 - 1], dtype=jnp.uint32)
    ours = jax.jit(jax.vmap(jax.vmap(lambda key, k: period_uniforms(key, k, m), (None, 0)), (0, None)))
    theirs = jax.jit(jax.vmap(jax.vmap(lambda key, k: _jax_random_uniforms(key, k, m), (None, 0)), (0, None)))
    a, b = np.asarray(ours(keys, periods)), np.asarray(theirs(keys, periods))
    assert a.shape == (8, 7, m + 2)
    np.testing.assert_array_equal(a, b)
    assert np.all((a > 0) & (a < 1))


def test_a_key_of_another_implementation_draws_through_jax_random():
    key = jax.random.key(7, impl="rbg")
    for k in (0, 5, 2**31):
        ours, theirs = period_uniforms(key, k, 2), _jax_random_uniforms(key, k, 2)
        np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))
