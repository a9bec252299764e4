"""The outer loop: JointReference, JointAdmittance and CartesianAdmittance.

Step responses of the admittance law ``Md z'' + Cd z' + Gd z = F`` (z the
deviation of the reference from the desired path) are compared with closed
forms computed here (underdamped and overdamped axes, and a full-matrix case
via the matrix exponential). The recorded joint reference is checked against
docs/model.md eq. (4): ``Psi(q_r) = x_r``, ``J qdot_r = xdot_r``, ``J qddot_r + Jdot qdot_r = xddot_r``.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
import scipy.linalg

import phrikit as pk
from conftest import T_SHORT

T_ADM = 3.0
X_HOME = np.array([0.3, 0.3])  # well inside the workspace (|x| = 0.42 m, reach 0.546 m)

# Axis 1 underdamped (omega0 = 5 rad/s, zeta = 0.2), axis 2 overdamped (poles -2, -10).
MD_DIAG, CD_DIAG, GD_DIAG = np.array([1.0, 2.0]), np.array([2.0, 24.0]), np.array([25.0, 40.0])
FORCE = np.array([0.5, -0.4])  # N: static deflections 0.02 m and -0.01 m

# RK4 at dt = 1e-3 integrates these modes (|pole| dt <= 1e-2) with a global
# error ~(|pole| dt)^4 |z| ~ 1e-11 m (measured: 2e-13 m); a second-order
# integrator would be off by ~(|pole| dt)^2 |z| ~ 1e-6 m, Euler by ~1e-4 m.
RK4_TOL = 1e-10


def step_response(m, c, k, F, t):
    """``z, z', z''`` of ``m z'' + c z' + k z = F H(t)``, ``z(0) = z'(0) = 0``, for one axis."""
    t = np.asarray(t, dtype=float)
    disc = c * c - 4 * m * k
    if disc < 0:
        w0, zeta = np.sqrt(k / m), c / (2 * np.sqrt(k * m))
        wd = w0 * np.sqrt(1 - zeta**2)
        decay = np.exp(-zeta * w0 * t)
        z = F / k * (1 - decay * (np.cos(wd * t) + zeta * w0 / wd * np.sin(wd * t)))
        zd = F / k * w0**2 / wd * decay * np.sin(wd * t)
    elif disc > 0:
        r1, r2 = (-c + np.sqrt(disc)) / (2 * m), (-c - np.sqrt(disc)) / (2 * m)
        z = F / k * (1 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2))
        zd = F / k * r1 * r2 * (np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2)
    else:
        raise ValueError("critically damped case not needed")
    zdd = (F - c * zd - k * z) / m
    return z, zd, zdd


def diag_step_response(t, F=FORCE):
    parts = [step_response(MD_DIAG[i], CD_DIAG[i], GD_DIAG[i], F[i], t) for i in range(2)]
    return tuple(np.stack([p[j] for p in parts], axis=-1) for j in range(3))


def reference_rates(robot, res):
    """``xdot_r, xddot_r`` rebuilt from the recorded joint reference by docs/model.md eq. (4)."""
    J = np.asarray(jax.vmap(robot.jacobian)(res.q_r))
    Jd = np.asarray(jax.vmap(robot.jacobian_dot)(res.q_r, res.qdot_r))
    xd = np.einsum("tij,tj->ti", J, res.qdot_r)
    xdd = np.einsum("tij,tj->ti", J, res.qddot_r) + np.einsum("tij,tj->ti", Jd, res.qdot_r)
    return xd, xdd


@pytest.fixture(scope="module")
def q_home(robot):
    q, margin = robot.inverse_kinematics(X_HOME, 1.0)
    assert float(margin) > 0
    return np.asarray(q)


def run_cartesian(robot, q_home, force_signal, Md=MD_DIAG, Cd=CD_DIAG, Gd=GD_DIAG, path=None):
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME) if path is None else path, Md, Cd, Gd)
    inter = pk.Interaction(human_force=force_signal) if force_signal is not None else None
    # A boundary layer keeps the exact-model SMC continuous, so the arm follows x_r to rounding; the pure
    # sign, held over each step, would leave its O(dt) chatter (about 2e-4 m here) in the comparison.
    return pk.simulate(robot, pk.SMC(boundary_layer=0.05), adm, q0=q_home, t_final=T_ADM, interaction=inter)


@pytest.fixture(scope="module")
def cart_step(robot, q_home):
    """Constant push over the whole run (the window outlasts it)."""
    return run_cartesian(robot, q_home, pk.ConstantPulse(FORCE, 0.0, T_ADM + 1.0))


