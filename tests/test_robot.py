"""TwoLinkArm: dynamics identities, energy conservation, kinematics and inverse kinematics.

Dynamics are checked against the docs/model.md section 2 formulas written out again
here in NumPy, and against properties that any correct rigid-body model has
(M symmetric positive definite, Mdot - 2C skew, C from the Christoffel
symbols of M, G = dP/dq, energy conserved without torque). Kinematics are
checked against finite differences and closed-form round trips. Every check
runs over 100 seeded random configurations (vectorised with ``jax.vmap``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import phrikit as pk
from conftest import B1, B2, B3, GRAV, L1, L2, wrap_angle
from phrikit.errors import ParameterError

N_CONFIGS = 100


def random_states(seed, n=N_CONFIGS, vmax=3.0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, size=(n, 2))
    qd = rng.uniform(-vmax, vmax, size=(n, 2))
    tau = rng.uniform(-30.0, 30.0, size=(n, 2))
    return q, qd, tau


def away_from_singularity(seed, n=N_CONFIGS):
    """Configurations with |sin q2| >= sin(0.1), on both elbow branches."""
    rng = np.random.default_rng(seed)
    q1 = rng.uniform(-np.pi, np.pi, n)
    q2 = rng.choice([-1.0, 1.0], n) * rng.uniform(0.1, np.pi - 0.1, n)
    return np.stack([q1, q2], axis=1)


# The paper's arm, and one with every parameter changed, so a constant
# hard-coded in place of a field would show.
ARMS = {
    "paper": dict(b1=B1, b2=B2, b3=B3, g=GRAV, l1=L1, l2=L2),
    "other": dict(b1=2.0, b2=0.5, b3=0.7, g=9.81, l1=0.4, l2=0.3),
}


@pytest.fixture(params=list(ARMS), scope="module")
def arm(request):
    p = ARMS[request.param]
    return pk.TwoLinkArm(**p), p


def batched(fn, *args):
    """``fn`` mapped over the leading axis of every argument, returned as NumPy."""
    return np.asarray(jax.vmap(fn)(*(jnp.asarray(a) for a in args)))


def central_difference(fn, x, direction, h):
    """``(fn(x + h d) - fn(x - h d)) / 2h`` for a batch of points ``x`` and directions ``d``."""
    return (batched(fn, x + h * direction) - batched(fn, x - h * direction)) / (2 * h)


def partials(fn, x, h):
    """Central-difference partial derivatives of ``fn`` along each coordinate; last axis = coordinate."""
    return np.stack([central_difference(fn, x, np.broadcast_to(e, x.shape), h) for e in np.eye(x.shape[-1])], -1)


# --- NumPy restatement of docs/model.md section 2 (batched over leading axes) ---------------------


def np_mass(p, q):
    c2 = np.cos(q[..., 1])
    m11 = p["b1"] + p["b2"] + 2 * p["b3"] * c2
    m12 = p["b2"] + p["b3"] * c2
    return np.stack([np.stack([m11, m12], -1), np.stack([m12, np.full_like(c2, p["b2"])], -1)], -2)


def np_coriolis_vec(p, q, qd):
    s2 = np.sin(q[..., 1])
    a, b = qd[..., 0], qd[..., 1]
    return p["b3"] * s2[..., None] * np.stack([-(2 * a * b + b**2), a**2], -1)


def np_gravity(p, q):
    c1, c12 = np.cos(q[..., 0]), np.cos(q[..., 0] + q[..., 1])
    return p["g"] * np.stack([p["b1"] * c1 + p["b3"] * c12, p["b3"] * c12], -1)


def np_fk(p, q):
    q = np.asarray(q, dtype=float)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([p["l1"] * np.cos(q1) + p["l2"] * np.cos(q12), p["l1"] * np.sin(q1) + p["l2"] * np.sin(q12)], -1)


# --- dynamics ---------------------------------------------------------------------


def test_mass_matrix_matches_spec_and_is_spd(arm):
    robot, p = arm
    q, _, _ = random_states(0)
    Ms = batched(robot.mass_matrix, q)
    np.testing.assert_allclose(Ms, np_mass(p, q), rtol=1e-14, atol=1e-15)
    assert np.array_equal(Ms, Ms.transpose(0, 2, 1)), "M(q) must be exactly symmetric"
    eig = np.linalg.eigvalsh(Ms)
    assert eig.min() > 0, f"M(q) not positive definite: smallest eigenvalue {eig.min()}"
    # docs/model.md: det M = b1 b2 - b3^2 cos^2 q2.
    np.testing.assert_allclose(np.linalg.det(Ms), p["b1"] * p["b2"] - p["b3"] ** 2 * np.cos(q[:, 1]) ** 2, rtol=1e-12)


def test_mdot_minus_2c_is_skew_symmetric(arm):
    """Mdot by central differences along qdot: Mdot = (M(q + h qd) - M(q - h qd)) / 2h.

    With h = 1e-5 the truncation error is ~h^2 |M'''| |qd|^3 / 6 < 1e-9 and
    the rounding error ~eps |M| / h ~ 1e-10, so 1e-7 is a safe bound on entries
    of size up to b3 |qd| ~ 2.
    """
    robot, _ = arm
    q, qd, _ = random_states(1)
    Mdot = central_difference(robot.mass_matrix, q, qd, 1e-5)
    N = Mdot - 2 * batched(robot.coriolis_matrix, q, qd)
    np.testing.assert_allclose(N + N.transpose(0, 2, 1), 0.0, atol=1e-7)
    # The quadratic form of a skew matrix vanishes for every vector.
    assert np.max(np.abs(np.einsum("ni,nij,nj->n", qd, N, qd))) < 1e-6


def test_coriolis_matrix_is_the_christoffel_form_of_M(arm):
    """C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k, dM from jax.jacfwd."""
    robot, _ = arm
    q, qd, _ = random_states(2)
    D = batched(jax.jacfwd(robot.mass_matrix), q)  # D[n, i, j, k] = dM_ij / dq_k
    gamma = 0.5 * (D + D.transpose(0, 1, 3, 2) - D.transpose(0, 3, 2, 1))
    C_expected = np.einsum("nijk,nk->nij", gamma, qd)
    np.testing.assert_allclose(batched(robot.coriolis_matrix, q, qd), C_expected, atol=1e-13)


def test_coriolis_vector_equals_matrix_times_qdot(arm):
    robot, p = arm
    q, qd, _ = random_states(3)
    vec = batched(robot.coriolis, q, qd)
    Cqd = np.einsum("nij,nj->ni", batched(robot.coriolis_matrix, q, qd), qd)
    np.testing.assert_allclose(vec, Cqd, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(vec, np_coriolis_vec(p, q, qd), rtol=1e-13, atol=1e-13)


def test_gravity_is_gradient_of_potential(arm):
    robot, p = arm
    q, _, _ = random_states(4)
    G = batched(robot.gravity, q)
    np.testing.assert_allclose(G, batched(jax.grad(robot.potential_energy), q), rtol=1e-13, atol=1e-12)
    # Central finite differences, h = 1e-6: error ~ h^2 |P'''| + eps |P| / h < 1e-8.
    np.testing.assert_allclose(G, partials(robot.potential_energy, q, 1e-6), atol=1e-7)
    np.testing.assert_allclose(G, np_gravity(p, q), rtol=1e-13, atol=1e-12)


