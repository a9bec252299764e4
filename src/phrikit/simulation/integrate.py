"""Fixed-step RK4 over the whole closed loop, as one ``lax.scan``.

The scan carries the state, a failure code and the step of the first
failure. After a failure the state is frozen, so the last finite state
survives for the report; the caller cuts the recorded samples there.
Online accumulators give the SPEC section 6 metrics without storing the
trajectory, which is what makes ``vmap`` over thousands of runs fit in memory.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from phrikit.simulation.system import ClosedLoop, Sample, SimState

OK, SINGULAR, NONFINITE = 0, 1, 2


class Accumulators(NamedTuple):
    """Running sums for the metrics (trapezoid rule on the sample grid)."""

    e2: jax.Array  # sum of e_k^2 over samples, per joint
    U2: jax.Array  # sum of U_k^2
    ema: jax.Array  # max |e| over the final window
    e_max: jax.Array  # max |e| over the run
    U_max: jax.Array  # max |U| over the run


class RunOutput(NamedTuple):
    samples: Sample  # leading axis: saved samples (the final sample not included)
    final_sample: Sample
    final_state: SimState
    code: jax.Array
    fail_step: jax.Array
    fail_leaf: jax.Array
    acc: Accumulators


def _tree_add(x, y, a):
    return jax.tree.map(lambda xi, yi: xi + a * yi, x, y)


def _leaf_finite(tree):
    return jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(tree)])


def _accumulate(acc: Accumulators, s: Sample, in_window) -> Accumulators:
    e = jnp.abs(s.q - s.q_r)
    return Accumulators(
        acc.e2 + e**2,
        acc.U2 + s.U**2,
        jnp.where(in_window, jnp.maximum(acc.ema, e), acc.ema),
        jnp.maximum(acc.e_max, e),
        jnp.maximum(acc.U_max, jnp.abs(s.U)),
    )


def run(
    system: ClosedLoop,
    X0: SimState,
    t0,
    dt,
    n_steps: int,
    save_every: int,
    window_start,
    unroll: int = 1,
):
    """Integrate ``n_steps`` RK4 steps of ``dt`` from ``(t0, X0)``; pure JAX.

    ``window_start`` is the first time (s) of the Ema window. Samples are
    recorded every ``save_every`` steps, taken from the first RK4 stage so
    no extra right-hand-side evaluation is spent on them.
    """
    n = system.robot.n_joints

    def step(carry, k):
        X, code, fail_step, fail_leaf, acc = carry
        t = t0 + k * dt
        k1, sample, m1 = system.rhs(t, X)
        k2, _, m2 = system.rhs(t + dt / 2, _tree_add(X, k1, dt / 2))
        k3, _, m3 = system.rhs(t + dt / 2, _tree_add(X, k2, dt / 2))
        k4, _, m4 = system.rhs(t + dt, _tree_add(X, k3, dt))
        X_new = jax.tree.map(
            lambda x, a, b, c, d: x + (dt / 6) * (a + 2 * b + 2 * c + d), X, k1, k2, k3, k4
        )
        finite = _leaf_finite(X_new)
        ref_ok = jnp.minimum(jnp.minimum(m1, m2), jnp.minimum(m3, m4)) > 0
        now = jnp.where(ref_ok, jnp.where(jnp.all(finite), OK, NONFINITE), SINGULAR)
        first = (code == OK) & (now != OK)
        fail_step = jnp.where(first, k, fail_step)
        fail_leaf = jnp.where(first & (now == NONFINITE), jnp.argmin(finite), fail_leaf)
        code = jnp.where(code == OK, now, code)
        healthy = code == OK
        X = jax.tree.map(lambda a, b: jnp.where(healthy, a, b), X_new, X)
        acc = _accumulate(acc, sample, t >= window_start - dt / 2)
        return (X, code, fail_step, fail_leaf, acc), sample

    def block(carry, kb):
        base = kb * save_every
        carry, sample = step(carry, base)
        if save_every > 1:
            carry, _ = lax.scan(
                lambda c, j: (step(c, base + j)[0], None),
                carry,
                jnp.arange(1, save_every),
                unroll=min(unroll, save_every - 1),
            )
        return carry, sample

    zeros = jnp.zeros(n)
    acc0 = Accumulators(zeros, zeros, zeros, zeros, zeros)
    carry0 = (X0, jnp.asarray(OK), jnp.asarray(-1), jnp.asarray(-1), acc0)
    n_blocks = n_steps // save_every
    carry, samples = lax.scan(
        block, carry0, jnp.arange(n_blocks), unroll=unroll if save_every == 1 else 1
    )
    X, code, fail_step, fail_leaf, acc = carry
    t_end = t0 + n_steps * dt
    _, final_sample, _ = system.rhs(t_end, X)
    acc = _accumulate(acc, final_sample, True)
    return RunOutput(samples, final_sample, X, code, fail_step, fail_leaf, acc)
