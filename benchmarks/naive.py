"""The naive reference: the paper's Section 4.1 and 4.2 runs written directly in NumPy.

This is what a user writes from the paper (and ``docs/model.md``
sections 2, 4, 5 and 8) without phrikit: small NumPy arrays, one Python
loop over the steps, ``np.linalg.solve`` for the accelerations, and a
classical RK4 over one flat state vector holding the plant and the
controller states together.

Plant ((3), no disturbance, no interaction: ``tau_f = f_d = 0``)::

    M(q) qddot + C(q, qdot) qdot + G(q) = U

with ``C`` in Christoffel form ``[[h qd2, h (qd1 + qd2)], [-h qd1, 0]]``,
``h = -b3 sin q2``. Controllers in integrated form (docs/model.md sections 4, 5)::

    U = -(ks + 1)(gamma - gamma(0)) - I
    RISE:     dI = (ks + 1) xi gamma + beta sign(gamma)
    ARINNSE:  dI = W^T Psi(alpha) + (ks + 1) xi gamma + beta sign(gamma)
              dW = kn (xi Psi gamma^T - kw ||gamma||_1 W)
              beta = ||gamma||_1 - ||gamma(0)||_1 + xi B,  dB = ||Z[gamma]||_1

with ``gamma = qdot - qdot_r + eta (q - q_r)``, ``q_r = q_d = [sin t, cos t]``,
``alpha = [q, qdot, q_r, qdot_r, qddot_r, U]`` and the RBF network
``psi_i = exp(-||alpha / s - mu_i||^2 / (2 sigma^2))``. The RK4 stage times
are ``t_k, t_k + dt/2, t_k + dt/2, t_k + dt`` with ``t_k = t0 + k dt``.

``simulate_hri`` adds the Section 4.2 outer loop, the push and the joint
disturbance; its docstring gives the equations.

Nothing here imports JAX or phrikit: the network arrays are passed in, so
the benchmark can hand over exactly the centres of phrikit's default network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ARM", "HRI_PATH", "Arm", "Network", "simulate_arinnse", "simulate_hri", "simulate_rise"]


@dataclass(frozen=True)
class Arm:
    """Lumped parameters of the paper's two-link arm (kg m^2, m/s^2) and its link lengths (m)."""

    b1: float = 3.473
    b2: float = 0.196
    b3: float = 0.242
    g: float = 9.8
    l1: float = 0.26
    l2: float = 0.286


ARM = Arm()


@dataclass(frozen=True)
class Network:
    """Gaussian RBF network: ``centers`` (p, d), width ``sigma``, ``input_scale`` (d,)."""

    centers: np.ndarray
    sigma: float
    input_scale: np.ndarray


def mass_matrix(q, arm=ARM):
    """``M(q)``, kg m^2."""
    c2 = np.cos(q[1])
    m11 = arm.b1 + arm.b2 + 2 * arm.b3 * c2
    m12 = arm.b2 + arm.b3 * c2
    return np.array([[m11, m12], [m12, arm.b2]])


def coriolis_matrix(q, qdot, arm=ARM):
    """Christoffel-form ``C(q, qdot)``, N m s."""
    h = -arm.b3 * np.sin(q[1])
    return np.array([[h * qdot[1], h * (qdot[0] + qdot[1])], [-h * qdot[0], 0.0]])


def gravity(q, arm=ARM):
    """``G(q)``, N m."""
    c12 = np.cos(q[0] + q[1])
    return np.array([arm.b1 * arm.g * np.cos(q[0]) + arm.b3 * arm.g * c12, arm.b3 * arm.g * c12])


def forward_dynamics(q, qdot, U, arm=ARM):
    """``qddot = M^-1 (U - C qdot - G)`` by ``np.linalg.solve``."""
    return np.linalg.solve(mass_matrix(q, arm), U - coriolis_matrix(q, qdot, arm) @ qdot - gravity(q, arm))


def desired(t):
    """``q_d, qdot_d, qddot_d`` of ``q_d = [sin t, cos t]`` (Section 4.1)."""
    s, c = np.sin(t), np.cos(t)
    return np.array([s, c]), np.array([c, -s]), np.array([-s, -c])


def rbf(alpha, net):
    """``Psi(alpha)``, shape (p,)."""
    z = alpha / net.input_scale
    d2 = np.sum((z - net.centers) ** 2, axis=1)
    return np.exp(-d2 / (2 * net.sigma**2))


