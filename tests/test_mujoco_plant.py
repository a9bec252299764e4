"""MuJoCo as the digital loop's plant (phrikit.digital.MujocoPlant, simulate(..., plant=...)).

The two-link arm's MJCF below has the dynamics of ``TwoLinkArm()`` (docs/model.md
section 2): with link masses ``m1, m2`` at ``lc = 0.5 m`` from their joints, inertias
``I1, I2`` and a first link of unit length, ``b2 = I2 + m2 lc^2``, ``b3 = m2 * 1 * lc``
and ``b1 = I1 + m1 lc^2 + m2`` with ``m1 lc + m2 = b1`` (the paper's gravity vector
``G = [b1 g cos q1 + b3 g cos(q1 + q2), b3 g cos(q1 + q2)]``), in the vertical x-z
plane, ``q = 0`` along +x. So the JAX plant and MuJoCo integrate the same equations, and
the kinematics of this file (unit links) are written out here, independently of both.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

import phrikit as pk
from phrikit.digital import (
    Actuator,
    AntiWindup,
    ContactPlane,
    DigitalLoop,
    Encoder,
    ForceFilter,
    ForceSensor,
    Jitter,
    MujocoPlant,
    PacketLoss,
    VelocityEstimator,
)
from phrikit.errors import PacketLossError, ParameterError

B1, B2, B3 = 3.473, 0.196, 0.242
LC, M2 = 0.5, 0.484
I2 = B2 - M2 * LC**2
M1 = (B1 - M2) / LC
I1 = B1 - M1 * LC**2 - M2
TWO_LINK = f"""<mujoco model="two_link">
  <option gravity="0 0 -9.8"/>
  <worldbody>
    <body name="link1">
      <joint name="joint1" axis="0 -1 0"/>
      <inertial pos="{LC} 0 0" mass="{M1}" diaginertia="{I1} {I1} {I1}"/>
      <body name="link2" pos="1 0 0">
        <joint name="joint2" axis="0 -1 0"/>
        <inertial pos="{LC} 0 0" mass="{M2}" diaginertia="{I2} {I2} {I2}"/>
        <site name="tcp" pos="1 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
Q0 = [0.0, 1.0]


def tip(q):
    """This file's end-effector point in the x-z plane (unit links), m."""
    return np.array([np.cos(q[0]) + np.cos(q[0] + q[1]), np.sin(q[0]) + np.sin(q[0] + q[1])])


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mjcf") / "two_link.xml"
    path.write_text(TWO_LINK)
    return path


@pytest.fixture(scope="module")
def arm():
    return pk.TwoLinkArm()


@pytest.fixture(scope="module")
def tracking():
    return pk.JointReference(pk.paper_tracking_trajectory())


def assert_same_run(a, b, tol):
    for name in ("q", "qdot", "q_r", "U", "tau", "x", "F_h"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=tol, err_msg=name)
    # The MuJoCo plant records the contact force besides the JAX plant's signals: zero in free space, as there.
    assert set(a.signals) - {"F_env"} == set(b.signals) - {"F_env"}
    np.testing.assert_array_equal(a.F_env, b.F_env)
    for name in b.signals:
        np.testing.assert_allclose(a.signals[name], b.signals[name], rtol=0, atol=tol, err_msg=name)


# --- agreement with the JAX plant ------------------------------------------------------


def test_free_space_agrees_with_the_jax_plant_to_1e9_over_10_s(arm, tracking, model_file):
    kw = dict(q0=Q0, t_final=10.0, digital=DigitalLoop())
    jax_run = pk.simulate(arm, pk.RISE(), tracking, **kw)
    mj_run = pk.simulate(arm, pk.RISE(), tracking, **kw, plant=MujocoPlant(model_file))
    assert mj_run.completed and type(mj_run) is type(jax_run) and mj_run.t.shape == (10_001,)
    assert_same_run(mj_run, jax_run, 1e-9)
    for joint, indices in jax_run.metrics().items():
        assert mj_run.metrics()[joint] == pytest.approx(indices, rel=1e-9)
    assert mj_run.info["plant"]["kind"] == "mujoco" and mj_run.info["mode"] == "digital"


