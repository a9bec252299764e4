"""Fixed-step RK4 over the whole closed loop, as one ``lax.scan``.

On a CPU a step of this small ODE costs less than the launch of the kernels
XLA splits it into, so the loop is laid out for few kernels, not few flops:

- the state is one flat vector (one fused RK4 update per stage instead of one
  per leaf), and the failure check is a single reduction;
- the loop records only that state vector; the signals of a sample (``U``,
  ``q_r``, ``x``, ...) are recomputed afterwards from the recorded states by
  the same right-hand side, vectorised over all samples
  (:func:`samples_from_states`), since a sample at ``t_k`` is a function of
  ``X_k`` alone. That halves the cost of a recorded step.

After a failure the state is frozen, so the last finite state survives for the
report; the caller cuts the record there. Online metric accumulators (for
batches, which keep no full trajectory) are compiled in only when asked for.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit.simulation.system import ClosedLoop, Sample, SimState

OK, SINGULAR, NONFINITE = 0, 1, 2


class Accumulators(NamedTuple):
    """Running sums for the metrics on the sample grid (every step)."""

    e2: jax.Array  # sum of e_k^2 over samples, per joint
    U2: jax.Array  # sum of U_k^2
    ema: jax.Array  # max |e| over the final window
    e_max: jax.Array  # max |e| over the run
    U_max: jax.Array  # max |U| over the run


class RunOutput(NamedTuple):
    states: jax.Array  # (n_saved + 1, dim): flat state at each saved time, the final one included
    final_state: SimState
    code: jax.Array
    fail_step: jax.Array
    acc: Accumulators | None


def samples_from_states(system: ClosedLoop, X0: SimState, t, states) -> Sample:
    """The recorded signals at times ``t`` (``(T,)``) from flat states ``(T, dim)``."""
    unravel = ravel_pytree(X0)[1]
    return jax.vmap(lambda tk, xk: system.rhs(tk, unravel(xk))[1])(t, states)


def _accumulate(acc: Accumulators, s: Sample, in_window) -> Accumulators:
    e = jnp.abs(s.q - s.q_r)
    return Accumulators(
        acc.e2 + e**2,
        acc.U2 + s.U**2,
        jnp.where(in_window, jnp.maximum(acc.ema, e), acc.ema),
        jnp.maximum(acc.e_max, e),
        jnp.maximum(acc.U_max, jnp.abs(s.U)),
    )


def rk4_step(system: ClosedLoop, unravel, t, x, dt):
    """One classical RK4 step of the flat state ``x``.

    Returns ``(x_next, sample at t, smallest reference margin of the four stages)``.
    """

    def f(tt, xx):
        dX, sample, margin = system.rhs(tt, unravel(xx))
        return ravel_pytree(dX)[0], sample, margin

    k1, sample, m1 = f(t, x)
    k2, _, m2 = f(t + dt / 2, x + (dt / 2) * k1)
    k3, _, m3 = f(t + dt / 2, x + (dt / 2) * k2)
    k4, _, m4 = f(t + dt, x + dt * k3)
    x_next = x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x_next, sample, jnp.minimum(jnp.minimum(m1, m2), jnp.minimum(m3, m4))


def first_nonfinite_leaf(system: ClosedLoop, X: SimState, t, dt) -> str:
    """Name of the first state leaf that one RK4 step from ``(t, X)`` makes non-finite."""
    x, unravel = ravel_pytree(X)
    x_next, _, _ = rk4_step(system, unravel, t, x, dt)
    paths = jax.tree_util.tree_flatten_with_path(unravel(x_next))[0]
    for path, leaf in paths:
        if not np.all(np.isfinite(np.asarray(leaf))):
            return jax.tree_util.keystr(path).lstrip(".")
    return "<none: the step is finite when repeated>"


def run(
    system: ClosedLoop,
    X0: SimState,
    t0,
    dt,
    n_steps: int,
    save_every: int,
    window_start,
    unroll: int = 1,
    accumulate: bool = False,
) -> RunOutput:
    """Integrate ``n_steps`` RK4 steps of ``dt`` from ``(t0, X0)``; pure JAX.

    Samples are recorded every ``save_every`` steps from the first RK4 stage,
    so recording costs no extra right-hand-side evaluation. ``window_start``
    (s) opens the ``Ema`` window of the online accumulators.
    """
    x0, unravel = ravel_pytree(X0)
    n = system.robot.n_joints

    def step(carry, k, record: bool):
        x, code, fail_step, acc = carry
        t = t0 + k * dt
        x_new, sample, margin = rk4_step(system, unravel, t, x, dt)
        ref_ok = margin > 0
        # A NaN or inf anywhere makes the sum non-finite: one reduction checks all.
        now = jnp.where(ref_ok, jnp.where(jnp.isfinite(jnp.sum(x_new)), OK, NONFINITE), SINGULAR)
        first = (code == OK) & (now != OK)
        fail_step = jnp.where(first, k, fail_step)
        code = jnp.where(code == OK, now, code)
        x = jnp.where(code == OK, x_new, x)
        if acc is not None:
            acc = _accumulate(acc, sample, t >= window_start - dt / 2)
        return (x, code, fail_step, acc), (carry[0] if record else None)

    def block(carry, kb):
        base = kb * save_every
        carry, row = step(carry, base, True)
        if save_every > 1:
            carry, _ = lax.scan(
                lambda c, j: step(c, base + j, False),
                carry,
                jnp.arange(1, save_every),
                unroll=min(unroll, save_every - 1),
            )
        return carry, row

    acc0 = Accumulators(*(jnp.zeros(n) for _ in range(5))) if accumulate else None
    carry0 = (x0, jnp.asarray(OK), jnp.asarray(-1), acc0)
    carry, rows = lax.scan(
        block, carry0, jnp.arange(n_steps // save_every), unroll=unroll if save_every == 1 else 1
    )
    x, code, fail_step, acc = carry
    X = unravel(x)
    if acc is not None:
        _, final_sample, _ = system.rhs(t0 + n_steps * dt, X)
        acc = _accumulate(acc, final_sample, True)
    states = jnp.concatenate([rows, x[None]])
    return RunOutput(states, X, code, fail_step, acc)
