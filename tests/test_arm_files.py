"""Arm files as they come (issue #22): every dynamics feature refused or modelled, hands, scenes, torque limits.

Each MuJoCo feature that changes an arm's dynamics is switched on alone in a
small three-joint model; ``from_mjcf`` either refuses it with one line naming
it, or agrees with MuJoCo's C library to 1e-9 at a few random states: the
mass matrix (``mj_fullM``), the bias without gravity compensation
(``qfrc_bias - qfrc_gravcomp``: phrikit's ``bias`` holds the net gravity) and
the forward dynamics (``qacc`` of ``mj_forward`` under ``qfrc_applied``).
The file's actuators are replaced by phrikit's torque, so where a file has
actuators the oracle runs it as the MuJoCo plant does, actuation disabled.
"""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest

import phrikit as pk
from phrikit.errors import ParameterError
from phrikit.experiments import ExperimentFileError, parse_experiment
from phrikit.experiments.runner import build_robot
from phrikit.robots import from_mjcf
from test_arms import assert_rel, compiled, random_states

RTOL = 1e-9
N_STATES = 6

ARM = """
<mujoco model="feature">
  <compiler angle="radian"/>
  <option gravity="0.3 -0.2 -9.81" {option}>{flags}</option>
  <worldbody>
    <body name="base" pos="0 0 0.1">
      <body name="l1" pos="0 0 0.2" gravcomp="{gc1}">
        <joint name="j1" axis="0 0 1" damping="0.3" armature="0.05" {j1}/>
        <inertial mass="2" pos="0.05 0.01 0.1" diaginertia="0.03 0.02 0.01"/>
        <body name="l2" pos="0 0 0.3" quat="0.7 0.7 0 0">
          <joint name="j2" axis="0 1 0" damping="0.2" {j2}/>
          <inertial mass="1.2" pos="0.15 0 0.02" diaginertia="0.01 0.015 0.012"/>
          <body name="l3" pos="0.3 0 0" gravcomp="{gc3}">
            <joint name="j3" type="slide" axis="1 0 0" range="-0.1 0.1" {j3}/>
            <inertial mass="0.5" pos="0.05 0 0" diaginertia="0.002 0.003 0.002"/>
            <site name="tcp" pos="0.1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  {extra}
</mujoco>
"""

TENDON = '<tendon><fixed name="t" {0}><joint joint="j1" coef="1"/><joint joint="j2" coef="0.5"/></fixed></tendon>'


def _arm_xml(**parts) -> str:
    fields = dict(option="", flags="", gc1="0", gc3="0", j1="", j2="", j3="", extra="")
    return ARM.format(**(fields | parts))


def _write(tmp_path, text: str, name: str = "arm.xml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _ours(arm, q, qd, tau) -> dict[str, np.ndarray]:
    def one(q, qd, tau):
        return dict(M=arm.mass_matrix(q), bias=arm.bias(q, qd), qdd=arm.forward_dynamics(q, qd, tau),
                    x=arm.forward_kinematics(q))

    return {k: np.asarray(val) for k, val in compiled(jax.vmap(one), q, qd, tau)(q, qd, tau).items()}


def _mujoco(model, q, qd, tau, site: str = "tcp") -> dict[str, np.ndarray]:
    """MuJoCo's M, bias without gravity compensation, qacc under ``qfrc_applied = tau`` and the site."""
    d = mujoco.MjData(model)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    out = {k: [] for k in ("M", "bias", "qdd", "x")}
    for qi, qdi, ti in zip(q, qd, tau, strict=True):
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = qi, qdi, ti
        mujoco.mj_forward(model, d)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, d, M)
        out["M"].append(M)
        out["bias"].append(d.qfrc_bias - d.qfrc_gravcomp)
        out["qdd"].append(d.qacc.copy())
        out["x"].append(d.site_xpos[sid].copy())
    return {k: np.array(val) for k, val in out.items()}


