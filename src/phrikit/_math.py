"""``sincos``: float64 sine and cosine in plain arithmetic; ``sign`` with an opt-in gradient surrogate (internal).

Why not ``jnp.sin``: XLA:CPU calls the C library's ``sin`` and ``cos`` one
element at a time, and for the plant's angles and the reference's phases in
every RK4 stage those calls were the largest single cost of a simulated
step (benchmarks/README.md, "Where the time goes"). The same function
written as multiplies and adds is inlined into the step and vectorised by
XLA across a batch. Used by the two-link arm's dynamics and kinematics,
:class:`~phrikit.trajectories.Sinusoid` and
:class:`~phrikit.interaction.HalfSinePulse`.

Method (Cody and Waite's reduction, as in fdlibm's ``__rem_pio2``): ``k =
round(x * 2/pi)``, ``r = x - k pi/2`` with pi/2 split in three parts so the
first two products are exact for ``|k| < 2**20``, then the Taylor series of
``sin r`` and ``cos r`` on ``|r| <= pi/4``, truncated where the next term is
below 1e-17, and the quadrant ``k mod 4``. Agreement with NumPy's ``sin``
and ``cos``: within 2.3e-16 absolute for ``|x| <= 1e5`` rad (tests/test_math.py);
beyond that the error grows like the rounding error ``x`` itself carries.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Iterator

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["sign", "sign_surrogate", "sincos"]

_TWO_OVER_PI = 0.6366197723675814
# pi/2 = _PIO2_1 + _PIO2_2 + _PIO2_3 + O(1e-37); the first two have 33 significant bits.
_PIO2_1 = float.fromhex("0x1.921fb54400000p+0")
_PIO2_2 = float.fromhex("0x1.0b4611a600000p-34")
_PIO2_3 = float.fromhex("0x1.3198a2e037073p-69")
# sin r = r (1 + r^2 S(r^2)), cos r = 1 - r^2/2 + r^4 C(r^2): Taylor coefficients, highest first.
_S = tuple((-1) ** n / math.factorial(2 * n + 1) for n in range(8, 0, -1))
_C = tuple((-1) ** n / math.factorial(2 * n) for n in range(8, 1, -1))


def _horner(coeffs, z):
    acc = lax.add(lax.mul(z, coeffs[0]), coeffs[1])
    for c in coeffs[2:]:
        acc = lax.add(lax.mul(acc, z), c)
    return acc


def sincos(x):
    """``(sin x, cos x)`` for a float64 array ``x`` (rad), element-wise.

    Written in ``lax`` primitives, not operators: ``x * y`` on a tracer goes
    through ``jnp``'s type-promoting ufuncs, and this function is traced
    dozens of times per compiled simulator, so that dispatch was a visible
    part of a warm ``phrikit reproduce``.
    """
    x = x if isinstance(x, jax.Array) else jnp.asarray(x, dtype=jnp.float64)
    mul, add, sub, select, eq = lax.mul, lax.add, lax.sub, lax.select, lax.eq
    k = lax.round(mul(x, _TWO_OVER_PI), lax.RoundingMethod.TO_NEAREST_EVEN)
    r = sub(sub(sub(x, mul(k, _PIO2_1)), mul(k, _PIO2_2)), mul(k, _PIO2_3))
    z = mul(r, r)
    s = add(r, mul(mul(r, z), _horner(_S, z)))
    c = add(sub(1.0, mul(z, 0.5)), mul(mul(z, z), _horner(_C, z)))
    quadrant = sub(k, mul(lax.floor(mul(k, 0.25)), 4.0))  # k mod 4, as a float in {0, 1, 2, 3}
    neg_s, neg_c = lax.neg(s), lax.neg(c)
    q0, q1, q2 = eq(quadrant, 0.0), eq(quadrant, 1.0), eq(quadrant, 2.0)
    sin = select(q0, s, select(q1, c, select(q2, neg_s, neg_c)))
    cos = select(q0, c, select(q1, neg_s, select(q2, neg_c, s)))
    return sin, cos


# --- sign, and its straight-through gradient for tuning ---------------------------------

#: The width (in the units of the argument) of the tanh surrogate while :func:`sign_surrogate` is active; None:
#: off. Read when a function is traced, so only programs traced inside the context take it.
_SURROGATE_WIDTH: float | None = None


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _sign_straight_through(x, width: float):
    return jnp.sign(x)


@_sign_straight_through.defjvp
def _sign_jvp(width, primals, tangents):
    (x,), (dx,) = primals, tangents
    # d/dx tanh(x / width) = (1 - tanh^2) / width: the surrogate's slope, the forward value stays sign(x).
    th = jnp.tanh(x / width)
    return jnp.sign(x), dx * (1 - th * th) / width


def sign(x):
    """``jnp.sign(x)``; inside :func:`sign_surrogate` the same value with the derivative of ``tanh(x / width)``.

    The controllers' discontinuous terms (``beta sign(gamma)`` of RISE and ARINNSE, SMC's ``sign(s)``) call
    this. Outside the context it is ``jnp.sign`` itself (derivative 0), so every simulation, the stability
    oracle's and differential IK's ``jacfwd`` and every golden value are unchanged.
    """
    if _SURROGATE_WIDTH is None:
        return jnp.sign(x)
    return _sign_straight_through(x, _SURROGATE_WIDTH)


@contextlib.contextmanager
def sign_surrogate(width: float) -> Iterator[None]:
    """Trace :func:`sign` as a straight-through estimator: forward ``sign(x)`` exactly, backward the derivative
    of ``tanh(x / width)`` (``width`` > 0, in the argument's units). Only the tuning pass enters it."""
    global _SURROGATE_WIDTH
    before, _SURROGATE_WIDTH = _SURROGATE_WIDTH, float(width)
    try:
        yield
    finally:
        _SURROGATE_WIDTH = before
