"""The continuous stepper: fixed-step RK4 over the whole closed loop (:class:`ContinuousStepper`).

The block scan, the failure replay and the report are the harness's
(:mod:`phrikit.simulation.harness`); this room holds the RK4 step and its
layouts. On a CPU a step of this small ODE costs less than the way XLA lays it out,
so the loop is laid out for that (measured in benchmarks/README.md):

- the state is one flat vector (one fused RK4 update per stage instead of one
  per leaf), and the failure check is a single reduction;
- each recorded sample is the first RK4 stage's evaluation of the step that
  starts at that time, so recording costs stores, not a second evaluation;
- the program holds two copies of the closed loop (:func:`rk4_steps`): a
  step's first stage, and its three later stages as one loop over the
  other; the final sample is one more step that does not advance. XLA's
  compile time grows with the copies (the earlier layout, four inlined
  stages, recorded and not, unrolled twice, held 17: a cold first result
  took 4x longer);
- phrikit asks XLA to compile the whole loop as one native function
  (``phrikit/_xla.py``), which removes the per-kernel dispatch of each step.

Online metric accumulators (for batches, which keep no full trajectory)
are compiled in only when asked for.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit.simulation.harness import OK, Stepper, accumulate
from phrikit.simulation.system import ClosedLoop, SimState

__all__ = ["ContinuousStepper", "rk4", "rk4_step", "rk4_steps"]


# Stage i of an RK4 step [t, t + dt] evaluates the closed loop at t + C[i] dt, at x + C[i] dt k_{i-1},
# and adds W[i] k_i to the sum of slopes; (dt / 6) times the sum completes the step.
_C = (0.0, 0.5, 0.5, 1.0)
_W = (1.0, 2.0, 2.0, 1.0)


def rk4_steps(system: ClosedLoop, unravel, t0, k0, x, dt, n_steps, advance=True, acc=None, window_start=None,
              compact: bool = False):
    """``n_steps`` classical RK4 steps of ``dt`` from the flat state ``x`` at ``t0 + k0 dt``.

    Returns ``(x_next, sample at t0 + k0 dt, smallest reference margin of all
    stages, acc)``; ``acc`` (:class:`Accumulators`, or None) takes each step's
    first-stage sample. With ``advance`` false (it may be traced) the stages
    are evaluated but ``x`` is kept: one such step is how the final sample is
    recorded, with no copy of the closed loop of its own.

    Layout, for compile time: XLA's compile time grows with the copies of the
    closed loop in a program, so a step holds two: the first stage (which
    records the sample and evaluates the controller's switching term, held
    over the step) and the three later stages as one loop over the other.
    The arithmetic is the unrolled RK4's, operation for operation. (One copy
    for all four stages compiles about a third faster again, but its
    per-stage selects cost 30-60 % of a warm RISE run: benchmarks/README.md.)
    A closed loop of more than :data:`ONE_COPY_EQUATIONS` operations (a
    7-joint arm with differential IK is about 4,000; the paper's loops are
    300-930, hri_operator's with its safety layer 1,300, the UR5e's with a
    joint reference 1,200-1,300) takes the one-copy layout: there compile
    time dominates (50 s against about 1 s for a warm 20 s Panda run), and
    the selects are small beside the stage. (At 1,300 operations the two
    copies measured: hri_operator 25 % faster warm, 0.5 s more to compile.)
    ``compact`` asks for the one-copy layout whatever the size (the failure
    replay's: it runs at most a block of steps, so only its compile time matters).
    """
    c_of, w_of = jnp.asarray(_C), jnp.asarray(_W)
    # The loop carries a sample: its zero of the right shapes, from tracing alone (the same trace
    # counts the closed loop's operations).
    closed, shapes = jax.make_jaxpr(system.evaluate, return_shape=True)(t0, unravel(x))
    sample0, held0 = (jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes[i]) for i in (1, 3))
    if compact or len(closed.jaxpr.eqns) > ONE_COPY_EQUATIONS:
        return _rk4_steps_one_copy(system, unravel, t0, k0, x, dt, n_steps, advance, acc, window_start,
                                   sample0, held0)

    def step(j, carry):
        x, sample, margin, acc = carry
        t = t0 + (k0 + j) * dt
        dX, now, m1, held = system.evaluate(t, unravel(x))
        k1 = ravel_pytree(dX)[0]
        if acc is not None:
            acc = accumulate(acc, now, t >= window_start - dt / 2)
        sample = jax.tree.map(lambda a, b: jnp.where(j == 0, a, b), now, sample)

        def later_stage(i, c):
            k, ksum, m = c
            h = c_of[i] * dt
            dX, _, m_i, _ = system.evaluate(t + h, unravel(x + h * k), held)
            k = ravel_pytree(dX)[0]
            return k, ksum + w_of[i] * k, jnp.minimum(m, m_i)

        _, ksum, m = lax.fori_loop(1, 4, later_stage, (k1, k1, m1))
        x = jnp.where(advance, _latched(system, unravel, x + (dt / 6) * ksum, held), x)
        return x, sample, jnp.minimum(margin, m), acc

    return lax.fori_loop(0, n_steps, step, (x, sample0, jnp.asarray(jnp.inf), acc))


def _latched(system: ClosedLoop, unravel, x, held):
    """The flat state ``x`` after a step with the first stage's latch decision written in.

    The outer loop's latched leaves have zero derivative, so RK4 leaves them
    as they were; the decision taken at the step's first stage (and held over
    its stages) becomes the state the next step starts from. Without a latch
    (``held.decision`` None: every run without shapers) ``x`` itself, so the
    program is unchanged.
    """
    if held.decision is None:
        return x
    return ravel_pytree(system.latch(unravel(x), held))[0]


#: Operations of one closed-loop evaluation (its jaxpr) above which :func:`rk4_steps` holds one copy.
ONE_COPY_EQUATIONS = 2000


def _rk4_steps_one_copy(system, unravel, t0, k0, x, dt, n_steps, advance, acc, window_start, sample0, held0):
    """:func:`rk4_steps` with its four stages as one loop over one copy of the closed loop (same arithmetic)."""
    c_of, w_of = jnp.asarray(_C), jnp.asarray(_W)

    def step(j, carry):
        x, sample, margin, acc = carry
        t = t0 + (k0 + j) * dt

        def stage(i, c):
            k, ksum, m, held, first = c
            h = c_of[i] * dt
            dX, now, m_i, held = system.evaluate(t + h, unravel(jnp.where(i == 0, x, x + h * k)), held, i != 0)
            k = ravel_pytree(dX)[0]
            first = jax.tree.map(lambda a, b: jnp.where(i == 0, a, b), now, first)
            return k, jnp.where(i == 0, k, ksum + w_of[i] * k), jnp.minimum(m, m_i), held, first

        zeros = jnp.zeros_like(x)
        _, ksum, m, held, now = lax.fori_loop(0, 4, stage, (zeros, zeros, jnp.asarray(jnp.inf), held0, sample0))
        if acc is not None:
            acc = accumulate(acc, now, t >= window_start - dt / 2)
        sample = jax.tree.map(lambda a, b: jnp.where(j == 0, a, b), now, sample)
        x = jnp.where(advance, _latched(system, unravel, x + (dt / 6) * ksum, held), x)
        return x, sample, jnp.minimum(margin, m), acc

    return lax.fori_loop(0, n_steps, step, (x, sample0, jnp.asarray(jnp.inf), acc))


def rk4(f, t, y, h):
    """One classical RK4 step of ``dy/dt = f(t, y)`` from ``(t, y)`` over ``h`` (s), with :data:`_C`, :data:`_W`.

    The digital loop's plant sub-steps and the sandbox's plant take it; the
    closed loop's own step (:func:`rk4_steps`) is the same table, laid out for
    XLA over the whole state.
    """
    k = ksum = f(t, y)
    for c, w in zip(_C[1:], _W[1:], strict=True):
        k = f(t + c * h, y + (c * h) * k)
        ksum = ksum + w * k
    return y + (h / 6) * ksum


def rk4_step(system: ClosedLoop, unravel, t, x, dt):
    """One classical RK4 step of the flat state ``x``.

    Returns ``(x_next, sample at t, smallest reference margin of the four stages)``.
    """
    x_next, sample, margin, _ = rk4_steps(system, unravel, t, 0, x, dt, 1)
    return x_next, sample, margin


class ContinuousStepper(Stepper):
    """The continuous closed loop as a :class:`~phrikit.simulation.harness.Stepper`: one step is one RK4 step.

    ``system`` is the closed loop (one ODE over plant, controller, outer
    loop and operator states), ``t0`` its start (s) and ``dt`` the step (s);
    both may be traced, so one compiled program serves every step size. The
    carry is the state raveled into one flat vector (one fused RK4 update
    per stage, one reduction for the failure check).
    """

    system: ClosedLoop
    t0: jax.Array
    dt: jax.Array

    @property
    def robot(self):
        return self.system.robot

    @property
    def cartesian_from_joints(self) -> bool:
        return self.system.reference.cartesian_from_joints

    def init(self, key, q0, qdot0) -> SimState:
        return self.system.init(self.t0, q0, qdot0)

    def pack(self, state: SimState):
        return ravel_pytree(state)

    def advance(self, key, carry, unpack, k, n, moving, acc, window_start, compact=False):
        x, sample, margin, acc = rk4_steps(self.system, unpack, self.t0, k, carry, self.dt, n, moving, acc,
                                           window_start, compact)
        return x, (sample, ()), margin, jnp.asarray(OK), acc

    def finite(self, carry):
        # A NaN or inf anywhere makes the sum non-finite: one reduction checks the block.
        return jnp.isfinite(jnp.sum(carry))

    def joints(self, state: SimState):
        return state.q, state.qdot

    def leaves(self, state: SimState):
        return state
