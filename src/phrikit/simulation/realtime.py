"""One control period at a time, as a real-time loop next to an arm runs it.

:class:`RealtimeLoop` is the digital loop's controller side,
:class:`~phrikit.digital.Firmware`, inside a fault guard. It holds no state:
``reset`` builds the loop state from the first measurement, ``step`` maps
``(state, q, qdot, F_h)`` to the actuator torque and the next state. With
``digital=`` a :class:`~phrikit.digital.DigitalLoop`, a tick is
:meth:`phrikit.digital.Firmware.step` with that loop's controller-side parts
(velocity estimator, force filter, command shaping, anti-windup, Euler or
trapezoidal update): fed the measurements a simulated run's controller saw,
it sends the torques that run sent, so what is simulated is what runs on the
arm. Without it the firmware is the empty ``DigitalLoop(period=dt)``: the
measurement is held between samples (zero-order hold) and the controller and
outer-loop states advance by one forward-Euler step of ``dt``, the usual
discrete implementation of a continuous-time law; as ``dt -> 0`` it
converges to the law :func:`simulate` integrates with RK4.

A measurement that is not finite or not plausible (a joint outside its
range, a speed above its limit, a force above the sensor's range or
changing faster than a hand can change it), and a controller output that is
not finite, never reach the actuators: the tick *faults* (see :class:`Fault`;
docs/faults.md is the whole contract, as one table). A faulted tick outputs
the safe torque (zero, or the last torque sent, by ``on_fault``), does not
advance any firmware state (the clock still advances), and the fault stays
latched in the loop state until the next ``reset``. Every torque sent,
faulted or not, is clamped to the arm's torque limits
(:meth:`RealtimeLoop._guard` is the guard).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from phrikit import _validation as v
from phrikit._xla import materialize
from phrikit.controllers.base import Controller
from phrikit.digital.firmware import Firmware, FirmwareState
from phrikit.digital.loop import DigitalLoop
from phrikit.errors import ParameterError
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.robots.base import Robot, describe_limit_violation, position_limits, torque_limits, velocity_limits
from phrikit.simulation import programs
from phrikit.simulation.harness import fmt

__all__ = ["Fault", "FirmwareLoopState", "LoopState", "RealtimeLoop", "Tick"]


def _torque_limit(value, n: int):
    """``torque_limit`` as an ``(n,)`` float64 vector of numbers > 0 (``inf`` allowed: no clamp), N m."""
    if _has_nan(value):
        raise ParameterError("torque_limit", value, "numbers > 0 (inf for no clamp), one per joint, N m")
    arr = np.asarray(value, dtype=float)
    arr = np.full(n, float(arr)) if arr.ndim == 0 else arr
    if arr.shape != (n,) or not np.all(arr > 0):
        raise ParameterError("torque_limit", value, f"{n} numbers > 0 (inf for no clamp), N m")
    return jnp.asarray(arr)


def _has_nan(value) -> bool:
    try:
        return bool(np.any(np.isnan(np.asarray(value, dtype=float))))
    except (TypeError, ValueError):
        return True



class Fault(IntEnum):
    """Why a :class:`RealtimeLoop` tick faulted; ``OK`` (0) when it did not.

    The first reason found is kept, in this order: ``q`` (not finite, then
    outside the position limits), ``qdot`` (not finite, then above the
    velocity limit), ``F_h`` (not finite, then above the force limit, then
    changing faster than the force-rate limit), the reference margin, the
    controller's output. ``Fault(code).reason`` is the sentence to log or show.
    The codes 1-5 are those of earlier versions; the plausibility codes were added after them.
    """

    OK = 0
    Q_NOT_FINITE = 1
    QDOT_NOT_FINITE = 2
    FORCE_NOT_FINITE = 3
    REFERENCE_MARGIN = 4
    CONTROL_NOT_FINITE = 5
    Q_OUTSIDE_LIMITS = 6
    QDOT_ABOVE_LIMIT = 7
    FORCE_ABOVE_LIMIT = 8
    FORCE_RATE_ABOVE_LIMIT = 9

    @property
    def reason(self) -> str:
        return _REASONS[self]


_REASONS = {
    Fault.OK: "no fault",
    Fault.Q_NOT_FINITE: "the measured joint angles q are NaN or inf",
    Fault.QDOT_NOT_FINITE: "the measured joint velocities qdot are NaN or inf",
    Fault.FORCE_NOT_FINITE: "the measured human force F_h is NaN or inf",
    Fault.REFERENCE_MARGIN: "the reference margin is <= 0 (an unreachable or singular reference)",
    Fault.CONTROL_NOT_FINITE: (
        "the controller's torque, its next state or the reference is NaN or inf (a NaN or inf in the loop "
        "state given, or the law overflowed)"
    ),
    Fault.Q_OUTSIDE_LIMITS: "the measured joint angles q are outside the position limits (position_limit)",
    Fault.QDOT_ABOVE_LIMIT: "the measured joint velocities |qdot| are above the velocity limit (velocity_limit)",
    Fault.FORCE_ABOVE_LIMIT: "the measured human force |F_h| is above the force limit (force_limit)",
    Fault.FORCE_RATE_ABOVE_LIMIT: (
        "the measured human force changed faster than the force-rate limit (force_rate_limit) since the last tick"
    ),
}

#: Joint angle (rad, or m for a slide) beyond which a reading is implausible on a joint whose model has no
#: range: about 160 turns, more than any encoder of a revolute joint reports in use.
PLAUSIBLE_POSITION = 1e3
#: Joint speed (rad/s) beyond which a reading is implausible on a joint whose model has no limit: about
#: 950 rpm at the joint, 30-40x the fastest arm joints (Franka 2.6 rad/s, UR5e 3.14 rad/s).
PLAUSIBLE_VELOCITY = 100.0
#: Default force limit (N, Euclidean norm): about the rated range of the 6-axis F/T sensors used at a
#: robot's wrist (ATI Mini45: 580 N in x, y) and above the 280 N that ISO/TS 15066 permits at any body region
#: in transient contact; a larger reading is a sensor fault, not a person.
DEFAULT_FORCE_LIMIT = 500.0
#: Default force-rate limit (N/s): 100 N in one 1 ms tick. A hand's force changes at most a few hundred
#: N/s (voluntary force bandwidth under 10 Hz); an F/T sensor's noise (about 0.1 N at 1 kHz) is 1e2 N/s.
DEFAULT_FORCE_RATE_LIMIT = 1e5

ON_FAULT = ("zero", "hold")


class LoopState(NamedTuple):
    """The loop between two ticks.

    ``firmware`` the :class:`~phrikit.digital.FirmwareState` (its clock
    ``t0 + k T_s``, s; the controller and outer-loop states; the estimator,
    filter and actuator states, empty without ``digital=``), ``tau`` the
    torque sent at the last tick (N m; zero after ``reset``), ``fault`` the
    latched :class:`Fault` code (int32; 0 until a tick faults, then kept until
    ``reset``) and ``force`` the force measured at the last tick (N, for the
    force-rate check). ``controller`` and ``outer`` read the two loop states
    out of the firmware's, :meth:`with_loop` replaces them;
    :meth:`RealtimeLoop.time` reads the clock.
    """

    firmware: FirmwareState
    tau: jax.Array
    fault: jax.Array
    force: jax.Array

    @property
    def controller(self):
        """The controller's state (Euler: the one the next tick uses)."""
        return self.firmware.loop[0]

    @property
    def outer(self):
        """The outer loop's (admittance) state."""
        return self.firmware.loop[1]

    def with_loop(self, controller=None, outer=None) -> LoopState:
        """This state with the controller's and/or the outer loop's state replaced (None keeps it)."""
        ctrl, out = self.firmware.loop
        loop = (ctrl if controller is None else controller, out if outer is None else outer)
        return self._replace(firmware=self.firmware._replace(loop=loop))


