"""Read a fixed-base arm from an MJCF file (MuJoCo's parser), and the shipped arms.

:func:`from_mjcf` compiles the file with ``mujoco.MjModel.from_xml_path``
and reads the compiled model: MuJoCo has already resolved defaults, frames,
inertial frames and angle units, so phrikit only walks its body tree. The
result is an :class:`~phrikit.robots.arm.Arm`.

The arm is the subtree of the end-effector's top body (``body_rootid``);
other subtrees of a scene (free objects, tables, a second robot) are left
out of it, named in ``Arm.left_out``, and stay in a MuJoCo plant's world.
Its controlled joints are ``joints`` (default: every joint of the subtree
not locked); every other joint of the subtree is locked, welded into its
link at the value given in ``lock`` (default its ``home`` keyframe value,
else ``qpos0``), so a hand's fingers become a rigid payload whose inertia is
part of the arm.

What is read and modelled exactly: hinge and slide joints (``jnt_axis``,
``jnt_pos``, ``qpos0``), ``dof_armature`` and ``dof_damping`` plus the
armature and damping of actuators on the joint (times ``gear^2``, as MuJoCo
adds them), ``jnt_range`` (where limited), the custom numeric
``velocity_limit``, the keyframe ``home``, ``opt.gravity``, bodies'
``gravcomp`` (gravity acts on ``(1 - gravcomp)`` of each body's mass), the
``gravity``, ``damper``, ``spring``, ``frictionloss``, ``equality`` and
``constraint`` disable flags (gravity, damping, friction or the refused
feature switched off). Dry joint friction (``dof_frictionloss``) is modelled
in the plant only, as a regularised Coulomb law
(:meth:`~phrikit.robots.arm.Arm.joint_friction`), not exactly as MuJoCo's
friction constraint; ``frictionloss="ignore"`` drops it. Torque limits: the smaller of the joint's ``actuatorfrcrange``
and its actuators' ``forcerange`` (or a motor's ``ctrlrange`` times its gain)
times ``gear``; ``Arm.torque_limit_source`` says which.

The file's actuators are replaced by phrikit's torque (a MuJoCo plant runs
the file with ``<flag actuation="disable"/>``), so their gains, bias terms
(position servos) and activation dynamics do not act; contacts and joint
limits are not part of the dynamics (a run stops at a joint limit).

What is refused, each with one :class:`~phrikit.errors.ParameterError`
naming the feature: free and ball joints in the arm; joint springs;
``frictionloss`` with ``frictionloss="refuse"``; nonlinear damping or
stiffness; tendons with stiffness, damping, armature, friction or limits
acting on the arm's joints; fluid forces (``density``, ``viscosity``);
sleeping; equality constraints on the arm's joints or bodies; armature or
damping of actuators with other transmissions; actuator gravity
compensation with actuation disabled; plugins and flexes; an unknown
end-effector, joint or lock; limit arrays of the wrong size or sign.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.errors import ParameterError
from phrikit.robots.arm import FRICTION_VELOCITY, Arm

__all__ = ["ARMS", "franka_fr3", "franka_panda", "from_mjcf", "kuka_iiwa14", "model_path", "ur5e"]

#: What ``frictionloss=`` accepts: model a file's dry joint friction in the plant, load the arm without it, or refuse.
FRICTIONLOSS = ("model", "ignore", "refuse")


def _names(model, kind: str, count: int) -> list[str]:
    return [getattr(model, kind)(i).name for i in range(count)]


def _load(path: Any):
    import mujoco

    file = Path(path)
    if not file.is_file():
        raise ParameterError("path", str(path), "an existing MJCF file")
    try:
        return mujoco.MjModel.from_xml_path(str(file))
    except Exception as exc:  # MuJoCo raises ValueError for XML and compile errors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError("path", str(path), f"an MJCF file MuJoCo can compile (MuJoCo says: {first})") from None


def _joint_name(model, j: int) -> str:
    return model.joint(j).name or f"joint{j}"


def _body_name(model, b: int) -> str:
    return model.body(b).name or f"body{b}"


def _find_end_effector(model, end_effector, where: str) -> tuple[int, np.ndarray, np.ndarray]:
    """The end-effector's body, and its frame in that body: a site first, else a body."""
    import mujoco

    named = isinstance(end_effector, str)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, end_effector) if named else -1
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, end_effector) if named else -1
    if site >= 0:
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, np.asarray(model.site_quat[site], dtype=float))
        return int(model.site_bodyid[site]), R.reshape(3, 3), np.array(model.site_pos[site])
    if body > 0:
        return body, np.eye(3), np.zeros(3)
    sites = ", ".join(_names(model, "site", model.nsite)) or "none"
    bodies = ", ".join(_names(model, "body", model.nbody)[1:]) or "none"
    raise ParameterError("end_effector", end_effector, f"a site ({sites}) or body ({bodies}) of {where}")