def test_forward_dynamics_matches_linear_solve(arm):
    robot, p = arm
    q, qd, tau = random_states(5)
    qdd = batched(robot.forward_dynamics, q, qd, tau)
    rhs = tau - np_coriolis_vec(p, q, qd) - np_gravity(p, q)
    expected = np.linalg.solve(np_mass(p, q), rhs[..., None])[..., 0]
    np.testing.assert_allclose(qdd, expected, rtol=1e-11, atol=1e-11)


def test_kinetic_energy(arm):
    robot, p = arm
    q, qd, _ = random_states(6)
    expected = 0.5 * np.einsum("ni,nij,nj->n", qd, np_mass(p, q), qd)
    np.testing.assert_allclose(batched(robot.kinetic_energy, q, qd), expected, rtol=1e-13)


# --- energy conservation (plant alone, RK4 written here) ------------------------------


def _rk4_energy_drift(robot, dt, t_final=10.0, q0=(0.0, 1.0), qdot0=(1.0, -2.0)):
    """Max |E(t) - E(0)| of the unforced arm over ``t_final`` with RK4 at step ``dt``."""

    def f(x):
        q, qd = x[:2], x[2:]
        return jnp.concatenate([qd, robot.forward_dynamics(q, qd, jnp.zeros(2))])

    def energy(x):
        return robot.kinetic_energy(x[:2], x[2:]) + robot.potential_energy(x[:2])

    def step(x, _):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, (energy(x), robot.kinetic_energy(x[:2], x[2:]))

    x0 = jnp.array([*q0, *qdot0])
    _, (E, K) = lax.scan(step, x0, None, length=round(t_final / dt))
    return float(jnp.max(jnp.abs(E - energy(x0)))), float(jnp.max(K))


