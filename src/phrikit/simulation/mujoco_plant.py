"""MuJoCo as the plant of the digital loop: the arm's physics stepped by MuJoCo's C library.

``phrikit.simulate(robot, controller, reference, ..., digital=DigitalLoop(...),
plant=MujocoPlant(path, environment=ContactPlane(...)))`` runs the same
digital loop as the JAX plant (:mod:`phrikit.digital.core`), period by
period, with one difference: the plant. The controller side is
:meth:`phrikit.digital.Firmware.step`, the code that
:class:`~phrikit.simulation.realtime.RealtimeLoop` runs beside a real arm, and
the simulation side (encoder, force-sensor noise, sensing and actuation
delays, jitter, packet loss) is :meth:`phrikit.digital.core.DigitalSystem.period`
itself, with its plant integration left out; then MuJoCo integrates the arm
over the period's true length with its RK4 integrator, ``T_s / dt`` steps of
``dt`` under the held torque. So every effect of the digital loop applies
exactly as on the JAX plant, and the result is the same
:class:`~phrikit.digital.DigitalResult` with the same signals (its metrics and
plots work unchanged).

Why a ``plant=`` argument of :func:`phrikit.simulate`, and not a separate
function or a field of :class:`~phrikit.digital.DigitalLoop`: the plant is
neither the controller nor its loop (a study compares the same
``DigitalLoop`` on both plants, and the firmware beside a real arm never sees
it), and a user who has a digital run adds one argument to the call they
already have. ``robot`` stays what the controller knows (kinematics for
``J^T F``, the model SMC uses); the plant's dynamics are the MJCF file's.

What MuJoCo adds: the file's joint limits act (MuJoCo's limit constraints),
an optional environment, planes the end-effector touches through a
contact sphere (:class:`ContactPlane`), and the rest of a scene file: a free
object or another subtree that ``from_mjcf`` left out of the arm
(``Arm.left_out``) stays in MuJoCo's world, at the file's pose, where it
falls, rests and is pushed by the arm as MuJoCo's physics says. In free
space and away from the limits the two plants integrate the same equations
with the same RK4, and agree to rounding (tests/test_mujoco_plant.py: 1e-9
over 10 s).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from phrikit import _validation as v
from phrikit.digital import core
from phrikit.errors import ParameterError
from phrikit.simulation import checks, harness, programs
from phrikit.simulation.programs import FlatProgram
from phrikit.simulation.result import CHANNELS, DigitalResult, outer_series

__all__ = ["ContactPlane", "MujocoPlant", "simulate_mujoco"]

#: The contacts' constant impedance (MuJoCo's ``solimp`` d0 = d_width); see :class:`ContactPlane`.
IMPEDANCE = 0.01


class ContactPlane(eqx.Module):
    """A flat, frictionless environment surface (a table or a wall) with a stated stiffness and damping.

    Parameters
    ----------
    point : array_like, shape (3,)
        A point of the plane, m, in the world frame.
    normal : array_like, shape (3,)
        Its normal, pointing to the free side (where the arm is); any
        non-zero length, normalised here.
    stiffness : float
        ``k``, N/m, > 0: the normal force per metre of penetration of the
        end-effector's contact sphere.
    damping : float
        ``b``, N s/m, >= 0: the normal force per m/s of penetration rate.

    Notes
    -----
    The plane is a MuJoCo plane geom; the end-effector carries a massless
    sphere of radius ``MujocoPlant(contact_radius=...)`` (m) centred on the
    end-effector point, and one explicit contact pair (``condim`` 1,
    frictionless) joins the two, so nothing else in the file touches the
    plane. MuJoCo's soft contact is set in its direct form:
    ``solimp = (d, d, 0.001, 0.5, 2)`` with the constant impedance
    ``d = IMPEDANCE`` (0.01) and ``solref = (-k (1 - d) w, -b (1 - d) w)``,
    where ``w`` is MuJoCo's approximate inverse inertia of the contact
    (``body_invweight0`` of the end-effector's body, translation, 1/kg).
    MuJoCo's contact force along the normal is then
    ``f = R/(A + R) (k p - b pdot) - a0/(A + R)`` with the penetration ``p``
    (m), ``R = (1 - d) w / d = 99 w`` its regularizer, ``A`` the true
    inverse inertia of the contact and ``a0`` the unconstrained approach
    acceleration: exactly ``k p`` at rest (the penetration under a force
    ``F`` is ``F / k``), and within about ``A / R``, 1 %, of the
    spring-damper ``k p - b pdot`` in motion. The force never pulls
    (a unilateral contact).
    """

    point: np.ndarray
    normal: np.ndarray
    stiffness: float
    damping: float

    def __init__(self, point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), stiffness: float = 1e4, damping: float = 100.0):
        self.point = v.np_vector("point", point, 3)
        normal = v.np_vector("normal", normal, 3)
        length = float(np.linalg.norm(normal))
        if not length > 0:
            raise ParameterError("normal", normal.tolist(), "a non-zero vector of length 3 (the side the arm is on)")
        self.normal = normal / length
        self.stiffness = v.number("stiffness", stiffness, positive=True)
        self.damping = v.number("damping", damping, nonnegative=True)

    def describe(self) -> dict[str, Any]:
        return {
            "point": self.point.tolist(), "normal": self.normal.tolist(), "stiffness": self.stiffness,
            "damping": self.damping,
        }


class MujocoPlant:
    """The arm's physics stepped by MuJoCo (RK4 at ``dt``), for ``phrikit.simulate(..., plant=...)``.

    Parameters
    ----------
    model : str, Path, mujoco.MjSpec or mujoco.MjModel, optional
        The arm's MJCF file (or its parsed spec, or a compiled model;
        default: the file the robot was read from, ``robot.source`` of a
        :func:`phrikit.robots.from_mjcf` arm): a
        fixed-base arm whose joints (hinge or slide) are those of ``robot``,
        in the same order. The file's integrator and timestep are replaced
        (RK4 at ``dt``), its actuators switched off (the command enters as
        ``qfrc_applied``, limited by the digital loop's
        :class:`~phrikit.digital.Actuator` if any) and MuJoCo's automatic
        reset on instability disabled (a diverging run stops with status
        ``"diverged"`` as on the JAX plant). Its joint limits, damping,
        armature and gravity act as MuJoCo defines them.
    environment : ContactPlane or sequence of ContactPlane, optional
        Surfaces the end-effector touches (default: free space). Needs the
        file or spec, not a compiled model (they are added to it).
    end_effector : str, optional
        The site or body whose point takes the human force and carries the
        contact sphere (default: ``robot.end_effector`` where the robot has
        one, else ``"tcp"``).
    contact_radius : float
        Radius of the contact sphere, m, > 0 (default 0.01): the
        end-effector point stops ``contact_radius`` in front of a plane.

    Notes
    -----
    Forces: in each MuJoCo step of ``dt`` the joints receive
    ``qfrc_applied = tau + J(q)^T F_h - f_d``: the held command, the human
    force at the end-effector point (MuJoCo's Jacobian of the end-effector,
    world frame, at the step's start; so ``robot.task_dim`` must be 3 when
    there is a human force) and the joint disturbance. MuJoCo's RK4 holds
    ``qfrc_applied`` over its four stages, where the JAX plant evaluates
    ``F_h(t)``, ``f_d(t)`` and ``J(q)`` at each stage; ``F_h`` and ``f_d``
    are therefore the step's mean by Simpson's rule (RK4's own weights at its
    stage times), so the two plants differ by ``O(dt^2)`` with a disturbance
    (2.5e-6 rad over 10 s of the Section 4.2 disturbance at ``dt = 1e-3``)
    and by ``O(dt)`` through the held ``J`` with a human force; without
    either they agree to rounding.

    MuJoCo's own warnings during a run (a diverging run's "Nan, Inf or huge
    value in QACC") are kept in the result's ``info["mujoco_warnings"]``
    instead of being printed and written to ``MUJOCO_LOG.TXT``.

    The result's ``signals`` hold one more channel, ``F_env`` (N, world
    frame; zero without planes): the planes' total force on the
    end-effector at each recorded sample, also :attr:`SimulationResult.F_env`.

    With a simulated operator (``interaction.operator``) its hand is
    integrated on the host beside each MuJoCo step, its force applied as
    ``J^T F_h`` by Heun's scheme (:func:`_coupled_step`): second order in
    ``dt``, where the JAX plant's coupled RK4 is fourth. A stiff grasp on a
    light arm needs a finer ``dt`` than the JAX plant for the same accuracy
    (tests/test_mujoco_operator.py: a 2 kg carriage pulled by the default
    hand agrees with the JAX plant to 1 % of its motion at ``dt = 1e-3``,
    0.06 % at ``dt = 2.5e-4``); each step costs two MuJoCo steps and two
    calls of the compiled hand. This object never enters a compiled program
    (it holds MuJoCo's C structures), so it is a plain class, not a pytree;
    it pickles (for :func:`phrikit.simulate_batch`'s worker processes).
    """

    def __init__(
        self, model=None, *, environment=None, end_effector: str | None = None, contact_radius: float = 0.01
    ):
        import mujoco

        if model is None:
            self.source = None  # the robot's own file, found by build
        elif isinstance(model, str | Path):
            self.source = str(model)
            model = _parse(model, "model")
        elif isinstance(model, mujoco.MjSpec | mujoco.MjModel):
            self.source = f"<{type(model).__name__}>"
        else:
            raise ParameterError("model", model, "an MJCF file's path, a mujoco.MjSpec, a mujoco.MjModel or None")
        self.model = model
        if environment is None:
            planes = ()
        elif isinstance(environment, ContactPlane):
            planes = (environment,)
        elif isinstance(environment, list | tuple) and all(isinstance(p, ContactPlane) for p in environment):
            planes = tuple(environment)
        else:
            raise ParameterError("environment", environment, "a ContactPlane, a sequence of them, or None")
        if planes and isinstance(model, mujoco.MjModel):
            raise ParameterError(
                "environment", "<ContactPlane>",
                "None with a compiled MjModel: give the MJCF file (or its MjSpec) so the planes can be added",
            )
        self.environment = planes
        if end_effector is not None and not isinstance(end_effector, str):
            raise ParameterError("end_effector", end_effector, "a site or body name, or None")
        self.end_effector = end_effector
        self.contact_radius = v.number("contact_radius", contact_radius, positive=True)

    def __getstate__(self) -> dict[str, Any]:
        # For simulate_batch's worker processes: MuJoCo's MjSpec cannot be pickled. A file is read
        # again there, a spec travels as its MJCF text (assets must then resolve from the working
        # folder), a compiled MjModel pickles as it is.
        import mujoco

        state = dict(self.__dict__)
        if isinstance(self.model, mujoco.MjSpec):
            from_file = self.source is not None and not self.source.startswith("<")
            state["model"] = ("file", self.source) if from_file else ("xml", self.model.to_xml())
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        import mujoco

        model = state["model"]
        if isinstance(model, tuple):
            kind, text = model
            state["model"] = _parse(text, "plant.model") if kind == "file" else mujoco.MjSpec.from_string(text)
        self.__dict__.update(state)

    def describe(self) -> dict[str, Any]:
        """The plant as plain JSON data (for the result's ``info``)."""
        return {
            "kind": "mujoco", "model": self.source, "end_effector": self.end_effector,
            "contact_radius": self.contact_radius, "environment": [p.describe() for p in self.environment],
            "impedance": IMPEDANCE,
        }

    def build(self, robot, dt: float) -> _World:
        """The compiled model and data for ``robot`` at step ``dt``; a :class:`ParameterError` if they do not fit."""
        import mujoco

        name = self.end_effector or getattr(robot, "end_effector", None) or "tcp"
        if not isinstance(name, str):
            name = "tcp"
        model, source = self.model, self.source
        if model is None:
            source = getattr(robot, "source", None) or None
            if not isinstance(source, str):
                raise ParameterError(
                    "plant.model", None, f"an MJCF file: {type(robot).__name__} has none (give MujocoPlant(path))"
                )
            model = _parse(source, "plant.model")
        if isinstance(model, mujoco.MjModel):
            m = _copy_model(model)
        else:
            spec = model.copy()
            try:
                _weld_locked(spec, robot, source)
                if self.environment:
                    _add_environment(spec, name, self.environment, self.contact_radius)
                m = spec.compile()
            except ValueError as err:
                allowed = f"a model MuJoCo can compile ({_one_line(err)})"
                raise ParameterError("plant.model", source, allowed) from None
        qadr, vadr = _check_joints(m, robot, source)
        site, body = _end_effector(m, name)
        m.opt.timestep = dt
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        if np.any(m.jnt_actgravcomp):
            # Actuation stays on so that MuJoCo keeps routing these joints' gravity compensation through the
            # actuators (it drops it with actuation disabled); the actuators' own force is made 0 instead.
            m.actuator_gainprm[:], m.actuator_biasprm[:] = 0.0, 0.0
        else:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
        friction = getattr(robot, "frictionloss", False)
        if friction is not False:
            # The robot's friction, not the file's: 0 where it was loaded with frictionloss="ignore".
            m.dof_frictionloss[:] = 0.0 if friction is None else np.asarray(friction)
        if self.environment:
            # Direct solref from the stated stiffness and damping (ContactPlane's Notes).
            w = float(m.body_invweight0[body, 0])
            for i, plane in enumerate(self.environment):
                m.pair_solref[i] = (-plane.stiffness * (1 - IMPEDANCE) * w, -plane.damping * (1 - IMPEDANCE) * w)
        return _World(m, mujoco.MjData(m), site, body, source, qadr, vadr)


def _parse(path, field: str):
    """The MjSpec of the MJCF file at ``path``; one :class:`ParameterError` on ``field`` if there is none."""
    import mujoco

    if not Path(path).is_file():
        raise ParameterError(field, str(path), "an existing MJCF file (no file there)")
    try:
        return mujoco.MjSpec.from_file(str(path))
    except ValueError as err:
        raise ParameterError(field, str(path), f"an MJCF file MuJoCo can read ({_one_line(err)})") from None


def _one_line(err) -> str:
    return " ".join(str(err).split())


class _World:
    """A compiled model, its data, the end-effector's ids (site id -1 when it is a body) and the model's source.

    ``qadr`` and ``vadr`` are the arm's joints' addresses in ``qpos`` and in the
    dofs, in the robot's order; the model's other joints (free bodies and other
    subtrees of a scene) are MuJoCo's alone: they start at the file's ``qpos0``,
    at rest, and move only as the world moves them (gravity, a touch of the arm).
    """

    def __init__(self, m, d, site: int, body: int, source: str, qadr, vadr):
        self.m, self.d, self.site, self.body, self.source = m, d, site, body, source
        self.qadr, self.vadr = np.asarray(qadr, dtype=int), np.asarray(vadr, dtype=int)
        self.jacp = np.zeros((3, m.nv))
        self.saved = None  # a second MjData, for the steps taken twice with an operator (_coupled_step)

    def q(self) -> np.ndarray:
        """The arm's joint positions, rad (m for a slide)."""
        return self.d.qpos[self.qadr]

    def qdot(self) -> np.ndarray:
        """The arm's joint velocities, rad/s."""
        return self.d.qvel[self.vadr]

    def set_arm(self, q, qdot) -> None:
        """Set the arm's joint state (the other joints keep theirs)."""
        self.d.qpos[self.qadr], self.d.qvel[self.vadr] = q, qdot

    def apply(self, tau) -> None:
        """``tau`` (N m) on the arm's dofs as ``qfrc_applied``; nothing on the other joints."""
        self.d.qfrc_applied[:] = 0.0
        self.d.qfrc_applied[self.vadr] = tau

    def jacobian(self, h: float):
        """The end-effector's position Jacobian at the middle of the coming step of ``h`` s, (3, nv).

        At ``q + (h/2) qdot``: the held Jacobian then misses RK4's stage-wise
        ones by ``O(h^2)`` (at ``q`` it would be ``O(h)``).
        """
        import mujoco

        q = self.d.qpos.copy()
        # Only the arm's joints are advanced: the end-effector's Jacobian does not depend on the others.
        self.d.qpos[self.qadr] = q[self.qadr] + (h / 2) * self.d.qvel[self.vadr]
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)
        if self.site >= 0:
            mujoco.mj_jacSite(self.m, self.d, self.jacp, None, self.site)
        else:
            mujoco.mj_jacBody(self.m, self.d, self.jacp, None, self.body)
        self.d.qpos[:] = q  # mj_step recomputes everything from the state
        return self.jacp[:, self.vadr]

    def environment_force(self):
        """The planes' total force on the end-effector at the data's state, N (world frame)."""
        import mujoco

        mujoco.mj_forward(self.m, self.d)
        total, f = np.zeros(3), np.zeros(6)
        for i in range(self.d.ncon):
            mujoco.mj_contactForce(self.m, self.d, i, f)
            # The normal (the frame's first row) points from the plane (geom1) to the sphere.
            total += f[:3] @ self.d.contact[i].frame.reshape(3, 3)
        return total


def _copy_model(m):
    import copy

    return copy.copy(m)


def _add_environment(spec, name: str, planes, radius: float) -> None:
    import mujoco

    site = spec.site(name)
    body = spec.body(name) if site is None else site.parent
    if body is None:
        return  # _end_effector names the problem after compiling
    sphere = body.add_geom()
    sphere.name = "phrikit_contact_sphere"
    sphere.type = mujoco.mjtGeom.mjGEOM_SPHERE
    sphere.size = [radius, 0.0, 0.0]
    sphere.pos = site.pos if site is not None else [0.0, 0.0, 0.0]
    # Massless and out of the default collisions: the explicit pairs below are its only contacts.
    sphere.mass, sphere.density, sphere.contype, sphere.conaffinity = 0.0, 0.0, 0, 0
    solimp = [IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0]
    for i, plane in enumerate(planes):
        geom = spec.worldbody.add_geom()
        geom.name = f"phrikit_plane_{i}"
        geom.type = mujoco.mjtGeom.mjGEOM_PLANE
        geom.size = [0.0, 0.0, 1.0]
        geom.pos = plane.point
        quat = np.zeros(4)
        mujoco.mju_quatZ2Vec(quat, plane.normal)
        geom.quat = quat
        geom.contype, geom.conaffinity = 0, 0
        # solref is set from the compiled model's inverse inertia in MujocoPlant.build.
        spec.add_pair(
            name=f"phrikit_pair_{i}", geomname1=geom.name, geomname2=sphere.name, condim=1, solref=[-1.0, 0.0],
            solimp=solimp,
        )


def _weld_locked(spec, robot, source: str) -> None:
    """Weld the robot's locked joints (``robot.locked``) into their bodies in ``spec``, at their lock values.

    The joints are removed and each body's pose is moved by their displacement (MuJoCo's ``mj_kinematics``:
    a hinge turns the body about its anchor by ``q - qpos0``, a slide shifts it along its axis), so the
    compiled model has the robot's controlled joints only, the locked ones held exactly where
    :func:`phrikit.robots.from_mjcf` welded them. What only those joints used goes with them: equality
    constraints, tendons and the actuators and sensors on either; keyframes keep the other joints' values.
    """
    import mujoco

    locked = dict(getattr(robot, "locked", ()))
    if not locked:
        return
    m0 = spec.compile()
    for name in locked:
        if spec.joint(name) is None:
            raise ParameterError("plant.model", source, f"a model with the robot's locked joint {name}")
    J = mujoco.mjtJoint
    gone_q = [int(m0.jnt_qposadr[m0.joint(name).id]) for name in locked]  # hinges and slides: one entry each
    bodies = {int(m0.jnt_bodyid[m0.joint(name).id]) for name in locked}
    R_j, quat = np.zeros(9), np.zeros(4)
    for b in sorted(bodies):
        R, t = np.eye(3), np.zeros(3)  # the joints' displacement in the body's own frame
        for j in range(m0.body_jntadr[b], m0.body_jntadr[b] + m0.body_jntnum[b]):
            axis, anchor = np.array(m0.jnt_axis[j]), np.array(m0.jnt_pos[j])
            shift = locked[m0.joint(j).name] - float(m0.qpos0[m0.jnt_qposadr[j]])
            if int(m0.jnt_type[j]) == int(J.mjJNT_HINGE):
                mujoco.mju_axisAngle2Quat(quat, axis, shift)
                mujoco.mju_quat2Mat(R_j, quat)
                point = R @ anchor + t
                R = R @ R_j.reshape(3, 3)
                t = point - R @ anchor
            else:
                t = t + R @ axis * shift
        body = spec.body(m0.body(b).name) if m0.body(b).name else spec.bodies[b - 1]
        q_b = np.array(spec.resolve_orientation(spec.compiler.degree, spec.compiler.eulerseq, body.alt)
                       if int(body.alt.type) != int(mujoco.mjtOrientation.mjORIENTATION_QUAT) else body.quat)
        q_b /= np.linalg.norm(q_b)
        R_b = np.zeros(9)
        mujoco.mju_quat2Mat(R_b, q_b)
        mujoco.mju_mat2Quat(quat, R.reshape(-1))
        new_quat = np.zeros(4)
        mujoco.mju_mulQuat(new_quat, q_b, quat)
        body.pos = np.asarray(body.pos) + R_b.reshape(3, 3) @ t
        body.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
        body.quat = new_quat
    gone_tendons = {t for t in range(m0.ntendon)
                    for w in range(m0.tendon_adr[t], m0.tendon_adr[t] + m0.tendon_num[t])
                    if int(m0.wrap_type[w]) == int(mujoco.mjtWrap.mjWRAP_JOINT)
                    and m0.joint(int(m0.wrap_objid[w])).name in locked}
    joint_trn = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
    gone_actuators = {a for a in range(m0.nu)
                      if (int(m0.actuator_trntype[a]) in joint_trn
                          and m0.joint(int(m0.actuator_trnid[a, 0])).name in locked)
                      or (int(m0.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_TENDON)
                          and int(m0.actuator_trnid[a, 0]) in gone_tendons)}
    obj = mujoco.mjtObj
    gone_sensors = [spec.sensors[i] for i in range(m0.nsensor)
                    if (int(m0.sensor_objtype[i]) == int(obj.mjOBJ_JOINT)
                        and m0.joint(int(m0.sensor_objid[i])).name in locked)
                    or (int(m0.sensor_objtype[i]) == int(obj.mjOBJ_TENDON) and int(m0.sensor_objid[i]) in gone_tendons)
                    or (int(m0.sensor_objtype[i]) == int(obj.mjOBJ_ACTUATOR)
                        and int(m0.sensor_objid[i]) in gone_actuators)]
    gone_eq = [spec.equalities[e] for e in range(m0.neq)
               if (int(m0.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT)
                   and any(o >= 0 and m0.joint(int(o)).name in locked for o in (m0.eq_obj1id[e], m0.eq_obj2id[e])))
               or (int(m0.eq_type[e]) == int(mujoco.mjtEq.mjEQ_TENDON)
                   and any(int(o) in gone_tendons for o in (m0.eq_obj1id[e], m0.eq_obj2id[e])))]
    for element in [*gone_sensors, *gone_eq, *(spec.actuators[a] for a in sorted(gone_actuators)),
                    *(spec.tendons[t] for t in sorted(gone_tendons)), *(spec.joint(n) for n in locked)]:
        spec.delete(element)
    gone_act = [int(m0.actuator_actadr[a]) + i for a in gone_actuators for i in range(int(m0.actuator_actnum[a]))]
    for key in spec.keys:
        if len(key.qpos) == m0.nq:
            key.qpos = np.delete(np.asarray(key.qpos), gone_q)
        if len(key.ctrl) == m0.nu:
            key.ctrl = np.delete(np.asarray(key.ctrl), sorted(gone_actuators))
        if len(key.act) == m0.na:
            key.act = np.delete(np.asarray(key.act), gone_act)


def _check_joints(m, robot, source: str) -> tuple[np.ndarray, np.ndarray]:
    """The arm's ``(qpos addresses, dof addresses)`` in the model, in the robot's joint order.

    The arm's joints must be hinges or slides. A model may hold other joints
    (a free object, another subtree of a scene) when none of them moves with
    the arm (none is on a body below one of the arm's): they stay MuJoCo's.
    """
    import mujoco

    n = robot.n_joints
    allowed = {int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)}
    names = getattr(robot, "joint_names", None)
    if names is None:
        # A robot that names no joints: the model's joints are its, in order.
        if m.nq != m.nv or any(int(t) not in allowed for t in m.jnt_type):
            raise ParameterError(
                "plant.model", source, "a fixed-base arm: hinge and slide joints only (no free or ball joint)"
            )
        if m.nv != n:
            raise ParameterError("plant.model", source, f"a model with the robot's {n} joints (it has {m.nv})")
        return np.arange(n), np.arange(n)
    theirs = tuple(m.joint(i).name for i in range(m.njnt))
    missing = [j for j in names if j not in theirs]
    if missing:
        locked = getattr(robot, "locked", ())
        hint = (f" (the robot's locked joints {', '.join(k for k, _ in locked)} are welded only in an MJCF file "
                "or MjSpec, not in a compiled MjModel)" if locked else "")
        raise ParameterError("plant.model", source, f"a model with the robot's joints {tuple(names)} (it has "
                             f"{theirs}; missing {', '.join(missing)}){hint}")
    ids = [theirs.index(j) for j in names]
    if ids != sorted(ids):
        raise ParameterError("plant.model", source, f"the robot's joints {tuple(names)} in order (it has {theirs})")
    for i in ids:
        if int(m.jnt_type[i]) not in allowed:
            raise ParameterError("plant.model", source, f"the arm's joint {theirs[i]!r} a hinge or a slide")
    arm_bodies = {int(m.jnt_bodyid[i]) for i in ids}
    locked = dict(getattr(robot, "locked", ()))
    for j in range(m.njnt):
        if j in ids:
            continue
        body = int(m.jnt_bodyid[j])
        while body > 0:
            if body in arm_bodies:
                if theirs[j] in locked:
                    raise ParameterError(
                        "plant.model", source,
                        f"a model without the robot's locked joint {theirs[j]!r}: locked joints are welded only in "
                        "an MJCF file or MjSpec, not in a compiled MjModel",
                    )
                raise ParameterError(
                    "plant.model", source,
                    f"no joint moving with the arm beyond the robot's: {theirs[j]!r} is on the arm (control it "
                    "with joints= or lock it with lock= when the robot is loaded)",
                )
            body = int(m.body_parentid[body])
    return np.asarray(m.jnt_qposadr[ids], dtype=int), np.asarray(m.jnt_dofadr[ids], dtype=int)


def _end_effector(m, name: str) -> tuple[int, int]:
    import mujoco

    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
    if site >= 0:
        return site, int(m.site_bodyid[site])
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    if body > 0:
        return -1, body
    sites = [m.site(i).name for i in range(m.nsite)]
    bodies = [m.body(i).name for i in range(1, m.nbody)]
    raise ParameterError("plant.end_effector", name, f"a site {sites} or body {bodies} of the model")


def check_plant(plant) -> MujocoPlant:
    """``plant`` if it is a :class:`MujocoPlant`; one :class:`ParameterError` otherwise."""
    if isinstance(plant, MujocoPlant):
        return plant
    if isinstance(plant, ContactPlane) or (
        isinstance(plant, list | tuple) and plant and all(isinstance(p, ContactPlane) for p in plant)
    ):
        raise ParameterError(
            "plant", "<ContactPlane>",
            "a phrikit.digital.MujocoPlant: environment contact needs the MuJoCo plant "
            "(plant=MujocoPlant(path, environment=ContactPlane(...))); the JAX plant has no environment",
        )
    raise ParameterError("plant", plant, "a phrikit.digital.MujocoPlant, or None for the JAX plant")


# --- the compiled period -----------------------------------------------------------


class _NoPlant(core.DigitalSystem):
    """:class:`~phrikit.digital.core.DigitalSystem` whose period leaves the plant where it was: MuJoCo moves it."""

    def plant_step(self, tau_true, x, tau, h, n_sub):
        return x


class _Layout:
    """Where each leaf of a pytree of arrays sits in its raveled vector (row-major, leaf order)."""

    def __init__(self, tree):
        leaves, self.treedef = jax.tree.flatten(tree)
        self.shapes = [tuple(leaf.shape) for leaf in leaves]
        self.dtypes = [leaf.dtype for leaf in leaves]
        sizes = [math.prod(s) for s in self.shapes]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.size = int(self.offsets[-1])

    def stacked(self, rows: np.ndarray):
        """The tree of ``(N, ...)`` arrays held in ``rows`` of shape ``(N, size)``."""
        N = rows.shape[0]
        leaves = [
            rows[:, a:b].reshape(N, *shape).astype(dtype)
            for a, b, shape, dtype in zip(self.offsets[:-1], self.offsets[1:], self.shapes, self.dtypes, strict=True)
        ]
        return jax.tree.unflatten(self.treedef, leaves)


def _tick(system: _NoPlant, key, S: core.DigitalState, n_sub: int):
    """One period without the plant: ``(next state, (sample, signals), margin, h, tau, F, f_d)``.

    ``h`` is the length of the period's MuJoCo steps (s), ``tau`` the true
    time of its start (s). ``F`` (N) and ``f_d`` (N m) are the scripted human
    force and the joint disturbance averaged over each of the period's MuJoCo
    steps, ``(n_sub, dim)`` (``()`` where the interaction has none; a
    simulated operator's force is the host loop's, :func:`_hand_programs`).
    """
    c = system.closed
    S_next, row, margin = system.period(key, S, n_sub)
    T = system.loop.period
    h = (T + S_next.drift - S.drift) / n_sub
    tau_true = row[1].t_true
    times = tau_true + h * jnp.arange(n_sub)

    def step_mean(fn):
        # Simpson's rule over each step, RK4's own weights at its stage times: MuJoCo holds the force
        # over the step, and its mean loses only O(dt^4) of the impulse where the start value loses O(dt).
        return jax.vmap(lambda t: (fn(t) + 4 * fn(t + h / 2) + fn(t + h)) / 6)(times)

    F, f_d = (), ()
    if c.interaction.human_force is not None:
        F = step_mean(lambda t: c.interaction.force(t, c.robot.task_dim))
    if c.interaction.disturbance is not None:
        f_d = step_mean(lambda t: c.interaction.joint_disturbance(t, c.robot.n_joints))
    return S_next, row, margin, h, tau_true, F, f_d


def _hand_programs(system: _NoPlant):
    """``(grasp, hand)``: a simulated operator's force and one step of its hand, on flat vectors.

    ``grasp(t, z, q, qdot) -> F_h`` (N) is the operator's force at true time
    ``t`` (s) with the hand state ``z`` (raveled) on the arm's state.
    ``hand(t, h, z, q0, qdot0, q1, qdot1) -> (z1, F_h1)`` integrates the hand
    over one MuJoCo step of ``h`` s by RK4, the end-effector moving along the
    cubic Hermite curve through its positions and velocities at the step's
    ends (``FK(q)``, ``J(q) qdot``: an error of ``O(h^4)`` in position), and
    returns the force at the step's end. The host loop
    (:func:`_coupled_steps`) alternates them with MuJoCo's steps.
    """
    c = system.closed
    op = c.interaction.operator
    unravel = system._operator_unravel()

    def grasp(t, z, q, qdot):
        return op.force(t, unravel(z), *c.end_effector(q, qdot))

    def hand(t, h, z, q0, qdot0, q1, qdot1):
        (p0, v0), (p1, v1) = c.end_effector(q0, qdot0), c.end_effector(q1, qdot1)

        def ee(s):  # the cubic Hermite curve at s = 0, 1/2, 1 of the step
            if s == 0:
                return p0, v0
            if s == 1:
                return p1, v1
            return (p0 + p1) / 2 + h * (v0 - v1) / 8, 1.5 * (p1 - p0) / h - (v0 + v1) / 4

        def rate(s, y):
            hand_state, (x, xdot) = unravel(y), ee(s)
            F = op.force(t + s * h, hand_state, x, xdot)
            return ravel_pytree(op.derivative(t + s * h, hand_state, x, xdot, F))[0]

        k1 = rate(0, z)
        k2 = rate(0.5, z + h / 2 * k1)
        k3 = rate(0.5, z + h / 2 * k2)
        k4 = rate(1, z + h * k3)
        z1 = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return z1, grasp(t + h, z1, q1, qdot1)

    return grasp, hand


def _period(system: _NoPlant, S: core.DigitalState, key_data, n_sub: int, impl: str):
    """One period's outputs, in the order the host loop reads them from the packed vector (:func:`_run`).

    ``(S_next, margin, h, tau, F, f_d, q, q_r, U, row)``: the next state, the
    reference's margin, the MuJoCo step ``h`` (s) and true time ``tau`` (s)
    of the period, the human force and the joint disturbance at each
    sub-step, the period's ``q``, ``q_r`` and ``U`` for the accumulators, and
    the recorded sample.
    """
    S_next, row, margin, h, tau, F, f_d = _tick(system, jax.random.wrap_key_data(key_data, impl=impl), S, n_sub)
    return S_next, margin, h, tau, F, f_d, row[0].q, row[0].q_r, row[0].U, row


def _grasp(system: _NoPlant, t, z, q, qdot):
    return _hand_programs(system)[0](t[0], z, q, qdot)


def _hand_step(system: _NoPlant, t, h, z, q0, qdot0, q1, qdot1):
    return _hand_programs(system)[1](t[0], h[0], z, q0, qdot0, q1, qdot1)


def _compile(system: _NoPlant, S0: core.DigitalState, key, n_sub: int):
    """``(tick, hand, (system vector, state vector, key data))`` from phrikit's one program cache.

    ``tick(system vector, state vector, key data) -> packed output`` is the
    period (:func:`_period`) compiled on flat vectors
    (:class:`~phrikit.simulation.programs.FlatProgram`): once per problem
    structure, not per run, since the system's values (gains, masses,
    reference parameters) and the key enter as vectors; a call moves three
    arrays in and one out. With a simulated operator ``hand`` holds the
    grasp force and hand step programs (:func:`_hand_programs`, taking the
    system vector first, times as 1-vectors), else None.
    """
    key_data = np.asarray(jax.random.key_data(key))
    tick = programs.program("mujoco.period", _period, (system, S0, key_data),
                            (n_sub, str(jax.random.key_impl(key))))
    vectors = tuple(FlatProgram.vector(tree) for tree in (system, S0, key_data))
    hand = None
    if system.closed.interaction.operator is not None:
        n = system.closed.robot.n_joints
        z = vectors[1][2 * n : np.asarray(S0.x).size]
        q, t = np.zeros(n), np.zeros(1)
        hand = (programs.program("mujoco.grasp", _grasp, (system, t, z, q, q)),
                programs.program("mujoco.hand", _hand_step, (system, t, t, z, q, q, q, q)))
    return tick, hand, vectors


# --- the run -------------------------------------------------------------------------


def needs_digital(digital) -> None:
    """Refuse the MuJoCo plant without a digital loop, in one line."""
    if digital is None:
        raise ParameterError(
            "digital", None,
            "a phrikit.digital.DigitalLoop: the MuJoCo plant runs the controller as a digital loop "
            "(DigitalLoop(period=dt) is an ideal zero-order hold at dt)",
        )


def simulate_mujoco(
    robot, controller, reference, *, q0, qdot0, t_final, dt, interaction, t0, save_every, metrics_window,
    on_failure, unroll, digital, key, plant,
):
    """:func:`phrikit.simulate` with ``plant=`` a :class:`MujocoPlant` (see the module docstring)."""
    return _simulate(
        robot, controller, reference, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction, t0=t0,
        save_every=save_every, metrics_window=metrics_window, on_failure=on_failure, unroll=unroll, digital=digital,
        key=key, plant=plant,
    )[0]


def _simulate(
    robot, controller, reference, *, q0, qdot0, t_final, dt, interaction, t0, save_every, metrics_window,
    on_failure, unroll, digital, key, plant,
):
    """``(result, accumulators)``: the run, and its :class:`~phrikit.simulation.harness.Accumulators`
    (NumPy) of every period, as a JAX batch accumulates them."""
    plant = check_plant(plant)
    needs_digital(digital)
    loop, dt_v, n_sub, closed, q0, qdot0, grid = checks.prepare_digital(
        robot, controller, reference, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interaction, t0=t0,
        save_every=save_every, metrics_window=metrics_window, on_failure=on_failure, unroll=unroll, digital=digital,
    )
    # The plant first: an arm with no model file for MuJoCo is the first reason a run cannot be.
    world = plant.build(robot, dt_v)
    human = closed.interaction.human_force is not None
    if closed.interaction.has_force and robot.task_dim != 3:
        field = "interaction.human_force" if human else "interaction.operator"
        value = "<signal>" if human else type(closed.interaction.operator).__name__
        raise ParameterError(
            field, value,
            f"None with the MuJoCo plant for a robot of task dimension {robot.task_dim}: the plant applies "
            "the human force at its end-effector point in 3-D",
        )
    key = checks.prng_key("key", key, loop.random)
    system = _NoPlant(closed, loop)
    S0 = _init(system, key, np.float64(grid[0]), q0, qdot0)
    info = checks.digital_info(closed, loop, grid, dt_v, n_sub, np.asarray(jax.random.key_data(key)).tolist())
    info["plant"] = {**plant.describe(), "model": world.source}
    return _run(system, S0, key, world, grid, n_sub, info, on_failure, q0, qdot0, human)


@eqx.filter_jit
def _init(system, key, t0, q0, qdot0):
    return system.init(key, t0, q0, qdot0)


def _run(system, S0, key, world, grid, n_sub, info, on_failure, q0, qdot0, human):
    import mujoco

    t0, T, window_start, n_periods, save_every = grid
    environment = world.m.npair > 0
    n = system.closed.robot.n_joints
    tick, hand, (sys_flat, state, key_data) = _compile(system, S0, key, n_sub)
    state = np.array(state)
    shapes = tick.output
    L_state = _Layout(shapes[0])
    L_row = _Layout(shapes[9])
    size_F = math.prod(shapes[4].shape) if human else 0
    size_fd = math.prod(shapes[5].shape) if system.closed.interaction.disturbance is not None else 0
    n_x = math.prod(shapes[0].x.shape)  # q, qdot and the operator's hand state (x is the state's first leaf)
    i_margin = L_state.size
    i_h = i_margin + 1
    i_tau = i_h + 1
    o_F = i_tau + 1
    o_fd = o_F + size_F
    o_acc = o_fd + size_fd  # the period's q, q_r and U, for the accumulators
    o_row = o_acc + 3 * n
    # The torque the plant receives (DigitalState.held) and the count of lost packets, in the flat state.
    leaf = {name: k for k, name in enumerate(core.DigitalState._fields)}
    i_held = L_state.offsets[_leaf_index(shapes[0], "held", leaf)]
    i_lost = L_state.offsets[_leaf_index(shapes[0], "lost_run", leaf)]
    limit = core.loss_limit(system)
    limit = None if limit is None else int(np.asarray(limit))
    jitter = system.loop.jitter is not None

    m, d = world.m, world.d
    world.set_arm(q0, qdot0)
    d.time = t0
    mujoco.mj_forward(m, d)
    n_saved = n_periods // save_every
    rows = np.empty((n_saved + 1, L_row.size))
    f_env = np.zeros((n_saved + 1, 3))
    e2, U2, ema, e_max, U_max = (np.zeros(n) for _ in range(5))
    code, k_fail = harness.OK, -1
    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    # MuJoCo's warnings (a diverging run's "Nan, Inf or huge value") go to the result's info,
    # not to stdout and a MUJOCO_LOG.TXT in the working folder; the handler is MuJoCo's global,
    # so it is restored however the loop ends.
    mujoco.set_mju_user_warning(lambda text: warnings.append(" ".join(str(text).split())))
    try:
        for k in range(n_periods):
            out = np.asarray(tick(sys_flat, state, key_data))
            if not out[i_margin] > 0:
                code, k_fail = harness.SINGULAR, k
                break
            if k % save_every == 0:
                rows[k // save_every] = out[o_row:]
                if environment:
                    f_env[k // save_every] = world.environment_force()
            e, U = np.abs(out[o_acc : o_acc + n] - out[o_acc + n : o_acc + 2 * n]), out[o_acc + 2 * n : o_row]
            e2 += e**2
            U2 += U**2
            if t0 + k * T >= window_start - T / 2:
                ema = np.maximum(ema, e)
            e_max, U_max = np.maximum(e_max, e), np.maximum(U_max, np.abs(U))
            applied = out[i_held : i_held + n]
            if jitter:
                m.opt.timestep = out[i_h]
            nxt = out[:i_margin].copy()
            if human or size_fd or hand is not None:
                F = out[o_F : o_F + size_F].reshape(n_sub, -1) if human else None
                f_d = out[o_fd : o_fd + size_fd].reshape(n_sub, n) if size_fd else None
                h, t = m.opt.timestep, out[i_tau]
                if hand is not None:
                    z = state[2 * n : n_x]
                    F_op = hand[0](sys_flat, np.atleast_1d(t), z, world.q(), world.qdot())
                for i in range(n_sub):
                    force = applied if f_d is None else applied - f_d[i]
                    if hand is not None:
                        z, F_op = _coupled_step(world, hand, sys_flat, t + i * h, h, force, z, F_op)
                        continue
                    if human:
                        force = force + world.jacobian(h).T @ F[i]
                    world.apply(force)
                    mujoco.mj_step(m, d)
                if hand is not None:
                    nxt[2 * n : n_x] = z
            else:
                world.apply(applied)
                mujoco.mj_step(m, d, n_sub)
            nxt[:n], nxt[n : 2 * n] = world.q(), world.qdot()
            if not np.isfinite(np.sum(nxt)):
                code, k_fail = harness.NONFINITE, k
                break
            if limit is not None and nxt[i_lost] >= limit:
                code, k_fail = harness.PACKET_LOSS, k
                break
            state = nxt
    finally:
        mujoco.set_mju_user_warning(previous)
    if warnings:
        info = {**info, "mujoco_warnings": warnings[:10]}
    status, message, n_valid = "completed", "completed", n_saved + 1
    if code == harness.OK:
        out = np.asarray(tick(sys_flat, state, key_data))
        rows[n_saved] = out[o_row:]
        if environment:
            f_env[n_saved] = world.environment_force()
    else:
        if code == harness.SINGULAR and k_fail == 0:
            checks.check_initial_reference(system.closed, t0, q0)
        n_valid = k_fail // save_every + 1
        status, message = _failure(code, k_fail, state, nxt if code == harness.NONFINITE else None, rows, L_row,
                                   n_valid, functools.partial(tick.unravel, 1), system, grid, info)
        info = {**info, "failure_time": t0 + k_fail * T, "failure_period": k_fail}
    sample, signals = L_row.stacked(rows[:n_valid])
    sample = _derive(system, sample)
    signals = {name: np.asarray(val) for name, val in signals._asdict().items()}
    signals["F_env"] = f_env[:n_valid]
    series = {name: np.asarray(getattr(sample, name)) for name in CHANNELS}
    result = DigitalResult(
        t=checks.sample_times(grid)[:n_valid], **series, status=status, message=message, info=info, signals=signals,
        outer=outer_series(sample),
    )
    if not result.completed:
        harness.report(result, on_failure, stacklevel=5)
    return result, harness.Accumulators(e2, U2, ema, e_max, U_max)


def _coupled_step(world: _World, hand, sys_flat, t: float, h: float, base, z, F0):
    """One MuJoCo step of ``h`` s (from true time ``t``) of the arm holding a simulated operator's hand.

    Heun's scheme (the explicit trapezoidal rule) for the grasp force:
    MuJoCo steps the arm once under ``base + J^T F0`` (``base``: the held
    torque less the disturbance, N m; ``F0``: the force at the step's start,
    N), the hand follows by RK4 (:func:`_hand_programs`) to the predicted
    force ``F1``; then the step is taken again from the same data under
    ``base + J^T (F0 + F1) / 2``, and the hand integrated along the corrected
    arm. The force's impulse over the step is then the trapezoidal rule's
    with an ``O(h^2)`` error in the predicted end, ``O(h^3)`` per step: the
    coupled run is second order in ``h`` (tests/test_mujoco_operator.py),
    where the held start force would be first. ``(z1, F1)``: the hand state
    and the force at the step's end.
    """
    import mujoco

    m, d = world.m, world.d
    if world.saved is None:
        world.saved = mujoco.MjData(m)
    q0, qdot0 = world.q().copy(), world.qdot().copy()
    J = world.jacobian(h).copy()
    mujoco.mj_copyData(world.saved, m, d)
    world.apply(base + J.T @ F0)
    mujoco.mj_step(m, d)
    times = np.array([t]), np.array([h])
    F1 = hand[1](sys_flat, *times, z, q0, qdot0, world.q(), world.qdot())[z.size :]
    mujoco.mj_copyData(d, m, world.saved)
    world.apply(base + J.T @ ((F0 + F1) / 2))
    mujoco.mj_step(m, d)
    out = hand[1](sys_flat, *times, z, q0, qdot0, world.q(), world.qdot())
    return out[: z.size], out[z.size :]


def _leaf_index(tree, field: str, fields: dict) -> int:
    """Index among the leaves of a DigitalState-shaped tree of the (single) leaf of ``field``."""
    before = sum(len(jax.tree.leaves(getattr(tree, f))) for f in list(fields)[: fields[field]])
    return before


def _derive(system, sample):
    """The sample's Cartesian signals from its joint ones, as the harness records them."""
    robot = system.closed.robot
    derived = ("x", "x_r", "x_d") if system.closed.reference.cartesian_from_joints else ("x",)
    joint_of = {"x": sample.q, "x_r": sample.q_r, "x_d": sample.q_d}
    return sample._replace(**{name: np.asarray(_vmapped_fk(robot, jnp.asarray(joint_of[name]))) for name in derived})


@eqx.filter_jit
def _vmapped_fk(robot, q):
    return jax.vmap(robot.forward_kinematics)(q)


def _failure(code, k, good, bad, rows, L_row, n_valid, unravel_state, system, grid, info):
    """``(status, message)`` of a run stopped in period ``k`` (:func:`phrikit.simulation.harness.failure_report`)."""
    t0, T = grid[0], grid[1]
    nj = system.closed.robot.n_joints
    detail = ""
    if code == harness.NONFINITE:
        X = unravel_state(jnp.asarray(bad))
        named = {"q": bad[:nj], "qdot": bad[nj : 2 * nj], "controller": X.firmware.loop[0],
                 "outer": X.firmware.loop[1]}
        detail = harness.first_nonfinite(named) or "<controller state>"
    last, _ = L_row.stacked(rows[n_valid - 1 : n_valid])
    last = _derive(system, last)
    loss = system.loop.packet_loss
    status, message = harness.failure_report(
        harness.Failure(code, k, detail, None), t0=t0, step=T, periods=True, controller=info["controller"],
        q=good[:nj], qdot=good[nj : 2 * nj], x_r=np.asarray(last.x_r)[0], q_r=np.asarray(last.q_r)[0],
        packet_limit=None if loss is None else int(np.asarray(loss.max_consecutive)),
    )
    return status, message + harness.kept(n_valid, t0, grid[4] * T)


# --- batches: one process per worker ---------------------------------------------------


def run_member(member: dict):
    """``(result, accumulators)`` of one run of a MuJoCo batch (:func:`run_members`); in a worker process.

    ``member`` holds :func:`phrikit.simulate`'s keyword arguments, with the
    run's key as ``key_data`` and ``key_impl`` (a typed key does not pickle).
    A :class:`ParameterError` comes back as its ``(field, value, allowed)``
    (its one-argument pickled form cannot be rebuilt) and is raised again by
    :func:`run_members`.
    """
    kw = dict(member)
    data, impl = kw.pop("key_data"), kw.pop("key_impl")
    kw["key"] = jax.random.wrap_key_data(np.asarray(data), impl=impl)
    try:
        return _simulate(**kw, on_failure="ignore")
    except ParameterError as err:
        return ParameterError, (err.field, repr(err.value) if not _plain(err.value) else err.value, err.allowed)


def _plain(value) -> bool:
    return value is None or isinstance(value, str | int | float | bool | list | tuple)


def run_members(members: list[dict], workers: int) -> list:
    """:func:`run_member` of each member, in ``min(workers, len(members))`` processes (in this one for 1).

    JAX does not survive ``fork`` (its threads and compiled state), so the
    processes are started by ``spawn``: each imports phrikit and compiles the
    period once for its runs. ``pool.map`` keeps the members' order.
    """
    k = min(workers, len(members))
    if k <= 1:
        outs = [run_member(m) for m in members]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(k, mp_context=multiprocessing.get_context("spawn")) as pool:
            outs = list(pool.map(run_member, members, chunksize=-(-len(members) // k)))
    for out in outs:
        if out[0] is ParameterError:
            raise ParameterError(*out[1])
    return outs
