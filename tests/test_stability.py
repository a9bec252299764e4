"""The analytic stability oracle (phrikit.stability) against closed forms and against simulation.

The textbook case: a mass ``m`` with damping ``b`` held by a spring ``K``
that the controller renders (Colgate & Schenkel 1997's one-mass device;
the one-mass admittance against a spring). Continuous: the eigenvalues are
the roots of ``m s^2 + b s + K``. Sampled at ``T`` with a zero-order hold:
the characteristic polynomial is ``(z - 1)(z - e) + (K / b)(c1 z + c0)``,
``e = exp(-b T / m)``, ``c1 = T - (1 - e) m / b``, ``c0 = (1 - e) m / b - T e``,
and by Jury's test the loop is stable iff ``K < b (1 - e) / c0`` (about
``2 b / T`` for a short period: Colgate and Schenkel's ``b > K T / 2``).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import phrikit as pk
from phrikit import stability
from phrikit.controllers.base import ControlInfo, Controller
from phrikit.digital import DigitalLoop
from phrikit.errors import ParameterError
from phrikit.interaction import JointReference
from phrikit.robots.base import Robot
from phrikit.trajectories import Constant

M, B, T = 2.0, 4.0, 1e-3  # kg, N s/m, s


class PointMass(Robot):
    """A mass on a line with viscous damping: ``m qddot + b qdot = tau`` (the task is the joint)."""

    m: float = M
    b: float = B

    @property
    def n_joints(self):
        return 1

    @property
    def task_dim(self):
        return 1

    def mass_matrix(self, q):
        return jnp.full((1, 1), self.m)

    def coriolis_matrix(self, q, qdot):
        return jnp.full((1, 1), self.b)

    def gravity(self, q):
        return jnp.zeros(1)

    def potential_energy(self, q):
        return jnp.zeros(())

    def forward_dynamics(self, q, qdot, tau):
        return (tau - self.b * qdot) / self.m

    def forward_kinematics(self, q):
        return q

    def jacobian(self, q):
        return jnp.ones((1, 1))

    def jacobian_dot(self, q, qdot):
        return jnp.zeros((1, 1))

    def solve_jacobian(self, q, rhs):
        return rhs

    def inverse_kinematics(self, x, branch):
        return x, jnp.ones(())

    def branch_of(self, q):
        return jnp.ones(())


class Spring(Controller):
    """``U = -K (q - q_r)``: the rendered spring, N."""

    K: jax.Array

    @property
    def n_joints(self):
        return 1

    def init(self, t0, measurement, reference):
        return ()

    def __call__(self, t, state, measurement, reference, switching=None):
        return -self.K * (measurement.q - reference.q_r), (), ControlInfo(jnp.zeros(()), jnp.zeros(()))


REFERENCE = JointReference(Constant([0.0]))


def k_max(m=M, b=B, T=T):
    """The sampled loop's stiffness limit, N/m (Jury's ``|a0| < 1`` on the ZOH model)."""
    a = b / m
    e = np.exp(-a * T)
    return b * (1 - e) / ((1 - e) / a - T * e)


def sampled_roots(K, m=M, b=B, T=T):
    a = b / m
    e = np.exp(-a * T)
    c1, c0 = T - (1 - e) / a, (1 - e) / a - T * e
    return np.roots([1.0, -(1 + e) + K * c1 / b, e + K * c0 / b])


def analyse(K, digital=None):
    return stability.analyse(PointMass(), Spring(jnp.asarray([K])), REFERENCE, q0=[0.0], digital=digital,
                             settle=0.0, dt=T / 4)


def test_continuous_eigenvalues_are_the_roots_of_the_mass_spring_damper():
    K = 5.0e3
    lam = analyse(K).eigenvalues()
    np.testing.assert_allclose(np.sort_complex(lam), np.sort_complex(np.roots([M, B, K])), rtol=1e-12)
    assert stability.stable(analyse(K))


def test_sampled_boundary_is_the_closed_form_one():
    ideal = DigitalLoop(period=T)
    limit = k_max()
    assert limit == pytest.approx(2 * B / T, rel=1e-2)  # Colgate and Schenkel's b > K T / 2
    for factor in (0.9, 0.99, 1.01, 1.1):
        lin = analyse(factor * limit, ideal)
        rho = stability.spectral_radius(lin)
        # Exact but for the plant's RK4 sub-steps (local error ~ (b T / 4 m)^5).
        assert rho == pytest.approx(np.max(np.abs(sampled_roots(factor * limit))), abs=1e-10)
        assert stability.stable(lin) == (factor < 1)


def test_sampled_with_an_actuation_delay_is_the_exact_discrete_model():
    # One whole period of actuation delay: z^{-1} in the loop, built here from expm.
    K = 0.3 * k_max()
    A = np.array([[0.0, 1.0], [0.0, -B / M]])
    Bu = np.array([[0.0], [1.0 / M]])
    E = scipy.linalg.expm(np.block([[A, Bu], [np.zeros((1, 3))]]) * T)
    Ad, Bd = E[:2, :2], E[:2, 2:]
    # State [q, qdot, u in flight, u last applied]: the plant runs under the one arriving from the buffer.
    F = np.zeros((4, 4))
    F[:2, :2], F[:2, 2:3] = Ad, Bd
    F[2, 0] = -K  # this period's command enters the buffer
    F[3, 2] = 1.0  # what the plant received (kept for a lost packet, which this loop has not)
    lin = analyse(K, DigitalLoop(period=T, actuation_delay=1))
    expected = np.max(np.abs(np.linalg.eigvals(F)))
    assert stability.spectral_radius(lin) == pytest.approx(expected, abs=1e-10)


def test_the_oracle_agrees_with_simulation_of_the_sampled_loop():
    # Either side of the sampled boundary: the simulated oscillation decays or grows as the oracle says.
    loop = DigitalLoop(period=T)
    for factor in (0.95, 1.05):
        K = factor * k_max()
        rho = stability.spectral_radius(analyse(K, loop))
        run = pk.simulate(PointMass(), Spring(jnp.asarray([K])), REFERENCE, q0=[1e-3], t_final=0.5, dt=T / 4,
                          digital=loop, key=jax.random.key(0), on_failure="ignore")
        q = np.abs(np.asarray(run.q)[:, 0])
        n = len(q)
        late, early = np.max(q[3 * n // 4:]), np.max(q[: n // 4])
        assert (late < early) == (rho < 1)


def test_spectral_radius_of_a_continuous_model_is_refused_with_one_line():
    with pytest.raises(ParameterError, match=r"lin\.kind"):
        stability.spectral_radius(analyse(100.0))


def test_operator_study_agreement_leaves_out_the_band_and_counts_the_rest(tmp_path):
    from phrikit.experiments.operator_study import AGREEMENT_BAND, StabilityMap, write_stability_map

    unstable = np.array([[False, False, True], [False, True, True]])
    # One cell inside the band (a slow unstable mode the run cannot show), one outside that disagrees
    # (stable by the oracle, unstable in the run), four that agree.
    analytic = np.array([[-5.0, 0.5 * AGREEMENT_BAND, 3.0], [-2.0, -4.0, 9.0]])
    shape = unstable.shape
    smap = StabilityMap(np.array([1.0, 2.0]), np.array([1e2, 1e3, 1e4]), np.full(shape, "completed"),
                        np.ones(shape), np.ones(shape), np.zeros(shape), unstable, {
                            "t_final": 1.0, "dt": 1e-3, "offset": 0.02, "push": (0.2, 0.4), "growth": 1.25,
                            "floor": 0.05, "controller": "PD", "experiment": "x"}, analytic)
    assert smap.agreement() == (pytest.approx(4 / 5), 5)
    text = write_stability_map(smap, tmp_path)[1].read_text()
    assert "80.0% of the 5 cells" in text


# --- the sign term as a relay (phrikit.stability.relay) ----------------------------------------------
# RISE on the mass, q_r = 0, the sign channel closed through a gain n: m s^3 + (b + k) s^2 + (k eta + k xi + n) s
# + (k xi + n) eta, k = ks + 1. By Routh it is unstable for n > n* = k ((b + k)(eta + xi) - m xi eta) / (m eta
# - (b + k)) where m eta > b + k, and stable for every n where m eta < b + k.

KS, XI = 1.0, 1.0  # N m s/rad, 1/s


def relay_loop(eta, beta=1.0):
    from phrikit.interaction import Interaction
    from phrikit.simulation.system import ClosedLoop

    controller = pk.RISE(ks=KS, beta=beta, xi=XI, eta=eta, n_joints=1)
    loop = ClosedLoop(PointMass(), controller, REFERENCE, Interaction())
    return controller, loop, stability.operating_point(loop, [0.0], settle=0.0)


def test_the_sign_channels_critical_gain_is_rouths():
    from phrikit.stability.relay import critical_gain, sign_channel

    k, eta = KS + 1, 10.0
    _, loop, X = relay_loop(eta)
    expected = k * ((B + k) * (eta + XI) - M * XI * eta) / (M * eta - (B + k))
    assert critical_gain(sign_channel(loop, X)) == pytest.approx(expected, rel=1e-5)
    _, loop, X = relay_loop(1.0)  # m eta < b + k: no gain destabilises it
    assert critical_gain(sign_channel(loop, X)) == np.inf


def test_the_relays_limit_cycle_has_the_describing_functions_amplitude():
    from phrikit.stability.relay import critical_gain, limit_cycle_amplitude, sign_channel

    eta = 10.0
    controller, loop, X = relay_loop(eta, beta=1.0)
    amplitude = limit_cycle_amplitude(1.0, critical_gain(sign_channel(loop, X)))  # (R3), rad/s
    run = pk.simulate(PointMass(), controller, REFERENCE, q0=[0.01], t_final=15.0, dt=1e-3)
    gamma = np.asarray(run.qdot)[:, 0] + eta * np.asarray(run.q)[:, 0]
    late = gamma[len(gamma) // 2:]
    # The cycle the simulation settles on, against the first-harmonic prediction (0.3 % here: the loop
    # filters the relay's odd harmonics).
    assert 0.5 * np.ptp(late) == pytest.approx(amplitude, rel=0.02)


def test_operator_study_counts_a_drifting_gain_as_unstable(tmp_path):
    from phrikit.experiments.operator_study import StabilityMap, write_stability_map

    eps = 1e-3
    unstable = np.array([[True, False, True]])
    analytic = np.array([[-1.0, -1.0, 5.0]])  # the linearization at rest: stable, stable, unstable
    n_star = np.array([[100.0, 100.0, 0.0]])
    # 4 beta / (pi n*) against epsilon: 2.5x above it (drifts), 0.5x (stays); the third is unstable at rest.
    beta = np.pi * n_star * eps / 4 * np.array([[2.5, 0.5, 1.0]])
    shape = unstable.shape
    smap = StabilityMap(np.array([0.2]), np.array([1e2, 1e3, 1e4]), np.full(shape, "completed"), np.ones(shape),
                        np.ones(shape), np.zeros(shape), unstable, {
                            "t_final": 1.0, "dt": 1e-3, "offset": 0.02, "push": (0.2, 0.4), "growth": 1.25,
                            "floor": 0.05, "controller": "ARINNSE", "experiment": "x", "epsilon": eps}, analytic,
                        relay_gain=n_star, beta_push=beta)
    np.testing.assert_array_equal(smap.drift, [[True, False, True]])
    assert smap.agreement() == (pytest.approx(2 / 3), 3)
    assert smap.agreement(relay=True) == (1.0, 3)
    text = write_stability_map(smap, tmp_path)[1].read_text()
    assert "agrees in 100.0% of the same 3 cells" in text and " D |" in text
