"""Read a fixed-base arm from an MJCF file (MuJoCo's parser), and the three shipped arms.

:func:`from_mjcf` compiles the file with ``mujoco.MjModel.from_xml_path``
and reads the compiled model: MuJoCo has already resolved defaults, frames
(``body_pos``, ``body_quat``), inertial frames (``body_ipos``, ``body_iquat``,
``body_inertia``) and angle units, so phrikit only walks its body tree
(``body_parentid``, ``body_weldid``). The result is an :class:`~phrikit.robots.arm.Arm`.

What is read: hinge and slide joints (``jnt_axis``, ``jnt_pos``, ``qpos0``),
``dof_armature``, ``dof_damping``, ``jnt_range`` (where limited),
``jnt_actfrcrange`` (where limited), the custom numeric ``velocity_limit``,
the keyframe ``home``, ``opt.gravity``. Bodies without joints are welded to
their parent and their inertia merged into it; bodies welded to the world are
the fixed base and carry no dynamics. A tree (branches) is accepted; the
Jacobian then has zero columns for joints off the end-effector's branch.

What is refused, each with one :class:`~phrikit.errors.ParameterError`: a
missing or unparseable file, free and ball joints (phrikit's arms are fixed
base with scalar joints), joint springs, dry friction, gravity compensation
and equality constraints (they would change the dynamics without phrikit
modelling them), an unknown end-effector name, limit arrays of the wrong
size or sign.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.errors import ParameterError
from phrikit.robots.arm import Arm

__all__ = ["ARMS", "franka_panda", "from_mjcf", "kuka_iiwa14", "model_path", "ur5e"]


def _quat2mat(quat) -> np.ndarray:
    import mujoco

    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float))
    return out.reshape(3, 3)


def _relative_pose(model, top: int, body: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose ``(R, t)`` of ``body``'s frame in ``top``'s frame, composing ``body_pos``/``body_quat`` down the tree."""
    path = []
    b = body
    while b != top:
        path.append(b)
        b = int(model.body_parentid[b])
    R, t = np.eye(3), np.zeros(3)
    for b in reversed(path):
        t = t + R @ model.body_pos[b]
        R = R @ _quat2mat(model.body_quat[b])
    return R, t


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


