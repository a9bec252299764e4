"""The general arm (phrikit.robots.Arm) against MuJoCo's C library, plus its invariants and errors.

Every shipped arm is compared with MuJoCo (mj_fullM, qfrc_bias, site_xpos and
site_xmat, mj_jacSite, mj_jacDot) at 100 seeded random states, to 1e-12
relative to each quantity's size at that state. MuJoCo is an independent
implementation of the same rigid-body model (its own CRB, RNE and Jacobian
code in C), so agreement there checks the parser and the algorithms at once.
One compiled, vmapped function per arm evaluates everything. The compile is
most of this file's time, so test programs are compiled at LLVM optimisation
level 0 (:func:`compiled`): half the compile time, the same arithmetic.
"""

from __future__ import annotations

import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import phrikit as pk
from phrikit.errors import ParameterError
from phrikit.robots import ARMS, Arm, from_mjcf, model_path

N_STATES = 100
RTOL = 1e-12


#: XLA options for the test programs: they run once, so LLVM's optimisation passes only cost time.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def compiled(fn, *args):
    """``jax.jit(fn)`` compiled for ``args`` with :data:`FAST_COMPILE`."""
    return jax.jit(fn).lower(*args).compile(compiler_options=FAST_COMPILE)


def evaluate(arm: Arm, q, qd, tau, kinematics_only=False):
    """Everything the tests compare at the states ``(q, qdot, tau)`` (batched), as NumPy arrays."""

    def kinematics(q, qd):
        x, R = arm.pose(q)
        return dict(x=x, R=R, J6=arm.spatial_jacobian(q), Jdqd=arm.spatial_jacobian_dot_qdot(q, qd))

    def one(q, qd, tau):
        x, R = arm.pose(q)
        M = arm.mass_matrix(q)
        Mdot = jax.jvp(arm.mass_matrix, (q,), (qd,))[1]
        return dict(
            M=M,
            Mdot=Mdot,
            C=arm.coriolis_matrix(q, qd),
            bias=arm.bias(q, qd),
            gravity=arm.gravity(q),
            dPdq=jax.grad(arm.potential_energy)(q),
            qdd=arm.forward_dynamics(q, qd, tau),
            x=x,
            fk=arm.forward_kinematics(q),
            R=R,
            J=arm.jacobian(q),
            J6=arm.spatial_jacobian(q),
            Jdot=arm.jacobian_dot(q, qd),
            Jdqd=arm.spatial_jacobian_dot_qdot(q, qd),
            dls=arm.solve_jacobian(q, tau[:3]),
            frames=arm.frame_positions(q),
        )

    if kinematics_only:
        out = compiled(jax.vmap(kinematics), q, qd)(q, qd)
    else:
        out = compiled(jax.vmap(one), q, qd, tau)(q, qd, tau)
    return {k: np.asarray(v) for k, v in out.items()}


def mujoco_reference(model, site: int, q, qd):
    """MuJoCo's own values at each state, from its C functions."""
    d = mujoco.MjData(model)
    n = model.nv
    out = {k: [] for k in ("M", "bias", "gravity", "x", "R", "J6", "Jdot6")}
    for qi, qdi in zip(q, qd, strict=True):
        d.qpos[:], d.qvel[:] = qi, 0.0
        mujoco.mj_forward(model, d)
        out["gravity"].append(d.qfrc_bias.copy())
        d.qvel[:] = qdi
        mujoco.mj_forward(model, d)
        M = np.zeros((n, n))
        mujoco.mj_fullM(model, d, M)
        jp, jr, jdp, jdr = (np.zeros((3, n)) for _ in range(4))
        mujoco.mj_jacSite(model, d, jp, jr, site)
        mujoco.mj_jacDot(model, d, jdp, jdr, d.site_xpos[site], model.site_bodyid[site])
        out["M"].append(M)
        out["bias"].append(d.qfrc_bias.copy())
        out["x"].append(d.site_xpos[site].copy())
        out["R"].append(d.site_xmat[site].reshape(3, 3).copy())
        out["J6"].append(np.vstack([jp, jr]))
        out["Jdot6"].append(np.vstack([jdp, jdr]))
    return {k: np.array(v) for k, v in out.items()}


def random_states(arm: Arm, seed: int, n_states: int = N_STATES):
    rng = np.random.default_rng(seed)
    lim = np.clip(np.asarray(arm.position_limit), -np.pi, np.pi)
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(n_states, arm.n_joints))
    qd = rng.uniform(-2.0, 2.0, size=(n_states, arm.n_joints))
    tau = rng.uniform(-10.0, 10.0, size=(n_states, arm.n_joints))
    return q, qd, tau


