"""Differential inverse kinematics in the Cartesian admittance (phrikit.interaction.diffik).

Checked against independent computations: the forward kinematics of the
integrated ``q_r`` against the admittance's ``x_r``; the two-link arm's closed
form; a central finite difference of ``qdot_r`` along the outer state's own
motion; the Jacobian of the test arms (``jax.jacfwd`` of their own forward
kinematics, not the arm's code under test). The test arms are kinematic
(unit inertia, no gravity): the plant does not enter ``q_r``.
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import T_SHORT
from phrikit.interaction import DifferentialIK
from phrikit.interaction.diffik import damped_solve, manipulability_squared
from phrikit.robots.base import Robot

T_IK = 1.0
TRACK_TOL = 1e-9  # m: FK(q_r) against x_r


class KinematicArm(Robot):
    """Unit inertia, no gravity: a Robot whose kinematics are all that matters here."""

    closed_form_ik: ClassVar[bool] = False

    @property
    def task_dim(self) -> int:
        return 2

    def mass_matrix(self, q):
        return jnp.eye(self.n_joints)

    def coriolis_matrix(self, q, qdot):
        return jnp.zeros((self.n_joints, self.n_joints))

    def gravity(self, q):
        return jnp.zeros(self.n_joints)

    def potential_energy(self, q):
        return jnp.zeros(())

    def forward_dynamics(self, q, qdot, tau):
        return tau

    def jacobian(self, q):
        return jax.jacfwd(self.forward_kinematics)(q)

    def jacobian_dot(self, q, qdot):
        return jax.jvp(self.jacobian, (q,), (qdot,))[1]

    def solve_jacobian(self, q, rhs):
        J = self.jacobian(q)
        return J.T @ jnp.linalg.solve(J @ J.T, rhs)

    def inverse_kinematics(self, x, branch):
        raise NotImplementedError("no closed form")

    def branch_of(self, q):
        return jnp.zeros(0)


class Planar3R(KinematicArm):
    """Planar three-link arm, 2-D position task: redundant by one."""

    lengths: jax.Array

    def __init__(self, lengths=(0.3, 0.25, 0.15)):
        self.lengths = jnp.asarray(lengths, dtype=float)

    @property
    def n_joints(self) -> int:
        return 3

    def forward_kinematics(self, q):
        a = jnp.cumsum(q)
        return jnp.stack([self.lengths @ jnp.cos(a), self.lengths @ jnp.sin(a)])


def _rot(axis, angle):
    """Rodrigues' formula."""
    K = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * K + (1 - jnp.cos(angle)) * K @ K


class Spatial7R(KinematicArm):
    """A 7-joint spatial chain (Panda-like axes z y z -y z -y z, offsets along z and x): redundant for a pose."""

    AXES: ClassVar = np.array([[0, 0, 1], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, 1], [0, -1, 0], [0, 0, 1.0]])
    OFFSETS: ClassVar = np.array(
        [[0, 0, 0.33], [0, 0, 0], [0, 0, 0.32], [0.08, 0, 0], [-0.08, 0, 0.38], [0, 0, 0], [0.09, 0, 0], [0, 0, -0.2]]
    )

    @property
    def n_joints(self) -> int:
        return 7

    @property
    def task_dim(self) -> int:
        return 3

    def _frames(self, q):
        """World joint axes and origins, and the end-effector pose."""
        p, R = jnp.asarray(self.OFFSETS[0]), jnp.eye(3)
        axes, origins = [], []
        for i in range(7):
            axes.append(R @ self.AXES[i])
            origins.append(p)
            R = R @ _rot(self.AXES[i], q[i])
            p = p + R @ self.OFFSETS[i + 1]
        return jnp.stack(axes), jnp.stack(origins), p, R

    def pose(self, q):
        return self._frames(q)[2:]

    def forward_kinematics(self, q):
        return self._frames(q)[2]

    def spatial_jacobian(self, q):
        """Geometric Jacobian ``[w_i x (p - o_i); w_i]`` (checked against ``jax.jacfwd`` of the pose below)."""
        w, o, p, _ = self._frames(q)
        return jnp.concatenate([jnp.cross(w, p - o).T, w.T])

    def jacobian(self, q):
        return self.spatial_jacobian(q)[:3]


Q0_3R = np.array([0.4, 0.9, 0.6])
Q0_7R = np.array([0.1, -0.5, 0.2, -2.0, 0.1, 1.6, 0.7])


def _fk(robot, q):
    return np.asarray(jax.vmap(robot.forward_kinematics)(jnp.asarray(q)))


