"""The stepper contract, and the one block scan, failure replay and failure report every stepper runs through.

This room holds mechanisms only; the ways of advancing the closed loop live
beside it and implement :class:`Stepper`:

- :class:`phrikit.simulation.integrate.ContinuousStepper`: plant, inner and
  outer loop as one ODE, fixed-step RK4 (docs/design.md);
- :class:`phrikit.digital.core.DigitalSystem`: the sampled loop, one period a
  step, the plant by RK4 sub-steps under the held torque;
- :mod:`phrikit.simulation.mujoco_plant`: the sampled loop on MuJoCo's C
  plant, a host loop (``Stepper.host``) that cannot live inside ``lax.scan``;
  it reports its failures with :func:`failure_report`.

The entry points (:func:`phrikit.simulate`, :func:`phrikit.simulate_batch`)
build a stepper and hand it to :func:`run`; a failed run is replayed step by
step by :func:`locate_failure` and worded by :func:`failure_report`, whatever
the stepper. Units: s, rad, rad/s, N m.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from phrikit.errors import DivergenceError, JointLimitError, PacketLossError, ReferenceSingularityError
from phrikit.robots.base import Robot, describe_limit_violation, limit_excess
from phrikit.simulation.system import Sample

__all__ = [
    "ERRORS",
    "JOINT_LIMIT",
    "NONFINITE",
    "OK",
    "PACKET_LOSS",
    "SINGULAR",
    "STATUS",
    "Accumulators",
    "Failure",
    "RunOutput",
    "SimulationWarning",
    "Stepper",
    "accumulate",
    "block_samples",
    "failure_report",
    "kept",
    "locate_failure",
    "outside_limits",
    "report",
    "run",
]

#: Why a run stopped, as every stepper reports it (an int in the compiled program).
OK, SINGULAR, NONFINITE, PACKET_LOSS, JOINT_LIMIT = 0, 1, 2, 3, 4
#: The result's ``status`` for each code.
STATUS = {OK: "completed", SINGULAR: "singular_reference", NONFINITE: "diverged", PACKET_LOSS: "packet_loss",
          JOINT_LIMIT: "joint_limit"}


class Stepper(eqx.Module):
    """The contract every way of advancing the closed loop implements (a pytree: batched by ``vmap``).

    A step is one RK4 step of the continuous loop or one period of a digital
    loop; its length is the run's grid step. The state a stepper keeps is its
    own; :meth:`pack` turns it into the *carry* the scan holds (one flat
    vector where it can, so one fused update and one reduction check it).
    """

    #: True for a stepper whose plant is not JAX (MuJoCo's C library): it runs a host loop of its own.
    host: ClassVar[bool] = False

    @property
    def robot(self) -> Robot:
        """The simulated arm (its joint range is checked at every recorded sample)."""
        raise NotImplementedError

    def init(self, key, q0, qdot0):
        """The state at the run's start from ``q0`` (rad), ``qdot0`` (rad/s); ``key`` for random effects or None."""
        raise NotImplementedError

    def pack(self, state) -> tuple[Any, Any]:
        """``(carry, unpack)``: the state as the scan carries it, and the function that gives it back."""
        raise NotImplementedError

    def advance(self, key, carry, unpack, k, n, moving, acc, window_start, compact: bool = False):
        """``n`` steps (traced) from step ``k``: ``(carry, record, margin, code, acc)``.

        ``record`` is ``(Sample, extras)`` at step ``k`` (the first step's
        evaluation), ``margin`` the smallest reference margin met (``<= 0``:
        a bad reference), ``code`` :data:`OK` or a stepper's own failure
        (:data:`PACKET_LOSS`); ``acc`` (online metric accumulators, or None)
        takes each step's sample at or after ``window_start``. With ``moving``
        false (traced) the first step is evaluated and the carry kept: how the
        final sample is recorded. ``compact`` asks for the layout of fewest
        copies of the loop (the replay's, where only compile time matters).
        """
        raise NotImplementedError

    def finite(self, carry) -> jax.Array:
        """Whether every number of the carry is finite (one reduction)."""
        raise NotImplementedError

    def joints(self, state) -> tuple[jax.Array, jax.Array]:
        """``(q, qdot)`` of the plant in a (unpacked) state, rad and rad/s."""
        raise NotImplementedError

    def leaves(self, state) -> dict[str, Any]:
        """The state's parts by name, for a report of which became non-finite."""
        raise NotImplementedError


