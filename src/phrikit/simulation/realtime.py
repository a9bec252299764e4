"""One control period at a time, as a real-time loop next to an arm runs it.

:class:`RealtimeLoop` holds no state: ``reset`` builds the loop state from
the first measurement, ``step`` maps ``(state, q, qdot, F_h)`` to the actuator
torque and the next state. Between samples the measurement is held (zero-order
hold) and the controller and outer-loop states advance by one forward-Euler
step of the period ``dt``, the usual discrete implementation of a
continuous-time law; as ``dt -> 0`` it converges to the law :func:`simulate`
integrates with RK4.

A measurement or controller output that is not finite never reaches the
actuators: the tick *faults* (see :class:`Fault`). A faulted tick outputs the
safe torque (zero, or the last torque sent, by ``on_fault``), does not advance
the controller or outer-loop state, and the fault stays latched in the loop
state until the next ``reset``.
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
from phrikit.errors import ParameterError
from phrikit.interaction.admittance import ReferenceGenerator
from phrikit.robots.base import Robot
from phrikit.simulation.system import dual_loop, initial_states, interaction_torque

__all__ = ["Fault", "LoopState", "RealtimeLoop", "Tick"]


class Fault(IntEnum):
    """Why a :class:`RealtimeLoop` tick faulted; ``OK`` (0) when it did not.

    The first reason found is kept: the measurement is checked first (``q``,
    then ``qdot``, then ``F_h``), then the reference, then the controller's
    output. ``Fault(code).reason`` is the sentence to log or show.
    """

    OK = 0
    Q_NOT_FINITE = 1
    QDOT_NOT_FINITE = 2
    FORCE_NOT_FINITE = 3
    REFERENCE_MARGIN = 4
    CONTROL_NOT_FINITE = 5

    @property
    def reason(self) -> str:
        return _REASONS[self]


_REASONS = {
    Fault.OK: "no fault",
    Fault.Q_NOT_FINITE: "the measured joint angles q are NaN or inf",
    Fault.QDOT_NOT_FINITE: "the measured joint velocities qdot are NaN or inf",
    Fault.FORCE_NOT_FINITE: "the measured human force F_h is NaN or inf",
    Fault.REFERENCE_MARGIN: "the reference margin is <= 0 (an unreachable or singular reference)",
    Fault.CONTROL_NOT_FINITE: "the controller's torque or next state is NaN or inf",
}

ON_FAULT = ("zero", "hold")


class LoopState(NamedTuple):
    """The loop between two ticks.

    ``t`` (s), controller state, outer-loop (admittance) state, ``tau`` the
    torque sent at the last tick (N m; zero after ``reset``) and ``fault``, the
    latched :class:`Fault` code (int32; 0 until a tick faults, then kept until
    ``reset``).
    """

    t: jax.Array
    controller: object
    outer: object
    tau: jax.Array
    fault: jax.Array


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
    dt : float
        Control period, s (e.g. 1e-3 for 1 kHz).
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

    Notes
    -----
    A tick faults when the measurement ``q``, ``qdot`` or ``F_h`` is NaN or
    inf, when the reference margin is not > 0 (the simulator stops a run there
    with :class:`~phrikit.errors.ReferenceSingularityError`), or when the
    controller's torque or next state is NaN or inf. A faulted tick sends the
    safe torque, leaves the controller and outer-loop states as they were (so
    no NaN enters them; the clock ``t`` still advances) and latches the fault
    code in the state; every later tick sends the safe torque too, whatever it
    measures, until :meth:`reset` builds a new state. Shapes and types are
    checked in Python by :meth:`reset`, :meth:`compile` and the callables it
    returns, each with one :class:`~phrikit.errors.ParameterError` naming the
    argument; non-finite values are the fault logic's job, inside the
    compiled tick.
    """

    robot: Robot
    controller: Controller
    reference: ReferenceGenerator
    dt: jax.Array
    on_fault: str = eqx.field(static=True)

    def __init__(
        self,
        robot: Robot,
        controller: Controller,
        reference: ReferenceGenerator,
        dt: float = 1e-3,
        on_fault: str = "zero",
    ):
        if not isinstance(robot, Robot):
            raise ParameterError("robot", robot, "a phrikit Robot")
        if not isinstance(controller, Controller):
            raise ParameterError("controller", controller, "a phrikit Controller")
        if not isinstance(reference, ReferenceGenerator):
            raise ParameterError("reference", reference, "a phrikit ReferenceGenerator")
        reference.check(robot)
        self.robot, self.controller, self.reference = robot, controller, reference
        self.dt = v.scalar("dt", dt, positive=True)
        self.on_fault = v.choice("on_fault", on_fault, ON_FAULT)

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
        a loop is never started from a bad measurement.
        """
        n = self.robot.n_joints
        t0 = t0 if v.is_traced(t0) else v.number("t0", t0)
        q, qdot = v.vector("q", q, n), v.vector("qdot", qdot, n)
        if human_force is not None:
            human_force = v.vector("human_force", human_force, self.robot.task_dim)
        F_h = self._force(human_force)
        tau_f = interaction_torque(self.robot, q, F_h)
        ctrl, outer = initial_states(self.robot, self.controller, self.reference, t0, q, qdot, F_h, tau_f)
        return LoopState(
            jnp.asarray(t0, dtype=jnp.float64), ctrl, outer, jnp.zeros(n), jnp.asarray(Fault.OK, jnp.int32)
        )

    def step(self, state: LoopState, q, qdot, human_force=None) -> Tick:
        """:class:`Tick` ``(tau, next_state, margin, fault)`` for one period.

        ``q`` (rad), ``qdot`` (rad/s) and ``F_h`` (N) of the wrong shape or
        type raise a :class:`~phrikit.errors.ParameterError`; NaN or inf
        values fault the loop (see the class Notes), they never raise.
        """
        q, qdot = self._tick_input("q", q, self.robot.n_joints), self._tick_input("qdot", qdot, self.robot.n_joints)
        F_h = self._force(None if human_force is None else self._tick_input("human_force", human_force, None))
        c = dual_loop(
            self.robot, self.controller, self.reference, state.t, state.controller, state.outer, q, qdot, F_h,
            interaction_torque(self.robot, q, F_h),
        )
        dt = self.dt
        # The loop states as one vector: one select keeps or advances them all,
        # which XLA fuses with the packed output; per-leaf selects cost a kernel each.
        held, unravel = ravel_pytree((state.controller, state.outer))
        advanced = held + dt * ravel_pytree((c.d_controller, c.d_outer))[0]
        # One finiteness test per signal: a sum is non-finite iff an entry is
        # (short of overflow); lean, as the tick must stay under XLA's inline limit.
        checks = (
            (Fault.Q_NOT_FINITE, ~jnp.isfinite(jnp.sum(q))),
            (Fault.QDOT_NOT_FINITE, ~jnp.isfinite(jnp.sum(qdot))),
            (Fault.FORCE_NOT_FINITE, ~jnp.isfinite(jnp.sum(F_h))),
            (Fault.REFERENCE_MARGIN, ~(c.margin > 0)),
            (Fault.CONTROL_NOT_FINITE, ~jnp.isfinite(jnp.sum(c.tau) + jnp.sum(advanced))),
        )
        code = jnp.int32(Fault.OK)
        for reason, failed in reversed(checks):  # the first failed check names the fault
            code = jnp.where(failed, jnp.int32(reason), code)
        fault = jnp.where(state.fault != Fault.OK, state.fault, code)  # latched until reset
        # Computed once: XLA would otherwise redo the checks in every selected element.
        fault = materialize(fault)
        bad = fault != Fault.OK
        safe = state.tau if self.on_fault == "hold" else jnp.zeros_like(c.tau)
        tau = jnp.where(bad, safe, c.tau)
        ctrl, outer = unravel(jnp.where(bad, held, advanced))
        nxt = LoopState(state.t + dt, ctrl, outer, tau, fault)
        return Tick(tau, nxt, c.margin, fault)

    def _tick_input(self, field, value, n):
        """``value`` as a float64 vector of length ``n`` (task_dim when None); the shape test is all it costs."""
        n = self.robot.task_dim if n is None else n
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
        JAX's first use, which makes every CPU program run inline.
        """
        arrays = self._arrays(q, qdot, human_force)
        x0, meas0, reset, packed_step = self._packed(*arrays)
        n, d = self.robot.n_joints, self.robot.task_dim
        compiled_reset = jax.jit(reset).lower(0.0, *arrays).compile()
        compiled_step = jax.jit(packed_step).lower(x0, meas0).compile()
        meas_shape, zero_force, new_tuple = meas0.shape, np.zeros(d), tuple.__new__

        def checked_reset(t0, a, b, f=None):
            return compiled_reset(v.number("t0", t0), *(np.asarray(x) for x in self._arrays(a, b, f)))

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
                    try:
                        arr = np.asarray(value, dtype=np.float64)
                    except (TypeError, ValueError):
                        raise ParameterError(field, value, f"a real vector of length {size}") from None
                    if arr.shape != (size,):
                        raise ParameterError(field, value, f"a real vector of length {size} (got shape {arr.shape})")
            try:
                out = np.asarray(compiled_step(x, meas))
            except (TypeError, ValueError):
                raise ParameterError("x", x, f"the loop state vector of shape {x0.shape} from reset or step") from None
            # tuple.__new__ skips NamedTuple's Python-level __new__ (about 0.4 us a call).
            return new_tuple(Tick, (out[:n], out[n:-2], out[-2], int(out[-1])))

        return checked_reset, step

    def estimated_flops(self, q, qdot, human_force=None) -> float:
        """XLA's cost estimate of one compiled :meth:`compile` step, flops (see its Notes)."""
        x0, meas0, _, packed_step = self._packed(*self._arrays(q, qdot, human_force))
        cost = jax.jit(packed_step).lower(x0, meas0).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, list | tuple) else cost
        return float(cost["flops"])

    def _arrays(self, q, qdot, human_force):
        """``(q, qdot, F_h)`` checked as :meth:`reset` checks them, as float64 JAX arrays."""
        n = self.robot.n_joints
        F_h = None if human_force is None else v.vector("human_force", human_force, self.robot.task_dim)
        return v.vector("q", q, n), v.vector("qdot", qdot, n), self._force(F_h)

    def _packed(self, q, qdot, F):
        """``(x0, measurement template, reset, packed_step)`` on the flat state vector, from :meth:`_arrays`."""
        _, unravel = ravel_pytree(self.reset(0.0, q, qdot, F))
        n = self.robot.n_joints

        def reset(t0, a, b, f):
            return ravel_pytree(self.reset(t0, a, b, f))[0]

        def packed_step(x, meas):
            tau, nxt, margin, fault = self.step(unravel(x), meas[:n], meas[n : 2 * n], meas[2 * n :])
            return jnp.concatenate([tau, ravel_pytree(nxt)[0], margin[None], fault[None].astype(jnp.float64)])

        return reset(0.0, q, qdot, F), jnp.concatenate([q, qdot, F]), reset, packed_step

    def unflatten(self, x, q, qdot) -> LoopState:
        """The :class:`LoopState` held in a flat vector from :meth:`compile`'s callables."""
        template = self.reset(0.0, q, qdot)
        return ravel_pytree(template)[1](jnp.asarray(x))