def every_effect():
    return DigitalLoop(
        encoder=Encoder(614_400), velocity=VelocityEstimator("butterworth", 100.0),
        force_sensor=ForceSensor(noise_std=0.1, bias=0.05), force_filter=ForceFilter("exponential", 0.05),
        sensing_delay=1, actuation_delay=2, jitter=Jitter(0.05), packet_loss=PacketLoss(1e-2, 20),
        actuator=Actuator(torque_limit=30.0, rate_limit=1000.0, cutoff=100.0), anti_windup=AntiWindup("clamping"),
    )


def test_every_simulated_effect_applies_as_on_the_jax_plant(arm, tracking, model_file):
    # Quantization, noise, delays, jitter (the MuJoCo step follows each true period) and packet loss
    # come from the same period function and the same key: the runs agree to rounding.
    kw = dict(q0=Q0, t_final=2.0, dt=5e-4, digital=every_effect(), key=jax.random.key(3))
    jax_run = pk.simulate(arm, pk.RISE(), tracking, **kw)
    mj_run = pk.simulate(arm, pk.RISE(), tracking, **kw, plant=MujocoPlant(model_file))
    assert mj_run.completed and np.sum(mj_run.signals["lost"]) > 0
    assert np.ptp(np.diff(mj_run.signals["t_true"])) > 1e-5  # jittered periods
    assert_same_run(mj_run, jax_run, 1e-9)


def test_a_disturbance_is_averaged_over_each_step_second_order_in_dt(arm, tracking, model_file):
    push = pk.Interaction(disturbance=pk.Sinusoid(amplitude=10.0, omega=1.0, dim=2))
    gaps = []
    for dt in (1e-3, 5e-4):
        kw = dict(q0=Q0, t_final=2.0, dt=dt, interaction=push, digital=DigitalLoop())
        a = pk.simulate(arm, pk.RISE(), tracking, **kw)
        b = pk.simulate(arm, pk.RISE(), tracking, **kw, plant=MujocoPlant(model_file))
        gaps.append(np.max(np.abs(a.q - b.q)))
    assert gaps[0] < 1e-5
    assert 3.0 < gaps[0] / gaps[1] < 5.0  # O(dt^2): MuJoCo holds the step's mean force over its RK4 stages


def test_a_compiled_model_is_used_as_a_copy(arm, tracking):
    import mujoco

    m = mujoco.MjModel.from_xml_string(TWO_LINK)
    res = pk.simulate(arm, pk.RISE(), tracking, q0=Q0, t_final=0.1, digital=DigitalLoop(), plant=MujocoPlant(m))
    assert res.completed and res.info["plant"]["model"] == "<MjModel>"
    assert m.opt.timestep == 0.002 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER  # the user's, untouched


# --- environment contact -----------------------------------------------------------------


def test_a_table_stops_the_end_effector_with_the_stated_stiffness(arm, model_file):
    # PD + gravity drives the end-effector 0.23 m into a table at z = -1.2 m; at rest the
    # table's force, from the torque balance J^T F = G - tau (this file's kinematics), must
    # equal stiffness * penetration of the 1 cm contact sphere.
    k, radius = 2e4, 0.01
    table = ContactPlane(point=(0.0, 0.0, -1.2), normal=(0.0, 0.0, 1.0), stiffness=k, damping=200.0)
    plant = MujocoPlant(model_file, environment=table, contact_radius=radius)
    ref = pk.JointReference(pk.Constant([-0.9, 0.2]))
    res = pk.simulate(arm, pk.PDGravity(200.0, 30.0, model=arm), ref, q0=Q0, t_final=3.0, digital=DigitalLoop(),
                      plant=plant)
    assert res.completed
    z = tip(res.q.T)[1]
    assert np.min(z) > -1.2 + radius - 1e-2  # the impact (at about 2 m/s) goes under 1 cm deep
    q, tau = res.q[-1], res.tau[-1]
    assert np.max(np.abs(res.qdot[-1])) < 1e-6  # at rest on the table
    s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q.sum()), np.cos(q.sum())
    J = np.array([[-s1 - s12, -s12], [c1 + c12, c12]])  # rows: x, z
    F = np.linalg.solve(J.T, np.asarray(arm.gravity(q)) - tau)
    penetration = radius - (z[-1] + 1.2)
    assert F[1] > 5.0 and abs(F[0]) < 1e-6  # frictionless: normal only
    assert penetration == pytest.approx(F[1] / k, rel=1e-6)
    np.testing.assert_allclose(res.signals["F_env"][-1], [F[0], 0.0, F[1]], atol=1e-6)