def _agree(arm, model, seed: int = 3):
    q, qd, tau = random_states(arm, seed=seed, n_states=N_STATES)
    q[:, 2] = np.clip(q[:, 2], -0.09, 0.09)  # inside the slide's range: no limit constraint acts in MuJoCo
    ours, theirs = _ours(arm, q, qd, tau), _mujoco(model, q, qd, tau)
    for key in ("M", "bias", "qdd", "x"):
        assert_rel(ours[key], theirs[key], rtol=RTOL, what=key)


# --- each feature alone: refused, with its message ---------------------------------------------------

REFUSED = {
    "joint stiffness": (dict(j2='stiffness="5"'), "joints.j2.stiffness", "joint springs"),
    "springref with stiffness": (dict(j2='stiffness="5" springref="0.3"'), "joints.j2.stiffness", "springref"),
    "nonlinear stiffness": (dict(j2='stiffness="0 2"'), "joints.j2.stiffnesspoly", "nonlinear joint stiffness"),
    "nonlinear damping": (dict(j3='damping="0.3 1"'), "joints.j3.dampingpoly", "nonlinear joint damping"),
    "frictionloss refused": (dict(j1='frictionloss="0.5"', load=dict(frictionloss="refuse")), "joints.j1.frictionloss",
                             'frictionloss="refuse": pass frictionloss="model" .* frictionloss="ignore"'),
    "tendon stiffness": (dict(extra=TENDON.format('stiffness="3"')), "tendons.t.stiffness", "tendon springs"),
    "tendon damping": (dict(extra=TENDON.format('damping="3"')), "tendons.t.damping", "tendon damping"),
    "tendon armature": (dict(extra=TENDON.format('armature="0.2"')), "tendons.t.armature", "tendon armature"),
    "tendon frictionloss": (dict(extra=TENDON.format('frictionloss="1"')), "tendons.t.frictionloss", "friction"),
    "tendon limits": (dict(extra=TENDON.format('range="-1 1"')), "tendons.t.limited", "tendon limits"),
    "density": (dict(option='density="1.2"'), "option.density", "fluid forces"),
    "viscosity": (dict(option='viscosity="0.1"'), "option.viscosity", "fluid forces"),
    "sleep": (dict(flags='<flag sleep="enable"/>'), "option.flag.sleep", "sleeping"),
    "equality on the arm": (dict(extra='<equality><joint joint1="j1" joint2="j2"/></equality>'), "equality",
                            "couple only locked joints"),
    "weld on the arm": (dict(extra='<equality><weld body1="l3"/></equality>'), "equality", "do not move"),
    "actuator armature, tendon transmission": (
        dict(extra=TENDON.format("") + '<actuator><motor tendon="t" armature="0.1"/></actuator>'),
        "actuators.0.armature", "without a joint transmission"),
    "actuator gravcomp, actuation disabled": (
        dict(gc3="0.5", j2='actuatorgravcomp="true"', flags='<flag actuation="disable"/>'),
        "joints.j2.actuatorgravcomp", "actuation disabled"),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_each_unmodelled_feature_is_refused_in_one_line(tmp_path, case):
    parts, field, message = REFUSED[case]
    parts = dict(parts)
    load = parts.pop("load", {})
    with pytest.raises(ParameterError, match=message) as err:
        from_mjcf(_write(tmp_path, _arm_xml(**parts)), "tcp", **load)
    assert err.value.field == field
    assert "\n" not in str(err.value)


# --- each feature alone: modelled, agreeing with MuJoCo ----------------------------------------------

ACTUATION_OFF = '<flag actuation="disable"/>'
MODELLED = {
    "plain arm": (dict(), {}, {}),
    "gravity disabled": (dict(flags='<flag gravity="disable"/>'), {}, {}),
    "damper disabled": (dict(flags='<flag damper="disable"/>'), {}, {}),
    "spring disabled, with stiffness": (dict(flags='<flag spring="disable"/>', j2='stiffness="5"'), {}, {}),
    "frictionloss disabled": (dict(flags='<flag frictionloss="disable"/>', j1='frictionloss="0.5"'), {}, {}),
    "frictionloss ignored": (dict(j1='frictionloss="0.5"'), dict(frictionloss="ignore"),
                             dict(flags='<flag frictionloss="disable"/>')),
    # Modelled in the plant only (Arm.joint_friction): the controllers' model is MuJoCo's without it.
    "frictionloss modelled": (dict(j1='frictionloss="0.5"'), {}, dict(flags='<flag frictionloss="disable"/>')),
    "constraints disabled, with an equality": (
        dict(flags='<flag constraint="disable"/>', extra='<equality><joint joint1="j1" joint2="j2"/></equality>'),
        {}, {}),
    "contact disabled": (dict(flags='<flag contact="disable"/>'), {}, {}),
    "springref alone": (dict(j2='springref="0.4"'), {}, {}),
    "wind alone": (dict(option='wind="3 1 0"'), {}, {}),
    "magnetic field": (dict(option='magnetic="0 2 1"'), {}, {}),
    "gravcomp": (dict(gc1="0.5", gc3="1"), {}, {}),
    "buoyancy (gravcomp > 1)": (dict(gc3="1.7"), {}, {}),
    "actuator gravcomp": (dict(gc1="0.5", gc3="0.8", j2='actuatorgravcomp="true"'), {}, {}),
    "tendon without passive terms": (dict(extra=TENDON.format("")), {}, {}),
    "position servos (bias terms)": (
        dict(extra='<actuator><position joint="j1" kp="50" kv="5"/><position joint="j3" kp="80"/></actuator>'),
        {}, dict(flags=ACTUATION_OFF)),
    "actuator with dynamics": (
        dict(extra='<actuator><general joint="j2" dyntype="filter" dynprm="0.05" gainprm="3"/></actuator>'),
        {}, dict(flags=ACTUATION_OFF)),
    "actuator armature and damping": (
        dict(extra='<actuator><position joint="j1" kp="10" armature="0.2" damping="1.5" gear="2"/></actuator>'),
        {}, dict(flags=ACTUATION_OFF)),
}


@pytest.mark.parametrize("case", list(MODELLED))
def test_each_modelled_feature_agrees_with_mujoco(tmp_path, case):
    parts, kwargs, oracle_parts = MODELLED[case]
    arm = from_mjcf(_write(tmp_path, _arm_xml(**parts)), "tcp", **kwargs)
    _agree(arm, mujoco.MjModel.from_xml_string(_arm_xml(**(parts | oracle_parts))))


def test_gravity_compensation_is_exact_in_gravity_and_energy(tmp_path):
    """With gravcomp, ``gravity(q)`` is MuJoCo's ``qfrc_bias - qfrc_gravcomp`` at rest and the gradient of P."""
    path = _write(tmp_path, _arm_xml(gc1="0.5", gc3="1"))
    arm, model = from_mjcf(path, "tcp"), mujoco.MjModel.from_xml_path(str(path))
    assert arm.gravity_mass is not None and from_mjcf(_write(tmp_path, _arm_xml(), "b.xml"), "tcp").gravity_mass is None
    q, _, _ = random_states(arm, seed=5, n_states=N_STATES)
    theirs = _mujoco(model, q, np.zeros_like(q), np.zeros_like(q))["bias"]
    fn = compiled(jax.vmap(lambda q: (arm.gravity(q), jax.grad(arm.potential_energy)(q))), q)
    gravity, dPdq = (np.asarray(x) for x in fn(q))
    assert_rel(gravity, theirs, rtol=RTOL, what="G")
    assert_rel(dPdq, theirs, rtol=RTOL, what="dP/dq")


# --- hands and scenes ------------------------------------------------------------------------------

HAND_SCENE = """
<mujoco model="hand_scene">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="table" pos="0.5 0 0"><geom type="box" size="0.3 0.3 0.02" mass="20"/></body>
    <body name="arm_base">
      <body name="l1" pos="0 0 0.2">
        <joint name="j1" axis="0 0 1" damping="0.3" armature="0.05"/>
        <inertial mass="2" pos="0.05 0.01 0.1" diaginertia="0.03 0.02 0.01"/>
        <body name="l2" pos="0 0 0.3" quat="0.7 0.7 0 0">
          <joint name="j2" axis="0 1 0" damping="0.2"/>
          <inertial mass="1.2" pos="0.15 0 0.02" diaginertia="0.01 0.015 0.012"/>
          <body name="l3" pos="0.3 0 0" quat="0.9 0 0.3 0.2">
            <joint name="j3" axis="1 0 0" damping="0.1" frictionloss="0.2"/>
            <inertial mass="0.6" pos="0.05 0 0" diaginertia="0.002 0.003 0.002"/>
            <body name="hand" pos="0.1 0 0" quat="0.92 0 0 -0.38">
              <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
              <site name="tcp" pos="0 0 0.1034"/>
              <body name="left_finger" pos="0 0 0.0584">
                <joint name="finger1" type="slide" axis="0 1 0" range="0 0.04" frictionloss="0.5"/>
                <inertial mass="0.15" pos="0 0.01 0.02" diaginertia="2e-4 2e-4 1e-4"/>
              </body>
              <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1">
                <joint name="finger2" type="slide" axis="0 1 0" range="0 0.04" frictionloss="0.5"/>
                <inertial mass="0.15" pos="0 0.01 0.02" diaginertia="2e-4 2e-4 1e-4"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="box" pos="0.5 0 0.1"><freejoint/><geom type="box" size="0.03 0.03 0.03" mass="0.2"/></body>
  </worldbody>
  <tendon>
    <fixed name="split"><joint joint="finger1" coef="0.5"/><joint joint="finger2" coef="0.5"/></fixed>
  </tendon>
  <equality><joint joint1="finger1" joint2="finger2"/></equality>
  <actuator>
    <position name="a1" joint="j1" kp="100" forcerange="-40 40"/>
    <motor name="a2" joint="j2" gear="3" ctrlrange="-5 5"/>
    <general name="grip" tendon="split" ctrlrange="0 255" forcerange="-100 100" gainprm="0.0157" biasprm="0 -100 -10"/>
  </actuator>
  <keyframe><key name="home" qpos="0 0.5 0 0.02 0.02 0.5 0 0.1 1 0 0 0"/></keyframe>
</mujoco>
"""


def _held_reference(model, arm, q, qd, tau):
    """MuJoCo with the locked joints held: M and bias restricted to the controlled dofs, locked velocities 0.

    Holding a joint (its velocity and acceleration 0) leaves the controlled
    rows of MuJoCo's equations as they are, with the locked joints' terms
    gone: ``M_cc qdd_c = tau_c - D qd_c - bias_c``.
    """
    d = mujoco.MjData(model)
    ids = [model.joint(name).id for name in arm.joint_names]
    dof = model.jnt_dofadr[ids]
    qpos = np.array(model.key("home").qpos)
    for name, value in arm.locked:
        qpos[model.jnt_qposadr[model.joint(name).id]] = value
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    out = {k: [] for k in ("M", "bias", "qdd", "x")}
    for qi, qdi, ti in zip(q, qd, tau, strict=True):
        d.qpos[:] = qpos
        d.qpos[model.jnt_qposadr[ids]] = qi
        d.qvel[:] = 0.0
        d.qvel[dof] = qdi
        mujoco.mj_forward(model, d)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, d, M)
        M_cc, bias = M[np.ix_(dof, dof)], d.qfrc_bias[dof]
        out["M"].append(M_cc)
        out["bias"].append(bias)
        out["qdd"].append(np.linalg.solve(M_cc, ti - model.dof_damping[dof] * qdi - bias))
        out["x"].append(d.site_xpos[sid].copy())
    return {k: np.array(val) for k, val in out.items()}