class RunOutput(NamedTuple):
    """What :func:`run` returns (leaves batched by ``vmap`` in a batch)."""

    samples: Sample  # leaves (n_saved + 1, ...): the signals at each saved time, the final one included
    extras: Any  # the stepper's own recorded signals, (n_saved + 1, ...) leaves; () for none
    final_state: Any  # the state at the end, or at the start of the failed block
    code: jax.Array
    fail_step: jax.Array  # first step of the failed block (-1 if none)
    acc: Any


class Failure(NamedTuple):
    """Where, inside a flagged block, a run first failed (found by :func:`locate_failure`)."""

    code: int  # SINGULAR, NONFINITE, PACKET_LOSS or JOINT_LIMIT
    step: int  # index k of the failing step [t_k, t_k + dt]
    detail: str  # the state leaf that became non-finite, or the line naming the joint out of range; else ""
    state: Any  # the last good state, at t_k


class Accumulators(NamedTuple):
    """Running sums for a batch's metrics on the step grid (every step, whatever is recorded)."""

    e2: jax.Array  # sum of e_k^2 over samples, per joint
    U2: jax.Array  # sum of U_k^2
    ema: jax.Array  # max |e| over the final window
    e_max: jax.Array  # max |e| over the run
    U_max: jax.Array  # max |U| over the run


def accumulate(acc: Accumulators, s: Sample, in_window) -> Accumulators:
    """``acc`` with one step's sample ``s`` added (e = q - q_r in rad, U in N m); ``in_window`` opens Ema's window."""
    e = jnp.abs(s.q - s.q_r)
    return Accumulators(
        acc.e2 + e**2,
        acc.U2 + s.U**2,
        jnp.where(in_window, jnp.maximum(acc.ema, e), acc.ema),
        jnp.maximum(acc.e_max, e),
        jnp.maximum(acc.U_max, jnp.abs(s.U)),
    )


def outside_limits(robot: Robot, q):
    """True (a JAX bool) when ``q`` (rad) is outside the arm's joint range; None for an arm without one.

    A real arm stops with a reflex there (the Franka's joint-limit reflex);
    the JAX plants have no limit forces, so every run stops there instead of
    letting the arm pass through its limits.
    """
    excess = limit_excess(robot, q)
    return None if excess is None else jnp.any(excess > 0)