def test_cartesian_step_matches_analytic_response(cart_step):
    res = cart_step
    assert res.completed
    z, _, _ = diag_step_response(res.t)
    np.testing.assert_array_equal(res.x_d, np.broadcast_to(X_HOME, res.x_d.shape))
    err = np.max(np.abs(res.x_r - res.x_d - z))
    assert err < RK4_TOL, f"x_r - x_d deviates from the analytic step response by {err:.3g} m"
    # The reference yields along the push and, on the underdamped axis, overshoots.
    dev = res.x_r - res.x_d
    assert np.max(dev[:, 0]) > FORCE[0] / GD_DIAG[0] * 1.3
    assert np.all(dev[1:, 1] < 0) and np.min(dev[:, 1]) >= FORCE[1] / GD_DIAG[1] - 1e-9


def test_cartesian_joint_reference_obeys_spec_4(robot, cart_step):
    """q_r from IK lies exactly on x_r, and qdot_r, qddot_r map back to the analytic rates."""
    res = cart_step
    fk = np.asarray(jax.vmap(robot.forward_kinematics)(res.q_r))
    np.testing.assert_allclose(fk, res.x_r, atol=1e-14)
    xd, xdd = reference_rates(robot, res)
    _, zd, zdd = diag_step_response(res.t)
    np.testing.assert_allclose(xd, zd, atol=RK4_TOL)
    np.testing.assert_allclose(xdd, zdd, atol=1e-9)
    # The admittance law holds sample by sample (an algebraic identity of the state).
    residual = (
        MD_DIAG * xdd + CD_DIAG * xd + GD_DIAG * (res.x_r - res.x_d) - res.F_h
    )
    np.testing.assert_allclose(residual, 0.0, atol=1e-10)


def test_cartesian_robot_follows_the_yielding_reference(cart_step):
    res = cart_step
    late = res.t >= T_ADM - 1.0
    assert np.max(np.abs(res.x[late] - res.x_r[late])) < 1e-5


def test_cartesian_full_matrix_admittance(robot, q_home):
    """Coupled Md, Cd, Gd: y = [z, z'], y' = A y + b, y(t) = A^-1 (e^{At} - I) b."""
    Md = np.array([[2.0, 0.5], [0.5, 1.0]])
    Cd = np.array([[6.0, 1.0], [1.0, 4.0]])
    Gd = np.array([[30.0, -5.0], [-5.0, 20.0]])
    res = run_cartesian(robot, q_home, pk.ConstantPulse(FORCE, 0.0, T_ADM + 1.0), Md, Cd, Gd)
    Mi = np.linalg.inv(Md)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ Gd, -Mi @ Cd]])
    b = np.concatenate([np.zeros(2), Mi @ FORCE])
    idx = np.arange(0, res.t.size, 50)
    y = np.stack([np.linalg.solve(A, (scipy.linalg.expm(A * t) - np.eye(4)) @ b) for t in res.t[idx]])
    np.testing.assert_allclose(res.x_r[idx] - res.x_d[idx], y[:, :2], atol=RK4_TOL)
    # Static deflection Gd^-1 F differs from the diagonal reading Gd_ii^-1 F_i.
    assert not np.allclose(np.linalg.solve(Gd, FORCE), FORCE / np.diag(Gd), atol=1e-3)


def test_cartesian_push_and_release_returns_to_path(robot, q_home):
    """A push on [0.5, 1.5) s: superposition of two step responses; x_r returns to x_d.

    The force jumps at step boundaries, where RK4 drops to first order: the
    final RK4 stage of the step that ends at the jump sees the new force, an
    error of ~dt |F| / (6 m) ~ 1e-4 m/s in velocity, ~dt |F| / (6 m omega) in
    position. The tolerance 5e-5 m reflects that, not RK4's smooth-case accuracy.
    """
    t_on, t_off = 0.5, 1.5
    res = run_cartesian(robot, q_home, pk.ConstantPulse(FORCE, t_on, t_off))
    on = diag_step_response(np.clip(res.t - t_on, 0, None))[0] * (res.t >= t_on)[:, None]
    off = diag_step_response(np.clip(res.t - t_off, 0, None))[0] * (res.t >= t_off)[:, None]
    dev = res.x_r - res.x_d
    np.testing.assert_allclose(dev, on - off, atol=5e-5)
    np.testing.assert_array_equal(dev[res.t < t_on], 0.0)
    peak = np.max(np.abs(dev), axis=0)
    assert np.all(np.abs(dev[-1]) < 0.1 * peak), "the reference must decay back to x_d after release"