@pytest.fixture(params=list(ARMS), scope="module")
def shipped(request):
    """(name, arm, states, phrikit values, MuJoCo values) for one shipped arm."""
    name = request.param
    arm = ARMS[name]()
    model = mujoco.MjModel.from_xml_path(str(model_path(name)))
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, arm.end_effector)
    q, qd, tau = random_states(arm, seed=sum(map(ord, name)))
    ours = evaluate(arm, q, qd, tau)
    return name, arm, (q, qd, tau), ours, mujoco_reference(model, site, q, qd)


def assert_rel(actual, expected, rtol=RTOL, what=""):
    """``|actual - expected| <= rtol * max|expected|`` per state (the leading axis)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    axes = tuple(range(1, expected.ndim))
    scale = np.max(np.abs(expected), axis=axes, keepdims=True)
    err = np.max(np.abs(actual - expected) / np.maximum(scale, 1e-300), axis=axes)
    assert np.all(err <= rtol), f"{what}: worst relative error {err.max():.3g} > {rtol:g}"


# --- MuJoCo oracle --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "ours, ref",
    [
        ("M", "M"),
        ("bias", "bias"),
        ("gravity", "gravity"),
        ("x", "x"),
        ("fk", "x"),
        ("R", "R"),
        ("J6", "J6"),
    ],
)
def test_matches_mujoco(shipped, ours, ref):
    name, _, _, mine, theirs = shipped
    assert_rel(mine[ours], theirs[ref], what=f"{name} {ours}")


def test_jacobian_and_its_rate_match_mujoco(shipped):
    name, _, (_, qd, _), mine, theirs = shipped
    assert_rel(mine["J"], theirs["J6"][:, :3], what=f"{name} J")
    assert_rel(mine["Jdot"], theirs["Jdot6"][:, :3], what=f"{name} Jdot")
    assert_rel(mine["Jdqd"], np.einsum("bij,bj->bi", theirs["Jdot6"], qd), what=f"{name} Jdot qdot")


# --- invariants -----------------------------------------------------------------------------------


def test_mass_matrix_symmetric_positive_definite(shipped):
    name, _, _, mine, _ = shipped
    M = mine["M"]
    np.testing.assert_array_equal(M, np.swapaxes(M, 1, 2))
    assert np.linalg.eigvalsh(M).min() > 0, name


def test_christoffel_coriolis(shipped):
    """``Mdot - 2C`` is skew, and ``C qdot`` is the velocity part of the RNEA bias."""
    name, _, (_, qd, _), mine, _ = shipped
    N = mine["Mdot"] - 2 * mine["C"]
    scale = np.max(np.abs(mine["Mdot"]), axis=(1, 2), keepdims=True)
    assert np.max(np.abs(N + np.swapaxes(N, 1, 2)) / scale) < 1e-12, name
    assert_rel(np.einsum("bij,bj->bi", mine["C"], qd) + mine["gravity"], mine["bias"], what=f"{name} C qdot + G")


def test_gravity_is_gradient_of_potential(shipped):
    name, _, _, mine, _ = shipped
    assert_rel(mine["dPdq"], mine["gravity"], what=f"{name} dP/dq")


def test_forward_dynamics_inverts_the_equation_of_motion(shipped):
    name, arm, (_, qd, tau), mine, _ = shipped
    lhs = np.einsum("bij,bj->bi", mine["M"], mine["qdd"]) + mine["bias"]
    rhs = tau - np.asarray(arm.damping) * qd
    assert_rel(lhs, rhs, rtol=1e-11, what=f"{name} M qdd + bias = tau - d qdot")


def test_kinematic_helpers(shipped):
    _, arm, (_, _, tau), mine, _ = shipped
    J, lam = mine["J"], pk.robots.arm.DLS_DAMPING
    y = np.linalg.solve(J @ np.swapaxes(J, 1, 2) + lam**2 * np.eye(3), tau[:, :3, None])[..., 0]
    dls = np.einsum("bji,bj->bi", J, y)
    assert_rel(mine["dls"], dls, rtol=1e-9, what="damped least squares")
    np.testing.assert_array_equal(mine["frames"][:, -1], mine["x"])
    np.testing.assert_array_equal(mine["frames"][:, 0], np.broadcast_to(np.asarray(arm.base_pos), mine["x"].shape))
    assert mine["frames"].shape[1] == arm.n_joints + 2


# --- energy ---------------------------------------------------------------------------------------


def _rk4_energy_drift(arm: Arm, q0, qd0, t_final: float, dts):
    def energy(x):
        q, qd = jnp.split(x, 2)
        return arm.kinetic_energy(q, qd) + arm.potential_energy(q)

    def f(x):
        q, qd = jnp.split(x, 2)
        return jnp.concatenate([qd, arm.forward_dynamics(q, qd, jnp.zeros_like(q))])

    # Classical RK4 with its four stages as a loop, so the dynamics are compiled once, not four times.
    nodes, weights = jnp.array([0.0, 0.5, 0.5, 1.0]), jnp.array([1.0, 2.0, 2.0, 1.0]) / 6

    def run(x0, dt, steps):
        def step(_, x):
            def stage(s, carry):
                k, total = carry
                k = f(x + nodes[s] * dt * k)
                return k, total + weights[s] * k

            return x + dt * jax.lax.fori_loop(0, 4, stage, (jnp.zeros_like(x), jnp.zeros_like(x)))[1]

        return jnp.abs(energy(jax.lax.fori_loop(0, steps, step, x0)) - energy(x0))

    x0 = jnp.concatenate([jnp.asarray(q0), jnp.asarray(qd0)])
    program = compiled(run, x0, 0.1, 1)
    return np.array([float(program(x0, dt, round(t_final / dt))) for dt in dts])


def test_energy_is_conserved_with_fourth_order_drift():
    """Unforced, undamped arm under RK4: |E(T) - E(0)| falls like dt^4."""
    arm = eqx.tree_at(lambda a: a.damping, pk.robots.franka_panda(), jnp.zeros(7))
    dts = (0.01, 0.005, 0.0025)
    qd0 = np.full(7, 1.5)
    drift = _rk4_energy_drift(arm, arm.home, qd0, 0.4, dts)
    slopes = np.diff(np.log(drift)) / np.diff(np.log(dts))
    assert np.all((slopes > 3.6) & (slopes < 4.4)), (drift, slopes)
    assert drift[-1] < 1e-6 * float(arm.kinetic_energy(arm.home, qd0)), drift


# --- interface ------------------------------------------------------------------------------------


def test_interface_of_shipped_arms():
    panda = pk.robots.franka_panda()
    assert (panda.n_joints, panda.task_dim) == (7, 3)
    assert panda.joint_names == tuple(f"joint{i}" for i in range(1, 8))
    assert pk.robots.Arm.closed_form_ik is False and pk.TwoLinkArm.closed_form_ik is True
    assert panda.branch_of(panda.home).shape == (0,)
    np.testing.assert_array_equal(panda.torque_limit, [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_array_equal(panda.velocity_limit, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_array_equal(panda.position_limit[3], [-3.0718, -0.0698])
    np.testing.assert_array_equal(panda.armature, np.full(7, 0.1))
    np.testing.assert_array_equal(panda.passive_torque(jnp.ones(7)), -np.ones(7))
    np.testing.assert_array_equal(panda.home, [0, 0, 0, -1.57079, 0, 1.57079, -0.7853])
    ur, iiwa = pk.robots.ur5e(), pk.robots.kuka_iiwa14()
    assert (ur.n_joints, iiwa.n_joints) == (6, 7)
    np.testing.assert_array_equal(ur.torque_limit, [150, 150, 150, 28, 28, 28])
    np.testing.assert_array_equal(iiwa.torque_limit, [320, 320, 176, 176, 110, 40, 40])
    np.testing.assert_allclose(ur.velocity_limit, np.full(6, np.pi), rtol=1e-6)  # 180 deg/s
    np.testing.assert_allclose(iiwa.velocity_limit, np.radians([85, 85, 100, 75, 130, 135, 135]), rtol=1e-5)
    np.testing.assert_array_equal(ur.home, [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0])
    np.testing.assert_array_equal(iiwa.home, [0, 0.785398, 0, -1.5708, 0, 0, 0])
    np.testing.assert_array_equal(iiwa.position_limit[6], [-3.05433, 3.05433])
    assert (ur.end_effector, iiwa.end_effector, panda.end_effector) == ("flange", "flange", "tcp")
    assert set(pk.robots.ARMS) == {"franka_panda", "franka_fr3", "ur5e", "kuka_iiwa14"}
    assert pk.robots.ARMS is pk.ARMS and pk.from_mjcf is from_mjcf and pk.franka_fr3 is pk.robots.franka_fr3
    fr3 = pk.franka_fr3()
    assert fr3.joint_names == tuple(f"fr3_joint{i}" for i in range(1, 8)) and fr3.end_effector == "tcp"
    np.testing.assert_array_equal(fr3.torque_limit, [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_array_equal(fr3.velocity_limit, [2.62] * 4 + [5.26, 4.18, 5.26])
    np.testing.assert_array_equal(fr3.armature, [0.195] * 4 + [0.074] * 3)
    np.testing.assert_array_equal(fr3.position_limit[5], [0.5445, 4.5169])
    assert fr3.torque_limit_source == ("actuatorfrcrange",) * 7 and fr3.locked == () and fr3.left_out == ()


def test_limits_can_be_given():
    arm = pk.robots.franka_panda(torque_limit=50.0, velocity_limit=np.arange(1.0, 8.0))
    np.testing.assert_array_equal(arm.torque_limit, np.full(7, 50.0))
    np.testing.assert_array_equal(arm.velocity_limit, np.arange(1.0, 8.0))
    lim = np.tile([-1.0, 1.0], (7, 1))
    np.testing.assert_array_equal(pk.robots.franka_panda(position_limit=lim).position_limit, lim)


def test_inverse_kinematics_points_to_differential_ik():
    arm = pk.robots.ur5e()
    with pytest.raises(ParameterError, match="DifferentialIK") as err:
        arm.inverse_kinematics(jnp.zeros(3), arm.branch_of(arm.home))
    assert err.value.field == "inverse_kinematics"


# --- other MJCF features: a tree, slides, offset axes, several joints in one body, welded masses ------

FEATURES_XML = """
<mujoco model="features">
  <compiler angle="radian"/>
  <option gravity="0.5 -1 -9.7"/>
  <custom><numeric name="velocity_limit" data="1 2 3 4 5"/></custom>
  <worldbody>
    <body name="base" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2">
      <inertial mass="3" pos="0 0 0" diaginertia="1 1 1"/>
      <body name="torso" pos="0 0 0.2">
        <joint name="yaw" type="hinge" axis="0 0 1" pos="0.05 0 0" damping="0.3" armature="0.02" ref="0.3"/>
        <inertial mass="2" pos="0.01 0.02 0.1" quat="0.8 0.2 0.1 0.4" diaginertia="0.03 0.02 0.01"/>
        <body name="left" pos="0 0.2 0.1" quat="0.7 0.7 0 0">
          <joint name="lift" type="slide" axis="0.6 0 0.8" range="-0.1 0.2" armature="0.5"/>
          <joint name="twist" type="hinge" axis="0 1 0" pos="0 0 0.03" actuatorfrcrange="-5 7"/>
          <inertial mass="1" pos="0.1 0 0" diaginertia="0.01 0.02 0.015"/>
          <body name="left_tool" pos="0.3 0 0" quat="0.5 0.5 0.5 0.5">
            <inertial mass="0.4" pos="0 0.02 0.05" diaginertia="0.002 0.003 0.001"/>
            <site name="grip" pos="0.02 0.03 0.1" quat="0.9 0 0.4 0.1"/>
          </body>
        </body>
        <body name="right" pos="0 -0.2 0.1">
          <joint name="r1" axis="1 0 0"/>
          <inertial mass="1.5" pos="0 0 -0.1" diaginertia="0.02 0.02 0.01"/>
          <body name="right_fore" pos="0 0 -0.25">
            <joint name="r2" axis="0 1 1"/>
            <inertial mass="0.8" pos="0 0.05 -0.1" diaginertia="0.01 0.01 0.004"/>
            <site name="right_hand" pos="0 0 -0.2"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_tree_with_every_joint_feature_matches_mujoco(tmp_path):
    """A branching tree; the end-effector on one branch (dynamics and kinematics), then on the other."""
    path = tmp_path / "features.xml"
    path.write_text(FEATURES_XML)
    model = mujoco.MjModel.from_xml_path(str(path))
    for site in ("grip", "right_hand"):
        arm = from_mjcf(path, site)
        assert arm.joint_names == ("yaw", "lift", "twist", "r1", "r2")
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        q, qd, tau = random_states(arm, seed=7, n_states=20)
        ours = evaluate(arm, q, qd, tau, kinematics_only=site != "grip")
        theirs = mujoco_reference(model, sid, q, qd)
        for key in ("M", "bias", "gravity", "x", "R", "J6"):
            if key in ours:
                assert_rel(ours[key], theirs[key], what=f"{site} {key}")
        assert_rel(ours["Jdqd"], np.einsum("bij,bj->bi", theirs["Jdot6"], qd), what=f"{site} Jdot qdot")
    np.testing.assert_array_equal(arm.velocity_limit, [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(arm.torque_limit, [np.inf, np.inf, 5.0, np.inf, np.inf])
    np.testing.assert_array_equal(arm.damping, [0.3, 0, 0, 0, 0])
    np.testing.assert_array_equal(arm.armature, [0.02, 0.5, 0, 0, 0])


# --- errors ---------------------------------------------------------------------------------------


def _write(tmp_path, body: str, name="arm.xml"):
    path = tmp_path / name
    path.write_text(f'<mujoco><worldbody>{textwrap.dedent(body)}</worldbody></mujoco>')
    return path


ONE_LINK = '<body name="b"><joint name="j" axis="0 0 1"/><geom size="0.1" mass="1"/><site name="s"/></body>'


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="an existing MJCF file") as err:
        from_mjcf(tmp_path / "nope.xml")
    assert err.value.field == "path"


def test_unparseable_file(tmp_path):
    path = tmp_path / "bad.xml"
    path.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ParameterError, match="MuJoCo can compile") as err:
        from_mjcf(path)
    assert err.value.field == "path"