def _rk4(f, x, t0, dt, n_steps):
    """Classical RK4 of ``dx/dt = f(t, x)`` for ``n_steps`` fixed steps."""
    for k in range(n_steps):
        t = t0 + k * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def simulate_rise(
    q0=(0.0, 1.0),
    qdot0=(0.0, 0.0),
    t_final=20.0,
    dt=1e-3,
    ks=20.0,
    beta=5.8,
    xi=20.0,
    eta=1.5,
    t0=0.0,
    arm=ARM,
):
    """RISE on the Section 4.1 run (docs/model.md section 5).

    Parameters
    ----------
    q0, qdot0 : array_like, shape (2,)
        Initial joint positions (rad) and velocities (rad/s).
    t_final, dt, t0 : float
        Run length, step and initial time, s; ``t_final / dt`` steps are taken.
    ks, beta, xi, eta : float
        RISE gains (paper: 20, 5.8, 20, 1.5).
    arm : Arm
        Plant parameters.

    Returns
    -------
    q, qdot : ndarray, shape (2,)
        Final joint state at ``t0 + t_final``.
    """
    q0, qdot0 = np.asarray(q0, dtype=float), np.asarray(qdot0, dtype=float)
    k = ks + 1
    qd, qd_dot, _ = desired(t0)
    gamma0 = qdot0 - qd_dot + eta * (q0 - qd)

    def f(t, x):
        q, qdot, integral = x[0:2], x[2:4], x[4:6]
        q_r, qdot_r, _ = desired(t)
        gamma = qdot - qdot_r + eta * (q - q_r)
        U = -k * (gamma - gamma0) - integral
        qddot = forward_dynamics(q, qdot, U, arm)
        d_integral = k * xi * gamma + beta * np.sign(gamma)
        return np.concatenate([qdot, qddot, d_integral])

    x0 = np.concatenate([q0, qdot0, np.zeros(2)])
    x = _rk4(f, x0, t0, dt, round(t_final / dt))
    return x[0:2], x[2:4]


def simulate_arinnse(
    net,
    q0=(0.0, 1.0),
    qdot0=(0.0, 0.0),
    t_final=20.0,
    dt=1e-3,
    ks=20.0,
    kw=1.0,
    kn=1.0,
    xi=20.0,
    eta=1.5,
    epsilon=1e-3,
    t0=0.0,
    arm=ARM,
):
    """ARINNSE on the Section 4.1 run (docs/model.md section 4), ``W(0) = 0``, ``U(0) = 0``.

    Parameters
    ----------
    net : Network
        The RBF network (centres in scaled-input units, width, input scale).
    q0, qdot0 : array_like, shape (2,)
        Initial joint positions (rad) and velocities (rad/s).
    t_final, dt, t0 : float
        Run length, step and initial time, s.
    ks, kw, kn, xi, eta, epsilon : float
        ARINNSE gains (paper Section 4.1: 20, 1, 1, 20, 1.5; dead zone 1e-3).
    arm : Arm
        Plant parameters.

    Returns
    -------
    q, qdot : ndarray, shape (2,)
        Final joint state at ``t0 + t_final``.
    """
    q0, qdot0 = np.asarray(q0, dtype=float), np.asarray(qdot0, dtype=float)
    p = net.centers.shape[0]
    k = ks + 1
    qd, qd_dot, _ = desired(t0)
    gamma0 = qdot0 - qd_dot + eta * (q0 - qd)
    gamma0_l1 = np.sum(np.abs(gamma0))
    nw = 2 * p  # W is stored row-major (p, 2) inside the flat state

    def f(t, x):
        q, qdot, integral = x[0:2], x[2:4], x[4:6]
        W = x[6 : 6 + nw].reshape(p, 2)
        B = x[6 + nw]
        q_r, qdot_r, qddot_r = desired(t)
        gamma = qdot - qdot_r + eta * (q - q_r)
        U = -k * (gamma - gamma0) - integral
        Psi = rbf(np.concatenate([q, qdot, q_r, qdot_r, qddot_r, U]), net)
        gamma_l1 = np.sum(np.abs(gamma))
        beta = gamma_l1 - gamma0_l1 + xi * B
        qddot = forward_dynamics(q, qdot, U, arm)
        d_integral = W.T @ Psi + k * xi * gamma + beta * np.sign(gamma)
        d_W = kn * (xi * np.outer(Psi, gamma) - kw * gamma_l1 * W)
        d_B = gamma_l1 if gamma_l1 > epsilon else 0.0
        return np.concatenate([qdot, qddot, d_integral, d_W.ravel(), [d_B]])

    x0 = np.concatenate([q0, qdot0, np.zeros(2 + nw + 1)])
    x = _rk4(f, x0, t0, dt, round(t_final / dt))
    return x[0:2], x[2:4]