def test_a_wall_is_a_plane_of_any_normal(arm, model_file):
    wall = ContactPlane(point=(1.7, 0.0, 0.0), normal=(-2.0, 0.0, 0.0), stiffness=5e4, damping=300.0)
    ref = pk.JointReference(pk.Constant([0.0, 0.2]))  # the free tip would reach x = 1.98 m
    res = pk.simulate(arm, pk.PDGravity(200.0, 30.0, model=arm), ref, q0=Q0, t_final=2.0, digital=DigitalLoop(),
                      plant=MujocoPlant(model_file, environment=[wall], contact_radius=0.02))
    x = tip(res.q.T)[0]
    F = res.signals["F_env"][-1]
    assert res.completed and np.max(x) < 1.7 - 0.02 + 1e-2
    assert F[0] < -10.0 and np.allclose(F[1:], 0.0, atol=1e-9)  # pushes back along the wall's normal
    assert x[-1] - (1.7 - 0.02) == pytest.approx(-F[0] / 5e4, rel=1e-6)


# --- failures as on the JAX plant --------------------------------------------------------


def test_a_packet_loss_stop_is_the_jax_plants_stop(arm, tracking, model_file):
    loop = DigitalLoop(packet_loss=PacketLoss(0.6, max_consecutive=4))
    kw = dict(q0=Q0, t_final=1.0, digital=loop, key=jax.random.key(1))
    errors = []
    for extra in ({}, {"plant": MujocoPlant(model_file)}):
        with pytest.raises(PacketLossError) as info:
            pk.simulate(arm, pk.RISE(), tracking, **kw, **extra)
        errors.append(info.value)
    a, b = (e.result for e in errors)
    assert b.status == "packet_loss" and b.message == a.message
    assert b.info["failure_period"] == a.info["failure_period"] and len(b.t) == len(a.t)


def test_divergence_is_reported_as_on_the_jax_plant(arm, tracking, model_file, tmp_path, monkeypatch):
    import equinox as eqx

    monkeypatch.chdir(tmp_path)  # where MuJoCo's default handler would write MUJOCO_LOG.TXT
    flipped = eqx.tree_at(lambda c: c.ks, pk.RISE(), -pk.RISE().ks - 2)
    with pytest.raises(pk.DivergenceError) as info:
        pk.simulate(arm, flipped, tracking, q0=Q0, t_final=0.5, digital=DigitalLoop(), plant=MujocoPlant(model_file))
    res, k = info.value.result, info.value.result.info["failure_period"]
    assert res.status == "diverged" and f"in period {k} " in res.message and "became non-finite" in res.message
    assert len(res.t) == k + 1 and np.all(np.isfinite(res.q))
    assert "unstable" in res.info["mujoco_warnings"][0] and not (tmp_path / "MUJOCO_LOG.TXT").exists()


# --- bad input ---------------------------------------------------------------------------


FREE_JOINT = "<mujoco><worldbody><body><freejoint/><inertial pos='0 0 0' mass='1' diaginertia='1 1 1'/>" \
             "</body></worldbody></mujoco>"