def test_energy_conserved_with_rk4_fourth_order(robot):
    """With tau = 0 the energy 1/2 qd^T M qd + P is a constant of motion, so RK4's
    drift must shrink as dt^4. At dt = 1e-3 over 10 s the drift is ~1e-9 J, far
    above rounding (~1e-16 * 1e4 steps * 40 J ~ 1e-11 J), so the slope is clean.
    """
    dts = np.array([4e-3, 2e-3, 1e-3])
    drifts, kmax = zip(*(_rk4_energy_drift(robot, dt) for dt in dts), strict=True)
    # The arm really swings (kinetic energy of tens of J), so conservation is not trivial.
    assert min(kmax) > 10.0
    assert drifts[-1] < 1e-8, f"energy drift {drifts[-1]:.3g} J at dt = 1e-3 s"
    slope = np.polyfit(np.log(dts), np.log(drifts), 1)[0]
    assert 3.5 <= slope <= 4.5, f"energy drift ~ dt^{slope:.2f}, expected dt^4 (drifts {drifts})"


# --- kinematics -----------------------------------------------------------------------


def test_forward_kinematics_matches_spec(arm):
    robot, p = arm
    q, _, _ = random_states(7)
    np.testing.assert_allclose(batched(robot.forward_kinematics, q), np_fk(p, q), rtol=1e-14, atol=1e-15)


def test_jacobian_matches_finite_differences(arm):
    """Central differences, h = 1e-6: error ~ h^2 (l1 + l2) + eps / h < 1e-9."""
    robot, _ = arm
    q, _, _ = random_states(8)
    J = batched(robot.jacobian, q)
    np.testing.assert_allclose(J, partials(robot.forward_kinematics, q, 1e-6), atol=1e-9)
    np.testing.assert_allclose(J, batched(jax.jacfwd(robot.forward_kinematics), q), atol=1e-14)


def test_jacobian_dot_matches_finite_differences(arm):
    """Jdot(q, qd) = d/dt J(q(t)) = (J(q + h qd) - J(q - h qd)) / 2h + O(h^2)."""
    robot, _ = arm
    q, qd, _ = random_states(9)
    fd = central_difference(robot.jacobian, q, qd, 1e-6)
    np.testing.assert_allclose(batched(robot.jacobian_dot, q, qd), fd, atol=1e-8)


