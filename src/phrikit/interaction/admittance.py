"""The outer loop: reference generators, with or without admittance.

Cartesian admittance, docs/model.md section 3 (the paper's (1) with its sign fixed):

    Md (xddot_r - xddot_d) + Cd (xdot_r - xdot_d) + Gd (x_r - x_d) = F_h - F_d

integrated as the deviation ``dx = x_r - x_d`` and its rate, so the reference
returns exactly to ``x_d`` when the push ends. Joint references follow from
closed-form inverse kinematics on the elbow branch of the initial
configuration and from docs/model.md eq. (4):

    qdot_r  = J^+(q_r) xdot_r
    qddot_r = J^+(q_r) (xddot_r - Jdot(q_r, qdot_r) qdot_r)

Positions come from inverse kinematics, not from integrating ``qdot_r``, so
``Psi(q_r) = x_r`` holds to rounding and cannot drift. An arm without a
closed form (``robot.closed_form_ik`` False) integrates ``q_r`` instead, by
closed-loop differential inverse kinematics
(:class:`~phrikit.interaction.diffik.DifferentialIK`). The joint-space
variant applies the same law to ``q`` with the human's joint torque
``J(q)^T F_h``. The inner loop never sees ``Md, Cd, Gd``.
"""

from __future__ import annotations

import abc
import functools
import inspect
from collections.abc import Sequence
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.diffik import DifferentialIK
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext
from phrikit.robots.base import Robot
from phrikit.trajectories.signals import Signal

__all__ = [
    "CartesianAdmittance",
    "JointAdmittance",
    "JointReference",
    "Reference",
    "ReferenceGenerator",
    "takes_measured",
]


class Reference(NamedTuple):
    """What the outer loop hands the inner loop at one instant (rad, rad/s, rad/s^2, m).

    ``signals`` is what the outer loop records besides the reference: a dict of
    arrays from its :class:`~phrikit.interaction.shaping.ReferenceShaper` chain (the
    active mode, a constraint's factor, ...), None where it records nothing.
    """

    q_r: jax.Array
    qdot_r: jax.Array
    qddot_r: jax.Array
    q_d: jax.Array
    x_r: jax.Array
    x_d: jax.Array
    signals: dict | None = None


class ReferenceGenerator(eqx.Module):
    """Interface of an outer loop with explicit state.

    ``init`` builds the state from the initial configuration;
    ``__call__`` returns ``(reference, state_derivative, margin)`` where
    ``margin <= 0`` flags an unreachable or singular reference.

    ``cartesian_from_joints`` is True for a generator whose ``x_r`` and
    ``x_d`` are ``robot.forward_kinematics`` of ``q_r`` and ``q_d``: the
    simulator then computes them after the loop from the recorded joint
    references, for all samples at once, instead of at every step.
    """

    cartesian_from_joints: ClassVar[bool] = False

    @abc.abstractmethod
    def init(self, t0, q0, robot: Robot):
        """Outer-loop state at ``t0`` for the arm starting at ``q0``."""

    @abc.abstractmethod
    def __call__(self, t, state, robot: Robot, human_force):
        """Reference at ``t`` given the measured human force ``human_force`` (N).

        A generator may also take the keyword ``measured=(q, qdot)``, the measured joint state
        (rad, rad/s; default None where a caller has none): the loop passes it to a generator
        whose ``__call__`` names it (:func:`takes_measured`), and calls the others as above.
        """

    def check(self, robot: Robot) -> None:
        """Raise :class:`ParameterError` if this generator does not fit ``robot``."""

    def check_start(self, t0: float, q0, robot: Robot) -> None:
        """Raise :class:`ParameterError` if a run cannot start at ``t0`` (s) from ``q0`` (rad); concrete values.

        Default: any start is fine (the reference's own margin is checked by the run).
        """

    def decide(self, t, state, robot: Robot, human_force):
        """The latched values of the state at a decision instant (:mod:`phrikit.interaction.latch`).

        None (the default) for a generator without a latch; the loop then runs exactly as before.
        """
        return None

    def latch(self, state, decision):
        """``state`` with the values :meth:`decide` returned put in (default: ``state``)."""
        return state


