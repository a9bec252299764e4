"""Dry joint friction (issue #22 item 2): the plant's regularised Coulomb law, its cross-check against
MuJoCo's friction constraint, the MuJoCo plant's welding of locked joints, and the friction study.

The arm is the conftest's three-joint arm with ``frictionloss`` on every joint (gravity on, so the
joints stick and slip as they reverse under a joint path).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import phrikit as pk
from conftest import THREE_JOINT_XML, invoke, two_hinge_xml
from phrikit.digital import MujocoPlant
from phrikit.errors import ParameterError
from phrikit.experiments import ExperimentFileError, parse_experiment
from phrikit.experiments.friction_study import friction_study, write_friction_study
from phrikit.robots import FRICTION_VELOCITY, from_mjcf
from phrikit.simulation.system import plant_rate
from test_arm_files import HAND_SCENE
from test_arms import compiled

LOSS = (0.8, 0.6, 0.4)  # N m, frictionloss of j1, j2, j3
FRICTION_XML = THREE_JOINT_XML
for _j, _f in zip(("j1", "j2", "j3"), LOSS, strict=True):
    FRICTION_XML = FRICTION_XML.replace(f'<joint name="{_j}" ', f'<joint name="{_j}" frictionloss="{_f}" ')
Q0 = [0.0, 0.3, -0.5]
PATH = pk.Sinusoid(amplitude=[0.4, 0.3, 0.5], omega=[1.0, 1.7, 2.3], phase=[0.0] * 3, offset=Q0)


@pytest.fixture(scope="module")
def arm_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("friction") / "three_friction.xml"
    path.write_text(FRICTION_XML)
    return path


@pytest.fixture(scope="module")
def arm(arm_file):
    return from_mjcf(arm_file, "tool")


def without_friction(arm):
    """The same arm, friction 0: the same pytree structure, so the same compiled programs."""
    return eqx.tree_at(lambda a: a.frictionloss, arm, jnp.zeros_like(arm.frictionloss))


# --- the law, and where it acts ---------------------------------------------------------------------


def test_friction_is_a_regularised_coulomb_torque_opposing_the_motion(arm):
    np.testing.assert_array_equal(arm.frictionloss, LOSS)
    assert arm.friction_velocity == FRICTION_VELOCITY
    fast = np.asarray(arm.joint_friction(jnp.array([1.0, -1.0, 0.5])))  # 50 to 100 v_s: Coulomb's -f sign(qdot)
    np.testing.assert_allclose(fast, [-0.8, 0.6, -0.4], rtol=1e-12)
    np.testing.assert_array_equal(arm.joint_friction(jnp.zeros(3)), np.zeros(3))  # smooth through rest
    slow = np.asarray(arm.joint_friction(jnp.full(3, 1e-3 * FRICTION_VELOCITY)))  # a steep viscous law there
    np.testing.assert_allclose(slow, -np.array(LOSS) * 1e-3, rtol=1e-6)
    # An arm without friction, and the two-link arm, add exactly nothing.
    np.testing.assert_array_equal(without_friction(arm).joint_friction(jnp.ones(3)), np.zeros(3))
    np.testing.assert_array_equal(pk.TwoLinkArm().joint_friction(jnp.ones(2)), np.zeros(2))


def test_friction_acts_in_the_plant_only_not_in_the_controllers_model(arm):
    q, qdot, tau = jnp.array([0.2, -0.4, 0.6]), jnp.array([0.3, -0.2, 0.05]), jnp.array([1.0, -2.0, 0.5])
    frictionless = from_mjcf(arm.source, "tool", frictionloss="ignore")
    assert frictionless.frictionloss is None

    def both(q, qdot, tau):
        return (arm.forward_dynamics(q, qdot, tau), frictionless.forward_dynamics(q, qdot, tau),
                plant_rate(arm, q, qdot, tau, jnp.zeros(3), jnp.zeros(3))[3:],
                arm.forward_dynamics(q, qdot, tau + arm.joint_friction(qdot)))

    model, theirs, rate, with_friction = (np.asarray(x) for x in compiled(both, q, qdot, tau)(q, qdot, tau))
    np.testing.assert_array_equal(model, theirs)  # the controllers' model: no friction in it
    np.testing.assert_allclose(rate, with_friction, rtol=1e-12)  # the plant: with it
    assert not np.allclose(rate, model)


def test_the_frictionloss_option_in_files_and_calls(arm_file, tmp_path):
    flagged = FRICTION_XML.replace("<worldbody>", '<option><flag frictionloss="disable"/></option><worldbody>')
    off = tmp_path / "off.xml"
    off.write_text(flagged)
    assert from_mjcf(off, "tool").frictionloss is None  # MuJoCo would apply none either
    assert from_mjcf(arm_file, "tool", friction_velocity=0.003).friction_velocity == 0.003
    with pytest.raises(ParameterError, match="friction_velocity = 0") as err:
        from_mjcf(arm_file, "tool", friction_velocity=0)
    assert "\n" not in str(err.value)
    assert pk.franka_fr3().frictionloss is not None and pk.franka_panda().frictionloss is None
    with pytest.raises(ParameterError, match="frictionloss = 'coulomb'") as err:
        from_mjcf(arm_file, "tool", frictionloss="coulomb")
    assert "model" in err.value.allowed and "\n" not in str(err.value)
    text = f"""
