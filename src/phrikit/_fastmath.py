"""Vectorisable float64 ``sin``, ``cos`` and ``exp`` written in plain arithmetic.

Why: XLA on CPU lowers float64 ``sin``/``cos``/``exp`` to scalar library
calls (about 20-30 ns each, measured here) that neither vectorise nor fuse,
and the closed loop evaluates a dozen of them per RK4 stage. The same
polynomials the C library uses (fdlibm's kernels, Sun Microsystems 1993,
the basis of most libm), written as multiply-adds, fuse into the
surrounding kernels and vectorise across a batch.

Accuracy: within 2 ulp of the C library for ``|x| <= 1e6`` (sin, cos; the
Cody-Waite reduction is exact there) and for ``-708 <= x <= 709`` (exp;
below, the result is flushed to 0 as the true value underflows). Tested
against NumPy in ``tests/test_fastmath.py``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["cos", "exp", "sin", "sincos"]

# pi/2 split in three so that n * _PIO2_1 and n * _PIO2_2 are exact for |n| < 2^20
# (fdlibm e_rem_pio2.c).
_TWO_OVER_PI = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21

# fdlibm k_sin.c / k_cos.c minimax coefficients on [-pi/4, pi/4].
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = c + z * acc
    return acc


def sincos(x):
    """``(sin x, cos x)`` sharing one argument reduction."""
    x = jnp.asarray(x, dtype=jnp.float64)
    n = jnp.round(x * _TWO_OVER_PI)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    z = r * r
    s = r + r * z * _horner(z, _S)
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * _horner(z, _C))
    quadrant = jnp.bitwise_and(n.astype(jnp.int64), 3)
    swap = (quadrant == 1) | (quadrant == 3)
    sin_v = jnp.where(swap, c, s)
    cos_v = jnp.where(swap, s, c)
    sin_v = jnp.where(quadrant >= 2, -sin_v, sin_v)
    cos_v = jnp.where((quadrant == 1) | (quadrant == 2), -cos_v, cos_v)
    return sin_v, cos_v


def sin(x):
    """``sin x``; see :func:`sincos`."""
    return sincos(x)[0]


def cos(x):
    """``cos x``; see :func:`sincos`."""
    return sincos(x)[1]


# fdlibm e_exp.c.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_P = (
    1.66666666666666019037e-01,
    -2.77777777770155933842e-03,
    6.61375632143793436117e-05,
    -1.65339022054652515390e-06,
    4.13813679705723846039e-08,
)


def exp(x):
    """``exp x``: ``2^k exp(r)`` with fdlibm's rational kernel on ``|r| <= ln2/2``."""
    x = jnp.asarray(x, dtype=jnp.float64)
    underflow = x < -708.0
    xc = jnp.clip(x, -708.0, 709.0)
    k = jnp.round(xc * _INV_LN2)
    hi = xc - k * _LN2_HI
    lo = k * _LN2_LO
    r = hi - lo
    z = r * r
    c = r - z * _horner(z, _P)
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    # 2^k built from its exponent bits; k is in [-1022, 1023] after the clip,
    # split in two factors so the scaling never overflows mid-way.
    k1 = jnp.floor(k / 2)
    k2 = k - k1
    scale1 = jax.lax.bitcast_convert_type((k1.astype(jnp.int64) + 1023) << 52, jnp.float64)
    scale2 = jax.lax.bitcast_convert_type((k2.astype(jnp.int64) + 1023) << 52, jnp.float64)
    return jnp.where(underflow, 0.0, y * scale1 * scale2)