def _run(robot, q0, goal_offset, ik=None, force=None, t_final=T_IK, **kw):
    x0 = np.asarray(robot.forward_kinematics(jnp.asarray(q0)))
    path = pk.minimum_jerk(x0, x0 + goal_offset, t_final)
    adm = pk.CartesianAdmittance(path, 2.0, 10.0, 20.0, ik=ik)
    inter = None if force is None else pk.Interaction(human_force=force)
    ctrl = pk.PDGravity(kp=100.0, kd=20.0, model=robot)
    return pk.simulate(robot, ctrl, adm, q0=q0, t_final=t_final, interaction=inter, **kw), adm


@pytest.fixture(scope="module")
def planar_run():
    push = pk.HalfSinePulse([1.5, -1.0], 0.2, 0.7)
    return _run(Planar3R(), Q0_3R, np.array([-0.1, 0.12]), force=push)


def test_reachable_path_is_tracked_by_fk_of_q_r(planar_run):
    res, adm = planar_run
    assert res.completed
    assert adm.differential_ik(Planar3R()) is not None  # no closed form: differential IK by default
    assert np.max(np.abs(res.x_r - res.x_d)) > 1e-2  # the push moves the reference off the path
    err = np.max(np.abs(_fk(Planar3R(), res.q_r) - res.x_r))
    assert err < TRACK_TOL, f"FK(q_r) misses x_r by {err:.3g} m"
    assert np.max(np.abs(_fk(Planar3R(), res.q_d) - res.x_d)) < TRACK_TOL
    np.testing.assert_allclose(res.q_r[0], Q0_3R, atol=1e-14)  # FK(q0) = x_d(0): no start-up correction


def test_qddot_r_is_the_time_derivative_of_qdot_r():
    """Central difference along the outer state's own motion (and F_h(t)), h = 1e-5 s: O(h^2) ~ 1e-10."""
    robot = Planar3R()
    x0 = np.asarray(robot.forward_kinematics(jnp.asarray(Q0_3R)))
    adm = pk.CartesianAdmittance(pk.minimum_jerk(x0, x0 + np.array([-0.1, 0.12]), T_IK), 2.0, 10.0, 20.0,
                                 ik=DifferentialIK(posture=[0.2, 1.2, 0.3], posture_gain=3.0))
    force = pk.HalfSinePulse([1.5, -1.0], 0.0, 1.0)
    state = adm.init(0.0, jnp.asarray(Q0_3R), robot)
    # Somewhere generic: off the path, moving, q_r 2 cm off x_r (the gain term acts) and off the posture.
    dx, dxdot, q_r, q_d, held = state
    state = (dx + jnp.array([0.01, -0.02]), dxdot + jnp.array([0.05, 0.03]), q_r + jnp.array([0.03, -0.04, 0.02]),
             q_d, held)
    t, h = 0.4, 1e-5

    @jax.jit
    def ref(t, s):
        return adm(t, s, robot, force.value(t))

    r, d, _ = ref(t, state)
    plus = ref(t + h, jax.tree.map(lambda s, ds: s + h * ds, state, d))[0].qdot_r
    minus = ref(t - h, jax.tree.map(lambda s, ds: s - h * ds, state, d))[0].qdot_r
    fd = (plus - minus) / (2 * h)
    scale = np.max(np.abs(np.asarray(r.qddot_r)))
    assert scale > 1.0
    np.testing.assert_allclose(r.qddot_r, fd, atol=1e-8 * scale)


def test_null_space_posture_does_not_disturb_the_end_effector():
    robot = Planar3R()
    posture = np.array([0.0, 1.4, 0.2])
    off = dict(goal_offset=np.array([0.05, 0.05]))
    free, _ = _run(robot, Q0_3R, ik=DifferentialIK(posture_gain=0.0), **off)
    held, _ = _run(robot, Q0_3R, ik=DifferentialIK(posture=posture, posture_gain=5.0), **off)
    assert free.completed and held.completed
    # The posture task moves the joints (toward the posture) ...
    assert np.max(np.abs(held.q_r - free.q_r)) > 0.05
    assert np.linalg.norm(held.q_r[-1] - posture) < np.linalg.norm(free.q_r[-1] - posture)
    # ... but not the end-effector: both track the same x_r.
    np.testing.assert_allclose(_fk(robot, held.q_r), _fk(robot, free.q_r), atol=2 * TRACK_TOL)
    # And instant by instant: the posture's joint rate lies in the null space of J.
    J = np.asarray(jax.vmap(robot.jacobian)(jnp.asarray(held.q_r)))
    xd_r = np.einsum("tij,tj->ti", J, held.qdot_r)
    xd_free = np.einsum("tij,tj->ti", np.asarray(jax.vmap(robot.jacobian)(jnp.asarray(free.q_r))), free.qdot_r)
    np.testing.assert_allclose(xd_r, xd_free, atol=1e-7)