def test_a_locked_hand_in_a_scene_agrees_with_mujoco_holding_the_fingers(tmp_path):
    path = _write(tmp_path, HAND_SCENE)
    model = mujoco.MjModel.from_xml_path(str(path))
    arm = from_mjcf(path, "tcp", joints=["j1", "j2", "j3"], frictionloss="ignore")
    assert arm.joint_names == ("j1", "j2", "j3")
    assert arm.locked == (("finger1", 0.02), ("finger2", 0.02))  # the fingers where the home keyframe holds them
    assert arm.left_out == ("table", "box")
    q, qd, tau = random_states(arm, seed=11, n_states=N_STATES)
    ours, theirs = _ours(arm, q, qd, tau), _held_reference(model, arm, q, qd, tau)
    for key in ("M", "bias", "qdd", "x"):
        assert_rel(ours[key], theirs[key], rtol=RTOL, what=key)
    # The fingers are part of the arm: the hand alone (fingers dropped) has a different mass matrix.
    relocked = from_mjcf(path, "tcp", lock={"finger1": 0.04, "finger2": 0.04}, frictionloss="ignore")
    assert relocked.joint_names == arm.joint_names and relocked.locked == (("finger1", 0.04), ("finger2", 0.04))
    assert_rel(_ours(relocked, q, qd, tau)["M"], _held_reference(model, relocked, q, qd, tau)["M"], rtol=RTOL)
    assert np.max(np.abs(_ours(relocked, q, qd, tau)["M"] - ours["M"])) > 1e-6


