"""Inner-loop controllers: the control laws, closed-loop tracking, and what a controller may read.

- Each law (ARINNSE, RISE, SMC, PD + gravity) is evaluated at random states
  and compared with docs/model.md sections 4-5 written out again in NumPy.
- Each controller tracks the docs/model.md section 7 test-1 trajectory; sign-flipped
  ARINNSE feedback diverges; the network weights move, matter and stay bounded.
- No acceleration reaches a controller: ``Measurement`` has no such field, and
  the controller output is bit-identical for two plants whose accelerations differ.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import B1, B2, B3, GRAV, T_SHORT
from phrikit.controllers import Measurement
from phrikit.interaction import Reference
from phrikit.simulation import ClosedLoop

T_TRACK = 20.0  # docs/model.md section 8: Section 4.1 run length
Q0 = [0.0, 1.0]  # docs/model.md section 7: q(0) = [0, 1], qdot(0) = 0

CONTROLLERS = {
    "SMC": pk.SMC,
    "RISE": pk.RISE,
    "ARINNSE": pk.ARINNSE,
    "PDGravity": pk.PDGravity,
}


def random_inputs(seed):
    rng = np.random.default_rng(seed)
    meas = Measurement(
        jnp.asarray(rng.uniform(-1.5, 1.5, 2)), jnp.asarray(rng.uniform(-2, 2, 2)), jnp.asarray(rng.normal(size=2))
    )
    ref = Reference(*(jnp.asarray(rng.uniform(-1.5, 1.5, 2)) for _ in range(6)))
    return rng, meas, ref


# --- the control laws, against docs/model.md written out in NumPy ------------------------------


def np_M(q, b1=B1, b2=B2, b3=B3):
    c2 = np.cos(q[1])
    return np.array([[b1 + b2 + 2 * b3 * c2, b2 + b3 * c2], [b2 + b3 * c2, b2]])


def np_Cqd(q, qd, b3=B3):
    s2 = np.sin(q[1])
    return b3 * s2 * np.array([-(2 * qd[0] * qd[1] + qd[1] ** 2), qd[0] ** 2])


def np_G(q, b1=B1, b3=B3, g=GRAV):
    return g * np.array([b1 * np.cos(q[0]) + b3 * np.cos(q[0] + q[1]), b3 * np.cos(q[0] + q[1])])


@pytest.mark.parametrize("seed", range(5))
def test_arinnse_law_matches_spec(seed):
    """docs/model.md section 4: U, the weight law (26), the adaptive gain (29)-(30), with the default RBF grid."""
    ks, kw, kn, xi, eta, eps = 20.0, 0.7, 1.3, 15.0, np.array([1.5, 2.0]), 1e-3
    ctrl = pk.ARINNSE(ks=ks, kw=kw, kn=kn, xi=xi, eta=eta, epsilon=eps)
    rng, meas, ref = random_inputs(seed)
    p = ctrl.network.n_nodes
    state = pk.controllers.ARINNSEState(
        jnp.asarray(rng.normal(size=2)), jnp.asarray(rng.normal(size=(p, 2))),
        jnp.asarray(rng.uniform(0, 1)), jnp.asarray(rng.normal(size=2)),
    )
    U, d, info = ctrl(0.3, state, meas, ref)
    q, qd = np.asarray(meas.q), np.asarray(meas.qdot)
    q_r, qd_r, qdd_r = (np.asarray(a) for a in ref[:3])
    integral, W, beta_int, gamma0 = (np.asarray(a) for a in state)
    e = q - q_r
    gamma = qd - qd_r + eta * e
    U_exp = -(ks + 1) * (gamma - gamma0) - integral
    # Default network: 9 centres c_i [1, ..., 1], c_i in linspace(-2, 2), sigma = 3,
    # joint signals unscaled, U divided by 20 N m (see controllers/rbf.py).
    alpha = np.concatenate([q, qd, q_r, qd_r, qdd_r, U_exp]) / np.concatenate([np.ones(10), np.full(2, 20.0)])
    centres = np.linspace(-2, 2, 9)[:, None] * np.ones(12)
    Psi = np.exp(-np.sum((alpha - centres) ** 2, axis=1) / (2 * 3.0**2))
    g1 = np.sum(np.abs(gamma))
    beta = g1 - np.sum(np.abs(gamma0)) + xi * beta_int
    np.testing.assert_allclose(np.asarray(U), U_exp, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(np.asarray(d.integral), W.T @ Psi + (ks + 1) * xi * gamma + beta * np.sign(gamma),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(d.W_hat), kn * (xi * np.outer(Psi, gamma) - kw * g1 * W),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(float(d.beta_integral), g1 if g1 > eps else 0.0, rtol=1e-14)
    np.testing.assert_array_equal(np.asarray(d.gamma0), 0.0)
    np.testing.assert_allclose(float(info.W_hat_norm), np.linalg.norm(W), rtol=1e-14)
    np.testing.assert_allclose(float(info.beta), beta, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("scale", [0.1, 1.0, 10.0])
def test_rbf_grid_expansion_agrees_with_the_direct_distance(scale):
    """The default grid stores mu as (p, 1) and expands the distance; (10) computed directly must agree."""
    net = pk.RBFNetwork.grid(9, 2)
    assert net.mu.shape == (9, 1) and net.centers.shape == (9, 12)
    general = eqx.tree_at(lambda m: m.mu, net, jnp.asarray(net.centers))  # the same centres, stored (p, d)
    rng = np.random.default_rng(1)
    for _ in range(20):
        alpha = scale * rng.normal(size=12)
        z = alpha / np.asarray(net.input_scale)
        direct = np.exp(-np.sum((z - np.asarray(net.centers)) ** 2, axis=1) / (2 * 3.0**2))
        # Rounding of the exponent's largest terms (the expansion's, or the sum's), times exp.
        bound = 8 * np.finfo(float).eps * (1 + (z @ z + 12 * 2.0**2) / (2 * 3.0**2))
        np.testing.assert_allclose(np.asarray(net(alpha)), direct, rtol=bound, atol=1e-300)
        np.testing.assert_allclose(np.asarray(general(alpha)), direct, rtol=bound, atol=1e-300)
    # At a centre the expansion may round the distance below zero; it is clamped, so Psi_i = 1 exactly.
    at_centre = net(np.asarray(net.centers[4]) * np.asarray(net.input_scale))
    assert float(at_centre[4]) == 1.0


def test_rbf_general_centres_are_kept_as_given():
    rng = np.random.default_rng(2)
    c = rng.normal(size=(5, 12))
    net = pk.RBFNetwork(c, 2.0, np.ones(12))
    assert net.mu.shape == (5, 12) and (net.n_nodes, net.input_dim) == (5, 12)
    alpha = rng.normal(size=12)
    want = np.exp(-np.sum((alpha - c) ** 2, axis=1) / 8.0)
    np.testing.assert_allclose(np.asarray(net(alpha)), want, rtol=1e-15)


def test_arinnse_dead_zone_stops_gain_integration():
    ctrl = pk.ARINNSE(epsilon=0.5)
    _, meas, ref = random_inputs(0)
    # gamma = qdot - qdot_r + eta e = 0.1 [1, 1] exactly: inside the dead zone (||gamma||_1 = 0.2).
    meas = Measurement(ref.q_r, ref.qdot_r + 0.1, meas.tau_f)
    state = ctrl.init(0.0, meas, ref)
    _, d, _ = ctrl(0.0, state, meas, ref)
    assert float(d.beta_integral) == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_rise_law_matches_spec(seed):
    ks, beta, xi, eta = 12.0, 5.8, 20.0, np.array([1.5, 0.5])
    ctrl = pk.RISE(ks=ks, beta=beta, xi=xi, eta=eta)
    rng, meas, ref = random_inputs(seed)
    state = pk.controllers.RISEState(jnp.asarray(rng.normal(size=2)), jnp.asarray(rng.normal(size=2)))
    U, d, info = ctrl(0.0, state, meas, ref)
    gamma = np.asarray(meas.qdot - ref.qdot_r) + eta * np.asarray(meas.q - ref.q_r)
    np.testing.assert_allclose(np.asarray(U), -(ks + 1) * (gamma - state.gamma0) - state.integral, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(d.integral), (ks + 1) * xi * gamma + beta * np.sign(gamma), rtol=1e-13)
    assert float(info.beta) == beta


@pytest.mark.parametrize("boundary_layer", [0.0, 0.3])
@pytest.mark.parametrize("seed", range(3))
def test_smc_law_matches_spec(seed, boundary_layer):
    """docs/model.md section 5: U = M(q)(qddot_r - lambda edot) + C qdot + G - beta sign(s), s = edot + lambda e."""
    lam, beta = np.array([5.0, 3.0]), 1.5
    model = dict(b1=3.0, b2=0.25, b3=0.2)  # the controller's own model, not the paper's arm
    ctrl = pk.SMC(lam=lam, beta=beta, boundary_layer=boundary_layer, model=pk.TwoLinkArm(**model))
    _, meas, ref = random_inputs(seed)
    U, _, _ = ctrl(0.0, (), meas, ref)
    q, qd = np.asarray(meas.q), np.asarray(meas.qdot)
    e, ed = q - np.asarray(ref.q_r), qd - np.asarray(ref.qdot_r)
    s = ed + lam * e
    switch = np.clip(s / boundary_layer, -1, 1) if boundary_layer > 0 else np.sign(s)
    expected = (
        np_M(q, **model) @ (np.asarray(ref.qddot_r) - lam * ed)
        + np_Cqd(q, qd, b3=model["b3"])
        + np_G(q, b1=model["b1"], b3=model["b3"])
        - beta * switch
    )
    np.testing.assert_allclose(np.asarray(U), expected, rtol=1e-12, atol=1e-12)


def test_pd_gravity_law():
    kp, kd = np.array([400.0, 100.0]), np.array([40.0, 10.0])
    ctrl = pk.PDGravity(kp=kp, kd=kd)
    _, meas, ref = random_inputs(4)
    U, _, _ = ctrl(0.0, (), meas, ref)
    q = np.asarray(meas.q)
    expected = -kp * (q - np.asarray(ref.q_r)) - kd * np.asarray(meas.qdot - ref.qdot_r) + np_G(q)
    np.testing.assert_allclose(np.asarray(U), expected, rtol=1e-13)


# --- closed-loop tracking, docs/model.md section 7 test 1 ------------------------------------------


@pytest.fixture(scope="module")
def tracking(robot, tracking_reference):
    ctrls = {name: make() for name, make in CONTROLLERS.items()}
    ctrls["ARINNSE_kn0"] = pk.ARINNSE(kn=0.0)
    return {
        name: pk.simulate(robot, c, tracking_reference, q0=Q0, t_final=T_TRACK, save_every=10)
        for name, c in ctrls.items()
    }


# Bounds on max |e| over the last 2 s (the paper's Ema), rad. Measured here with
# dt = 1e-3: SMC 5.4e-4 (joint 2: its held sign chatters, see CHATTER), RISE 1.4e-2,
# ARINNSE 7.2e-3, PD 9.4e-3 (joint 1 dominates).
# The bounds leave a factor ~2 for the model-free laws and are far below the
# O(1) rad error of an arm left to gravity.
EMA_BOUND = {"SMC": 1e-3, "RISE": 3e-2, "ARINNSE": 2e-2, "PDGravity": 3e-2}
# SMC's sign, held over each step, makes s chatter in a band ~ beta dt |M^-1| (about 10 dt rad/s);
# any period-2 orbit in it is a fixed point of the sampled law, so e can settle anywhere within
# about band / lambda = 2e-3 rad of zero. SMC's joint 2 starts inside it (e2(0) = 0), so its error
# never exceeds that level and "converges" means: stays within it.
CHATTER = {"SMC": 1e-3}


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_controller_tracks_paper_trajectory(tracking, name):
    res = tracking[name]
    assert res.completed, res.message
    np.testing.assert_allclose(res.t[-1], T_TRACK)
    late = res.t >= T_TRACK - 2.0 - 1e-9
    ema = np.max(np.abs(res.error[late]), axis=0)
    assert np.all(ema < EMA_BOUND[name]), f"{name}: max |e| over the last 2 s = {ema}"
    # The error converges: the final window is well below the transient (or below the chatter level).
    assert np.all((ema < 0.3 * np.max(np.abs(res.error), axis=0)) | (ema < CHATTER.get(name, 0.0)))
    np.testing.assert_allclose(res.metrics()["joint1"]["Ema"], ema[0], rtol=1e-12)


def test_arinnse_final_accuracy_beats_rise(tracking):
    """Table 1's ordering on joint 1: ARINNSE's Ema is below RISE's (same ks, xi, eta)."""
    assert tracking["ARINNSE"].metrics()["joint1"]["Ema"] < tracking["RISE"].metrics()["joint1"]["Ema"]