def test_two_link_differential_ik_agrees_with_the_closed_form(robot):
    path = pk.paper_hri_path()
    q0 = np.asarray(robot.inverse_kinematics(np.asarray(path.value(0.0)), 1.0)[0])
    push = pk.Interaction(human_force=pk.HalfSinePulse([3.0, -2.0], 0.5, 1.5))
    kw = dict(q0=q0, t_final=T_SHORT, interaction=push)
    closed = pk.simulate(robot, pk.PDGravity(), pk.CartesianAdmittance(path, 10.0, 10.0, 1.0), **kw)
    diff = pk.simulate(robot, pk.PDGravity(), pk.CartesianAdmittance(path, 10.0, 10.0, 1.0, ik=DifferentialIK()), **kw)
    assert pk.CartesianAdmittance(path, 10.0, 10.0, 1.0).differential_ik(robot) is None  # closed form by default
    assert np.max(np.abs(closed.x_r - closed.x_d)) > 0.05
    np.testing.assert_allclose(diff.q_r, closed.q_r, atol=1e-9)
    np.testing.assert_allclose(diff.q_d, closed.q_d, atol=1e-9)
    np.testing.assert_allclose(diff.qdot_r, closed.qdot_r, atol=1e-8)
    np.testing.assert_allclose(diff.qddot_r, closed.qddot_r, atol=1e-6)


def test_near_a_singularity_the_damped_solution_is_bounded_and_the_run_stops(robot):
    """The two-link arm driven out of its reach (l1 + l2 = 0.546 m): the damped rates stay bounded,
    the manipulability falls through the damping threshold and the margin stops the run as singular."""
    ik = DifferentialIK()
    path = pk.Polynomial([[0.3, 0.3, 0.0, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]])  # 0.3 m/s outward
    q0 = np.asarray(robot.inverse_kinematics(np.array([0.3, 0.3]), 1.0)[0])
    adm = pk.CartesianAdmittance(path, 10.0, 10.0, 1.0, ik=ik)
    with pytest.raises(pk.ReferenceSingularityError) as info:
        pk.simulate(robot, pk.PDGravity(), adm, q0=q0, t_final=T_IK)
    res = info.value.result
    w = np.abs(robot.l1 * robot.l2 * np.sin(res.q_r[:, 1]))
    assert w.min() < float(ik.threshold), "the damped zone must have been entered before the stop"
    assert np.all(np.isfinite(res.qdot_r)) and np.max(np.abs(res.qdot_r)) < 20.0
    # At the singularity itself: finite rates bounded by |v| / (2 lambda), margin <= 0.
    q_sing = jnp.array([0.7, 0.0])
    state = (jnp.zeros(2), jnp.zeros(2), q_sing, q_sing, ((), ()))
    ref, _, margin = adm(0.0, state, robot, jnp.zeros(2))
    rhs = np.asarray(path.derivatives(0.0)[1] + ik.gain * (path.value(0.0) - robot.forward_kinematics(q_sing)))
    assert np.all(np.isfinite(np.asarray(ref.qdot_r))) and np.all(np.isfinite(np.asarray(ref.qddot_r)))
    assert np.linalg.norm(ref.qdot_r) <= np.linalg.norm(rhs) / (2 * float(ik.damping)) + 1e-12
    assert float(margin) <= 0


def test_damped_solve_and_manipulability_match_numpy():
    rng = np.random.default_rng(3)
    for m in (2, 3, 6):
        J = rng.normal(size=(m, 7))
        A = J @ J.T
        np.testing.assert_allclose(float(manipulability_squared(jnp.asarray(A))), np.linalg.det(A), rtol=1e-12)
        b = rng.normal(size=m)
        np.testing.assert_allclose(damped_solve(jnp.asarray(A), 0.3, jnp.asarray(b)),
                                   np.linalg.solve(A + 0.3 * np.eye(m), b), rtol=1e-11)
    # Rank-deficient: w^2 = 0, finite.
    J = rng.normal(size=(3, 2)) @ rng.normal(size=(2, 7))
    assert 0.0 <= float(manipulability_squared(jnp.asarray(J @ J.T))) < 1e-12