name: f
title: "friction option"
robot: {{type: mjcf, file: {arm_file}, end_effector: tool, frictionloss: {{mode}}}}
simulation: {{t_final: 0.01, dt: 1.0e-3, metrics_window: 0.01}}
initial_state: {{q0: {Q0}, qdot0: [0.0, 0.0, 0.0]}}
reference: {{type: joint, trajectory: {{type: constant, level: {Q0}}}}}
interaction: {{disturbance: null, human_force: null}}
controllers: [{{type: RISE, ks: 5.0, beta: 1.0, xi: 5.0, eta: [2.0, 2.0, 2.0]}}]
"""
    from phrikit.experiments.runner import build_robot

    for mode, loaded in (("model", LOSS), ("ignore", None)):
        robot = build_robot(parse_experiment(text.replace("{mode}", mode)).robot)
        assert (robot.frictionloss is None) if loaded is None else np.allclose(robot.frictionloss, loaded)
    with pytest.raises(ExperimentFileError, match=r"robot.*frictionloss") as err:
        parse_experiment(text.replace("{mode}", "refuse"))
    assert "\n" not in str(err.value) and 'frictionloss="model"' in str(err.value)


# --- against MuJoCo's friction constraint -----------------------------------------------------------


KP, KD = 50.0, 5.0  # N m/rad, N m s/rad: the PD law both plants' runs below are driven by


def _desired(n_steps, dt):
    """``(q_d, qdot_d)`` of ``PATH`` at the steps' starts, (n_steps, 3) each."""
    q_d, qdot_d, _ = jax.jit(jax.vmap(PATH.derivatives))(dt * jnp.arange(n_steps))
    return np.asarray(q_d), np.asarray(qdot_d)


def test_the_jax_plant_agrees_with_mujocos_friction_constraint_to_a_tenth_of_its_effect(arm, arm_file):
    """2 s of PD tracking, torque held per 1 ms step: phrikit's plant (RK4 of ``plant_rate``) against MuJoCo's RK4.

    The friction changes the path by ``|q_on - q_off|`` (MuJoCo with and without it); the two friction
    laws, ours ``f tanh(qdot / v_s)`` and MuJoCo's soft constraint, differ while a joint sticks or
    reverses, which is what limits their agreement: measured here, 4.6 % of the friction's effect
    (1.8e-2 rad) at ``v_s`` = 0.01 rad/s; with 0.8 N m on every joint, over 10 s on the 1 kHz loop
    (``simulate`` with ``MujocoPlant``), 4.6 % too, 1.3 % at ``v_s`` = 0.003 and 17 % at 0.03: the
    difference scales with the regularisation. Asserted: under 10 %.
    """
    dt, n_steps = 1e-3, 2000
    q_d, qdot_d = _desired(n_steps, dt)

    def ours(q_d, qdot_d):
        def rate(x, tau):
            return plant_rate(arm, x[:3], x[3:], tau, jnp.zeros(3), jnp.zeros(3))

        def step(x, desired):
            tau = KP * (desired[0] - x[:3]) + KD * (desired[1] - x[3:])
            k1 = rate(x, tau)
            k2 = rate(x + dt / 2 * k1, tau)
            k3 = rate(x + dt / 2 * k2, tau)
            k4 = rate(x + dt * k3, tau)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return x, x[:3]

        return jax.lax.scan(step, jnp.concatenate([jnp.asarray(Q0), jnp.zeros(3)]), (q_d, qdot_d))[1]

    path = np.asarray(compiled(ours, q_d, qdot_d)(q_d, qdot_d))

    def mujoco_run(friction: bool):
        model = mujoco.MjModel.from_xml_path(str(arm_file))
        model.opt.timestep, model.opt.integrator = dt, mujoco.mjtIntegrator.mjINT_RK4
        if not friction:
            model.dof_frictionloss[:] = 0.0
        data = mujoco.MjData(model)
        data.qpos[:] = Q0
        out = []
        for k in range(n_steps):
            data.qfrc_applied[:] = KP * (q_d[k] - data.qpos) + KD * (qdot_d[k] - data.qvel)
            mujoco.mj_step(model, data)
            out.append(data.qpos.copy())
        return np.array(out)

    on, off = mujoco_run(True), mujoco_run(False)
    effect = np.max(np.abs(on - off))
    assert effect > 1e-2  # friction moves this run by centiradians: the comparison means something
    assert np.max(np.abs(path - on)) < 0.1 * effect


# --- the MuJoCo plant welds locked joints -------------------------------------------------------------