def _home(model) -> np.ndarray:
    try:
        return np.array(model.key("home").qpos, dtype=float)
    except KeyError:
        return np.array(model.qpos0, dtype=float)


def _select_joints(model, arm_joints: list[int], joints, lock, where: str) -> tuple[list[int], dict[int, float]]:
    """The controlled joints (file order) and the locked ones with their values, rad or m."""
    names = {_joint_name(model, j): j for j in arm_joints}
    listing = ", ".join(names) or "none"
    locked: dict[int, float] = {}
    if lock is not None:
        if not isinstance(lock, Mapping):
            raise ParameterError("lock", lock, "a mapping {joint name: value in rad or m}")
        for key, value in lock.items():
            if key not in names:
                raise ParameterError(f"lock.{key}", value, f"a joint of the arm in {where} ({listing})")
            j = names[key]
            val = v.number(f"lock.{key}", value)
            if model.jnt_limited[j] and not model.jnt_range[j, 0] <= val <= model.jnt_range[j, 1]:
                lo, hi = model.jnt_range[j]
                raise ParameterError(f"lock.{key}", value, f"a value within the joint's range [{lo:g}, {hi:g}]")
            locked[j] = val
    if joints is None:
        controlled = [j for j in arm_joints if j not in locked]
    else:
        if isinstance(joints, str) or not isinstance(joints, Sequence):
            raise ParameterError("joints", joints, "a list of joint names")
        for key in joints:
            if key not in names:
                raise ParameterError("joints", key, f"a joint of the arm in {where} ({listing})")
            if names[key] in locked:
                raise ParameterError("joints", key, "a joint that is not also in lock")
        if len(set(joints)) != len(joints):
            raise ParameterError("joints", list(joints), "joint names without repeats")
        controlled = [names[key] for key in joints]
        if controlled != sorted(controlled):
            order = [key for key in names if key in set(joints)]
            raise ParameterError("joints", list(joints), f"the joints in the file's order ({', '.join(order)})")
        home = _home(model)
        for j in arm_joints:  # the rest are a payload, held where the home keyframe (else qpos0) puts them
            if j not in controlled and j not in locked:
                locked[j] = float(home[model.jnt_qposadr[j]])
    if not controlled:
        raise ParameterError("joints", joints, f"at least one joint of the arm in {where} left unlocked")
    moving = {int(model.jnt_bodyid[j]) for j in controlled}
    for j in locked:
        if int(model.jnt_bodyid[j]) in moving:
            b = _body_name(model, int(model.jnt_bodyid[j]))
            raise ParameterError(
                f"lock.{_joint_name(model, j)}", locked[j], f"every joint of body {b} locked or none of them"
            )
    return controlled, locked