def test_cartesian_without_force_reference_is_the_path(robot):
    """No human force: x_r == x_d and q_r == q_d bit for bit, along a moving path."""
    path = pk.minimum_jerk(X_HOME, [0.35, 0.2], T_ADM)
    q0, _ = robot.inverse_kinematics(X_HOME, -1.0)
    adm = pk.CartesianAdmittance(path, 10.0, 10.0, 1.0)
    res = pk.simulate(robot, pk.SMC(), adm, q0=np.asarray(q0), t_final=T_ADM)
    assert res.completed
    np.testing.assert_array_equal(res.x_r, res.x_d)
    np.testing.assert_array_equal(res.q_r, res.q_d)
    np.testing.assert_allclose(res.x_d, np.asarray(jax.vmap(path.value)(res.t)), atol=1e-15)
    # The elbow branch of q0 (elbow down here) is kept throughout.
    assert np.all(np.sin(res.q_r[:, 1]) < 0)


# --- joint space -------------------------------------------------------------------


def test_joint_reference_is_the_trajectory(robot, tracking_reference):
    res = pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=[0.0, 1.0], t_final=T_SHORT)
    t = res.t
    np.testing.assert_array_equal(res.q_r, res.q_d)
    np.testing.assert_allclose(res.q_r, np.stack([np.sin(t), np.cos(t)], axis=1), atol=1e-15)
    np.testing.assert_allclose(res.qdot_r, np.stack([np.cos(t), -np.sin(t)], axis=1), atol=1e-15)
    np.testing.assert_allclose(res.qddot_r, np.stack([-np.sin(t), -np.cos(t)], axis=1), atol=1e-15)
    fk = np.asarray(jax.vmap(robot.forward_kinematics)(res.q_d))
    np.testing.assert_allclose(res.x_d, fk, atol=1e-15)
    np.testing.assert_array_equal(res.x_r, res.x_d)


def run_joint_admittance(robot, desired_torque=0.0, force=None):
    adm = pk.JointAdmittance(pk.paper_tracking_trajectory(), MD_DIAG, CD_DIAG, GD_DIAG, desired_torque=desired_torque)
    inter = pk.Interaction(human_force=force) if force is not None else None
    return pk.simulate(robot, pk.SMC(), adm, q0=[0.0, 1.0], t_final=T_ADM, interaction=inter)


def test_joint_admittance_step_matches_analytic_response(robot):
    """A constant desired torque -T is a constant forcing T of the joint-space law."""
    res = run_joint_admittance(robot, desired_torque=-FORCE)
    assert res.completed
    z, _, zdd = diag_step_response(res.t)
    err = np.max(np.abs(res.q_r - res.q_d - z))
    assert err < RK4_TOL, f"q_r - q_d deviates from the analytic step response by {err:.3g} rad"
    t = res.t
    qd_d = np.stack([np.cos(t), -np.sin(t)], axis=1)
    qdd_d = np.stack([-np.sin(t), -np.cos(t)], axis=1)
    _, zd, _ = diag_step_response(t)
    np.testing.assert_allclose(res.qdot_r - qd_d, zd, atol=RK4_TOL)
    np.testing.assert_allclose(res.qddot_r - qdd_d, zdd, atol=1e-9)


def test_joint_admittance_without_force_is_the_trajectory(robot):
    res = run_joint_admittance(robot)
    np.testing.assert_array_equal(res.q_r, res.q_d)
    np.testing.assert_allclose(res.q_d[:, 0], np.sin(res.t), atol=1e-15)


def test_joint_admittance_human_force_enters_through_jacobian_transpose(robot):
    """Sample by sample: Md dq'' + Cd dq' + Gd dq = J(q_r)^T F_h - tau_d (sign fixed by docs/model.md section 3)."""
    tau_d = np.array([0.1, -0.2])
    res = run_joint_admittance(robot, desired_torque=tau_d, force=pk.ConstantPulse([3.0, -2.0], 0.5, 2.0))
    t = res.t
    dq = res.q_r - np.stack([np.sin(t), np.cos(t)], axis=1)
    dqd = res.qdot_r - np.stack([np.cos(t), -np.sin(t)], axis=1)
    dqdd = res.qddot_r - np.stack([-np.sin(t), -np.cos(t)], axis=1)
    tau_h = np.einsum("tji,tj->ti", np.asarray(jax.vmap(robot.jacobian)(res.q_r)), res.F_h)
    residual = MD_DIAG * dqdd + CD_DIAG * dqd + GD_DIAG * dq - (tau_h - tau_d)
    np.testing.assert_allclose(residual, 0.0, atol=1e-10)
    active = (t >= 0.5) & (t < 2.0)
    assert np.all(np.abs(tau_h[active]).max(axis=1) > 0.1), "the push must produce a joint torque"