#: The name the state had with ``digital=`` when the two forms had two states; they are one now.
FirmwareLoopState = LoopState


class Tick(NamedTuple):
    """What one :meth:`RealtimeLoop.step` returns.

    ``tau`` the torque to send (N m; the safe torque while faulted),
    ``state`` the next :class:`LoopState` (a flat vector from
    :meth:`RealtimeLoop.compile`'s step), ``margin`` the reference margin
    (``<= 0`` flags a bad reference) and ``fault`` the latched :class:`Fault`
    code, 0 when the loop is healthy.
    """

    tau: jax.Array
    state: object
    margin: jax.Array
    fault: jax.Array


class RealtimeLoop(eqx.Module):
    """Sampled-data form of the dual loop.

    Parameters
    ----------
    robot : Robot
        Used for kinematics only (inverse kinematics, ``J^T F``), never for dynamics.
    controller : Controller
    reference : ReferenceGenerator
    dt : float, optional
        Control period, s (default 1e-3, 1 kHz). With ``digital=`` the period
        is the digital loop's: leave ``dt`` out or give that same value.
    on_fault : {"zero", "hold"}
        Torque sent while the loop is faulted (see :class:`Fault`): ``"zero"``
        (default) sends 0 N m, ``"hold"`` keeps sending the last torque sent
        before the fault. Zero is the default because it is the one torque
        that adds no energy whatever the arm is doing: after a bad measurement
        the loop no longer knows where the arm or the person is, so a held
        torque may keep pushing the arm towards the person, while with zero
        torque only gravity and the person move it (holding the arm up is the
        job of its brakes and safe-torque-off). ``"hold"`` is for an arm
        without brakes whose gravity load would make it fall.
    digital : DigitalLoop, optional
        The digital loop whose controller side, :class:`~phrikit.digital.Firmware`,
        a tick runs (default None: the empty ``DigitalLoop(period=dt)``, the
        plain sampled loop). Its controller-side parts are used: ``velocity`` (the velocity is
        then estimated from the ``q`` samples and the ``qdot`` argument is
        only checked for finiteness), ``force_filter``, ``actuator``,
        ``anti_windup`` and ``discretization``; the period is
        ``digital.period``. Its simulation-side parts (``encoder``,
        ``force_sensor``, ``sensing_delay``, ``actuation_delay``, ``jitter``,
        ``packet_loss``) stand for what a rig does to its signals by itself
        (its encoders count, its sensor is noisy, its bus delays and drops
        packets), so they are not applied here: the loop takes the rig's
        measurements as they come, and the ``DigitalLoop`` a study simulated
        with can be passed as it is.
    position_limit : (n, 2) array_like, optional
        Plausible joint range, rad (m for a slide): a ``q`` outside it faults
        (``Q_OUTSIDE_LIMITS``), as the Franka's joint-limit reflex stops the
        arm. Default: the arm's ``position_limit`` where finite, else
        ``+-PLAUSIBLE_POSITION`` (1e3 rad).
    velocity_limit : float or (n,) array_like, optional
        Largest plausible ``|qdot|``, rad/s (> 0); default the arm's
        ``velocity_limit`` where finite, else ``PLAUSIBLE_VELOCITY`` (100 rad/s).
    force_limit : float
        Largest plausible ``|F_h|`` (Euclidean norm), N (> 0; default
        ``DEFAULT_FORCE_LIMIT``, 500 N: a wrist F/T sensor's range).
    force_rate_limit : float
        Largest plausible ``|F_h(k) - F_h(k-1)| / dt``, N/s (> 0; default
        ``DEFAULT_FORCE_RATE_LIMIT``, 1e5 N/s: 100 N per 1 ms tick).
    torque_limit : float or (n,) array_like, optional
        Every torque sent is clamped to ``[-torque_limit, torque_limit]``, N m
        (> 0, ``inf`` for no clamp on a joint); default the arm's
        ``torque_limit`` (``inf`` where the model states none, as for
        :class:`~phrikit.robots.TwoLinkArm`: give it here).

    Notes
    -----
    A tick faults when the measurement ``q``, ``qdot`` or ``F_h`` is NaN or
    inf or outside its plausible range (``position_limit``,
    ``velocity_limit``, ``force_limit``, ``force_rate_limit``), when the
    reference margin is not > 0 (the simulator stops a run there
    with :class:`~phrikit.errors.ReferenceSingularityError`), or when the
    controller's torque or next state is NaN or inf. A faulted tick sends the
    safe torque, leaves every firmware state as it was (controller, outer
    loop, estimators, filters, actuator: so no NaN enters them; the clock,
    period index ``k``, still advances) and latches the fault code in the
    state; every later tick sends the safe torque too, whatever it measures,
    until :meth:`reset` builds a new state. With an actuator in ``digital=``,
    "the torque" is the shaped command. Shapes and types are
    checked in Python by :meth:`reset`, :meth:`compile` and the callables it
    returns, each with one :class:`~phrikit.errors.ParameterError` naming the
    argument; non-finite values are the fault logic's job, inside the
    compiled tick.
    """

    robot: Robot
    controller: Controller
    reference: ReferenceGenerator
    dt: jax.Array
    position_limit: jax.Array  # (n, 2) rad
    velocity_limit: jax.Array  # (n,) rad/s
    force_limit: jax.Array  # N
    force_rate_limit: jax.Array  # N/s
    torque_limit: jax.Array  # (n,) N m
    on_fault: str = eqx.field(static=True)
    digital: DigitalLoop  # the empty DigitalLoop(period=dt) when none was given

    def __init__(
        self,
        robot: Robot,
        controller: Controller,
        reference: ReferenceGenerator,
        dt: float | None = None,
        on_fault: str = "zero",
        digital: DigitalLoop | None = None,
        *,
        position_limit=None,
        velocity_limit=None,
        force_limit: float = DEFAULT_FORCE_LIMIT,
        force_rate_limit: float = DEFAULT_FORCE_RATE_LIMIT,
        torque_limit=None,
    ):
        if not isinstance(robot, Robot):
            raise ParameterError("robot", robot, "a phrikit Robot")
        if not isinstance(controller, Controller):
            raise ParameterError("controller", controller, "a phrikit Controller")
        if not isinstance(reference, ReferenceGenerator):
            raise ParameterError("reference", reference, "a phrikit ReferenceGenerator")
        reference.check(robot)
        self.robot, self.controller, self.reference = robot, controller, reference
        if digital is None:
            digital = DigitalLoop(period=1e-3 if dt is None else v.number("dt", dt, positive=True))
        else:
            if not isinstance(digital, DigitalLoop):
                raise ParameterError("digital", digital, "a phrikit.digital.DigitalLoop or None")
            digital.check(robot, controller)
            period = float(digital.period)
            if dt is not None and not np.isclose(v.number("dt", dt, positive=True), period, rtol=1e-12, atol=0.0):
                raise ParameterError("dt", dt, f"None or the digital loop's period {period:g} s")
        self.dt = digital.period
        self.on_fault = v.choice("on_fault", on_fault, ON_FAULT)
        self.digital = digital
        n = robot.n_joints
        if position_limit is None:
            arm = position_limits(robot)
            lim = np.tile([-PLAUSIBLE_POSITION, PLAUSIBLE_POSITION], (n, 1)) if arm is None else np.asarray(arm)
            position_limit = np.where(np.isfinite(lim), lim, np.sign(lim) * PLAUSIBLE_POSITION)
        position_limit = v.np_array("position_limit", position_limit)
        if position_limit.shape != (n, 2) or not np.all(position_limit[:, 0] < position_limit[:, 1]):
            raise ParameterError("position_limit", position_limit.tolist(), f"an ({n}, 2) array of [lower, upper] "
                                 "per joint, lower < upper, rad")
        if velocity_limit is None:
            arm = velocity_limits(robot)
            arm = np.full(n, np.inf) if arm is None else np.asarray(arm)
            velocity_limit = np.where(np.isfinite(arm), arm, PLAUSIBLE_VELOCITY)
        if torque_limit is None:
            arm = torque_limits(robot)
            torque_limit = np.full(n, np.inf) if arm is None else np.asarray(arm)
        self.position_limit = jnp.asarray(position_limit)
        self.velocity_limit = v.vector("velocity_limit", velocity_limit, n, positive=True)
        self.force_limit = v.scalar("force_limit", force_limit, positive=True)
        self.force_rate_limit = v.scalar("force_rate_limit", force_rate_limit, positive=True)
        self.torque_limit = _torque_limit(torque_limit, n)

    def torque_clamp(self, tau):
        """``tau`` (N m) clamped to ``[-torque_limit, torque_limit]``: what every tick sends at most."""
        return jnp.clip(tau, -self.torque_limit, self.torque_limit)

    @property
    def firmware(self) -> Firmware:
        """The :class:`~phrikit.digital.Firmware` a tick runs (``digital``'s controller side)."""
        return Firmware(self.robot, self.controller, self.reference, self.digital)

    def time(self, state: LoopState) -> jax.Array:
        """The time of the next tick of ``state``, s (the firmware's clock ``t0 + k T_s``)."""
        return state.firmware.t0 + state.firmware.k * self.dt

    @staticmethod
    def fault_reason(code) -> str:
        """The sentence for a :class:`Fault` code (as :meth:`step` returns it)."""
        try:
            return Fault(int(code)).reason
        except (TypeError, ValueError):
            allowed = "a Fault code, one of " + ", ".join(str(int(f)) for f in Fault)
            raise ParameterError("code", code, allowed) from None

    def reset(self, t0, q, qdot, human_force=None) -> LoopState:
        """Loop state at ``t0`` (s) from the first measurement ``(q, qdot)`` (rad, rad/s) and ``F_h`` (N).

        Lists are accepted. A non-numeric, wrong-length or non-finite
        argument raises one :class:`~phrikit.errors.ParameterError` naming it:
        a loop is never started from a bad measurement. The firmware's state
        is :meth:`Firmware.init <phrikit.digital.Firmware.init>`'s (with
        ``digital=``, its estimators at rest at ``qdot`` and ``F_h``).
        """
        n = self.robot.n_joints
        t0 = t0 if v.is_traced(t0) else v.number("t0", t0)
        q, qdot = v.vector("q", q, n), v.vector("qdot", qdot, n)
        if human_force is not None:
            human_force = v.vector("human_force", human_force, self.robot.task_dim)
        F_h = self._force(human_force)
        if not v.is_traced((t0, q, qdot, human_force)):
            self._check_start(q, qdot, F_h)
            self.reference.check_start(float(t0), np.asarray(q), self.robot)
        return LoopState(self.firmware.init(t0, q, qdot, F_h), jnp.zeros(n), jnp.asarray(Fault.OK, jnp.int32), F_h)

    def _check_start(self, q, qdot, F_h) -> None:
        """Refuse a first measurement outside the plausible ranges: a loop never starts faulted."""
        q, qdot, F_h = (np.asarray(x) for x in (q, qdot, F_h))
        lim = np.asarray(self.position_limit)
        line = describe_limit_violation(self.robot, q, "q", limits=lim)
        if line is not None:
            raise ParameterError("q", np.round(q, 6).tolist(), f"a start inside position_limit: {line}")
        fast = np.flatnonzero(np.abs(qdot) > np.asarray(self.velocity_limit))
        if fast.size:
            j = int(fast[0])
            raise ParameterError("qdot", qdot.tolist(), f"|qdot| <= velocity_limit = "
                                 f"{fmt(self.velocity_limit)} rad/s (joint {j} is above it)")
        if np.linalg.norm(F_h) > float(self.force_limit):
            raise ParameterError("human_force", F_h.tolist(), f"|F_h| <= force_limit = {float(self.force_limit):g} N")

    def step(self, state: LoopState, q, qdot, human_force=None) -> Tick:
        """:class:`Tick` ``(tau, next_state, margin, fault)`` for one period.

        ``q`` (rad), ``qdot`` (rad/s) and ``F_h`` (N) of the wrong shape or
        type raise a :class:`~phrikit.errors.ParameterError`; NaN or inf
        values fault the loop (see the class Notes), they never raise.
        """
        return self.recorded_step(state, q, qdot, human_force)[0]

    def recorded_step(self, state: LoopState, q, qdot, human_force=None):
        """:meth:`step` and what the tick computed on the way: ``(Tick, (reference, U, info))``.

        ``reference`` is the outer loop's :class:`~phrikit.interaction.Reference`, ``U`` the
        law's output (N m) and ``info`` its :class:`~phrikit.controllers.ControlInfo`, before
        any fault handling: for a caller that records them (the sandbox) without evaluating
        the loop a second time.
        """
        q, qdot = self._tick_input("q", q, self.robot.n_joints), self._tick_input("qdot", qdot, self.robot.n_joints)
        F_h = self._force(None if human_force is None else self._tick_input("human_force", human_force, None))
        fw = state.firmware
        sent, nxt, out = self.firmware.step(fw, q, qdot, F_h)
        # Every firmware state but the clock is held on a fault: as one vector, so that one select keeps or
        # advances them all, which XLA fuses with the packed output (per-leaf selects cost a kernel each).
        held, unravel = ravel_pytree((fw.loop, fw.rate, fw.velocity, fw.force, fw.command))
        advanced = ravel_pytree((nxt.loop, nxt.rate, nxt.velocity, nxt.force, nxt.command))[0]
        # Stored once: the checks and the select would each recompute the firmware's update
        # (87 of XLA's estimated flops for the ideal loop).
        advanced = materialize(advanced)
        tau, kept, fault = self._guard(state, q, qdot, F_h, out.margin, sent, held, advanced)
        loop, rate, velocity, force, command = unravel(kept)
        firmware = nxt._replace(loop=loop, rate=rate, velocity=velocity, force=force, command=command)
        return Tick(tau, LoopState(firmware, tau, fault, F_h), out.margin, fault), (out.reference, out.U, out.info)

    def _guard(self, state, q, qdot, F_h, margin, tau, held, advanced):
        """The latched fault logic around one tick: ``(torque to send, state vector to keep, fault code)``.

        ``tau`` is the tick's torque and ``advanced`` its next state vector,
        ``held`` the state vector it started from; ``state`` supplies the
        latched fault and the last torque sent.
        """
        # Entry-wise finiteness for the measurements (a sum overflows: q = 1e308 is finite, and implausible);
        # the state's test stays one sum (an overflow there is a fault all the same). Lean, as the tick must stay
        # under XLA's inline limit. A NaN margin is the state's or the law's NaN, not a bad reference.
        checks = (
            (Fault.Q_NOT_FINITE, ~jnp.all(jnp.isfinite(q))),
            (Fault.Q_OUTSIDE_LIMITS, jnp.any((q < self.position_limit[:, 0]) | (q > self.position_limit[:, 1]))),
            (Fault.QDOT_NOT_FINITE, ~jnp.all(jnp.isfinite(qdot))),
            (Fault.QDOT_ABOVE_LIMIT, jnp.any(jnp.abs(qdot) > self.velocity_limit)),
            (Fault.FORCE_NOT_FINITE, ~jnp.all(jnp.isfinite(F_h))),
            (Fault.FORCE_ABOVE_LIMIT, jnp.sum(F_h**2) > self.force_limit**2),
            (Fault.FORCE_RATE_ABOVE_LIMIT, jnp.sum((F_h - state.force) ** 2) > (self.force_rate_limit * self.dt) ** 2),
            (Fault.REFERENCE_MARGIN, margin <= 0),
            (Fault.CONTROL_NOT_FINITE, ~jnp.isfinite(jnp.sum(tau) + jnp.sum(advanced)) | jnp.isnan(margin)),
        )
        code = jnp.int32(Fault.OK)
        for reason, failed in reversed(checks):  # the first failed check names the fault
            code = jnp.where(failed, jnp.int32(reason), code)
        fault = jnp.where(state.fault != Fault.OK, state.fault, code)  # latched until reset
        # Computed once: XLA would otherwise redo the checks in every selected element.
        fault = materialize(fault)
        bad = fault != Fault.OK
        safe = state.tau if self.on_fault == "hold" else jnp.zeros_like(tau)
        return jnp.where(bad, safe, self.torque_clamp(tau)), jnp.where(bad, held, advanced), fault

    def _tick_input(self, field, value, n):
        """``value`` as a float64 vector of length ``n`` (task_dim when None); the shape test is all it costs."""
        n = self.robot.task_dim if n is None else n
        kind = np.dtype(value.dtype).kind if hasattr(value, "dtype") else np.asarray(value).dtype.kind
        if kind not in "fiu":  # complex, boolean, strings, objects: NumPy would cast some of them silently
            raise ParameterError(field, value, f"a real vector of length {n}")
        try:
            arr = jnp.asarray(value, dtype=jnp.float64)
        except (TypeError, ValueError):
            raise ParameterError(field, value, f"a real vector of length {n}") from None
        if arr.shape != (n,):
            raise ParameterError(field, value, f"a real vector of length {n} (got shape {arr.shape})")
        return arr

    def _force(self, human_force):
        if human_force is None:
            return jnp.zeros(self.robot.task_dim)
        return jnp.asarray(human_force, dtype=jnp.float64)

    def compile(self, q, qdot, human_force=None):
        """AOT-compiled flat-array ``(reset, step)``: the lowest call overhead from Python.

        ``reset(t0, q, qdot, F_h=None) -> x`` and
        ``step(x, q, qdot, F_h=None) -> Tick(tau, x_next, margin, fault)``
        where ``x`` is the loop state raveled into one float64 vector;
        :meth:`unflatten` turns it back into a :class:`LoopState`. ``step``
        hands the compiled program one packed input ``[q, qdot, F_h]`` and
        gets one packed output ``[tau, x_next, margin, fault]`` back, so a call
        moves two arrays across the Python/XLA boundary instead of seven;
        ``tau`` and ``x_next`` are NumPy views of that output, ``margin`` a
        NumPy scalar and ``fault`` a Python int (a :class:`Fault` code).
        ``reset`` checks its arguments as :meth:`reset` does; ``step`` only
        compares the packed input's shape with the one compiled for (a
        mismatch raises a :class:`~phrikit.errors.ParameterError` naming the
        argument) and leaves NaN and inf to the fault logic.

        Notes
        -----
        JAX's CPU runtime runs a program in the calling thread only when
        XLA's cost estimate for it is under 1000 flops; a costlier program
        is handed to a thread pool, which adds a thread hand-off to every call
        (5 us to over 100 us on a loaded machine). The default ARINNSE loop
        is under it (:meth:`estimated_flops`, checked in
        tests/test_realtime.py); for a larger one, start the process with
        ``jax.config.update("jax_cpu_enable_async_dispatch", False)`` before
        JAX's first use, which makes every CPU program run inline. The plain
        ARINNSE tick (the empty digital loop) is estimated at 759 flops; with
        every controller-side component on, 969 (a Butterworth velocity
        estimate adds about 120, the actuator with anti-windup about 90, the
        force filter about 15). The plain tick was 710 flops when it had its
        own Euler step beside the firmware's; one step for both costs those
        49 flops (the firmware's clock ``t0 + k T_s`` and its state layout)
        and about 3 % of the tick's p50 latency (benchmarks/README.md).
        """
        arrays = self._arrays(q, qdot, human_force)
        reset_program, step_program = self._programs(*arrays)
        x0, meas0 = step_program.templates
        n, d = self.robot.n_joints, self.robot.task_dim
        compiled_reset, compiled_step = reset_program.compile().compiled, step_program.compile().compiled
        meas_shape, zero_force, new_tuple = meas0.shape, np.zeros(d), tuple.__new__

        def checked_reset(t0, a, b, f=None):
            t0, arrays = v.number("t0", t0), [np.asarray(x) for x in self._arrays(a, b, f)]
            self._check_start(*arrays)
            self.reference.check_start(t0, arrays[0], self.robot)
            return compiled_reset(np.array([t0]), *arrays)

        def step(x, a, b, f=None):
            if f is None:
                f = zero_force
            try:
                meas = np.concatenate([a, b, f], dtype=np.float64)
            except (TypeError, ValueError):
                meas = None
            if meas is None or meas.shape != meas_shape:
                # Off the fast path: find which argument is wrong.
                for field, value, size in (("q", a, n), ("qdot", b, n), ("human_force", f, d)):
                    self._tick_input(field, value, size)
            try:
                out = np.asarray(compiled_step(x, meas))
            except (TypeError, ValueError):
                raise ParameterError("x", x, f"the loop state vector of shape {x0.shape} from reset or step") from None
            # tuple.__new__ skips NamedTuple's Python-level __new__ (about 0.4 us a call).
            return new_tuple(Tick, (out[:n], out[n:-2], out[-2], int(out[-1])))

        return checked_reset, step

    def estimated_flops(self, q, qdot, human_force=None) -> float:
        """XLA's cost estimate of one compiled :meth:`compile` step, flops (see its Notes)."""
        return float(self._programs(*self._arrays(q, qdot, human_force))[1].cost()["flops"])

    def _arrays(self, q, qdot, human_force):
        """``(q, qdot, F_h)`` checked as :meth:`reset` checks them, as float64 JAX arrays."""
        n = self.robot.n_joints
        F_h = None if human_force is None else v.vector("human_force", human_force, self.robot.task_dim)
        return v.vector("q", q, n), v.vector("qdot", qdot, n), self._force(F_h)

    def _programs(self, q, qdot, F):
        """The flat ``(reset, step)`` programs for the measurement shapes of :meth:`_arrays`' ``(q, qdot, F)``.

        The loop is a constant of both (XLA folds its gains and limits into
        the tick: the latency budget is tens of microseconds), so they are
        shared by loops with equal values (:mod:`phrikit.simulation.programs`).
        """
        x0 = ravel_pytree(self.reset(0.0, q, qdot, F))[0]
        reset = programs.program("RealtimeLoop.reset", _flat_reset, (jnp.zeros(()), q, qdot, F), (self,))
        return reset, programs.program("RealtimeLoop.step", _flat_step, (x0, jnp.concatenate([q, qdot, F])), (self,))

    def unflatten(self, x, q, qdot) -> LoopState:
        """The :class:`LoopState` held in a flat vector from :meth:`compile`'s callables."""
        template = self.reset(0.0, q, qdot)
        return ravel_pytree(template)[1](jnp.asarray(x))


def _flat_reset(t0, q, qdot, F, loop: RealtimeLoop):
    return ravel_pytree(loop.reset(t0, q, qdot, F))[0]


def _flat_step(x, meas, loop: RealtimeLoop):
    """One tick on flat vectors: ``[q, qdot, F_h] -> (tau, x_next, margin, fault)``."""
    n = loop.robot.n_joints
    q, qdot, F = meas[:n], meas[n : 2 * n], meas[2 * n :]
    unravel = ravel_pytree(loop.reset(0.0, q, qdot, F))[1]
    tau, nxt, margin, fault = loop.step(unravel(x), q, qdot, F)
    return tau, ravel_pytree(nxt)[0], margin, fault