def test_spatial_test_arm_jacobian_is_the_derivative_of_its_pose():
    robot, q = Spatial7R(), jnp.asarray(Q0_7R)
    J = np.asarray(robot.spatial_jacobian(q))
    np.testing.assert_allclose(J[:3], jax.jacfwd(robot.forward_kinematics)(q), atol=1e-14)
    dR = jax.jacfwd(lambda qq: robot.pose(qq)[1])(q)
    W = np.einsum("ijn,kj->nik", dR, robot.pose(q)[1])  # dR/dq_n R^T = [w_n]x
    np.testing.assert_allclose(J[3:], np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]]), atol=1e-14)


def _rotation_error(R1, R2):
    return np.max(np.abs(np.asarray(R1) - np.asarray(R2)))


def _outer_loop_rk4(adm, robot, q0, force, t_final, dt=1e-3):
    """The outer loop alone, RK4 at ``dt`` (its state does not depend on the plant): ``(q_r, x_r, x_d, margin)``."""
    s0 = adm.init(0.0, jnp.asarray(q0), robot)

    def f(t, s):
        return adm(t, s, robot, force.value(t))

    def step(s, k):
        t = k * dt
        ref, k1, margin = f(t, s)
        k2 = f(t + dt / 2, jax.tree.map(lambda a, b: a + dt / 2 * b, s, k1))[1]
        k3 = f(t + dt / 2, jax.tree.map(lambda a, b: a + dt / 2 * b, s, k2))[1]
        k4 = f(t + dt, jax.tree.map(lambda a, b: a + dt * b, s, k3))[1]
        nxt = jax.tree.map(lambda a, b1, b2, b3, b4: a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4), s, k1, k2, k3, k4)
        return nxt, (ref.q_r, ref.x_r, ref.x_d, margin)

    n = round(t_final / dt)
    return jax.device_get(jax.jit(lambda s: jax.lax.scan(step, s, jnp.arange(n))[1])(s0))


def test_pose_task_holds_the_orientation_while_tracking_position():
    """The outer loop alone (RK4, as the simulator integrates it; the closed loop runs the Panda below)."""
    robot = Spatial7R()
    reach = np.array([0.08, -0.05, 0.04])
    x0 = np.asarray(robot.forward_kinematics(jnp.asarray(Q0_7R)))
    adm = pk.CartesianAdmittance(pk.minimum_jerk(x0, x0 + reach, T_IK), 2.0, 10.0, 20.0,
                                 ik=DifferentialIK(orientation=True))
    q_r, x_r, x_d, margin = _outer_loop_rk4(adm, robot, Q0_7R, pk.HalfSinePulse([2.0, -1.0, 1.0], 0.2, 0.7), T_IK)
    assert np.all(margin > 0) and np.max(np.abs(x_r - x_d)) > 1e-2
    assert np.max(np.abs(_fk(robot, q_r) - x_r)) < TRACK_TOL
    R0 = robot.pose(jnp.asarray(Q0_7R))[1]
    Rs = jax.vmap(lambda q: robot.pose(q)[1])(jnp.asarray(q_r))
    assert _rotation_error(Rs, np.broadcast_to(R0, Rs.shape)) < 1e-9
    # Not a reach that keeps the hand level anyway: the position task alone would turn it.
    J = np.asarray(robot.spatial_jacobian(jnp.asarray(Q0_7R)))
    assert np.linalg.norm(J[3:] @ np.linalg.pinv(J[:3]) @ reach) > 0.05


def test_pose_task_reaches_a_given_orientation_at_start_up():
    """A target 0.2 rad away from R(q0): the start-up Newton steps put q_r(0) on it."""
    robot = Spatial7R()
    R0 = np.asarray(robot.pose(jnp.asarray(Q0_7R))[1])
    target = np.asarray(_rot(np.array([0.6, 0.0, 0.8]), 0.2)) @ R0
    ik = DifferentialIK(orientation=target)
    adm = pk.CartesianAdmittance(pk.Constant(np.asarray(robot.forward_kinematics(jnp.asarray(Q0_7R)))), 1.0, 1.0, 1.0,
                                 ik=ik)
    q_r = jax.jit(lambda q: adm.init(0.0, q, robot)[2])(jnp.asarray(Q0_7R))
    assert _rotation_error(robot.pose(q_r)[1], target) < 1e-12
    assert np.max(np.abs(np.asarray(robot.forward_kinematics(q_r) - robot.forward_kinematics(jnp.asarray(Q0_7R))))) \
        < 1e-12


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        (dict(gain=-1.0), "gain"),
        (dict(damping=0.0), "damping"),
        (dict(threshold="0.01"), "threshold"),
        (dict(stop=0.02, threshold=0.01), "stop"),
        (dict(tolerance=0.0), "tolerance"),
        (dict(posture_gain=-1.0), "posture_gain"),
        (dict(posture=[0.0, np.nan]), "posture"),
        (dict(orientation=[[1.0, 0.0], [0.0, 1.0]]), "orientation"),
        (dict(orientation=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]), "orientation"),
        (dict(iterations=-1), "iterations"),
        (dict(iterations=2.5), "iterations"),
    ],
)
def test_bad_parameters_give_one_parameter_error(kwargs, field):
    with pytest.raises(pk.ParameterError) as info:
        DifferentialIK(**kwargs)
    assert info.value.field == field
    assert "\n" not in str(info.value)