class JointReference(ReferenceGenerator):
    """No admittance: ``q_r = q_d`` (docs/model.md section 7, test 1).

    Parameters
    ----------
    trajectory : Signal
        Desired joint trajectory ``q_d(t)``, rad.
    """

    trajectory: Signal
    cartesian_from_joints: ClassVar[bool] = True

    def __check_init__(self):
        if not isinstance(self.trajectory, Signal):
            raise ParameterError("trajectory", self.trajectory, "a phrikit Signal")

    def check(self, robot):
        _check_dim("trajectory", self.trajectory, robot.n_joints)

    def init(self, t0, q0, robot):
        return ()

    def __call__(self, t, state, robot, human_force):
        q_d, qd_d, qdd_d = self.trajectory.derivatives(t)
        x_d = robot.forward_kinematics(q_d)
        return Reference(q_d, qd_d, qdd_d, q_d, x_d, x_d), (), jnp.ones(())


class JointAdmittance(ReferenceGenerator):
    """Joint-space admittance, the paper's (1) read literally.

    ``Md (qddot_r - qddot_d) + Cd (qdot_r - qdot_d) + Gd (q_r - q_d) = J(q)^T F_h - tau_d``

    Parameters
    ----------
    trajectory : Signal
        Desired joint trajectory ``q_d(t)``, rad.
    Md, Cd, Gd : array_like
        Virtual inertia (kg m^2), damping (N m s/rad) and stiffness (N m/rad);
        scalar, diagonal or full matrix. ``Md`` positive definite, ``Cd`` and
        ``Gd`` positive semidefinite.
    desired_torque : array_like
        ``tau_d``, N m (default 0).
    """

    trajectory: Signal
    Md: jax.Array
    Cd: jax.Array
    Gd: jax.Array
    desired_torque: jax.Array
    Md_inv: jax.Array
    cartesian_from_joints: ClassVar[bool] = True
    PARAMETERS: ClassVar = (
        Parameter("Md", "kg m^2", description="diagonal virtual inertia", kind="per_joint", gt=0),
        Parameter("Cd", "N m s/rad", description="diagonal virtual damping", kind="per_joint", ge=0),
        Parameter("Gd", "N m/rad", description="diagonal virtual stiffness", kind="per_joint", ge=0),
    )

    def __init__(self, trajectory: Signal, Md, Cd, Gd, desired_torque=0.0):
        if not isinstance(trajectory, Signal):
            raise ParameterError("trajectory", trajectory, "a phrikit Signal")
        n = trajectory.dim
        self.trajectory = trajectory
        self.Md = v.spd_matrix("Md", Md, n)
        self.Cd = v.spd_matrix("Cd", Cd, n, semidefinite=True)
        self.Gd = v.spd_matrix("Gd", Gd, n, semidefinite=True)
        self.desired_torque = v.vector("desired_torque", desired_torque, n)
        # Kept beside Md so the hot loop multiplies instead of solving.
        self.Md_inv = _inverse(self.Md)

    def check(self, robot):
        _check_dim("trajectory", self.trajectory, robot.n_joints)

    def init(self, t0, q0, robot):
        n = robot.n_joints
        return (jnp.zeros(n), jnp.zeros(n))

    def __call__(self, t, state, robot, human_force):
        dq, dqdot = state
        q_d, qd_d, qdd_d = self.trajectory.derivatives(t)
        q_r = q_d + dq
        tau_h = robot.jacobian(q_r).T @ human_force
        dqddot = self.Md_inv @ (tau_h - self.desired_torque - self.Cd @ dqdot - self.Gd @ dq)
        ref = Reference(
            q_r, qd_d + dqdot, qdd_d + dqddot, q_d, robot.forward_kinematics(q_r),
            robot.forward_kinematics(q_d),
        )
        return ref, (dqdot, dqddot), jnp.ones(())


