"""The naive reference: the paper's Section 4.1 run written directly in NumPy.

This is what a user writes from the paper (and ``/work/shared/SPEC.md``
sections 2, 4, 5 and 8) without phrikit: small NumPy arrays, one Python
loop over the steps, ``np.linalg.solve`` for the accelerations, and a
classical RK4 over one flat state vector holding the plant and the
controller states together.

Plant (SPEC (3), no disturbance, no interaction: ``tau_f = f_d = 0``)::

    M(q) qddot + C(q, qdot) qdot + G(q) = U

with ``C`` in Christoffel form ``[[h qd2, h (qd1 + qd2)], [-h qd1, 0]]``,
``h = -b3 sin q2``. Controllers in integrated form (SPEC 4, 5)::

    U = -(ks + 1)(gamma - gamma(0)) - I
    RISE:     dI = (ks + 1) xi gamma + beta sign(gamma)
    ARINNSE:  dI = W^T Psi(alpha) + (ks + 1) xi gamma + beta sign(gamma)
              dW = kn (xi Psi gamma^T - kw ||gamma||_1 W)
              beta = ||gamma||_1 - ||gamma(0)||_1 + xi B,  dB = ||Z[gamma]||_1

with ``gamma = qdot - qdot_r + eta (q - q_r)``, ``q_r = q_d = [sin t, cos t]``,
``alpha = [q, qdot, q_r, qdot_r, qddot_r, U]`` and the RBF network
``psi_i = exp(-||alpha / s - mu_i||^2 / (2 sigma^2))``. The RK4 stage times
are ``t_k, t_k + dt/2, t_k + dt/2, t_k + dt`` with ``t_k = t0 + k dt``.

Nothing here imports JAX or phrikit: the network arrays are passed in, so
the benchmark can hand over exactly the centres of phrikit's default network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ARM", "Arm", "Network", "simulate_arinnse", "simulate_rise"]


@dataclass(frozen=True)
class Arm:
    """Lumped parameters of the paper's two-link arm (kg m^2, m/s^2)."""

    b1: float = 3.473
    b2: float = 0.196
    b3: float = 0.242
    g: float = 9.8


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
    """RISE on the Section 4.1 run (SPEC 5).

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
    """ARINNSE on the Section 4.1 run (SPEC 4), ``W(0) = 0``, ``U(0) = 0``.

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