@pytest.mark.parametrize(
    "kwargs, field, message",
    [
        (dict(lock={"finger1": 0.01, "finger2": 0.03}), "lock.finger1", "satisfy equality constraint"),
        (dict(lock={"finger1": 0.05, "finger2": 0.05}), "lock.finger1", r"within the joint's range \[0, 0.04\]"),
        (dict(lock={"thumb": 0.0}), "lock.thumb", r"a joint of the arm .* \(j1, j2, j3, finger1, finger2\)"),
        (dict(lock={"finger1": "open"}), "lock.finger1", "real number"),
        (dict(joints=["j1", "box"]), "joints", "a joint of the arm"),
        (dict(joints=["j2", "j1"]), "joints", r"the file's order \(j1, j2\)"),
        (dict(joints=["j1", "j1"]), "joints", "without repeats"),
        (dict(joints=["j1", "finger1"], lock={"finger1": 0.0}), "joints", "not also in lock"),
        (dict(joints="j1"), "joints", "a list of joint names"),
        (dict(lock={"j1": 0, "j2": 0, "j3": 0, "finger1": 0, "finger2": 0}), "joints", "at least one joint"),
        (dict(), "equality", "couple only locked joints"),
        (dict(joints=["j1", "j2", "j3"], frictionloss="refuse"), "joints.j3.frictionloss", 'frictionloss="ignore"'),
    ],
)
def test_bad_joint_selections_are_refused_in_one_line(tmp_path, kwargs, field, message):
    kwargs = {"frictionloss": "ignore"} | kwargs if "frictionloss" not in field else kwargs
    with pytest.raises(ParameterError, match=message) as err:
        from_mjcf(_write(tmp_path, HAND_SCENE), "tcp", **kwargs)
    assert err.value.field == field
    assert "\n" not in str(err.value)