def _refuse_unmodelled(model, path: str) -> None:
    import mujoco

    kinds = {int(mujoco.mjtJoint.mjJNT_FREE): "free", int(mujoco.mjtJoint.mjJNT_BALL): "ball"}
    for j in range(model.njnt):
        kind = kinds.get(int(model.jnt_type[j]))
        if kind is not None:
            raise ParameterError(
                f"joints.{model.joint(j).name or j}",
                f"{kind} joint in {path}",
                "hinge or slide joints only (phrikit arms have a fixed base and scalar joints)",
            )
    checks = [
        ("jnt_stiffness", model.jnt_stiffness, "joint stiffness 0 (joint springs are not modelled)"),
        ("dof_frictionloss", model.dof_frictionloss, "frictionloss 0 (dry joint friction is not modelled)"),
        ("body_gravcomp", model.body_gravcomp, "gravcomp 0 (gravity compensation is not modelled)"),
    ]
    for field, values, allowed in checks:
        if np.any(np.asarray(values) != 0):
            raise ParameterError(field, np.asarray(values).tolist(), allowed)
    if model.neq:
        raise ParameterError("equality", f"{model.neq} equality constraint(s) in {path}", "none (not modelled)")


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
    _refuse_unmodelled(model, where)
    n = int(model.njnt)
    if n == 0:
        raise ParameterError("path", where, "a model with at least one hinge or slide joint")
    hinge_type = int(mujoco.mjtJoint.mjJNT_HINGE)

    # The end-effector: a site first, else a body.
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, end_effector) if isinstance(end_effector, str) else -1
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, end_effector) if isinstance(end_effector, str) else -1
    if site >= 0:
        ee_body = int(model.site_bodyid[site])
        ee_R, ee_t = _quat2mat(model.site_quat[site]), np.array(model.site_pos[site])
    elif body > 0:
        ee_body, ee_R, ee_t = body, np.eye(3), np.zeros(3)
    else:
        sites = ", ".join(_names(model, "site", model.nsite)) or "none"
        bodies = ", ".join(_names(model, "body", model.nbody)[1:]) or "none"
        raise ParameterError("end_effector", end_effector, f"a site ({sites}) or body ({bodies}) of {where}")
    weld = model.body_weldid
    ee_root = int(weld[ee_body])
    if ee_root == 0:
        raise ParameterError(
            "end_effector", end_effector, "a site or body that moves (this one is welded to the world)"
        )
    R_w, t_w = _relative_pose(model, ee_root, ee_body)
    ee_pos, ee_rot = t_w + R_w @ ee_t, R_w @ ee_R

    def last_joint(b: int) -> int:
        return int(model.body_jntadr[b] + model.body_jntnum[b] - 1)

    parent, hinge, tree_rot, tree_pos, axis, anchor = [], [], [], [], [], []
    mass, com, inertia = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3, 3))
    for j in range(n):
        b = int(model.jnt_bodyid[j])
        if j > int(model.body_jntadr[b]):  # a body's later joints act in the frame its earlier ones moved
            parent.append(j - 1)
            R, t = np.eye(3), np.zeros(3)
        else:
            top = int(weld[model.body_parentid[b]])
            parent.append(last_joint(top) if top > 0 else -1)
            R, t = _relative_pose(model, top, b)
        tree_rot.append(R)
        tree_pos.append(t)
        hinge.append(int(model.jnt_type[j]) == hinge_type)
        axis.append(np.array(model.jnt_axis[j]))
        anchor.append(np.array(model.jnt_pos[j]))
    # Inertia of each moving body and everything welded to it, on the body's last joint (the body frame).
    for b in range(1, model.nbody):
        if weld[b] != b or model.body_jntnum[b] == 0:
            continue
        parts = [k for k in range(model.nbody) if weld[k] == b]
        ms, cs, Is = [], [], []
        for k in parts:
            R, t = _relative_pose(model, b, k)
            Q = R @ _quat2mat(model.body_iquat[k])
            ms.append(float(model.body_mass[k]))
            cs.append(t + R @ model.body_ipos[k])
            Is.append(Q @ np.diag(model.body_inertia[k]) @ Q.T)
        m_b = sum(ms)
        c_b = sum(m * c for m, c in zip(ms, cs, strict=True)) / m_b if m_b > 0 else np.zeros(3)
        I_b = sum(
            I + m * (np.dot(c - c_b, c - c_b) * np.eye(3) - np.outer(c - c_b, c - c_b))
            for m, c, I in zip(ms, cs, Is, strict=True)
        )
        j = last_joint(b)
        mass[j], com[j], inertia[j] = m_b, c_b, I_b

    qadr = model.jnt_qposadr
    dof = model.jnt_dofadr
    lo_hi = np.where(model.jnt_limited[:, None].astype(bool), model.jnt_range, [-np.inf, np.inf])
    frc = model.jnt_actfrcrange
    # A symmetric bound is what the controllers clip to; an asymmetric range gives its smaller side.
    frc_sym = np.minimum(-frc[:, 0], frc[:, 1])
    tau_default = np.where(model.jnt_actfrclimited.astype(bool), frc_sym, np.inf)
    try:
        vel_default = np.array(model.numeric("velocity_limit").data, dtype=float)
    except KeyError:
        vel_default = np.full(n, np.inf)
    if vel_default.shape != (n,) or not np.all(vel_default > 0):
        raise ParameterError(
            "velocity_limit", vel_default.tolist(), f"custom numeric data of {n} positive numbers in {where}"
        )
    try:
        home = np.array(model.key("home").qpos, dtype=float)
    except KeyError:
        home = np.array(model.qpos0, dtype=float)

    # The chain to the end-effector starts at the fixed body its first link hangs from.
    first = last_joint(ee_root)
    while parent[first] >= 0:
        first = parent[first]
    base_body = int(model.body_parentid[model.jnt_bodyid[first]])
    _, base_t = _relative_pose(model, 0, base_body)

    f64 = lambda x: jnp.asarray(np.asarray(x, dtype=float), dtype=jnp.float64)  # noqa: E731
    return Arm(
        name=name or Path(source).stem or "arm",
        joint_names=tuple(model.joint(j).name or f"joint{j}" for j in range(n)),
        parent=tuple(parent),
        hinge=tuple(hinge),
        has_anchor=tuple(bool(np.any(a != 0)) for a in anchor),
        ee_link=last_joint(ee_root),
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
        ee_pos=f64(ee_pos),
        ee_rot=f64(ee_rot),
        base_pos=f64(base_t),
        gravity_vector=f64(model.opt.gravity),
        armature=f64(model.dof_armature[dof]),
        damping=f64(model.dof_damping[dof]),
        position_limit=f64(_position_limit(position_limit, n, lo_hi)),
        velocity_limit=f64(_limit("velocity_limit", velocity_limit, n, vel_default)),
        torque_limit=f64(_limit("torque_limit", torque_limit, n, tau_default)),
        home=f64(home[qadr]),
        angle_unit=angle_unit,
    )


def from_mjcf(
    path,
    end_effector: str = "tcp",
    *,
    torque_limit=None,
    velocity_limit=None,
    position_limit=None,
) -> Arm:
    """A fixed-base arm from an MJCF file.

    Parameters
    ----------
    path : str or Path
        The MJCF file (meshes are not needed: only inertial data is read).
    end_effector : str
        Name of a site (preferred) or body whose origin is the end-effector
        point ``x`` and whose frame is the end-effector orientation.
    torque_limit : float or (n,) array, optional
        N m (N for a slide); default the joints' ``actuatorfrcrange``, ``inf``
        where a joint has none.
    velocity_limit : float or (n,) array, optional
        rad/s (m/s); default the file's custom numeric ``velocity_limit``, else ``inf``.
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
    """Path of a shipped arm's MJCF file (``"franka_panda"``, ``"ur5e"``, ``"kuka_iiwa14"``)."""
    v.choice("name", name, tuple(ARMS))
    return Path(str(resources.files("phrikit.robots") / "models" / f"{name}.xml"))


def franka_panda(**limits) -> Arm:
    """Franka Emika Panda, 7 joints, Franka Hand welded, end-effector ``tcp`` (robots/models/franka_panda.xml)."""
    return from_mjcf(model_path("franka_panda"), "tcp", **limits)


def ur5e(**limits) -> Arm:
    """Universal Robots UR5e, 6 joints, end-effector ``flange`` (the tool flange; robots/models/ur5e.xml)."""
    return from_mjcf(model_path("ur5e"), "flange", **limits)


def kuka_iiwa14(**limits) -> Arm:
    """KUKA LBR iiwa 14 R820, 7 joints, end-effector ``flange`` (the media flange; robots/models/kuka_iiwa14.xml)."""
    return from_mjcf(model_path("kuka_iiwa14"), "flange", **limits)


#: The shipped arms by name: ``ARMS[name]()`` builds one.
ARMS = {"franka_panda": franka_panda, "ur5e": ur5e, "kuka_iiwa14": kuka_iiwa14}