def _refuse_unmodelled(model, data, controlled, locked, top, in_arm, frictionloss: str, where: str) -> None:
    """One :class:`ParameterError` for the first feature that would change the arm's dynamics unmodelled."""
    import mujoco

    dsbl, enbl = mujoco.mjtDisableBit, mujoco.mjtEnableBit
    off = lambda bit: bool(model.opt.disableflags & int(bit))  # noqa: E731
    constraint = not off(dsbl.mjDSBL_CONSTRAINT)
    spring, damper = not off(dsbl.mjDSBL_SPRING), not off(dsbl.mjDSBL_DAMPER)
    friction, limit = constraint and not off(dsbl.mjDSBL_FRICTIONLOSS), constraint and not off(dsbl.mjDSBL_LIMIT)
    equality = constraint and not off(dsbl.mjDSBL_EQUALITY)
    ours = set(controlled)
    for j in controlled:
        name, dof = _joint_name(model, j), int(model.jnt_dofadr[j])
        field = f"joints.{name}"
        if spring and model.jnt_stiffness[j] != 0:
            raise ParameterError(f"{field}.stiffness", float(model.jnt_stiffness[j]),
                                 f"0 in {where} (joint springs, with their springref, are not modelled)")
        if spring and np.any(model.jnt_stiffnesspoly[j] != 0):
            raise ParameterError(f"{field}.stiffnesspoly", model.jnt_stiffnesspoly[j].tolist(),
                                 "0 (nonlinear joint stiffness is not modelled)")
        if damper and np.any(model.dof_dampingpoly[dof] != 0):
            raise ParameterError(f"{field}.dampingpoly", model.dof_dampingpoly[dof].tolist(),
                                 "0 (nonlinear joint damping is not modelled)")
        if friction and frictionloss == "refuse" and model.dof_frictionloss[dof] != 0:
            raise ParameterError(
                f"{field}.frictionloss", float(model.dof_frictionloss[dof]),
                f'0 in {where} with frictionloss="refuse": pass frictionloss="model" to model the dry friction in '
                'the plant, frictionloss="ignore" to load the arm without it, or remove it from the file',
            )
    # A tendon acts on the arm where its length changes with a controlled joint (its Jacobian column is not 0).
    qvel = np.zeros(model.nv)
    qvel[model.jnt_dofadr[controlled]] = np.random.default_rng(0).normal(size=len(controlled))
    data.qvel[:] = qvel
    mujoco.mj_fwdVelocity(model, data)
    for t in range(model.ntendon):
        if data.ten_velocity[t] == 0:
            continue
        field = f"tendons.{model.tendon(t).name or t}"
        for attr, on, what in [
            ("stiffness", spring, "tendon springs"), ("stiffnesspoly", spring, "tendon springs"),
            ("damping", damper, "tendon damping"), ("dampingpoly", damper, "tendon damping"),
            ("armature", True, "tendon armature"), ("frictionloss", friction, "tendon friction"),
            ("limited", limit, "tendon limits"),
        ]:
            value = np.asarray(getattr(model, f"tendon_{attr}")[t])
            if on and np.any(value != 0):
                raise ParameterError(f"{field}.{attr}", value.tolist(),
                                     f"0 on a tendon that moves the arm's joints ({what} are not modelled)")
    if model.opt.density > 0 or model.opt.viscosity > 0:
        which = "density" if model.opt.density > 0 else "viscosity"
        raise ParameterError(f"option.{which}", float(getattr(model.opt, which)),
                             "0 (fluid forces on the arm are not modelled)")
    if model.opt.enableflags & int(enbl.mjENBL_SLEEP):
        raise ParameterError("option.flag.sleep", "enable", "disable (sleeping freezes bodies at rest; not modelled)")
    if model.nplugin:
        raise ParameterError("plugin", f"{model.nplugin} plugin(s) in {where}", "none (plugins are not modelled)")
    if model.nflex and np.any(in_arm[model.flex_vertbodyid]):
        raise ParameterError("flex", f"a flex attached to the arm in {where}", "none (flexes are not modelled)")
    if model.ngravcomp and off(dsbl.mjDSBL_ACTUATION):
        for j in controlled:
            if model.jnt_actgravcomp[j]:
                raise ParameterError(
                    f"joints.{_joint_name(model, j)}.actuatorgravcomp", True,
                    "false with actuation disabled (MuJoCo then drops this joint's gravity compensation only; "
                    "not modelled)",
                )
    joint_trn = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
    for a in range(model.nu):
        passive = {k: np.asarray(getattr(model, f"actuator_{k}")[a]) for k in ("armature", "damping", "dampingpoly")}
        if not any(np.any(x != 0) for x in passive.values()):
            continue
        field = f"actuators.{model.actuator(a).name or a}"
        target = int(model.actuator_trnid[a, 0])
        if int(model.actuator_trntype[a]) not in joint_trn:
            attr = next(k for k, x in passive.items() if np.any(x != 0))
            raise ParameterError(f"{field}.{attr}", passive[attr].tolist(),
                                 "0 on actuators without a joint transmission (not modelled)")
        if target in ours and damper and np.any(passive["dampingpoly"] != 0):
            raise ParameterError(f"{field}.dampingpoly", passive["dampingpoly"].tolist(),
                                 "0 (nonlinear actuator damping is not modelled)")
    if not equality:
        return
    eq = mujoco.mjtEq
    for e in range(model.neq):
        if not model.eq_active0[e]:
            continue
        kind, o1, o2 = int(model.eq_type[e]), int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        label = f"equality constraint {model.eq(e).name or e} in {where}"
        if kind == int(eq.mjEQ_JOINT):
            pair = [j for j in (o1, o2) if j >= 0]
            held = [j for j in pair if j in locked]
            if any(j in ours for j in pair) or 0 < len(held) < len(pair):
                coupled = ", ".join(_joint_name(model, j) for j in pair)
                raise ParameterError("equality", f"{label} on {coupled}", (
                    "constraints that couple only locked joints (not modelled otherwise): lock these with lock=, "
                    "or leave them out of joints="))
            if held:
                y = locked[o1] - model.qpos0[model.jnt_qposadr[o1]]
                x = locked[o2] - model.qpos0[model.jnt_qposadr[o2]] if o2 >= 0 else 0.0
                coef = model.eq_data[e, :5]
                residual = y - sum(c * x**k for k, c in enumerate(coef))
                if abs(residual) > 1e-9:
                    raise ParameterError(f"lock.{_joint_name(model, o1)}", locked[o1],
                                         f"lock values that satisfy {label} (off by {residual:.3g})")
        elif kind in (int(eq.mjEQ_CONNECT), int(eq.mjEQ_WELD)):
            bodies = [o if model.eq_objtype[e] == int(mujoco.mjtObj.mjOBJ_BODY) else int(model.site_bodyid[o])
                      for o in (o1, o2) if o >= 0]
            if any(in_arm[b] and top[b] > 0 for b in bodies):
                raise ParameterError("equality", label, "constraints on bodies that do not move with the arm")
        elif kind == int(eq.mjEQ_TENDON):
            if any(t >= 0 and data.ten_velocity[t] != 0 for t in (o1, o2)):
                raise ParameterError("equality", label, "constraints on tendons that do not move the arm's joints")
        else:
            raise ParameterError("equality", label, "joint, connect, weld or tendon constraints off the arm")