def _plant_agrees(robot, q, qdot):
    world = MujocoPlant().build(robot, 1e-3)
    m, d = world.m, world.d
    assert tuple(m.joint(i).name for i in range(m.njnt)) == robot.joint_names
    d.qpos[:], d.qvel[:] = q, qdot
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    q, qdot = jnp.asarray(q), jnp.asarray(qdot)

    def ours(q, qdot):
        return robot.mass_matrix(q), robot.bias(q, qdot), robot.forward_kinematics(q)

    M_ours, bias, x = (np.asarray(a) for a in compiled(ours, q, qdot)(q, qdot))
    np.testing.assert_allclose(M, M_ours, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.qfrc_bias, bias, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.site_xpos[world.site], x, rtol=0, atol=1e-12)
    return m


def test_the_mujoco_plant_holds_locked_joints_where_the_arm_welded_them(tmp_path, arm_file):
    # A hinge locked mid-chain's end: j3 welded at 0.7 rad (the arm's last link then hangs off l2).
    locked = from_mjcf(arm_file, "tool", lock={"j3": 0.7})
    m = _plant_agrees(locked, [0.3, -0.4], [0.2, -0.1])
    np.testing.assert_array_equal(m.dof_frictionloss, LOSS[:2])
    # A hand whose coupled fingers (an equality, a tendon, its actuator) are locked: welded, the rest dropped.
    scene = tmp_path / "hand.xml"
    scene.write_text(HAND_SCENE.replace(
        '<body name="box" pos="0.5 0 0.1"><freejoint/><geom type="box" size="0.03 0.03 0.03" mass="0.2"/></body>',
        "").replace("qpos=\"0 0.5 0 0.02 0.02 0.5 0 0.1 1 0 0 0\"", "qpos=\"0 0.5 0 0.03 0.03\""))
    hand = from_mjcf(scene, "tcp", joints=["j1", "j2", "j3"])
    assert hand.locked == (("finger1", 0.03), ("finger2", 0.03))
    m = _plant_agrees(hand, [0.3, -0.4, 0.6], [0.2, -0.1, 0.3])
    assert m.neq == 0 and m.ntendon == 0 and m.nu == 2
    np.testing.assert_array_equal(m.dof_frictionloss, [0.0, 0.0, 0.2])
    # Friction ignored on the arm is ignored by the MuJoCo plant too.
    np.testing.assert_array_equal(
        MujocoPlant().build(from_mjcf(scene, "tcp", joints=["j1", "j2", "j3"], frictionloss="ignore"), 1e-3)
        .m.dof_frictionloss, np.zeros(3))
    # A compiled model cannot be edited: the line says where the welding happens.
    with pytest.raises(ParameterError, match="welded only in an MJCF file") as err:
        MujocoPlant(mujoco.MjModel.from_xml_path(str(scene))).build(hand, 1e-3)
    assert err.value.field == "plant.model" and "\n" not in str(err.value)


# --- the friction study ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The study on a two-hinge arm with 0.5 N m of friction per joint (the cheapest arm to compile), 1 s.

    dt = 5e-4 s: at 1e-3 s the network replay drifts 10 % from the recorded weights on this arm after
    0.5 s (its RK4 stages are not recorded), at 5e-4 s it stays within 1e-4.
    """
    path = tmp_path_factory.mktemp("study") / "two_friction.xml"
    path.write_text(two_hinge_xml("-2 2", "-2 2", joint_extra='frictionloss="0.5" damping="0.1"'))
    reach = pk.Sinusoid(amplitude=[0.4, 0.5], omega=[1.0, 1.7], phase=[0.0, 0.0], offset=[0.3, -0.5])
    return friction_study(from_mjcf(path, "tool"), t_final=1.0, dt=5e-4, path=reach)


def test_feedback_cancels_the_friction_and_the_network_learns_little_of_it(study):
    """Measured on the FR3 (10 s, the README's arm section) and here (1 s): RISE's and ARINNSE's extra torque cancels
    the friction almost whole (share 0.99-1.01), the tracking error grows by 1-2 %, and ARINNSE's network
    takes 1-3 % of it: the robust feedback, fast and high-gain, answers the friction before the slowly
    adapting weights can."""
    for name in ("ARINNSE", "RISE"):
        assert np.all(np.abs(study.share[name] - 1.0) < 0.05), (name, study.share[name])
        errors = study.rms_error[name]
        assert errors["off"] < errors["on"] < 1.2 * errors["off"]
    assert np.all(np.abs(study.share["network"]) < 0.1), study.share["network"]


def test_the_study_writes_its_table_and_refuses_an_arm_without_friction(study, tmp_path):
    written = write_friction_study(study, tmp_path, figure=False)
    assert [p.name for p in written] == ["friction_study.md", "friction_study.json"]
    assert "| ARINNSE |" in written[0].read_text() and study.joint_names == ("j1", "j2")
    with pytest.raises(ParameterError, match="an arm with dry joint friction") as err:
        friction_study(pk.franka_panda(), t_final=0.01)
    assert "\n" not in str(err.value)
    result = invoke("friction-study", "--t-final", "-1", "--out", tmp_path / "x")
    assert result.exit_code != 0 and "--t-final" in result.output