ONE_JOINT = "<mujoco><worldbody><body><joint name='j' axis='0 1 0'/>" \
            "<inertial pos='0 0 0' mass='1' diaginertia='1 1 1'/></body></worldbody></mujoco>"

BAD_PLANE = [
    (dict(normal=(0.0, 0.0, 0.0)), "normal"),
    (dict(normal=(0.0, 1.0)), "normal"),
    (dict(point=(0.0, float("nan"), 0.0)), "point"),
    (dict(stiffness=0.0), "stiffness"),
    (dict(stiffness=-1e4), "stiffness"),
    (dict(damping=-1.0), "damping"),
]


@pytest.mark.parametrize(("kwargs", "field"), BAD_PLANE, ids=[f"{f}-{i}" for i, (_, f) in enumerate(BAD_PLANE)])
def test_bad_plane_parameters_give_one_parameter_error(kwargs, field):
    with pytest.raises(ParameterError) as info:
        ContactPlane(**kwargs)
    assert info.value.field == field and "\n" not in str(info.value)


def test_bad_plant_parameters_give_one_parameter_error(model_file, tmp_path):
    import mujoco

    (tmp_path / "broken.xml").write_text("<mujoco><worldbody><body></mujoco>")
    cases = [
        (lambda: MujocoPlant(tmp_path / "missing.xml"), "model"),
        (lambda: MujocoPlant(tmp_path / "broken.xml"), "model"),
        (lambda: MujocoPlant(42), "model"),
        (lambda: MujocoPlant(model_file, contact_radius=0.0), "contact_radius"),
        (lambda: MujocoPlant(model_file, environment="table"), "environment"),
        (lambda: MujocoPlant(model_file, end_effector=3), "end_effector"),
        (lambda: MujocoPlant(mujoco.MjModel.from_xml_string(TWO_LINK), environment=ContactPlane()), "environment"),
    ]
    for make, field in cases:
        with pytest.raises(ParameterError) as info:
            make()
        assert info.value.field == field and "\n" not in str(info.value), field


def run_short(arm, tracking, **kw):
    return pk.simulate(arm, pk.RISE(), tracking, q0=Q0, t_final=0.01, **kw)


def test_plants_that_do_not_fit_the_problem_give_one_parameter_error(arm, tracking, model_file, tmp_path):
    (tmp_path / "free.xml").write_text(FREE_JOINT)
    (tmp_path / "one.xml").write_text(ONE_JOINT)
    push = pk.Interaction(human_force=pk.Constant([1.0, 0.0]))
    cases = [
        (dict(plant=MujocoPlant(tmp_path / "free.xml"), digital=DigitalLoop()), "plant.model"),
        (dict(plant=MujocoPlant(tmp_path / "one.xml"), digital=DigitalLoop()), "plant.model"),
        (dict(plant=MujocoPlant(model_file, end_effector="flange"), digital=DigitalLoop()), "plant.end_effector"),
        (dict(plant=MujocoPlant(model_file, end_effector="flange", environment=ContactPlane()), digital=DigitalLoop()),
         "plant.end_effector"),
        (dict(plant=MujocoPlant(), digital=DigitalLoop()), "plant.model"),  # TwoLinkArm has no MJCF file
        (dict(plant=MujocoPlant(model_file)), "digital"),
        (dict(plant=MujocoPlant(model_file), digital=DigitalLoop(), interaction=push), "interaction.human_force"),
        (dict(plant="mujoco", digital=DigitalLoop()), "plant"),
    ]
    for kw, field in cases:
        with pytest.raises(ParameterError) as info:
            run_short(arm, tracking, **kw)
        assert info.value.field == field and "\n" not in str(info.value), field


def test_an_environment_without_the_mujoco_plant_is_refused_clearly(arm, tracking):
    table = ContactPlane(stiffness=1e4)
    for plant in (table, [table]):
        with pytest.raises(ParameterError) as info:
            run_short(arm, tracking, digital=DigitalLoop(), plant=plant)
        assert info.value.field == "plant" and "MujocoPlant" in str(info.value) and "JAX plant" in str(info.value)
    with pytest.raises(ParameterError) as info:
        pk.simulate_batch(arm, pk.RISE(), tracking, q0=[Q0], t_final=0.01, plant=MujocoPlant)
    assert info.value.field == "plant"