class CartesianAdmittance(ReferenceGenerator):
    """Cartesian admittance plus inverse kinematics (docs/model.md eqs. (1) and (4)).

    Parameters
    ----------
    path : Signal
        Desired end-effector path ``x_d(t)``, m.
    Md, Cd, Gd : array_like
        Virtual mass (kg), damping (N s/m) and stiffness (N/m); scalar,
        diagonal or full matrix (paper: ``diag(10, 10), diag(10, 10), diag(1, 1)``).
    desired_force : array_like
        ``F_d``, N (default 0: free guidance).
    ik : DifferentialIK, optional
        Joint references by differential inverse kinematics with these settings.
        None (default): the robot's closed-form inverse kinematics where it has one
        (``robot.closed_form_ik``, the two-link arm), ``DifferentialIK()`` otherwise.
    shapers : sequence of ReferenceShaper, optional
        Stages applied in order to the reference acceleration ``xddot_r`` between
        the admittance law and the inverse kinematics (cooperation modes, the safety
        layer: :mod:`phrikit.interaction.shaping`). Default none: the law as above.

    Notes
    -----
    Initial state: ``x_r(0) = x_d(0)``, ``xdot_r(0) = xdot_d(0)`` (docs/model.md section 8;
    the paper's path starts at rest so this is its ``xdot_r(0) = 0``).

    Closed form: the elbow branch is the one of ``q(0)``; ``q_d`` is the inverse
    kinematics of ``x_d``.

    Differential IK: the state adds ``q_r`` and ``q_d``, integrated by the same law, ``q_r``
    onto ``x_r`` and ``q_d`` onto ``x_d`` (so ``q_d = q_r`` exactly without a human force, and
    ``q_r - q_d`` is the yield in joint space, as in the closed form; ``q_d`` costs one more
    law evaluation, without derivative). ``q_r(0) = q_d(0)`` is ``q0`` corrected onto
    ``x_d(0)`` by :attr:`DifferentialIK.iterations` damped Newton steps (exactly ``q0``
    where ``FK(q0) = x_d(0)``), so ``FK(q_r(0)) = x_r(0)`` as in the closed form; a residual
    left there is pulled in at the rate ``K`` and counts against the margin (``q_r``'s
    only). The admittance stays 3-D in position also for a pose task.
    """

    path: Signal
    Md: jax.Array
    Cd: jax.Array
    Gd: jax.Array
    desired_force: jax.Array
    Md_inv: jax.Array
    ik: DifferentialIK | None
    shapers: tuple[ReferenceShaper, ...]
    # ui_min of Md: with Cd <= ui_max the 1 kHz explicit step of the admittance stays stable (dt Cd / Md < 2).
    PARAMETERS: ClassVar = (
        Parameter("Md", "kg", description="diagonal virtual mass", kind="per_axis", gt=0, ui_min=0.1, ui_max=100),
        Parameter("Cd", "N s/m", description="diagonal virtual damping", kind="per_axis", ge=0, ui_max=100),
        Parameter("Gd", "N/m", description="diagonal virtual stiffness", kind="per_axis", ge=0, ui_max=1000),
    )

    def __init__(
        self, path: Signal, Md, Cd, Gd, desired_force=0.0, ik: DifferentialIK | None = None,
        shapers: Sequence[ReferenceShaper] = (),
    ):
        if not isinstance(path, Signal):
            raise ParameterError("path", path, "a phrikit Signal")
        if ik is not None and not isinstance(ik, DifferentialIK):
            raise ParameterError("ik", ik, "None or a DifferentialIK")
        if isinstance(shapers, ReferenceShaper) or not isinstance(shapers, Sequence):
            raise ParameterError("shapers", shapers, "a sequence of ReferenceShaper (e.g. a list)")
        for i, s in enumerate(shapers):
            if not isinstance(s, ReferenceShaper):
                raise ParameterError(f"shapers[{i}]", s, "a ReferenceShaper")
        self.shapers = tuple(shapers)
        m = path.dim
        self.path = path
        self.Md = v.spd_matrix("Md", Md, m)
        self.Cd = v.spd_matrix("Cd", Cd, m, semidefinite=True)
        self.Gd = v.spd_matrix("Gd", Gd, m, semidefinite=True)
        self.desired_force = v.vector("desired_force", desired_force, m)
        self.Md_inv = _inverse(self.Md)
        self.ik = ik

    def differential_ik(self, robot: Robot) -> DifferentialIK | None:
        """The differential IK used with ``robot``; None where its closed form is used."""
        if self.ik is not None:
            return self.ik
        return None if robot.closed_form_ik else DifferentialIK()

    def check(self, robot):
        _check_dim("path", self.path, robot.task_dim)
        ik = self.differential_ik(robot)
        if ik is not None:
            ik.check(robot)
        for s in self.shapers:
            s.check(robot, self)

    def check_start(self, t0, q0, robot):
        # The reference starts on the path, x_r(t0) = x_d(t0) (the deviation state starts at zero).
        x_r0 = np.asarray(self.path.value(t0), dtype=float)
        for s in self.shapers:
            s.check_start(t0, x_r0, robot, self)

    def init(self, t0, q0, robot):
        m = robot.task_dim
        ik = self.differential_ik(robot)
        if ik is None:
            state = (jnp.zeros(m), jnp.zeros(m), robot.branch_of(q0))
        else:
            q_r, posture, R_target = ik.init(self.path.value(t0), q0, robot)
            state = (jnp.zeros(m), jnp.zeros(m), q_r, q_r, (posture, R_target))
        if not self.shapers:
            return state
        return (*state, tuple(s.init(t0, robot, self) for s in self.shapers))

    def decide(self, t, state, robot, human_force):
        """Each shaper's :meth:`~phrikit.interaction.shaping.ReferenceShaper.decide`; None where none latches."""
        if not self.shapers:
            return None
        x_d, xd_d, xdd_d = self.path.derivatives(t)
        # The closed form's third state is the elbow branch, differential IK's is q_r itself.
        ik = self.differential_ik(robot)
        q_r = state[2] if ik is not None else robot.inverse_kinematics(x_d + state[0], state[2])[0]
        ctx = self._context(t, state, robot, human_force, x_d, xd_d, xdd_d, q_r)
        decision = tuple(shaper.decide(ctx, s) for shaper, s in zip(self.shapers, state[-1], strict=True))
        return None if all(d is None for d in decision) else decision

    def latch(self, state, decision):
        if decision is None:
            return state
        shaped = tuple(
            s if d is None else shaper.latch(s, d)
            for shaper, s, d in zip(self.shapers, state[-1], decision, strict=True)
        )
        return (*state[:-1], shaped)

    def __call__(self, t, state, robot, human_force, measured=None):
        """The reference at ``t``; ``measured = (q, qdot)`` (rad, rad/s) is handed to the shapers
        (:attr:`~phrikit.interaction.shaping.ShapingContext.q`), None where the caller has none."""
        ik = self.differential_ik(robot)
        if ik is not None:
            return self._differential(ik, t, state, robot, human_force, measured)
        dx, dxdot, branch = state[:3]
        x_d, xd_d, xdd_d = self.path.derivatives(t)
        x_r, xd_r = x_d + dx, xd_d + dxdot
        q_r, margin = robot.inverse_kinematics(x_r, branch)
        dxddot, d_shapers, signals = self._acceleration(
            t, state, robot, human_force, x_d, xd_d, xdd_d, q_r, measured
        )
        xdd_r = xdd_d + dxddot
        qd_r = robot.solve_jacobian(q_r, xd_r)
        qdd_r = robot.solve_jacobian(q_r, xdd_r - robot.jacobian_dot(q_r, qd_r) @ qd_r)
        q_d, _ = robot.inverse_kinematics(x_d, branch)
        ref = Reference(q_r, qd_r, qdd_r, q_d, x_r, x_d, signals)
        return ref, (dxdot, dxddot, jnp.zeros_like(branch), *d_shapers), margin

    def _differential(self, ik: DifferentialIK, t, state, robot, human_force, measured):
        dx, dxdot, q_r, q_d, held = state[:5]
        x_d, xd_d, xdd_d = self.path.derivatives(t)
        dxddot, d_shapers, signals = self._acceleration(
            t, state, robot, human_force, x_d, xd_d, xdd_d, q_r, measured
        )
        x_r, xd_r, xdd_r = x_d + dx, xd_d + dxdot, xdd_d + dxddot
        qd_r, qdd_r, margin = ik.rates(q_r, x_r, xd_r, xdd_r, held, robot)
        qd_d = ik.velocity(q_d, x_d, xd_d, held, robot)
        ref = Reference(q_r, qd_r, qdd_r, q_d, x_r, x_d, signals)
        return ref, (dxdot, dxddot, qd_r, qd_d, jax.tree.map(jnp.zeros_like, held), *d_shapers), margin

    def law(self, human_force, dx, dxdot):
        """The admittance (1) solved for the deviation's acceleration ``dxddot`` (m/s^2) from the
        deviation ``dx = x_r - x_d`` (m), its rate (m/s) and the human force (N)."""
        return self.Md_inv @ (human_force - self.desired_force - self.Cd @ dxdot - self.Gd @ dx)

    def _context(self, t, state, robot, human_force, x_d, xd_d, xdd_d, q_r, measured=None) -> ShapingContext:
        """What the shapers see at ``t``: the reference before this instant's acceleration."""
        dx, dxdot = state[0], state[1]
        q, qdot = (None, None) if measured is None else measured
        xdot = None if measured is None else robot.jacobian(q) @ qdot
        return ShapingContext(
            t, x_d, xd_d, xdd_d, x_d + dx, xd_d + dxdot, dx, dxdot, human_force, q_r, robot, self, q, qdot, xdot
        )

    def _acceleration(self, t, state, robot, human_force, x_d, xd_d, xdd_d, q_r, measured):
        """``(dxddot, (d shaper states,) or (), signals or None)``: the law (1), then the shapers in order."""
        dxddot = self.law(human_force, state[0], state[1])
        if not self.shapers:
            return dxddot, (), None
        ctx = self._context(t, state, robot, human_force, x_d, xd_d, xdd_d, q_r, measured)
        xdd_r, d_states, signals = xdd_d + dxddot, [], {}
        for shaper, s in zip(self.shapers, state[-1], strict=True):
            xdd_r, d_s, recorded = shaper(ctx, s, xdd_r)
            d_states.append(d_s)
            signals.update(recorded)
        return xdd_r - xdd_d, (tuple(d_states),), signals


@functools.cache
def _names_measured(cls: type) -> bool:
    return "measured" in inspect.signature(cls.__call__).parameters


def takes_measured(generator: ReferenceGenerator) -> bool:
    """True where ``generator.__call__`` takes the ``measured=(q, qdot)`` keyword (cached per class)."""
    return _names_measured(type(generator))


def _inverse(M):
    """``M^-1``, in NumPy when ``M`` is concrete: an eager ``jnp.linalg.inv`` compiles a program
    (about 0.5 s) in every process that builds an admittance."""
    return jnp.linalg.inv(M) if v.is_traced(M) else jnp.asarray(np.linalg.inv(M))


def _check_dim(field: str, signal: Signal, n: int) -> None:
    if signal.dim != n:
        raise ParameterError(field, f"<{type(signal).__name__} of dim {signal.dim}>", f"dimension {n}")