@pytest.mark.parametrize("joint", ['<freejoint name="free"/>', '<joint name="ball" type="ball"/>'])
def test_free_and_ball_joints_are_refused(tmp_path, joint):
    path = _write(tmp_path, f'<body name="b">{joint}<geom size="0.1"/><site name="s"/></body>')
    with pytest.raises(ParameterError, match="hinge or slide joints only") as err:
        from_mjcf(path, "s")
    assert err.value.field.startswith("joints.")


def test_unknown_end_effector_lists_the_names(tmp_path):
    with pytest.raises(ParameterError, match=r"a site \(s\) or body \(b\)") as err:
        from_mjcf(_write(tmp_path, ONE_LINK), "tool")
    assert err.value.field == "end_effector"


def test_end_effector_body_and_unmovable_end_effector(tmp_path):
    path = _write(tmp_path, ONE_LINK + '<body name="fixed"><geom size="0.1"/></body>')
    arm = from_mjcf(path, "b")
    np.testing.assert_array_equal(compiled(lambda q: arm.pose(q)[0], jnp.zeros(1))(jnp.zeros(1)), [0, 0, 0])
    with pytest.raises(ParameterError, match="welded to the world") as err:
        from_mjcf(path, "fixed")
    assert err.value.field == "end_effector"


@pytest.mark.parametrize(
    "kwargs, field, message",
    [
        (dict(torque_limit=[1.0, 2.0]), "torque_limit", "length 1"),
        (dict(torque_limit=-1.0), "torque_limit", "all entries > 0"),
        (dict(velocity_limit=[0.0]), "velocity_limit", "all entries > 0"),
        (dict(velocity_limit="fast"), "velocity_limit", "not a string"),
        (dict(position_limit=[1.0, -1.0]), "position_limit", r"shape \(1, 2\)"),
        (dict(position_limit=[[1.0, -1.0]]), "position_limit", "lower < upper"),
    ],
)
def test_bad_limits(tmp_path, kwargs, field, message):
    with pytest.raises(ParameterError, match=message) as err:
        from_mjcf(_write(tmp_path, ONE_LINK), "s", **kwargs)
    assert err.value.field == field


def test_unmodelled_features_are_refused(tmp_path):
    stiff = ONE_LINK.replace('axis="0 0 1"', 'axis="0 0 1" stiffness="3"')
    with pytest.raises(ParameterError, match="springs") as err:
        from_mjcf(_write(tmp_path, stiff), "s")
    assert err.value.field == "joints.j.stiffness"
    bad_velocity = f'<custom><numeric name="velocity_limit" data="1 2"/></custom><worldbody>{ONE_LINK}</worldbody>'
    path = tmp_path / "v.xml"
    path.write_text(f"<mujoco>{bad_velocity}</mujoco>")
    with pytest.raises(ParameterError, match="custom numeric data of 1") as err:
        from_mjcf(path, "s")
    assert err.value.field == "velocity_limit"
