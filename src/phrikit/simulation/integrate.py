"""Fixed-step RK4 over the whole closed loop, as one ``lax.scan``.

On a CPU a step of this small ODE costs less than the way XLA lays it out,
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

Failures are checked once per block of recorded samples (about 64 steps;
a check per step costs as much as the step); a failed block is undone and
the state frozen at its start, and :func:`locate_failure` replays that block
step by step to name the exact step and state. The caller cuts the record
there. Online metric accumulators (for batches, which keep no full
trajectory) are compiled in only when asked for.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit.robots.base import describe_limit_violation, limit_excess
from phrikit.simulation.system import ClosedLoop, Sample, SimState

#: Why a run stopped: every simulator (continuous, digital, MuJoCo plant) uses these codes (3 is the digital
#: loop's packet loss, ``phrikit.digital.core.PACKET_LOSS``).
OK, SINGULAR, NONFINITE, JOINT_LIMIT = 0, 1, 2, 4


def outside_limits(robot, q):
    """True (a JAX bool) when ``q`` (rad) is outside the arm's joint range; None for an arm without one.

    A real arm stops with a reflex there (the Franka's joint-limit reflex);
    the JAX plant has no limit forces, so the simulators stop the run there
    instead of letting the arm pass through its limits.
    """
    excess = limit_excess(robot, q)
    return None if excess is None else jnp.any(excess > 0)


class Accumulators(NamedTuple):
    """Running sums for the metrics on the sample grid (every step)."""

    e2: jax.Array  # sum of e_k^2 over samples, per joint
    U2: jax.Array  # sum of U_k^2
    ema: jax.Array  # max |e| over the final window
    e_max: jax.Array  # max |e| over the run
    U_max: jax.Array  # max |U| over the run


class RunOutput(NamedTuple):
    samples: Sample  # leaves (n_saved + 1, ...): the signals at each saved time, the final one included
    final_state: SimState
    code: jax.Array
    fail_step: jax.Array
    acc: Accumulators | None


def _accumulate(acc: Accumulators, s: Sample, in_window) -> Accumulators:
    e = jnp.abs(s.q - s.q_r)
    return Accumulators(
        acc.e2 + e**2,
        acc.U2 + s.U**2,
        jnp.where(in_window, jnp.maximum(acc.ema, e), acc.ema),
        jnp.maximum(acc.e_max, e),
        jnp.maximum(acc.U_max, jnp.abs(s.U)),
    )


# Stage i of an RK4 step [t, t + dt] evaluates the closed loop at t + C[i] dt, at x + C[i] dt k_{i-1},
# and adds W[i] k_i to the sum of slopes; (dt / 6) times the sum completes the step.
_C = (0.0, 0.5, 0.5, 1.0)
_W = (1.0, 2.0, 2.0, 1.0)


def rk4_steps(system: ClosedLoop, unravel, t0, k0, x, dt, n_steps, advance=True, acc=None, window_start=None):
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
    """
    c_of, w_of = jnp.asarray(_C), jnp.asarray(_W)
    # The loop carries a sample: its zero of the right shapes, from tracing alone (the same trace
    # counts the closed loop's operations).
    closed, shapes = jax.make_jaxpr(system.evaluate, return_shape=True)(t0, unravel(x))
    sample0, held0 = (jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes[i]) for i in (1, 3))
    if len(closed.jaxpr.eqns) > ONE_COPY_EQUATIONS:
        return _rk4_steps_one_copy(system, unravel, t0, k0, x, dt, n_steps, advance, acc, window_start,
                                   sample0, held0)

    def step(j, carry):
        x, sample, margin, acc = carry
        t = t0 + (k0 + j) * dt
        dX, now, m1, held = system.evaluate(t, unravel(x))
        k1 = ravel_pytree(dX)[0]
        if acc is not None:
            acc = _accumulate(acc, now, t >= window_start - dt / 2)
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
            acc = _accumulate(acc, now, t >= window_start - dt / 2)
        sample = jax.tree.map(lambda a, b: jnp.where(j == 0, a, b), now, sample)
        x = jnp.where(advance, _latched(system, unravel, x + (dt / 6) * ksum, held), x)
        return x, sample, jnp.minimum(margin, m), acc

    return lax.fori_loop(0, n_steps, step, (x, sample0, jnp.asarray(jnp.inf), acc))


def rk4_step(system: ClosedLoop, unravel, t, x, dt):
    """One classical RK4 step of the flat state ``x``.

    Returns ``(x_next, sample at t, smallest reference margin of the four stages)``.
    """
    x_next, sample, margin, _ = rk4_steps(system, unravel, t, 0, x, dt, 1)
    return x_next, sample, margin