def test_a_body_is_locked_whole(tmp_path):
    slide = '<joint name="j3" type="slide"'
    two = _arm_xml().replace(slide, f'<joint name="j3b" axis="0 0 1"/>{slide}')
    with pytest.raises(ParameterError, match="every joint of body l3 locked or none") as err:
        from_mjcf(_write(tmp_path, two), "tcp", lock={"j3": 0.0})
    assert err.value.field == "lock.j3"


# --- torque limits from the actuators --------------------------------------------------------------


def test_torque_limits_come_from_the_actuators_and_say_where_from(tmp_path):
    path = _write(tmp_path, HAND_SCENE)
    arm = from_mjcf(path, "tcp", joints=["j1", "j2", "j3"], frictionloss="ignore")
    # j1: a servo's forcerange; j2: a motor's ctrlrange x gear; j3: no actuator.
    np.testing.assert_array_equal(arm.torque_limit, [40.0, 15.0, np.inf])
    assert arm.torque_limit_source == ("forcerange", "ctrlrange", "none")
    j2 = '<joint name="j2" axis="0 1 0"'
    capped = HAND_SCENE.replace(j2, f'{j2} actuatorfrcrange="-9 12"')
    arm = from_mjcf(_write(tmp_path, capped, "capped.xml"), "tcp", joints=["j1", "j2", "j3"], frictionloss="ignore")
    np.testing.assert_array_equal(arm.torque_limit, [40.0, 9.0, np.inf])  # the joint's range bounds the sum
    assert arm.torque_limit_source == ("forcerange", "actuatorfrcrange", "none")
    given = from_mjcf(path, "tcp", joints=["j1", "j2", "j3"], frictionloss="ignore", torque_limit=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(given.torque_limit, [1.0, 2.0, 3.0])
    assert given.torque_limit_source == ("argument",) * 3


# --- experiment files -------------------------------------------------------------------------------

HAND_EXPERIMENT = """
name: hand
title: "a 3-joint arm with a locked hand"
robot: {{type: mjcf, file: {file}, end_effector: tcp, joints: [j1, j2, j3], frictionloss: ignore{extra}}}
simulation: {{t_final: 0.01, dt: 1.0e-3, metrics_window: 0.01}}
initial_state: {{q0: [0.0, 0.5, 0.0], qdot0: [0.0, 0.0, 0.0]}}
reference:
  type: joint
  trajectory: {{type: constant, level: [0.0, 0.5, 0.0]}}
interaction: {{disturbance: null, human_force: null}}
controllers:
  - {{type: RISE, ks: 5.0, beta: 1.0, xi: 5.0, eta: [2.0, 2.0, 2.0]}}
"""


def test_the_robot_section_takes_joints_lock_and_frictionloss(tmp_path):
    path = _write(tmp_path, HAND_SCENE)
    cfg = parse_experiment(HAND_EXPERIMENT.format(file=path, extra=", lock: {finger1: 0.03, finger2: 0.03}"))
    arm = build_robot(cfg.robot)
    assert arm.joint_names == ("j1", "j2", "j3") and arm.locked == (("finger1", 0.03), ("finger2", 0.03))
    with pytest.raises(ExperimentFileError, match=r"robot\.lock\.finger1") as err:
        parse_experiment(HAND_EXPERIMENT.format(file=path, extra=", lock: {finger1: 0.01, finger2: 0.03}"))
    assert "\n" not in str(err.value) and "satisfy equality constraint" in str(err.value)
    four = HAND_EXPERIMENT.format(file="", extra="").replace("[0.0, 0.5, 0.0]", "[0.0, 0.5, 0.0, -1.5]")
    four = four.replace("[0.0, 0.0, 0.0]", "[0.0, 0.0, 0.0, 0.0]").replace("[2.0, 2.0, 2.0]", "[2.0, 2.0, 2.0, 2.0]")
    four = four.replace("type: mjcf, file: , end_effector: tcp, joints: [j1, j2, j3], frictionloss: ignore",
                        "type: franka_fr3, lock: {fr3_joint5: 0.0, fr3_joint6: 1.6, fr3_joint7: 0.0}")
    shipped = build_robot(parse_experiment(four).robot)
    assert shipped.joint_names == ("fr3_joint1", "fr3_joint2", "fr3_joint3", "fr3_joint4")


def test_the_fr3_is_the_reported_model():
    """The shipped FR3: Menagerie's links, the hand's 0.73 kg as its load, the TCP 0.1034 m beyond the flange."""
    fr3 = pk.franka_fr3()
    assert float(np.sum(fr3.mass)) == pytest.approx(2.92747 + 2.93554 + 2.2449 + 2.6156 + 2.32712 + 1.81704 + 0.627143
                                                     + 0.73)
    x = np.asarray(fr3.forward_kinematics(np.zeros(7)))
    np.testing.assert_allclose(x, [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107 - 0.1034], atol=1e-12)


def test_fr3_hri_is_the_fr3_with_friction_on_libfrankas_loop():
    """fr3_hri.yaml: the FR3 with its friction modelled, the safety layer, an operator, libfranka's 1 kHz limits."""
    from phrikit.experiments import load_experiment, resolve_experiment

    cfg = load_experiment(resolve_experiment("fr3_hri"))
    built = build_robot(cfg.robot)
    assert cfg.robot.type == "franka_fr3" and built.frictionloss is not None and built.locked == ()
    impl = cfg.implementation
    assert impl.mode == "digital" and impl.period == 1e-3 and impl.actuator.rate_limit == 1000.0
    np.testing.assert_array_equal(impl.actuator.torque_limit, built.torque_limit)
    assert cfg.reference.safety is not None and cfg.interaction.operator is not None