@pytest.mark.parametrize("name", ["RISE", "ARINNSE"])
def test_integral_controllers_start_from_zero(tracking, name):
    """docs/model.md section 8: U(0) = 0, gamma(0) from the initial state, so U[0] is exactly zero."""
    res = tracking[name]
    np.testing.assert_array_equal(res.U[0], 0.0)
    assert np.max(np.abs(res.U[1:])) > 1.0


def test_arinnse_initial_gain_and_weights_are_zero(tracking):
    res = tracking["ARINNSE"]
    assert res.beta[0] == 0.0  # beta(0) = ||gamma(0)|| - ||gamma(0)|| + 0
    assert res.W_hat_norm[0] == 0.0  # W(0) = 0


def test_network_weights_move_matter_and_stay_bounded(tracking):
    res, frozen = tracking["ARINNSE"], tracking["ARINNSE_kn0"]
    # kn = 0 freezes the network at W = 0.
    np.testing.assert_array_equal(frozen.W_hat_norm, 0.0)
    # kn = 1: the weights move (measured peak ~4)...
    assert np.max(res.W_hat_norm) > 0.5
    # ...change the closed loop (measured max |dq| ~2.5e-3 rad)...
    assert np.max(np.abs(res.q - frozen.q)) > 1e-4
    # ...and stay bounded, with no new peak in the last quarter of the run (leakage kw works).
    assert np.max(res.W_hat_norm) < 20.0
    late = res.t >= 0.75 * T_TRACK
    assert np.max(res.W_hat_norm[late]) <= np.max(res.W_hat_norm[~late])
    assert np.all(np.isfinite(res.beta)) and np.max(np.abs(res.beta)) < 100.0