# --- the Franka Panda (phrikit.robots.franka_panda, its shipped MJCF file) --------------------

PANDA_HOME = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])


@pytest.fixture(scope="module")
def panda():
    make = getattr(pk.robots, "franka_panda", None)
    if make is None:
        pytest.skip("phrikit.robots.franka_panda is not available")
    arm = make()
    ref = pk.JointReference(pk.Sinusoid(amplitude=0.1, omega=1.0, phase=0.3 * np.arange(7), offset=PANDA_HOME))
    q0 = PANDA_HOME + 0.1 * np.sin(0.3 * np.arange(7))
    return arm, pk.PDGravity(400.0, 40.0, model=arm), ref, q0


def panda_push(amplitude) -> pk.Interaction:
    """A half-sine push on the Panda's end-effector from 2 s to 4 s, N (zero amplitude: free space)."""
    return pk.Interaction(human_force=pk.HalfSinePulse(np.asarray(amplitude, dtype=float), 2.0, 4.0))


def test_the_panda_agrees_with_the_jax_plant_to_1e9_over_10_s_and_feels_a_push_alike(panda):
    # PD + gravity keeps the 10 s runs cheap; the free run is a push of zero amplitude, so the pushed
    # run reuses its programs. With JointReference the actuators cancel the measured push
    # (tau = U + tau_f); what moves the arm is the push's change within each period, a response
    # that exercises the plant's J^T F and that the two plants must share to about 1 %.
    arm, ctrl, ref, q0 = panda
    kw = dict(q0=q0, t_final=10.0, digital=DigitalLoop())
    runs = {
        (plant, name): pk.simulate(arm, ctrl, ref, **kw, interaction=panda_push(F), **extra)
        for plant, extra in (("jax", {}), ("mujoco", {"plant": MujocoPlant()}))
        for name, F in (("free", [0.0, 0.0, 0.0]), ("pushed", [15.0, -10.0, 20.0]))
    }
    free = runs["mujoco", "free"]
    assert free.completed and free.info["plant"]["model"] == arm.source  # the arm's own file
    assert_same_run(free, runs["jax", "free"], 1e-9)
    response = {p: runs[p, "pushed"].x - runs[p, "free"].x for p in ("jax", "mujoco")}
    size = np.max(np.abs(response["jax"]))
    assert size > 1e-5 and np.max(np.abs(response["mujoco"] - response["jax"])) < 0.01 * size


def test_a_table_stops_the_panda_at_the_stated_stiffness(panda):
    arm, ctrl, _, q0 = panda
    p0 = np.asarray(arm.forward_kinematics(q0))
    k, radius = 3e4, 0.01
    table = ContactPlane(point=p0 - [0.0, 0.0, 0.05], normal=(0.0, 0.0, 1.0), stiffness=k, damping=300.0)
    target = q0 + np.array([0.0, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0])  # would put the tcp 15 cm lower, 10 cm under the table
    res = pk.simulate(arm, ctrl, pk.JointReference(pk.Constant(target)), q0=q0, t_final=2.0, digital=DigitalLoop(),
                      plant=MujocoPlant(environment=table, contact_radius=radius))
    assert res.completed and np.max(np.abs(res.qdot[-1])) < 1e-4  # at rest, but for a slow slide
    q, tau = res.q[-1], res.tau[-1]
    J = np.asarray(arm.jacobian(q))
    F, *_ = np.linalg.lstsq(J.T, np.asarray(arm.gravity(q)) - tau, rcond=None)
    penetration = radius - (res.x[-1][2] - table.point[2])
    assert F[2] > 5.0 and penetration == pytest.approx(F[2] / k, rel=1e-3)
    np.testing.assert_allclose(res.signals["F_env"][-1], F, atol=1e-3 * F[2])