def test_settings_that_do_not_fit_the_robot_are_refused_before_running(robot):
    path = pk.Constant([0.3, 0.3])
    with pytest.raises(pk.ParameterError, match="ik"):
        pk.CartesianAdmittance(path, 1.0, 1.0, 1.0, ik="differential")
    bad = [
        (DifferentialIK(posture=[0.1, 0.2]), Planar3R(), Q0_3R, "ik.posture"),
        (DifferentialIK(orientation=True), Planar3R(), Q0_3R, "ik.orientation"),
    ]
    for ik, arm, q0, field in bad:
        adm = pk.CartesianAdmittance(path, 1.0, 1.0, 1.0, ik=ik)
        with pytest.raises(pk.ParameterError) as info:
            pk.simulate(arm, pk.PDGravity(model=arm), adm, q0=q0, t_final=0.01)
        assert info.value.field == field


# --- the Panda (phrikit.robots.franka_panda) ---------------------------------------

Q_PANDA = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])  # the ready pose: hand 0.31 m in front, 0.49 m up
REACH = np.array([0.12, 0.15, -0.1])  # m, a minimum-jerk reach forward, left and down
T_PANDA = 0.5


@pytest.fixture(scope="module")
def panda():
    return pk.robots.franka_panda()


def _panda_run(arm, ik):
    push = pk.HalfSinePulse([4.0, -3.0, 5.0], 0.1, 0.4)
    return _run(arm, Q_PANDA, REACH, ik=ik, force=push, t_final=T_PANDA)


def test_panda_reach_is_tracked_by_fk_of_q_r(panda):
    res, adm = _panda_run(panda, None)
    assert isinstance(adm.differential_ik(panda), DifferentialIK)  # no closed form: differential IK by default
    assert res.completed
    np.testing.assert_allclose(res.q_r[0], Q_PANDA, atol=1e-14)
    assert np.max(np.abs(res.x_r - res.x_d)) > 5e-3
    err = np.max(np.abs(_fk(panda, res.q_r) - res.x_r))
    assert err < TRACK_TOL, f"FK(q_r) misses x_r by {err:.3g} m"
    assert np.max(np.abs(_fk(panda, res.q_d) - res.x_d)) < TRACK_TOL
    np.testing.assert_allclose(res.x_d[-1], res.x_d[0] + REACH, atol=1e-12)


def test_panda_pose_task_holds_the_hand_orientation(panda):
    """The 6-D task on the Panda, outer loop alone (the closed loop with a pose task runs on the 7R test arm)."""
    x0 = np.asarray(panda.forward_kinematics(jnp.asarray(Q_PANDA)))
    adm = pk.CartesianAdmittance(pk.minimum_jerk(x0, x0 + REACH, T_PANDA), 2.0, 10.0, 20.0,
                                 ik=DifferentialIK(orientation=True))
    push = pk.HalfSinePulse([4.0, -3.0, 5.0], 0.1, 0.4)
    q_r, x_r, x_d, margin = _outer_loop_rk4(adm, panda, Q_PANDA, push, T_PANDA)
    assert np.all(margin > 0)
    assert np.max(np.abs(x_r - x_d)) > 5e-3
    assert np.max(np.abs(_fk(panda, q_r) - x_r)) < TRACK_TOL
    R0 = panda.pose(jnp.asarray(Q_PANDA))[1]
    Rs = jax.vmap(lambda q: panda.pose(q)[1])(jnp.asarray(q_r))
    assert _rotation_error(Rs, np.broadcast_to(R0, Rs.shape)) < 1e-9
    J = np.asarray(panda.spatial_jacobian(jnp.asarray(Q_PANDA)))
    assert np.linalg.norm(J[3:] @ np.linalg.pinv(J[:3]) @ REACH) > 0.05  # position alone would turn the hand