def test_sign_flipped_arinnse_diverges(robot, tracking_reference):
    """ks -> -ks - 2 makes (ks + 1) negative: positive feedback, the run blows up."""
    ctrl = pk.ARINNSE()
    flipped = eqx.tree_at(lambda c: c.ks, ctrl, -ctrl.ks - 2)
    assert float(flipped.ks) + 1 < 0
    res = pk.simulate(robot, flipped, tracking_reference, q0=Q0, t_final=T_SHORT, on_failure="ignore")
    assert res.status == "diverged", res.message
    assert res.t[-1] < T_SHORT
    healthy = pk.simulate(robot, ctrl, tracking_reference, q0=Q0, t_final=T_SHORT)
    assert healthy.completed and np.max(np.abs(healthy.error)) < 0.5


# --- no acceleration reaches a controller ------------------------------------------------


def test_measurement_has_no_acceleration_field():
    assert Measurement._fields == ("q", "qdot", "tau_f")


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_controller_output_independent_of_plant_inertia(name, tracking_reference):
    """Same state, plants with different b1, b2: qddot differs, U and the controller's
    state derivative are bit-identical (model-based laws use their own model copy)."""
    plant_a = pk.TwoLinkArm()
    plant_b = pk.TwoLinkArm(b1=4.5, b2=0.35)
    inter = pk.Interaction(human_force=pk.Constant([1.0, -0.5]))
    sys_a = ClosedLoop(plant_a, CONTROLLERS[name](), tracking_reference, inter)
    sys_b = ClosedLoop(plant_b, CONTROLLERS[name](), tracking_reference, inter)
    X = sys_a.init(0.0, jnp.array([0.2, 0.8]), jnp.array([0.5, -0.3]))
    rng = np.random.default_rng(0)
    X = X._replace(controller=jax.tree.map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), X.controller))
    t = 0.7
    dX_a, s_a, _ = sys_a.rhs(t, X)
    dX_b, s_b, _ = sys_b.rhs(t, X)
    assert not np.allclose(np.asarray(dX_a.qdot), np.asarray(dX_b.qdot), rtol=1e-3), "the plants must differ"
    np.testing.assert_array_equal(np.asarray(s_a.U), np.asarray(s_b.U))
    for la, lb in zip(jax.tree.leaves(dX_a.controller), jax.tree.leaves(dX_b.controller), strict=True):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))


@pytest.mark.parametrize("make", [pk.SMC, pk.PDGravity], ids=["SMC", "PDGravity"])
def test_model_based_controllers_use_their_own_model(make):
    _, meas, ref = random_inputs(1)
    U_paper, _, _ = make()(0.0, (), meas, ref)
    U_other, _, _ = make(model=pk.TwoLinkArm(b1=4.5, b3=0.3))(0.0, (), meas, ref)
    assert not np.allclose(np.asarray(U_paper), np.asarray(U_other))