def _torque_limits(model, controlled: list[int]) -> tuple[np.ndarray, tuple[str, ...]]:
    """Default torque limits (N m or N) of the controlled joints and where each came from.

    The joint's ``actuatorfrcrange`` bounds the sum of its actuators' forces;
    an actuator bounds its own by ``forcerange``, or for a motor (fixed gain,
    no bias, no dynamics) by ``ctrlrange`` times its gain; both times
    ``|gear|``. The smaller bound applies; an asymmetric range gives its
    smaller side (a symmetric bound is what the controllers clip to).
    """
    import mujoco

    joint_trn = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
    motor = (int(mujoco.mjtGain.mjGAIN_FIXED), int(mujoco.mjtBias.mjBIAS_NONE), int(mujoco.mjtDyn.mjDYN_NONE))
    limits, sources = [], []
    for j in controlled:
        candidates = []
        if model.jnt_actfrclimited[j]:
            candidates.append((min(-model.jnt_actfrcrange[j, 0], model.jnt_actfrcrange[j, 1]), "actuatorfrcrange"))
        acts = [a for a in range(model.nu)
                if int(model.actuator_trntype[a]) in joint_trn and int(model.actuator_trnid[a, 0]) == j]
        total, kinds = 0.0, []
        for a in acts:
            gear = abs(float(model.actuator_gear[a, 0]))
            kind = (int(model.actuator_gaintype[a]), int(model.actuator_biastype[a]), int(model.actuator_dyntype[a]))
            if model.actuator_forcelimited[a]:
                lo, hi = model.actuator_forcerange[a]
                total, kinds = total + gear * min(-lo, hi), [*kinds, "forcerange"]
            elif model.actuator_ctrllimited[a] and kind == motor:
                lo, hi = model.actuator_ctrlrange[a]
                total, kinds = total + gear * abs(model.actuator_gainprm[a, 0]) * min(-lo, hi), [*kinds, "ctrlrange"]
            else:  # one unbounded actuator leaves the joint unbounded by its actuators
                kinds = []
                break
        if kinds:
            candidates.append((total, "forcerange" if "forcerange" in kinds else "ctrlrange"))
        candidates = [(float(x), s) for x, s in candidates if x > 0]
        best = min(candidates, default=(np.inf, "none"))
        limits.append(best[0])
        sources.append(best[1])
    return np.array(limits), tuple(sources)