class Failure(NamedTuple):
    """Where, inside a flagged block, a run first failed (found by :func:`locate_failure`)."""

    code: int  # SINGULAR, NONFINITE or JOINT_LIMIT
    step: int  # index k of the failing step [t_k, t_k + dt]
    leaf: str  # the state leaf that became non-finite; for a joint limit, the line naming the joint; else ""
    state: SimState  # the last good state, at t_k


def locate_failure(system: ClosedLoop, X: SimState, k0: int, t0: float, dt: float, n: int) -> Failure:
    """Replay up to ``n`` steps from the good state ``X`` at step ``k0`` to find the first bad one.

    The compiled loop checks only once per block; this replays the flagged
    block with the same RK4 step, checking after every step, so the report
    names the exact step and leaf. The replay is one compiled loop that stops
    at the first bad step, with times and counts traced: it is compiled once
    per closed-loop structure, whatever the block, the step or the failure.
    """
    j, code, X_good, X_bad = jax.device_get(
        _replay(system, X, np.int64(k0), np.float64(t0), np.float64(dt), np.int64(n))
    )
    j, code = int(j), int(code)
    if code == SINGULAR:
        return Failure(SINGULAR, k0 + j, "", X_good)
    if code == JOINT_LIMIT:
        return Failure(JOINT_LIMIT, k0 + j, describe_limit_violation(system.robot, X_bad.q) or "", X_good)
    if code == NONFINITE:
        paths = jax.tree_util.tree_flatten_with_path(X_bad)[0]
        bad = [jax.tree_util.keystr(p).lstrip(".") for p, v in paths if not np.all(np.isfinite(np.asarray(v)))]
        return Failure(NONFINITE, k0 + j, bad[0], X_good)
    # Not reproduced step by step (a NaN only the fused loop produced): report the block's end.
    return Failure(NONFINITE, k0 + n - 1, "<not reproduced when replayed>", X_good)


@eqx.filter_jit
def _replay(system: ClosedLoop, X: SimState, k0, t0, dt, n):
    """``(j, code, last good state, state after step k0 + j)``: step until the first bad step or ``n`` steps.

    ``code`` is :data:`OK` (with ``j == n``) when every step was good.
    """
    x0, unravel = ravel_pytree(X)

    def going(carry):
        j, code, _, _ = carry
        return (j < n) & (code == OK)

    c_of, w_of = jnp.asarray(_C), jnp.asarray(_W)
    held0 = jax.eval_shape(system.evaluate, t0, unravel(x0))[3]
    held0 = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), held0)

    def step(carry):
        # rk4_step's arithmetic with its four stages as one loop over one copy of the closed loop: the
        # replay runs at most a block of steps, so only its compile time matters (half of a two-copy step's).
        j, _, x, _ = carry
        t = t0 + (k0 + j) * dt

        def stage(i, c):
            k, ksum, margin, held = c
            h = c_of[i] * dt
            dX, _, m, held = system.evaluate(t + h, unravel(jnp.where(i == 0, x, x + h * k)), held, i != 0)
            k = ravel_pytree(dX)[0]
            return k, jnp.where(i == 0, k, ksum + w_of[i] * k), jnp.minimum(margin, m), held

        zeros = jnp.zeros_like(x)
        _, ksum, margin, held = lax.fori_loop(0, 4, stage, (zeros, zeros, jnp.asarray(jnp.inf), held0))
        x_next = _latched(system, unravel, x + (dt / 6) * ksum, held)
        # The same order as the report: a bad reference first, then a non-finite state, then a joint limit.
        code = jnp.where(jnp.all(jnp.isfinite(x_next)), OK, NONFINITE)
        out = outside_limits(system.robot, unravel(x_next).q)
        if out is not None:
            code = jnp.where((code == OK) & out, JOINT_LIMIT, code)
        code = jnp.where(margin > 0, code, SINGULAR)
        good = code == OK
        return j + good, code, jnp.where(good, x_next, x), x_next

    j, code, x, x_bad = lax.while_loop(going, step, (jnp.zeros_like(n), jnp.asarray(OK), x0, x0))
    return j, code, unravel(x), unravel(x_bad)


