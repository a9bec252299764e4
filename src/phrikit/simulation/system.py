"""The closed loop as one ODE: plant, inner loop and outer loop together.

State ``X = (q, qdot, controller_state, outer_state, operator_state)``. One
right-hand-side evaluation at time ``t`` (docs/model.md section 1, Fig. 2 of the paper):

0. the human force: a scripted ``F_h(t)``, or a simulated operator's
   ``F_h(t, operator_state, FK(q), J(q) qdot)`` (docs/model.md section 11);
1. outer loop: ``x_r, q_r, qdot_r, qddot_r`` from the admittance state and
   the measured human force ``F_h(t)``;
2. interaction torque ``tau_f = J(q)^T F_r = -J(q)^T F_h`` (docs/model.md eq. (3));
3. inner loop: ``U`` from ``(q, qdot, tau_f)`` and the reference, no
   acceleration; the actuators apply ``tau = U + tau_f``;
4. plant (3): ``M qddot + C qdot + G + f_d = tau - tau_f``.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit._xla import materialize
from phrikit.controllers.base import ControlInfo, Controller, Measurement
from phrikit.interaction.admittance import Reference, ReferenceGenerator, takes_measured
from phrikit.interaction.forces import Interaction
from phrikit.robots.base import Robot


class SimState(NamedTuple):
    """Everything integrated together by RK4."""

    q: jax.Array
    qdot: jax.Array
    controller: object
    outer: object
    operator: object = ()  # a simulated operator's state; () without one, so nothing else changes


class PackedSignals(eqx.Module):
    """The outer loop's recorded signals (a dict of float arrays) as one vector.

    In the compiled loop every recorded leaf costs a store and a select per step; a
    safety layer's eight scalars cost about as much as its arithmetic, and as one vector
    they cost one. :meth:`split` gives the dict back, for any leading (time, run) axes.
    """

    flat: jax.Array  # (..., K)
    names: tuple[str, ...] = eqx.field(static=True)
    shapes: tuple[tuple[int, ...], ...] = eqx.field(static=True)

    @classmethod
    def pack(cls, signals: dict | None) -> PackedSignals | None:
        if not signals:
            return None
        names = tuple(signals)
        values = [jnp.asarray(signals[k], dtype=jnp.float64) for k in names]
        return cls(jnp.concatenate([x.reshape(-1) for x in values]), names, tuple(x.shape for x in values))

    def split(self, flat) -> dict:
        """``flat`` (..., K) (this one's ``flat``, or a NumPy copy of it) as ``{name: (..., *shape)}``."""
        out, start = {}, 0
        for name, shape in zip(self.names, self.shapes, strict=True):
            size = int(np.prod(shape, dtype=int))
            out[name] = flat[..., start:start + size].reshape(*flat.shape[:-1], *shape)
            start += size
        return out


class Sample(NamedTuple):
    """The signals recorded at one instant (SI units: rad, rad/s, m, N m, N)."""

    q: jax.Array
    qdot: jax.Array
    q_r: jax.Array
    qdot_r: jax.Array
    qddot_r: jax.Array
    q_d: jax.Array
    x: jax.Array
    x_r: jax.Array
    x_d: jax.Array
    U: jax.Array
    tau: jax.Array
    F_h: jax.Array
    W_hat_norm: jax.Array
    beta: jax.Array
    outer: PackedSignals | None = None  # the outer loop's recorded signals (Reference.signals), None for none


class Control(NamedTuple):
    """The dual loop at one instant: what the actuators get and what the loop states do."""

    tau: jax.Array
    U: jax.Array
    tau_f: jax.Array
    reference: Reference
    d_controller: object
    d_outer: object
    margin: jax.Array
    info: ControlInfo
    switching: object  # the controller's switching value used here (None: it has none)
    decision: object = None  # the outer loop's latched values used here (None: it has no latch)


class Held(NamedTuple):
    """What a step's first stage decides and its other stages reuse (:meth:`ClosedLoop.evaluate`).

    ``switching`` is the controller's switching value, ``decision`` the outer
    loop's latch (:meth:`~phrikit.interaction.admittance.ReferenceGenerator.decide`);
    either is None where there is none. After the step the decision is written
    into the state (:meth:`ClosedLoop.latch`), so a latch changes exactly at a
    step's start.
    """

    switching: object
    decision: object = None


def plant_rate(robot: Robot, q, qdot, tau, tau_f, f_d):
    """The plant (3) as a first-order system: ``d[q, qdot]/dt`` (rad/s, rad/s^2), the one plant equation.

    ``M(q) qddot + C(q, qdot) qdot + G(q) + f_d = tau - tau_f + tau_fr(qdot)`` (docs/model.md
    eq. (3)): ``tau`` the actuator torque, ``tau_f = -J^T F_h`` the interaction
    torque, ``f_d`` the joint disturbance, ``tau_fr`` the joints' dry friction
    (:meth:`~phrikit.robots.Robot.joint_friction`: 0 unless the arm's file has
    it; the plant's only, the controllers do not model it), all N m. Every
    stepper's plant (the continuous loop, the digital loop's sub-steps, the sandbox) is this.
    """
    return jnp.concatenate([qdot, robot.forward_dynamics(q, qdot, tau - tau_f - f_d + robot.joint_friction(qdot))])


def interaction_torque(robot: Robot, q, F_h):
    """``tau_f = J(q)^T F_r = -J(q)^T F_h``, N m (docs/model.md eq. (3))."""
    return -robot.jacobian(q).T @ F_h


def initial_states(robot: Robot, controller: Controller, reference: ReferenceGenerator, t0, q0, qdot0, F_h, tau_f):
    """``(controller_state, outer_state)`` at ``t0`` from the first measurement."""
    outer = reference.init(t0, q0, robot)
    outer = reference.latch(outer, reference.decide(t0, outer, robot, F_h))
    ref, _, _ = _outer_loop(reference, t0, outer, robot, F_h, q0, qdot0)
    return controller.init(t0, Measurement(q0, qdot0, tau_f), ref), outer


def _outer_loop(reference: ReferenceGenerator, t, state, robot: Robot, F_h, q, qdot):
    """``reference(t, state, robot, F_h)``, with ``measured=(q, qdot)`` (rad, rad/s) where it takes that keyword.

    A generator written before the keyword existed keeps its four-argument call.
    """
    if takes_measured(reference):
        return reference(t, state, robot, F_h, measured=(q, qdot))
    return reference(t, state, robot, F_h)


def dual_loop(
    robot: Robot, controller: Controller, reference: ReferenceGenerator, t, ctrl_state, outer_state, q, qdot, F_h,
    tau_f, held=None, use_held=True, held_decision=None,
) -> Control:
    """Outer loop, then inner loop, at time ``t``; the actuators apply ``tau = U + tau_f``.

    Shared by the simulator (:meth:`ClosedLoop.rhs`) and the sampled-data
    :class:`~phrikit.simulation.realtime.RealtimeLoop`, so both run the same law.
    ``held`` is a value of the controller's :meth:`~phrikit.controllers.Controller.switching`
    to use instead of evaluating it now, where ``use_held`` (a bool, may be traced) is true;
    ``held_decision`` likewise for the outer loop's latch
    (:meth:`~phrikit.interaction.admittance.ReferenceGenerator.decide`), which the outer
    loop then sees in its state. Writing the decision into the state after a step or
    tick is the caller's (``Control.decision``).
    """
    decision = reference.decide(t, outer_state, robot, F_h)
    if decision is not None:
        if held_decision is not None:
            decision = jax.tree.map(lambda h, now: jnp.where(use_held, h, now), held_decision, decision)
        outer_state = reference.latch(outer_state, decision)
    # Computed once each: the controller's many outputs would otherwise each recompute them.
    ref, d_outer, margin = _outer_loop(reference, t, outer_state, robot, F_h, q, qdot)
    # The joint references only: the Cartesian ones are for the record, and a
    # stored value that nothing reads would still be computed.
    q_r, qdot_r, qddot_r, q_d = materialize((ref.q_r, ref.qdot_r, ref.qddot_r, ref.q_d))
    ref = ref._replace(q_r=q_r, qdot_r=qdot_r, qddot_r=qddot_r, q_d=q_d)
    meas = Measurement(q, qdot, tau_f)
    switching = controller.switching(t, ctrl_state, meas, ref)
    if switching is None:
        U, d_ctrl, info = controller(t, ctrl_state, meas, ref)
    else:
        if held is not None:
            switching = jax.tree.map(lambda h, now: jnp.where(use_held, h, now), held, switching)
        U, d_ctrl, info = controller(t, ctrl_state, meas, ref, switching=switching)
    U = materialize(U)
    return Control(U + tau_f, U, tau_f, ref, d_ctrl, d_outer, margin, info, switching, decision)


class ClosedLoop(eqx.Module):
    """Robot + controller + reference generator + interaction, as one pytree."""

    robot: Robot
    controller: Controller
    reference: ReferenceGenerator
    interaction: Interaction

    def init(self, t0, q0, qdot0) -> SimState:
        operator = self.interaction.operator
        if operator is None:
            F_h, op = self.interaction.force(t0, self.robot.task_dim), ()
        else:
            x, xdot = self.end_effector(q0, qdot0)
            op = operator.init(t0, x, xdot)
            F_h = operator.force(t0, op, x, xdot)
        ctrl, outer = initial_states(
            self.robot, self.controller, self.reference, t0, q0, qdot0, F_h, self.interaction_torque(q0, F_h)
        )
        return SimState(q0, qdot0, ctrl, outer, op)

    def end_effector(self, q, qdot):
        """``(FK(q), J(q) qdot)``: m, m/s."""
        return self.robot.forward_kinematics(q), self.robot.jacobian(q) @ qdot

    def human_force(self, t, X: SimState):
        """``(F_h, d operator_state / dt)`` at ``t``: scripted, or out of the operator's coupled state."""
        operator = self.interaction.operator
        if operator is None:
            return self.interaction.force(t, self.robot.task_dim), ()
        x, xdot = self.end_effector(X.q, X.qdot)
        F_h = operator.force(t, X.operator, x, xdot)
        return F_h, operator.derivative(t, X.operator, x, xdot, F_h)

    def interaction_torque(self, q, F_h):
        """:func:`interaction_torque`, exactly 0 when the interaction has no human force."""
        if not self.interaction.has_force:
            # Known zero at trace time: skip the Jacobian instead of multiplying it by 0.
            return jnp.zeros(self.robot.n_joints)
        return interaction_torque(self.robot, q, F_h)

    def rhs(self, t, X: SimState, switching=None):
        """``(dX/dt, sample, margin)`` at time ``t``; ``margin <= 0`` flags a bad reference.

        ``switching``: a held value of the controller's switching term (None:
        evaluated at ``(t, X)``). The sample's ``x`` is None: it is
        ``forward_kinematics(q)``, which :func:`phrikit.simulation.harness.run`
        computes for every sample at once.
        """
        return self.evaluate(t, X, None if switching is None else Held(switching))[:3]

    def latch(self, X: SimState, held: Held) -> SimState:
        """``X`` with the outer loop's decision ``held.decision`` written in (``X`` where there is none)."""
        if held.decision is None:
            return X
        return X._replace(outer=self.reference.latch(X.outer, held.decision))

    def evaluate(self, t, X: SimState, held=None, use_held=True):
        """:meth:`rhs` and the held values it used: ``(dX/dt, sample, margin, Held(switching, decision))``.

        The integrator evaluates the switching term (and the outer loop's
        latch) at a step's first stage and hands it back as ``held``
        (:class:`Held`) to the others; ``use_held`` (may be traced) selects
        between it and the value at ``(t, X)``.
        """
        switching, decision = (None, None) if held is None else held
        robot = self.robot
        F_h, d_operator = self.human_force(t, X)
        c = dual_loop(
            robot, self.controller, self.reference, t, X.controller, X.outer, X.q, X.qdot, F_h,
            self.interaction_torque(X.q, F_h), switching, use_held, decision,
        )
        f_d = self.interaction.joint_disturbance(t, robot.n_joints)
        qddot = plant_rate(robot, X.q, X.qdot, c.tau, c.tau_f, f_d)[robot.n_joints:]
        ref = c.reference
        sample = Sample(
            X.q, X.qdot, ref.q_r, ref.qdot_r, ref.qddot_r, ref.q_d,
            None, ref.x_r, ref.x_d, c.U, c.tau, F_h,
            c.info.W_hat_norm, c.info.beta, PackedSignals.pack(ref.signals),
        )
        return (
            SimState(X.qdot, qddot, c.d_controller, c.d_outer, d_operator), sample, c.margin,
            Held(c.switching, c.decision),
        )