def _limit(field: str, value, n: int, default: np.ndarray) -> np.ndarray:
    if value is None:
        return default
    arr = v.np_array(field, value)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(field, value, f"a positive scalar or a vector of length {n} (got shape {arr.shape})")
    if not np.all(arr > 0):
        raise ParameterError(field, value, "all entries > 0")
    return arr


def _position_limit(value, n: int, default: np.ndarray) -> np.ndarray:
    if value is None:
        return default
    arr = v.np_array("position_limit", value)
    if arr.shape != (n, 2):
        raise ParameterError("position_limit", value, f"an array of shape ({n}, 2): [lower, upper] per joint")
    if not np.all(arr[:, 0] < arr[:, 1]):
        raise ParameterError("position_limit", value, "lower < upper on every joint")
    return arr


def arm_from_model(
    model,
    end_effector: str = "tcp",
    *,
    joints: Sequence[str] | None = None,
    lock: Mapping[str, float] | None = None,
    frictionloss: str = "model",
    friction_velocity: float = FRICTION_VELOCITY,
    torque_limit=None,
    velocity_limit=None,
    position_limit=None,
    source: str = "",
    name: str | None = None,
    angle_unit: str = "radian",
) -> Arm:
    """:func:`from_mjcf` for an already compiled ``mujoco.MjModel`` (same arguments and checks)."""
    import mujoco

    where = source or "the model"
    v.choice("frictionloss", frictionloss, FRICTIONLOSS)
    friction_velocity = v.number("friction_velocity", friction_velocity, positive=True)
    ee_body, ee_R, ee_t = _find_end_effector(model, end_effector, where)
    root = int(model.body_rootid[ee_body])
    in_arm = np.asarray(model.body_rootid) == root
    in_arm[0] = False
    arm_joints = [j for j in range(model.njnt) if in_arm[model.jnt_bodyid[j]]]
    kinds = {int(mujoco.mjtJoint.mjJNT_FREE): "free", int(mujoco.mjtJoint.mjJNT_BALL): "ball"}
    for j in arm_joints:
        kind = kinds.get(int(model.jnt_type[j]))
        if kind is not None:
            raise ParameterError(
                f"joints.{_joint_name(model, j)}",
                f"{kind} joint in {where}",
                "hinge or slide joints only (phrikit arms have a fixed base and scalar joints)",
            )
    if not arm_joints:
        raise ParameterError(
            "end_effector", end_effector, f"a site or body that moves (this one is welded to the world in {where})"
        )
    controlled, locked = _select_joints(model, arm_joints, joints, lock, where)
    n = len(controlled)
    qadr = np.asarray(model.jnt_qposadr)[controlled]
    dof = np.asarray(model.jnt_dofadr)[controlled]

    # The reference configuration: qpos0, the locked joints at their values. Every body's frame there, in the
    # world, gives the fixed transforms between links (the controlled joints add no displacement at qpos0).
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    for j, value in locked.items():
        data.qpos[model.jnt_qposadr[j]] = value
    mujoco.mj_fwdPosition(model, data)
    xpos, xmat = np.array(data.xpos), np.array(data.xmat).reshape(-1, 3, 3)

    def relative(top: int, body: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose ``(R, t)`` of ``body``'s frame in ``top``'s frame at the reference configuration."""
        return xmat[top].T @ xmat[body], xmat[top].T @ (xpos[body] - xpos[top])

    # top[b]: the body whose controlled joints move b (b itself or its nearest such ancestor); 0: the fixed base.
    moving = np.zeros(model.nbody, dtype=bool)
    moving[np.asarray(model.jnt_bodyid)[controlled]] = True
    top = np.zeros(model.nbody, dtype=int)
    for b in range(1, model.nbody):  # MuJoCo numbers parents before children
        top[b] = b if moving[b] else top[model.body_parentid[b]]
    if top[ee_body] == 0:
        raise ParameterError(
            "end_effector", end_effector, "a site or body that moves (this one is welded to the world)"
        )
    _refuse_unmodelled(model, data, controlled, locked, top, in_arm, frictionloss, where)
    link = {j: i for i, j in enumerate(controlled)}

    def last_link(b: int) -> int:
        return max(link[j] for j in controlled if model.jnt_bodyid[j] == b)

    parent, hinge, tree_rot, tree_pos, axis, anchor = [], [], [], [], [], []
    hinge_type = int(mujoco.mjtJoint.mjJNT_HINGE)
    for i, j in enumerate(controlled):
        b = int(model.jnt_bodyid[j])
        if i > 0 and int(model.jnt_bodyid[controlled[i - 1]]) == b:  # later joints act in the frame earlier ones moved
            parent.append(i - 1)
            R, t = np.eye(3), np.zeros(3)
        else:
            up = int(top[model.body_parentid[b]])
            parent.append(last_link(up) if up > 0 else -1)
            R, t = relative(up, b)
        tree_rot.append(R)
        tree_pos.append(t)
        hinge.append(int(model.jnt_type[j]) == hinge_type)
        axis.append(np.array(model.jnt_axis[j]))
        anchor.append(np.array(model.jnt_pos[j]))

    # Inertia of each moving body and everything that moves with it, on its last joint (the body frame); the part
    # gravity acts on is (1 - gravcomp) of each body, where gravity is on.
    gravity_on = not model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    gravcomp = np.asarray(model.body_gravcomp) if gravity_on else np.zeros(model.nbody)
    mass, com, inertia = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3, 3))
    g_mass, g_com = np.zeros(n), np.zeros((n, 3))
    quat = np.zeros(9)
    for b in np.flatnonzero(moving):
        ms, cs, Is, ws = [], [], [], []
        for k in np.flatnonzero(in_arm & (top == b)):
            R, t = relative(b, k)
            mujoco.mju_quat2Mat(quat, np.asarray(model.body_iquat[k], dtype=float))
            Q = R @ quat.reshape(3, 3)
            ms.append(float(model.body_mass[k]))
            cs.append(t + R @ model.body_ipos[k])
            Is.append(Q @ np.diag(model.body_inertia[k]) @ Q.T)
            ws.append(1.0 - float(gravcomp[k]))
        m_b = sum(ms)
        c_b = sum(m * c for m, c in zip(ms, cs, strict=True)) / m_b if m_b > 0 else np.zeros(3)
        I_b = sum(
            I + m * (np.dot(c - c_b, c - c_b) * np.eye(3) - np.outer(c - c_b, c - c_b))
            for m, c, I in zip(ms, cs, Is, strict=True)
        )
        i = last_link(b)
        mass[i], com[i], inertia[i] = m_b, c_b, I_b
        g_mass[i] = sum(w * m for w, m in zip(ws, ms, strict=True))
        g_com[i] = sum(w * m * c for w, m, c in zip(ws, ms, cs, strict=True)) / g_mass[i] if g_mass[i] else 0.0
    compensated = bool(np.any(gravcomp[in_arm & (top > 0)] != 0))

    # Passive terms: the joints' armature and damping, plus those of the actuators driving them (times gear^2).
    armature = np.array(model.dof_armature[dof], dtype=float)
    damping = np.array(model.dof_damping[dof], dtype=float)
    joint_trn = (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT))
    for a in range(model.nu):
        target = int(model.actuator_trnid[a, 0])
        if int(model.actuator_trntype[a]) in joint_trn and target in link:
            gear2 = float(model.actuator_gear[a, 0]) ** 2
            armature[link[target]] += gear2 * float(model.actuator_armature[a])
            damping[link[target]] += gear2 * float(model.actuator_damping[a])
    if model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_DAMPER):
        damping[:] = 0.0
    # Dry friction acts where MuJoCo's friction constraints would: neither the frictionloss nor the constraint
    # flag disabled.
    dsbl = mujoco.mjtDisableBit
    friction_on = not model.opt.disableflags & int(dsbl.mjDSBL_FRICTIONLOSS | dsbl.mjDSBL_CONSTRAINT)
    friction = np.array(model.dof_frictionloss[dof], dtype=float)
    if frictionloss == "ignore" or not friction_on:
        friction[:] = 0.0

    lo_hi = np.where(model.jnt_limited[controlled, None].astype(bool), model.jnt_range[controlled], [-np.inf, np.inf])
    tau_default, tau_source = _torque_limits(model, controlled)
    if torque_limit is not None:
        tau_source = ("argument",) * n
    try:
        vel_default = np.array(model.numeric("velocity_limit").data, dtype=float)
    except KeyError:
        vel_default = np.full(n, np.inf)
    if vel_default.shape == (len(arm_joints),) and len(arm_joints) != n:  # one per joint of the file's arm
        vel_default = vel_default[[arm_joints.index(j) for j in controlled]]
    if vel_default.shape != (n,) or not np.all(vel_default > 0):
        raise ParameterError(
            "velocity_limit", vel_default.tolist(), f"custom numeric data of {n} positive numbers in {where}"
        )
    home = _home(model)

    # The chain to the end-effector starts at the fixed body its first link hangs from.
    first = last_link(int(top[ee_body]))
    while parent[first] >= 0:
        first = parent[first]
    base_body = int(model.body_parentid[model.jnt_bodyid[controlled[first]]])
    R_e, t_e = relative(int(top[ee_body]), ee_body)
    others = [b for b in range(1, model.nbody) if model.body_parentid[b] == 0 and b != root]

    f64 = lambda x: jnp.asarray(np.asarray(x, dtype=float), dtype=jnp.float64)  # noqa: E731
    return Arm(
        name=name or Path(source).stem or "arm",
        joint_names=tuple(_joint_name(model, j) for j in controlled),
        parent=tuple(parent),
        hinge=tuple(hinge),
        has_anchor=tuple(bool(np.any(a != 0)) for a in anchor),
        ee_link=last_link(int(top[ee_body])),
        end_effector=end_effector,
        source=str(source),
        tree_rot=f64(tree_rot),
        tree_pos=f64(tree_pos),
        axis=f64(axis),
        anchor=f64(anchor),
        qpos0=f64(model.qpos0[qadr]),
        mass=f64(mass),
        com=f64(com),
        inertia=f64(inertia),
        ee_pos=f64(t_e + R_e @ ee_t),
        ee_rot=f64(R_e @ ee_R),
        base_pos=f64(xpos[base_body]),
        gravity_vector=f64(model.opt.gravity if gravity_on else np.zeros(3)),
        armature=f64(armature),
        damping=f64(damping),
        position_limit=f64(_position_limit(position_limit, n, lo_hi)),
        velocity_limit=f64(_limit("velocity_limit", velocity_limit, n, vel_default)),
        torque_limit=f64(_limit("torque_limit", torque_limit, n, tau_default)),
        home=f64(home[qadr]),
        angle_unit=angle_unit,
        gravity_mass=f64(g_mass) if compensated else None,
        gravity_com=f64(g_com) if compensated else None,
        torque_limit_source=tau_source,
        locked=tuple((_joint_name(model, j), float(locked[j])) for j in sorted(locked)),
        left_out=tuple(_body_name(model, b) for b in others),
        frictionloss=f64(friction) if np.any(friction > 0) else None,
        friction_velocity=friction_velocity,
    )


def from_mjcf(
    path,
    end_effector: str = "tcp",
    *,
    joints: Sequence[str] | None = None,
    lock: Mapping[str, float] | None = None,
    frictionloss: str = "model",
    friction_velocity: float = FRICTION_VELOCITY,
    torque_limit=None,
    velocity_limit=None,
    position_limit=None,
) -> Arm:
    """A fixed-base arm from an MJCF file.

    Parameters
    ----------
    path : str or Path
        The MJCF file (meshes are not needed: only inertial data is read). A
        scene may hold more than the arm: subtrees other than the
        end-effector's are left out (``Arm.left_out``).
    end_effector : str
        Name of a site (preferred) or body whose origin is the end-effector
        point ``x`` and whose frame is the end-effector orientation.
    joints : list of str, optional
        The controlled joints, in the file's order; default every joint of
        the arm not in ``lock``. The others are locked at the home keyframe's
        value (else ``qpos0``) unless ``lock`` gives one: a hand's fingers
        then move with the hand as a rigid payload.
    lock : dict of str to float, optional
        Joints welded into their link at a value, rad or m (within the joint's
        range; every joint of a body or none). An equality constraint that
        couples only locked joints is accepted where the values satisfy it.
    frictionloss : {"model", "ignore", "refuse"}
        The joints' dry friction (``frictionloss``, N m or N). ``"model"``
        (default): the plant applies it as the regularised Coulomb torque
        ``-f_loss tanh(qdot / v_s)``, ``v_s = FRICTION_VELOCITY`` (0.01 rad/s
        or m/s; :meth:`~phrikit.robots.arm.Arm.joint_friction`); the
        controllers' model (``forward_dynamics``) does not contain it, as a
        real arm's friction is unknown to its controller. ``"ignore"``: a
        frictionless arm. ``"refuse"``: raise where a joint has it.
    friction_velocity : float
        ``v_s``, rad/s (m/s on a slide), > 0. Smaller follows MuJoCo's
        friction constraint more closely (the agreement scales with it) but
        steepens the law near rest: keep ``dt f_loss / (v_s I)`` under about
        2.8 for RK4 (``I`` the joint's inertia, kg m^2; ``dt`` the plant step, s).
    torque_limit : float or (n,) array, optional
        N m (N for a slide); default the smaller of the joint's
        ``actuatorfrcrange`` and the sum of its actuators' ``forcerange`` (a
        motor's ``ctrlrange`` times its gain) times ``|gear|``, ``inf`` where
        a joint has neither (``Arm.torque_limit_source`` says which).
    velocity_limit : float or (n,) array, optional
        rad/s (m/s); default the file's custom numeric ``velocity_limit`` (one
        per controlled joint, or per joint of the arm), else ``inf``.
    position_limit : (n, 2) array, optional
        rad (m); default the joints' ``range`` where limited, else ``-inf, inf``.

    Returns
    -------
    Arm
    """
    model = _load(path)
    return arm_from_model(
        model,
        end_effector,
        joints=joints,
        lock=lock,
        frictionloss=frictionloss,
        friction_velocity=friction_velocity,
        torque_limit=torque_limit,
        velocity_limit=velocity_limit,
        position_limit=position_limit,
        source=str(path),
        angle_unit=_angle_unit(path),
    )


def _angle_unit(path) -> str:
    """``"degree"`` or ``"radian"``: how the file's ``<compiler angle=...>`` (default degrees) reads its angles."""
    import mujoco

    try:
        return "degree" if mujoco.MjSpec.from_file(str(path)).compiler.degree else "radian"
    except Exception:  # the file compiled already; a spec it cannot parse only loses the hint
        return "radian"


def model_path(name: str) -> Path:
    """Path of a shipped arm's MJCF file (``"franka_panda"``, ``"franka_fr3"``, ``"ur5e"``, ``"kuka_iiwa14"``)."""
    v.choice("name", name, tuple(ARMS))
    return Path(str(resources.files("phrikit.robots") / "models" / f"{name}.xml"))


def franka_panda(**options) -> Arm:
    """Franka Emika Panda, 7 joints, Franka Hand welded, end-effector ``tcp`` (robots/models/franka_panda.xml).

    ``options``: the keyword arguments of :func:`from_mjcf` (limits, ``joints``, ``lock``).
    """
    return from_mjcf(model_path("franka_panda"), "tcp", **options)


def franka_fr3(**options) -> Arm:
    """Franka Research 3, 7 joints, Franka Hand welded, end-effector ``tcp`` (robots/models/franka_fr3.xml).

    The model libfranka reports: the FR3's links with the hand as its
    end-effector load (0.73 kg). ``options`` as for :func:`franka_panda`.
    """
    return from_mjcf(model_path("franka_fr3"), "tcp", **options)


def ur5e(**options) -> Arm:
    """Universal Robots UR5e, 6 joints, end-effector ``flange`` (the tool flange; robots/models/ur5e.xml)."""
    return from_mjcf(model_path("ur5e"), "flange", **options)


def kuka_iiwa14(**options) -> Arm:
    """KUKA LBR iiwa 14 R820, 7 joints, end-effector ``flange`` (the media flange; robots/models/kuka_iiwa14.xml)."""
    return from_mjcf(model_path("kuka_iiwa14"), "flange", **options)


#: The shipped arms by name: ``ARMS[name]()`` builds one.
ARMS = {"franka_panda": franka_panda, "franka_fr3": franka_fr3, "ur5e": ur5e, "kuka_iiwa14": kuka_iiwa14}