# --- Section 4.2: the dual loop (Cartesian admittance + inverse kinematics + ARINNSE) ---

#: ``x_d(t)`` of Section 4.2, ascending powers of t (m, s): the minimum-jerk path as printed.
HRI_PATH = np.array(
    [
        [0.2768, 0.0, 0.0, -1.4795e-5, 7.3975e-7, -9.8634e-9],
        [0.4065, 0.0, 0.0, 2.1242e-5, -1.0621e-6, 1.4162e-8],
    ]
)


def path(t, coeffs=HRI_PATH):
    """``x_d, xdot_d, xddot_d`` of the polynomial path at ``t``."""
    k = np.arange(coeffs.shape[1], dtype=float)
    powers = t ** k
    pos = coeffs @ powers
    vel = (coeffs[:, 1:] * k[1:]) @ powers[:-1]
    acc = (coeffs[:, 2:] * (k[2:] * (k[2:] - 1))) @ powers[:-2]
    return pos, vel, acc


def jacobian(q, arm=ARM):
    """``J(q)`` of the planar arm, m/rad."""
    s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    return np.array([[-arm.l1 * s1 - arm.l2 * s12, -arm.l2 * s12], [arm.l1 * c1 + arm.l2 * c12, arm.l2 * c12]])


def jacobian_dot(q, qdot, arm=ARM):
    """``dJ/dt`` along ``qdot``, m/(rad s)."""
    s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    w1, w12 = qdot[0], qdot[0] + qdot[1]
    return np.array(
        [
            [-arm.l1 * c1 * w1 - arm.l2 * c12 * w12, -arm.l2 * c12 * w12],
            [-arm.l1 * s1 * w1 - arm.l2 * s12 * w12, -arm.l2 * s12 * w12],
        ]
    )


def inverse_kinematics(x, branch, arm=ARM):
    """Closed-form ``q`` with ``Psi(q) = x`` on the elbow ``branch`` (+1: sin q2 >= 0)."""
    c2 = (x[0] ** 2 + x[1] ** 2 - arm.l1**2 - arm.l2**2) / (2 * arm.l1 * arm.l2)
    if not abs(c2) < 1:
        raise FloatingPointError(f"x = {x} is outside the workspace or on its boundary")
    s2 = branch * np.sqrt(1 - c2**2)
    q2 = np.arctan2(s2, c2)
    q1 = np.arctan2(x[1], x[0]) - np.arctan2(arm.l2 * s2, arm.l1 + arm.l2 * c2)
    return np.array([q1, q2])


def half_sine(t, amplitude=(0.05, 0.0), t_start=10.0, t_end=15.0):
    """The Section 4.2 push ``F_h(t)``, N: a half sine on ``[t_start, t_end)``, zero elsewhere."""
    if not t_start <= t < t_end:
        return np.zeros(2)
    return np.asarray(amplitude) * np.sin(np.pi * (t - t_start) / (t_end - t_start))