def test_solve_jacobian_is_inverse(arm):
    robot, _ = arm
    q = away_from_singularity(10)
    rhs = np.random.default_rng(10).normal(size=(N_CONFIGS, 2))
    expected = np.linalg.solve(batched(robot.jacobian, q), rhs[..., None])[..., 0]
    np.testing.assert_allclose(batched(robot.solve_jacobian, q, rhs), expected, rtol=1e-10, atol=1e-12)


# --- inverse kinematics ---------------------------------------------------------------


def test_ik_of_fk_returns_q_on_its_branch(arm):
    robot, _ = arm
    q = away_from_singularity(11)
    x = batched(robot.forward_kinematics, q)
    branch = batched(robot.branch_of, q)
    np.testing.assert_array_equal(branch, np.sign(np.sin(q[:, 1])))
    q_ik, margin = jax.vmap(robot.inverse_kinematics)(jnp.asarray(x), jnp.asarray(branch))
    np.testing.assert_allclose(wrap_angle(np.asarray(q_ik) - q), 0.0, atol=1e-10)
    assert np.all(np.asarray(margin) > 0)


@pytest.mark.parametrize("branch", [1.0, -1.0])
def test_fk_of_ik_returns_x_on_both_branches(arm, branch):
    robot, p = arm
    rng = np.random.default_rng(12)
    r_lo, r_hi = abs(p["l1"] - p["l2"]), p["l1"] + p["l2"]
    # Radii strictly inside the annulus, where both elbow solutions exist.
    r = rng.uniform(r_lo + 0.05 * (r_hi - r_lo), r_hi - 0.05 * (r_hi - r_lo), N_CONFIGS)
    phi = rng.uniform(-np.pi, np.pi, N_CONFIGS)
    x = r[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    q, margin = jax.vmap(robot.inverse_kinematics, in_axes=(0, None))(jnp.asarray(x), branch)
    q = np.asarray(q)
    np.testing.assert_allclose(np_fk(p, q), x, atol=1e-12)
    assert np.all(np.sign(np.sin(q[:, 1])) == branch), "solution not on the requested elbow branch"
    assert np.all(batched(robot.branch_of, q) == branch)
    assert np.all(np.asarray(margin) > 0)


@pytest.mark.parametrize(
    "x",
    [
        pytest.param([1.01 * (L1 + L2), 0.0], id="beyond-reach"),
        pytest.param([0.0, -2.0 * (L1 + L2)], id="far-beyond-reach"),
        pytest.param([0.4 * (L2 - L1), 0.0], id="inside-inner-hole"),
        pytest.param(np_fk(ARMS["paper"], [0.7, 0.0]), id="stretched"),
        pytest.param(np_fk(ARMS["paper"], [0.7, np.pi]), id="folded"),
        pytest.param(np_fk(ARMS["paper"], [0.7, 0.005]), id="within-singularity-margin"),
    ],
)
@pytest.mark.parametrize("branch", [1.0, -1.0])
def test_ik_margin_nonpositive_when_unreachable_or_singular(robot, x, branch):
    q, margin = robot.inverse_kinematics(jnp.asarray(x), branch)
    assert float(margin) <= 0
    assert np.all(np.isfinite(np.asarray(q))), "IK must stay finite so the run can be cut cleanly"


def test_ik_margin_follows_singularity_margin_parameter():
    x = np_fk(ARMS["paper"], [0.3, 0.05])  # |sin q2| = sin(0.05)
    _, m_default = pk.TwoLinkArm().inverse_kinematics(x, 1.0)
    _, m_strict = pk.TwoLinkArm(singularity_margin=0.1).inverse_kinematics(x, 1.0)
    np.testing.assert_allclose(float(m_default), np.sin(0.05) - 1e-2, atol=1e-9)
    assert float(m_strict) < 0


def test_invalid_inertia_parameters_rejected():
    with pytest.raises(ParameterError, match=r"^b3 = 1\.0 is invalid"):
        pk.TwoLinkArm(b1=1.0, b2=1.0, b3=1.0)
