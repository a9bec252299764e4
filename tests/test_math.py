"""phrikit._math.sincos agrees with NumPy's sin and cos, and differentiates like them."""

from decimal import Decimal, getcontext

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit  # noqa: F401  (float64)
from phrikit._math import _PIO2_1, _PIO2_2, _PIO2_3, sincos

PI_50 = "3.14159265358979323846264338327950288419716939937510"


def test_pi_over_two_split_is_exact_to_1e_35():
    getcontext().prec = 60
    rest = Decimal(PI_50) / 2 - Decimal(_PIO2_1) - Decimal(_PIO2_2) - Decimal(_PIO2_3)
    assert abs(rest) < Decimal("1e-35")
    # The first two parts have 33 significant bits, so k * part is exact for |k| < 2**20.
    for part in (_PIO2_1, _PIO2_2):
        mantissa = float.hex(part).split("p")[0].split(".")[1]
        assert int(mantissa, 16) & ((1 << 20) - 1) == 0


@pytest.mark.parametrize("limit", [1.0, 10.0, 1e3, 1e5])
def test_agrees_with_numpy(limit):
    x = np.random.default_rng(int(limit)).uniform(-limit, limit, 200_000)
    s, c = jax.jit(sincos)(x)
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=2.3e-16)


def test_quadrant_edges_and_special_values():
    k = np.arange(-8, 9)
    x = np.concatenate([k * np.pi / 4, k * np.pi / 2 + 1e-9, k * np.pi / 2 - 1e-9, [0.0, 1e-300]])
    s, c = sincos(x)
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=2.3e-16)
    s, c = sincos(np.array([np.inf, -np.inf, np.nan]))
    assert np.all(np.isnan(np.asarray(s))) and np.all(np.isnan(np.asarray(c)))


def test_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-7.0, 7.0, 101)
    ds = jax.vmap(jax.grad(lambda t: sincos(t)[0]))(x)
    dc = jax.vmap(jax.grad(lambda t: sincos(t)[1]))(x)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x)), rtol=0, atol=1e-15)