def simulate_hri(
    net,
    q0=(0.5, 0.9),
    qdot0=(0.0, 0.0),
    t_final=30.0,
    dt=1e-3,
    Md=10.0,
    Cd=10.0,
    Gd=1.0,
    ks=100.0,
    kw=1.0,
    kn=1.0,
    xi=100.0,
    eta=1.5,
    epsilon=1e-3,
    disturbance=10.0,
    t0=0.0,
    arm=ARM,
    coeffs=HRI_PATH,
):
    """The Section 4.2 interaction run: admittance outer loop, ARINNSE inner loop.

    Outer loop (diagonal ``Md, Cd, Gd``, scalars here), integrated as the
    deviation ``dx = x_r - x_d`` from ``dx(0) = 0, dxdot(0) = 0``::

        Md dxddot + Cd dxdot + Gd dx = F_h(t)
        x_r = x_d + dx,  q_r = IK(x_r)  (elbow branch of q0)
        qdot_r = J(q_r)^-1 xdot_r,  qddot_r = J(q_r)^-1 (xddot_r - Jdot(q_r, qdot_r) qdot_r)

    Interaction: ``tau_f = -J(q)^T F_h``; the actuators apply ``tau = U + tau_f``
    and the plant ``M qddot + C qdot + G + f_d = tau - tau_f`` with the joint
    disturbance ``f_d = disturbance * sin(t) [1, 1]`` (N m). The plant thus
    sees ``U - f_d``: the push reaches the arm only through the reference.
    ``tau_f`` is still computed each stage, as in phrikit and as a user
    following the paper would.

    Parameters
    ----------
    net : Network
        The RBF network (centres in scaled-input units, width, input scale).
    q0, qdot0 : array_like, shape (2,)
        Initial joint positions (rad) and velocities (rad/s).
    t_final, dt, t0 : float
        Run length, step and initial time, s.
    Md, Cd, Gd : float
        Admittance mass (kg), damping (N s/m), stiffness (N/m), same on both axes.
    ks, kw, kn, xi, eta, epsilon : float
        ARINNSE gains (paper Section 4.2: 100, 1, 1, 100, 1.5; dead zone 1e-3).
    disturbance : float
        Amplitude of the joint disturbance, N m.
    arm : Arm
        Plant parameters and link lengths.
    coeffs : ndarray, shape (2, k)
        The path ``x_d(t)``, ascending powers.

    Returns
    -------
    q, qdot : ndarray, shape (2,)
        Final joint state at ``t0 + t_final``.

    Raises
    ------
    FloatingPointError
        If ``x_r`` leaves the workspace (inverse kinematics has no solution).
    """
    q0, qdot0 = np.asarray(q0, dtype=float), np.asarray(qdot0, dtype=float)
    p = net.centers.shape[0]
    k = ks + 1
    branch = 1.0 if np.sin(q0[1]) >= 0 else -1.0
    nw = 2 * p

    def reference(t, dx, dxdot):
        x_d, xd_d, xdd_d = path(t, coeffs)
        dxddot = (half_sine(t) - Cd * dxdot - Gd * dx) / Md
        x_r, xd_r, xdd_r = x_d + dx, xd_d + dxdot, xdd_d + dxddot
        q_r = inverse_kinematics(x_r, branch, arm)
        J = jacobian(q_r, arm)
        qd_r = np.linalg.solve(J, xd_r)
        qdd_r = np.linalg.solve(J, xdd_r - jacobian_dot(q_r, qd_r, arm) @ qd_r)
        return q_r, qd_r, qdd_r, dxddot

    q_r0, qd_r0, _, _ = reference(t0, np.zeros(2), np.zeros(2))
    gamma0 = qdot0 - qd_r0 + eta * (q0 - q_r0)
    gamma0_l1 = np.sum(np.abs(gamma0))

    def f(t, x):
        q, qdot, integral = x[0:2], x[2:4], x[4:6]
        W = x[6 : 6 + nw].reshape(p, 2)
        B = x[6 + nw]
        dx, dxdot = x[7 + nw : 9 + nw], x[9 + nw : 11 + nw]
        q_r, qd_r, qdd_r, dxddot = reference(t, dx, dxdot)
        tau_f = -jacobian(q, arm).T @ half_sine(t)
        gamma = qdot - qd_r + eta * (q - q_r)
        U = -k * (gamma - gamma0) - integral
        Psi = rbf(np.concatenate([q, qdot, q_r, qd_r, qdd_r, U]), net)
        gamma_l1 = np.sum(np.abs(gamma))
        beta = gamma_l1 - gamma0_l1 + xi * B
        tau = U + tau_f
        f_d = disturbance * np.sin(t) * np.ones(2)
        qddot = forward_dynamics(q, qdot, tau - tau_f - f_d, arm)
        d_integral = W.T @ Psi + k * xi * gamma + beta * np.sign(gamma)
        d_W = kn * (xi * np.outer(Psi, gamma) - kw * gamma_l1 * W)
        d_B = gamma_l1 if gamma_l1 > epsilon else 0.0
        return np.concatenate([qdot, qddot, d_integral, d_W.ravel(), [d_B], dxdot, dxddot])

    x0 = np.concatenate([q0, qdot0, np.zeros(2 + nw + 1 + 4)])
    x = _rk4(f, x0, t0, dt, round(t_final / dt))
    return x[0:2], x[2:4]