def block_samples(n_saved: int, save_every: int, target: int = 64) -> int:
    """Recorded samples per failure check: a divisor of ``n_saved`` near ``target`` steps.

    It is the same for ``save_every`` from 1 to 4, so runs at ``dt`` and
    ``dt / 2`` with the same number of samples share one compiled program.
    """
    d = min(n_saved, target if save_every <= 4 else max(1, target // save_every))
    while n_saved % d:
        d -= 1
    return d


def run(stepper: Stepper, key, state0, n_saved: int, save_every, window_start, block: int, unroll: int = 1,
        acc0=None) -> RunOutput:
    """``n_saved * save_every`` steps from ``state0``, a sample every ``save_every``; pure JAX.

    Only ``n_saved``, ``block`` and ``unroll`` shape the program; ``save_every``
    and ``window_start`` (s, opens the ``Ema`` window of the accumulators
    ``acc0``, None for none) may be traced, so one compiled program serves
    every step size. Failures (a bad reference margin, a stepper's own code,
    a non-finite state, a recorded ``q`` outside the arm's joint range) are
    checked once per ``block`` samples (about 64 steps; a check per step costs
    as much as the step); a failed block is undone, the state stays frozen at
    its start (the last state known good) and ``fail_step`` is the block's
    first step, for :func:`locate_failure` to replay. The final sample is one
    more step that does not advance, inside the last block, so the program
    holds no extra copy of the loop.
    """
    carry0, unpack = stepper.pack(state0)
    robot = stepper.robot
    limits = outside_limits(robot, stepper.joints(state0)[0]) is not None
    # Cartesian signals that are forward kinematics of recorded joint signals are computed after
    # the loop, for all samples at once: in the loop they cost a third of a recorded RISE step.
    derived = ("x", "x_r", "x_d") if stepper.cartesian_from_joints else ("x",)

    def saved(c, j):
        carry, margin_min, code_max, acc = c
        moving = j < n_saved
        # The group j = n_saved takes no step: its one evaluation is the final sample; the groups after it,
        # which fill its block, do nothing.
        n_steps = jnp.where(moving, save_every, jnp.where(j == n_saved, 1, 0))
        carry, (sample, extras), margin, code, acc = stepper.advance(
            key, carry, unpack, j * save_every, n_steps, moving, acc, window_start
        )
        if limits:
            # A recorded q outside the range flags the block as a bad margin would; the replay tells them apart.
            margin = jnp.where(outside_limits(robot, sample.q), -jnp.inf, margin)
        # The final sample's margin and code are not checked: no step starts there.
        margin_min = jnp.minimum(margin_min, jnp.where(moving, margin, jnp.inf))
        code_max = jnp.where(moving & (code_max == OK), code, code_max)
        return (carry, margin_min, code_max, acc), (sample._replace(**dict.fromkeys(derived)), extras)

    def check_block(c, b):
        carry, code, fail_step, acc = c
        first = b * block
        (carry_end, margin_min, code_own, acc_end), rows = lax.scan(
            saved, (carry, jnp.asarray(jnp.inf), jnp.asarray(OK), acc), first + jnp.arange(block), unroll=unroll
        )
        now = _classify(stepper, unpack, carry_end, margin_min, code_own, limits)
        fail_step = jnp.where((code == OK) & (now != OK), first * save_every, fail_step)
        code = jnp.where(code == OK, now, code)
        carry = jax.tree.map(lambda a, b_: jnp.where(code == OK, a, b_), carry_end, carry)
        return (carry, code, fail_step, acc_end), rows

    init = (carry0, jnp.asarray(OK), jnp.asarray(-1), acc0)
    (carry, code, fail_step, acc), rows = lax.scan(check_block, init, jnp.arange(n_saved // block + 1))
    samples, extras = jax.tree.map(lambda r: r.reshape(-1, *r.shape[2:])[: n_saved + 1], rows)
    fk = jax.vmap(robot.forward_kinematics)
    joint_of = {"x": samples.q, "x_r": samples.q_r, "x_d": samples.q_d}
    samples = samples._replace(**{name: fk(joint_of[name]) for name in derived})
    return RunOutput(samples, extras, unpack(carry), code, fail_step, acc)


def _classify(stepper: Stepper, unpack, carry, margin, code, limits: bool):
    """The failure code of a stretch of steps that ended at ``carry``, the block check's and the replay's alike.

    In the report's order: a bad reference (``margin <= 0``), the stepper's
    own ``code`` (packet loss), a non-finite state, a joint outside its range
    (checked only where the arm has a range, ``limits``).
    """
    now = jnp.where(code != OK, code, jnp.where(stepper.finite(carry), OK, NONFINITE))
    if limits:
        now = jnp.where((now == OK) & outside_limits(stepper.robot, stepper.joints(unpack(carry))[0]), JOINT_LIMIT,
                        now)
    return jnp.where(margin > 0, now, SINGULAR)


def first_nonfinite(tree) -> str:
    """The name of the first leaf of ``tree`` (a dict or named tuple of state parts) holding a NaN or inf, or ""."""
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    names = [jax.tree_util.keystr(p).lstrip(".").strip("[]'") for p, v in paths
             if not np.all(np.isfinite(np.asarray(v)))]
    return names[0] if names else ""


def locate_failure(stepper: Stepper, key, state, k0: int, n: int) -> Failure:
    """Replay up to ``n`` steps from the good state ``state`` at step ``k0`` to find the first bad one.

    The compiled loop checks only once per block; this replays the flagged
    block with the same step, checking after every step, so the report names
    the exact step and leaf. The replay is one compiled loop that stops at the
    first bad step, with times and counts traced: it is compiled once per
    stepper structure, whatever the block, the step or the failure.
    """
    j, code, good, bad = jax.device_get(_replay(stepper, key, state, np.int64(k0), np.int64(n)))
    j, code = int(j), int(code)
    if code in (SINGULAR, PACKET_LOSS):
        return Failure(code, k0 + j, "", good)
    if code == JOINT_LIMIT:
        return Failure(code, k0 + j, describe_limit_violation(stepper.robot, stepper.joints(bad)[0]) or "", good)
    if code == NONFINITE:
        return Failure(NONFINITE, k0 + j, first_nonfinite(stepper.leaves(bad)) or "<controller state>", good)
    # Not reproduced step by step (a NaN only the fused loop produced): report the block's end.
    return Failure(NONFINITE, k0 + n - 1, "<not reproduced when replayed>", good)


@eqx.filter_jit
def _replay(stepper: Stepper, key, state, k0, n):
    """``(j, code, last good state, state after step k0 + j)``: step until the first bad step or ``n`` steps."""
    x0, unpack = stepper.pack(state)
    limits = outside_limits(stepper.robot, stepper.joints(state)[0]) is not None

    def going(c):
        j, code, _, _ = c
        return (j < n) & (code == OK)

    def step(c):
        j, _, x, _ = c
        x_next, _, margin, code, _ = stepper.advance(key, x, unpack, k0 + j, 1, True, None, None, compact=True)
        code = _classify(stepper, unpack, x_next, margin, code, limits)
        good = code == OK
        return j + good, code, jax.tree.map(lambda a, b: jnp.where(good, a, b), x_next, x), x_next

    j, code, x, x_bad = lax.while_loop(going, step, (jnp.zeros_like(n), jnp.asarray(OK), x0, x0))
    return j, code, unpack(x), unpack(x_bad)


def fmt(x) -> str:
    """An array as a short list for a message (6 decimals)."""
    return str(np.round(np.asarray(x, dtype=float), 6).tolist())


def kept(n_valid: int, t0: float, sample_period: float) -> str:
    """The end of a failed run's message: what its cut result keeps."""
    return f"; the result keeps the {n_valid} samples up to t = {t0 + (n_valid - 1) * sample_period:.6g} s"


def failure_report(failure: Failure, *, t0: float, step: float, periods: bool, controller: str, q, qdot,
                   x_r=None, q_r=None, packet_limit: int | None = None) -> tuple[str, str]:
    """``(status, message)`` of a run stopped by ``failure``: every stepper words its failures here.

    ``step`` is the step length (s), ``periods`` whether a step is a digital
    period (the message then names it); ``q``, ``qdot`` the last good state
    (rad, rad/s); ``x_r``, ``q_r`` the last valid reference (m, rad), for a
    singular reference; ``packet_limit`` the digital loop's consecutive-loss
    limit, for a packet loss.
    """
    k = failure.step
    t_a, t_b = t0 + k * step, t0 + (k + 1) * step
    where = f"in period {k} (t = {t_a:.6g} s to {t_b:.6g} s)" if periods else \
        f"between t = {t_a:.6g} s and t = {t_b:.6g} s"
    status = STATUS[failure.code]
    if failure.code == NONFINITE:
        message = (f"{controller}: state '{failure.detail}' became non-finite {where}; last finite state "
                   f"q = {fmt(q)} rad, qdot = {fmt(qdot)} rad/s")
    elif failure.code == SINGULAR:
        message = (f"the reference left the reachable workspace or reached a singularity {where}; last valid "
                   f"reference x_r = {fmt(x_r)} m, q_r = {fmt(q_r)} rad, arm at q = {fmt(q)} rad")
    elif failure.code == JOINT_LIMIT:
        message = (f"the arm left its joint range {where} ({failure.detail}); a real arm stops there with a "
                   f"reflex; last state inside the range q = {fmt(q)} rad")
    else:
        message = (f"{packet_limit} consecutive command packets lost, the last in period {k} (t = {t_a:.6g} s): "
                   f"the arm stops (as the Franka FCI does); arm at q = {fmt(q)} rad")
    return status, message


class SimulationWarning(RuntimeWarning):
    """Issued when a run stops early and ``on_failure="warn"``."""


#: The error a failed run raises, by its status.
ERRORS = {
    "diverged": DivergenceError, "singular_reference": ReferenceSingularityError, "packet_loss": PacketLossError,
    "joint_limit": JointLimitError,
}


def report(result, on_failure: str, stacklevel: int = 3) -> None:
    """Raise or warn about a failed run (a :class:`~phrikit.simulation.SimulationResult`) as ``on_failure`` says.

    ``stacklevel`` points the warning at the caller.
    """
    if on_failure == "ignore":
        return
    if on_failure == "raise":
        raise ERRORS[result.status](result.message, time=float(result.info["failure_time"]), result=result)
    warnings.warn(result.message, SimulationWarning, stacklevel=stacklevel)