def block_samples(n_saved: int, save_every: int, target: int = 64) -> int:
    """Recorded samples per failure check: a divisor of ``n_saved`` near ``target`` steps.

    It is the same for ``save_every`` from 1 to 4, so runs at ``dt`` and
    ``dt / 2`` with the same number of samples share one compiled program.
    """
    d = min(n_saved, target if save_every <= 4 else max(1, target // save_every))
    while n_saved % d:
        d -= 1
    return d


def run(
    system: ClosedLoop,
    X0: SimState,
    t0,
    dt,
    n_saved: int,
    save_every,
    window_start,
    block: int,
    unroll: int = 1,
    accumulate: bool = False,
) -> RunOutput:
    """Integrate ``n_saved * save_every`` RK4 steps of ``dt`` from ``(t0, X0)``; pure JAX.

    A sample is recorded every ``save_every`` steps. Only ``n_saved``,
    ``block`` and ``unroll`` shape the program; ``t0``, ``dt`` (s),
    ``save_every`` and ``window_start`` (s, opens the ``Ema`` window of the
    online accumulators) may be traced, so one compiled program serves every
    step size. Failures (a bad reference margin, a non-finite state, or a
    recorded ``q`` outside the arm's joint range) are checked once per
    ``block`` samples (:func:`block_samples`); a failed block is undone, the
    state stays frozen at its start (the last state known good) and
    ``fail_step`` is the block's first step, for :func:`locate_failure` to replay.
    """
    x0, unravel = ravel_pytree(X0)
    n = system.robot.n_joints
    limits = outside_limits(system.robot, X0.q) is not None
    # Cartesian signals that are forward kinematics of recorded joint signals are computed after
    # the loop, for all samples at once: in the loop they cost a third of a recorded RISE step.
    derived = ("x", "x_r", "x_d") if system.reference.cartesian_from_joints else ("x",)

    def recorded(sample: Sample) -> Sample:
        return sample._replace(**dict.fromkeys(derived))

    def saved(carry, j):
        # One sample per save_every steps: the first stage of the step that starts at it. The group
        # j = n_saved takes no step: its one evaluation is the final sample (so the program holds one
        # copy of the closed loop, not two); the groups after it, which fill its block, do nothing.
        x, margin_min, acc = carry
        n_steps = jnp.where(j < n_saved, save_every, jnp.where(j == n_saved, 1, 0))
        x, sample, margin, acc = rk4_steps(
            system, unravel, t0, j * save_every, x, dt, n_steps, j < n_saved, acc, window_start
        )
        if limits:
            # A recorded q outside the joint range flags the block as a bad margin would (one compare per
            # joint and sample); the block check tells the two apart from the state.
            margin = jnp.where(outside_limits(system.robot, sample.q), -jnp.inf, margin)
        # The final sample's margin is not checked: no step starts there.
        return (x, jnp.minimum(margin_min, jnp.where(j < n_saved, margin, jnp.inf)), acc), recorded(sample)

    def check_block(carry, b):
        x, code, fail_step, acc = carry
        first = b * block
        (x_end, margin_min, acc_end), rows = lax.scan(
            saved, (x, jnp.asarray(jnp.inf), acc), first + jnp.arange(block), unroll=unroll
        )
        # A NaN or inf anywhere makes the sum non-finite: one reduction checks the block. Which of a
        # bad reference or a joint limit it was is the replay's to say (locate_failure).
        now = jnp.where(margin_min > 0, jnp.where(jnp.isfinite(jnp.sum(x_end)), OK, NONFINITE), SINGULAR)
        if limits:
            now = jnp.where((now == OK) & outside_limits(system.robot, unravel(x_end).q), JOINT_LIMIT, now)
        fail_step = jnp.where((code == OK) & (now != OK), first * save_every, fail_step)
        code = jnp.where(code == OK, now, code)
        x = jnp.where(code == OK, x_end, x)
        return (x, code, fail_step, acc_end), rows

    acc0 = Accumulators(*(jnp.zeros(n) for _ in range(5))) if accumulate else None
    carry0 = (x0, jnp.asarray(OK), jnp.asarray(-1), acc0)
    carry, rows = lax.scan(check_block, carry0, jnp.arange(n_saved // block + 1))
    x, code, fail_step, acc = carry
    X = unravel(x)
    samples = jax.tree.map(lambda r: r.reshape(-1, *r.shape[2:])[: n_saved + 1], rows)
    fk = jax.vmap(system.robot.forward_kinematics)
    joint_of = {"x": samples.q, "x_r": samples.q_r, "x_d": samples.q_d}
    samples = samples._replace(**{name: fk(joint_of[name]) for name in derived})
    return RunOutput(samples, X, code, fail_step, acc)
