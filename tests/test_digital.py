"""The digital loop: sampling, controller discretization, sensors, delays, actuator, anti-windup.

Checked against independent computations (a NumPy loop, the bilinear
transform done by polynomial arithmetic, the documented random streams) and by each effect's signature. Runs
that share a structure share one compiled program (same horizon, sample
count and components).
"""

import equinox as eqx
import jax
import numpy as np
import pytest

import phrikit as pk
from conftest import B1, B2, B3, GRAV, assert_results_close
from phrikit.digital import (
    Actuator,
    AntiWindup,
    DigitalLoop,
    DigitalResult,
    Encoder,
    ForceFilter,
    ForceSensor,
    Jitter,
    PacketLoss,
    VelocityEstimator,
)
from phrikit.errors import PacketLossError, ParameterError

Q0 = [0.0, 1.0]


@pytest.fixture(scope="module")
def arm():
    return pk.TwoLinkArm()


@pytest.fixture(scope="module")
def tracking():
    return pk.JointReference(pk.paper_tracking_trajectory())


def _every_effect(discretization="euler", loss=1e-3):
    return DigitalLoop(
        encoder=Encoder(614_400), velocity=VelocityEstimator("butterworth", 100.0),
        force_sensor=ForceSensor(0.2, [0.1, -0.1]), force_filter=ForceFilter(), sensing_delay=1,
        actuation_delay=1, jitter=Jitter(0.1), packet_loss=PacketLoss(loss), actuator=Actuator(torque_limit=[80, 20]),
        anti_windup=AntiWindup(), discretization=discretization,
    )


# --- the ideal sampled loop ----------------------------------------------------------


def test_ideal_digital_loop_converges_to_the_continuous_loop_at_first_order(arm, tracking):
    """All effects off: the error of the zero-order hold shrinks like T_s (measured slope ~1)."""
    controller, t_final = pk.PDGravity(), 1.0
    cont = pk.simulate(arm, controller, tracking, q0=Q0, t_final=t_final, dt=2.5e-4, save_every=16)
    errors, periods = [], [4e-3, 2e-3, 1e-3]
    for T, every in zip(periods, (1, 2, 4), strict=True):
        res = pk.simulate(
            arm, controller, tracking, q0=Q0, t_final=t_final, dt=T, save_every=every, digital=DigitalLoop(period=T)
        )
        np.testing.assert_allclose(res.t, cont.t, atol=1e-12)
        errors.append(np.max(np.abs(res.q - cont.q)))
    slope = np.polyfit(np.log(periods), np.log(errors), 1)[0]
    assert 0.9 < slope < 1.1, (errors, slope)


def _numpy_rise_loop(T, n_sub, n_periods, q0, ks=20.0, beta=5.8, xi=20.0, eta=1.5):
    """The paper's arm under RISE on a 1 kHz ZOH loop, forward-Euler integral, plain NumPy.

    The joint disturbance ``f_d(t) = [10 sin(30 t), 2 sin(20 t)]`` acts at each RK4 stage's time.
    """

    def plant(t, x, tau):
        f_d = np.array([10 * np.sin(30 * t), 2 * np.sin(20 * t)])
        q1, q2, qd1, qd2 = x
        c2, s2 = np.cos(q2), np.sin(q2)
        M = np.array([[B1 + B2 + 2 * B3 * c2, B2 + B3 * c2], [B2 + B3 * c2, B2]])
        Cqd = np.array([-B3 * (2 * qd1 * qd2 + qd2**2) * s2, B3 * qd1**2 * s2])
        G = np.array([B1 * GRAV * np.cos(q1) + B3 * GRAV * np.cos(q1 + q2), B3 * GRAV * np.cos(q1 + q2)])
        return np.concatenate([x[2:], np.linalg.solve(M, tau - Cqd - G - f_d)])

    def gamma(t, x):
        q_d, qd_d = np.array([np.sin(t), np.cos(t)]), np.array([np.cos(t), -np.sin(t)])
        return x[2:] - qd_d + eta * (x[:2] - q_d)

    x = np.concatenate([q0, np.zeros(2)])
    gamma0, integral = gamma(0.0, x), np.zeros(2)
    qs, qds, Us = [], [], []
    h = T / n_sub
    for k in range(n_periods + 1):
        t = k * T
        g = gamma(t, x)
        U = -(ks + 1) * (g - gamma0) - integral
        qs.append(x[:2].copy())
        qds.append(x[2:].copy())
        Us.append(U)
        integral = integral + T * ((ks + 1) * xi * g + beta * np.sign(g))
        for i in range(n_sub):
            s = t + i * h
            k1 = plant(s, x, U)
            k2 = plant(s + h / 2, x + h / 2 * k1, U)
            k3 = plant(s + h / 2, x + h / 2 * k2, U)
            k4 = plant(s + h, x + h * k3, U)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(qs), np.array(qds), np.array(Us)


@pytest.fixture(scope="module")
def rise_zoh(arm, tracking):
    shake = pk.Interaction(disturbance=pk.Sinusoid([10.0, 2.0], [30.0, 20.0]))
    return pk.simulate(
        arm, pk.RISE(), tracking, q0=[0.1, 0.9], t_final=1.0, dt=5e-4, interaction=shake, digital=DigitalLoop()
    )


def test_zoh_euler_run_matches_an_independent_numpy_loop(rise_zoh):
    q, qdot, U = _numpy_rise_loop(1e-3, 2, 1000, np.array([0.1, 0.9]))
    res = rise_zoh
    assert res.completed and isinstance(res, DigitalResult)
    np.testing.assert_allclose(res.q, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.qdot, qdot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.U, U, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.tau, U, rtol=0, atol=1e-9)  # no interaction, no shaping: tau = U
    assert res.info["mode"] == "digital" and res.info["discretization"] == "euler"
    assert res.info["period"] == 1e-3 and res.info["substeps"] == 2 and res.info["dt"] == 5e-4


def _rise_integral(res, ks=20.0, xi=20.0, beta=5.8, eta=1.5):
    """RISE's integral and its rate at each sample, rebuilt from the recorded signals."""
    gamma = res.qdot - res.qdot_r + eta * (res.q - res.q_r)
    integral = -res.U - (ks + 1) * (gamma - gamma[0])
    return integral, (ks + 1) * xi * gamma + beta * np.sign(gamma)


def test_trapezoid_is_the_trapezoid_of_the_sampled_integrand_and_euler_the_left_rectangle(arm, tracking, rise_zoh):
    T = 1e-3
    integral, rate = _rise_integral(rise_zoh)
    np.testing.assert_allclose(np.diff(integral, axis=0), T * rate[:-1], rtol=1e-9, atol=1e-9)
    shake = pk.Interaction(disturbance=pk.Sinusoid([10.0, 2.0], [30.0, 20.0]))
    trap = pk.simulate(
        arm, pk.RISE(), tracking, q0=[0.1, 0.9], t_final=1.0, dt=5e-4, interaction=shake,
        digital=DigitalLoop(discretization="trapezoid"),
    )
    assert trap.info["discretization"] == "trapezoid"
    integral, rate = _rise_integral(trap)
    np.testing.assert_allclose(np.diff(integral, axis=0), T / 2 * (rate[:-1] + rate[1:]), rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(trap.q - rise_zoh.q)) > 1e-6  # a different rule, a different run


def test_a_digital_result_saves_and_loads_with_its_signals(tmp_path, rise_zoh):
    back = DigitalResult.load(rise_zoh.save(tmp_path / "run"))
    assert_results_close(back, rise_zoh, rtol=0)
    assert back.info == rise_zoh.info and set(back.signals) == set(rise_zoh.signals)
    np.testing.assert_array_equal(back.signals["tau_command"], rise_zoh.signals["tau_command"])


def test_divergence_is_located_to_its_period_and_the_result_cut(arm, tracking):
    flipped = eqx.tree_at(lambda c: c.ks, pk.RISE(), -pk.RISE().ks - 2)
    with pytest.raises(pk.DivergenceError) as info:
        pk.simulate(arm, flipped, tracking, q0=Q0, t_final=0.5, digital=DigitalLoop())
    res, k = info.value.result, info.value.result.info["failure_period"]
    assert res.status == "diverged" and f"in period {k} " in res.message
    # Cut at period k, or one sample earlier where a signal of period k's sample overflowed (as the continuous
    # loop cuts: every kept signal is finite).
    assert len(res.t) in (k, k + 1) and info.value.time == pytest.approx(k * 1e-3)
    assert all(np.all(np.isfinite(getattr(res, name))) for name in pk.simulation.CHANNELS)


# --- sensing, delays, actuator ----------------------------------------------------


@pytest.fixture(scope="module")
def delayed(arm, tracking):
    """Encoder, 3 periods of sensing delay and 2 of actuation delay; a force step at period 300."""
    push = pk.Interaction(human_force=pk.ConstantPulse([5.0, -3.0], 0.3005, 10.0))
    loop = DigitalLoop(encoder=Encoder(614_400), sensing_delay=3, actuation_delay=2)
    return pk.simulate(arm, pk.RISE(), tracking, q0=Q0, t_final=1.0, interaction=push, digital=loop)


def test_encoder_reads_whole_counts(delayed):
    counts = delayed.signals["q_meas"] * 614_400 / (2 * np.pi)
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    # The reading is the true position 3 periods earlier, to within half a count.
    err = delayed.signals["q_meas"][3:] - delayed.q[:-3]
    assert np.max(np.abs(err)) <= np.pi / 614_400 * (1 + 1e-9)
    assert np.max(np.abs(err)) > 0.4 * np.pi / 614_400  # it does quantize


def test_sensing_delay_shifts_the_force_by_whole_periods(delayed):
    i0 = int(np.argmax(np.any(delayed.F_h != 0, axis=1)))
    assert i0 == 301  # the push starts inside period 300, the sensor reads it at 301
    np.testing.assert_array_equal(delayed.signals["F_meas"][3:], delayed.F_h[:-3])
    tau_f = delayed.signals["tau_request"] - delayed.U
    assert np.all(tau_f[: i0 + 3] == 0) and np.all(tau_f[i0 + 3] != 0)


def test_actuation_delay_shifts_the_command_by_whole_periods(delayed):
    cmd, tau = delayed.signals["tau_command"], delayed.tau
    np.testing.assert_array_equal(tau[2:], cmd[:-2])
    np.testing.assert_array_equal(tau[:2], np.broadcast_to(cmd[0], (2, 2)))
    # The force step reaches the arm's torque 3 + 2 periods after the sensor could read it.
    feedforward = tau[2:] - delayed.U[:-2]  # the applied tau_f part
    assert int(np.argmax(np.any(feedforward != 0, axis=1))) + 2 == 301 + 5


def test_actuator_limits_hold_and_are_reached(arm, tracking):
    L, R, T = np.array([25.0, 4.0]), 500.0, 1e-3
    loop = DigitalLoop(actuator=Actuator(torque_limit=L, rate_limit=R, cutoff=100.0))
    res = pk.simulate(arm, pk.RISE(), tracking, q0=Q0, t_final=1.0, digital=loop)
    assert np.all(np.abs(res.tau) <= L)
    rate = np.abs(np.diff(res.tau, axis=0)) / T
    assert np.all(rate <= R * (1 + 1e-12))
    assert np.any(np.abs(res.tau[:, 0]) == L[0]) and np.any(rate > R * (1 - 1e-9))
    assert np.max(np.abs(res.signals["tau_request"][:, 0])) > 1.5 * L[0]  # the request did exceed it
    limited = np.any(res.signals["excess"] != 0, axis=1)
    at_limit = np.any(np.abs(res.tau) == L, axis=1)
    at_limit[1:] |= np.any(np.abs(np.diff(res.tau, axis=0)) >= R * T * (1 - 1e-9), axis=1)
    np.testing.assert_array_equal(limited, at_limit)  # excess is nonzero exactly where a limit acts


def _bilinear(num, den, T, fc):
    """Digital ``(b, a)`` of the analog ``num(s) / den(s)`` (coefficients in ``s / wa``) by Tustin, prewarped."""
    wa = 2 / T * np.tan(np.pi * fc * T)
    order = len(den) - 1
    zm1, zp1 = np.array([1.0, -1.0]), np.array([1.0, 1.0])  # (z - 1), (z + 1) in powers of z^-1
    c = 2 / (T * wa)

    def sub(poly):
        out = np.zeros(order + 1)
        for i, coef in enumerate(poly[::-1]):  # coef of (s/wa)^i
            if coef == 0:
                continue
            term = np.array([coef * c**i])
            for _ in range(i):
                term = np.polymul(term, zm1)
            for _ in range(order - i):
                term = np.polymul(term, zp1)
            out += term
        return out

    b, a = sub(np.pad(num, (order + 1 - len(num), 0))), sub(den)
    return b / a[0], a / a[0]


def _lfilter(b, a, x):
    y = np.zeros_like(x)
    for k in range(len(x)):
        acc = sum(b[i] * x[k - i] for i in range(len(b)) if k - i >= 0)
        y[k] = acc - sum(a[i] * y[k - i] for i in range(1, len(a)) if k - i >= 0)
    return y


def test_velocity_estimate_is_the_tustin_filter_of_the_backward_difference():
    T, fc = 1e-3, 40.0
    t = np.arange(300) * T
    q = 0.3 * np.sin(2 * np.pi * 7 * t) + 0.1 * t**2
    raw = np.concatenate([[0.0], np.diff(q) / T])
    prototypes = {"lowpass": ([1.0], [1.0, 1.0]), "butterworth": ([1.0], [1.0, np.sqrt(2.0), 1.0])}
    for kind, (num, den) in prototypes.items():
        est = VelocityEstimator(kind, fc)
        state, got = est.init(q[0], 0.0, T), []
        for qk in q:
            y, state = est.update(state, qk, T)
            got.append(float(y))
        b, a = _bilinear(np.array(num), np.array(den), T, fc)
        np.testing.assert_allclose(got, _lfilter(b, a, raw), rtol=1e-10, atol=1e-10)
        # Prewarped: exactly -3 dB at the cutoff, unit gain at DC.
        z = np.exp(-2j * np.pi * fc * T * np.arange(len(a)))
        assert abs(np.dot(b, z) / np.dot(a, z)) == pytest.approx(2**-0.5, rel=1e-9)
        assert np.sum(b) / np.sum(a) == pytest.approx(1.0, rel=1e-12)
    est = VelocityEstimator("none")
    _, state = est.update(est.init(q[0], 0.0, T), q[0], T)
    np.testing.assert_allclose(float(est.update(state, q[1], T)[0]), raw[1], rtol=1e-12)


def test_force_filter_is_exponential_smoothing_with_coefficient_005():
    f = ForceFilter()
    state, got = f.init(np.zeros(2)), []
    for _ in range(50):
        y, state = f.update(state, np.array([1.0, -2.0]), 1e-3)
        got.append(np.asarray(y))
    np.testing.assert_allclose(np.array(got)[:, 0], 1 - 0.95 ** np.arange(1, 51), rtol=1e-12)
    np.testing.assert_allclose(np.array(got)[:, 1], -2 * (1 - 0.95 ** np.arange(1, 51)), rtol=1e-12)


# --- packet loss ---------------------------------------------------------------------


def test_all_packets_lost_stops_the_run_at_the_limit(arm, tracking):
    loop = DigitalLoop(packet_loss=PacketLoss(1.0, max_consecutive=5))
    with pytest.raises(PacketLossError) as info:
        pk.simulate(arm, pk.RISE(), tracking, q0=Q0, t_final=0.5, digital=loop, key=jax.random.key(0))
    res = info.value.result
    assert res.status == "packet_loss" and res.info["failure_period"] == 4
    assert len(res.t) == 5 and info.value.time == pytest.approx(4e-3)
    assert "5 consecutive command packets lost" in res.message and "period 4" in res.message
    np.testing.assert_array_equal(res.tau, np.broadcast_to(res.tau[0], res.tau.shape))  # held throughout


def test_random_packet_loss_stops_at_the_first_run_of_n_losses(arm, tracking):
    key, p, N = jax.random.key(7), 0.3, 3
    loop = DigitalLoop(packet_loss=PacketLoss(p, max_consecutive=N))
    res = pk.simulate(arm, pk.RISE(), tracking, q0=Q0, t_final=0.5, digital=loop, key=key, on_failure="ignore")
    # The documented draw: slot m + 1 of (bits(fold_in(key, k), (m + 2,), uint32) + 0.5) / 2^32, m = 2.
    draws = jax.vmap(lambda k: jax.random.bits(jax.random.fold_in(key, k), (4,), dtype=np.uint32))(np.arange(500))
    lost = (np.asarray(draws[:, 3], dtype=float) + 0.5) * 2.0**-32 < p
    run = np.convolve(lost, np.ones(N, dtype=int))[: len(lost)]
    stop = int(np.argmax(run >= N))
    assert run[stop] >= N and res.status == "packet_loss" and res.info["failure_period"] == stop
    assert len(res.t) == stop + 1
    np.testing.assert_array_equal(res.signals["lost"].astype(bool), lost[: stop + 1])
    held = np.flatnonzero(lost[1 : stop + 1]) + 1
    np.testing.assert_array_equal(res.tau[held], res.tau[held - 1])
    assert np.any(res.tau[held] != res.signals["tau_command"][held])


# --- anti-windup ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def saturated(arm):
    """RISE holding q = 0 against gravity plus a 40 N m push on joint 1 for 10 s, with |tau_1| <= 50 N m."""
    ref = pk.JointReference(pk.Constant([0.0, 0.0]))
    push = pk.Interaction(disturbance=pk.ConstantPulse([40.0, 0.0], 0.0, 10.0))
    out = {}
    for name, aw in (("none", None), ("clamping", AntiWindup()), ("back_calculation", AntiWindup("back_calculation"))):
        loop = DigitalLoop(actuator=Actuator(torque_limit=[50.0, 10.0], rate_limit=None, cutoff=None), anti_windup=aw)
        out[name] = pk.simulate(
            arm, pk.RISE(), ref, q0=[0.0, 0.0], t_final=13.0, interaction=push, digital=loop, on_failure="ignore"
        )
    return out


def test_without_anti_windup_the_integral_winds_up(saturated):
    res = saturated["none"]
    U = np.abs(res.U[:, 0])
    assert U[res.t == 10.0][0] > 20 * 50.0 and U[res.t == 10.0][0] > 3 * U[res.t == 2.0][0]


@pytest.mark.parametrize("method", ["clamping", "back_calculation"])
def test_anti_windup_bounds_the_integral_and_the_overshoot(saturated, method):
    res, wound = saturated[method], saturated["none"]
    during = (res.t >= 1.0) & (res.t <= 10.0)
    U = np.abs(res.U[during, 0])
    assert U.max() < 3 * 50.0
    assert U[-1] < 1.05 * U[len(U) // 2]  # no growth over the last 5 s of saturation
    after = res.t > 10.0
    # The push held joint 1 below its target (e < 0); the overshoot is how far it then passes it.
    overshoot = np.max(res.q[after, 0] - res.q_r[after, 0])
    overshoot_wound = np.max(wound.q[after, 0] - wound.q_r[after, 0])
    assert overshoot < 0.1 < 1.0 < overshoot_wound


# --- randomness ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def noisy_runs(arm, tracking):
    push = pk.Interaction(human_force=pk.HalfSinePulse([3.0, 1.0], 0.1, 0.4))
    kw = dict(q0=Q0, t_final=0.5, interaction=push, digital=_every_effect())
    return [pk.simulate(arm, pk.ARINNSE(), tracking, key=jax.random.key(s), **kw) for s in (1, 1, 2)], kw


def test_same_key_same_run_and_another_key_another_run(noisy_runs):
    (a, b, c), _ = noisy_runs
    assert a.completed and c.completed
    for name in ("q", "U", "tau"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.signals["F_meas"], b.signals["F_meas"])
    assert np.max(np.abs(a.q - c.q)) > 1e-9
    assert a.info["key"] == np.asarray(jax.random.key_data(jax.random.key(1))).tolist()


def test_jitter_stretches_the_true_periods_within_bounds(noisy_runs):
    (a, _, _), _ = noisy_runs
    stretch = np.diff(a.signals["t_true"]) / 1e-3 - 1
    assert np.all(np.abs(stretch) <= 0.1 + 1e-9) and np.std(stretch) > 0.03
    np.testing.assert_allclose(np.diff(a.t), 1e-3, rtol=1e-9)  # the controller's clock is exact


def test_batch_with_keys_equals_its_runs(arm, tracking, noisy_runs):
    (a, _, c), kw = noisy_runs
    keys = jax.random.split(jax.random.key(5), 3)
    q0 = np.array([Q0, Q0, Q0])
    batch = pk.simulate_batch(
        arm, pk.ARINNSE(), tracking, q0=q0, t_final=0.5, interaction=kw["interaction"], digital=kw["digital"],
        keys=keys, save_every=1, workers=2,
    )
    singles = [
        pk.simulate(arm, pk.ARINNSE(), tracking, key=keys[i], **kw) if i else None for i in range(3)
    ]
    for i in (1, 2):
        assert_results_close(batch.run(i), singles[i], rtol=1e-10, channels=("t", "q", "qdot", "U", "tau"))
    assert list(batch.status) == ["completed"] * 3 and batch.info["mode"] == "digital"
    # Seeds given one per run are the same as their keys.
    again = pk.simulate_batch(
        arm, pk.ARINNSE(), tracking, q0=q0[:2], t_final=0.5, interaction=kw["interaction"], digital=kw["digital"],
        keys=[1, 2], save_every=1, workers=1,
    )
    assert_results_close(again.run(0), a, rtol=1e-10, channels=("q", "U"))
    assert_results_close(again.run(1), c, rtol=1e-10, channels=("q", "U"))


def test_every_effect_on_the_trapezoid_rule_runs(arm, tracking):
    res = pk.simulate(
        arm, pk.ARINNSE(), tracking, q0=Q0, t_final=0.5, digital=_every_effect("trapezoid"), key=jax.random.key(3)
    )
    assert res.completed and res.info["digital"]["anti_windup"]["method"] == "clamping"
    assert np.all(np.abs(res.tau) <= np.array([80.0, 20.0]))


# --- checks --------------------------------------------------------------------------


BAD = [
    (lambda: DigitalLoop(period=0.0), "period"),
    (lambda: DigitalLoop(period=-1e-3), "period"),
    (lambda: DigitalLoop(period="fast"), "period"),
    (lambda: DigitalLoop(sensing_delay=-1), "sensing_delay"),
    (lambda: DigitalLoop(sensing_delay=1.5), "sensing_delay"),
    (lambda: DigitalLoop(actuation_delay=-2), "actuation_delay"),
    (lambda: DigitalLoop(discretization="rk4"), "discretization"),
    (lambda: DigitalLoop(encoder=614_400), "encoder"),
    (lambda: DigitalLoop(actuator=Encoder()), "actuator"),
    (lambda: Encoder(0), "counts_per_rev"),
    (lambda: Encoder(1000.5), "counts_per_rev"),
    (lambda: VelocityEstimator("kalman"), "filter"),
    (lambda: VelocityEstimator(cutoff=0.0), "cutoff"),
    (lambda: DigitalLoop(velocity=VelocityEstimator(cutoff=600.0)), "velocity.cutoff"),
    (lambda: ForceSensor(noise_std=-0.1), "noise_std"),
    (lambda: ForceSensor(noise_std=np.nan), "noise_std"),
    (lambda: ForceSensor(bias=np.inf), "bias"),
    (lambda: ForceFilter("median"), "kind"),
    (lambda: ForceFilter(coefficient=0.0), "coefficient"),
    (lambda: ForceFilter(coefficient=1.5), "coefficient"),
    (lambda: ForceFilter("lowpass", cutoff=-1.0), "cutoff"),
    (lambda: DigitalLoop(force_filter=ForceFilter("lowpass", cutoff=500.0)), "force_filter.cutoff"),
    (lambda: Jitter(1.0), "amplitude"),
    (lambda: Jitter(-0.1), "amplitude"),
    (lambda: PacketLoss(1.1), "probability"),
    (lambda: PacketLoss(-0.1), "probability"),
    (lambda: PacketLoss(0.1, max_consecutive=0), "max_consecutive"),
    (lambda: PacketLoss(0.1, max_consecutive=2.5), "max_consecutive"),
    (lambda: Actuator(torque_limit=0.0), "torque_limit"),
    (lambda: Actuator(torque_limit=[10.0, -1.0]), "torque_limit"),
    (lambda: Actuator(rate_limit=-5.0), "rate_limit"),
    (lambda: Actuator(cutoff=0.0), "cutoff"),
    (lambda: AntiWindup("freeze"), "method"),
    (lambda: AntiWindup(gain=0.0), "gain"),
    (lambda: AntiWindup(freeze_adaptation="yes"), "freeze_adaptation"),
    (lambda: DigitalLoop(anti_windup=AntiWindup("back_calculation", gain=2000.0)), "anti_windup.gain"),
]


@pytest.mark.parametrize(("make", "field"), BAD, ids=[f for _, f in BAD])
def test_bad_values_give_one_parameter_error_naming_the_field(make, field):
    with pytest.raises(ParameterError) as info:
        make()
    assert info.value.field == field
    assert "\n" not in str(info.value) and str(info.value).startswith(f"{field} = ")


CALL_BAD = [
    (dict(digital="1kHz"), "digital"),
    (dict(digital=DigitalLoop(), dt=3e-4), "dt"),
    (dict(digital=DigitalLoop(period=3e-3), dt=1e-3, t_final=1.0), "t_final"),
    (dict(digital=DigitalLoop(jitter=Jitter())), "key"),
    (dict(digital=DigitalLoop(jitter=Jitter()), key="seed"), "key"),
    (dict(key=jax.random.key(0)), "key"),
    (dict(digital=DigitalLoop(actuator=Actuator(torque_limit=[1.0, 2.0, 3.0]))), "actuator.torque_limit"),
    (dict(digital=DigitalLoop(force_sensor=ForceSensor(bias=[1.0, 2.0, 3.0]))), "force_sensor.bias"),
]


@pytest.mark.parametrize(("kwargs", "field"), CALL_BAD, ids=[f for _, f in CALL_BAD])
def test_bad_digital_arguments_of_simulate(arm, tracking, kwargs, field):
    kwargs = {"t_final": 1.0, **kwargs}
    with pytest.raises(ParameterError) as info:
        pk.simulate(arm, pk.RISE(), tracking, q0=Q0, **kwargs)
    assert info.value.field == field


def test_anti_windup_needs_a_controller_with_an_integral(arm, tracking):
    with pytest.raises(ParameterError) as info:
        pk.simulate(arm, pk.SMC(), tracking, q0=Q0, t_final=1.0, digital=DigitalLoop(anti_windup=AntiWindup()))
    assert info.value.field == "anti_windup"


def test_batch_needs_one_key_per_run(arm, tracking):
    loop = DigitalLoop(jitter=Jitter())
    for keys, field in ((None, "keys"), (jax.random.split(jax.random.key(0), 2), "keys"), ([1, "x", 3], "keys[1]")):
        with pytest.raises(ParameterError) as info:
            pk.simulate_batch(arm, pk.RISE(), tracking, q0=np.zeros((3, 2)), t_final=1.0, digital=loop, keys=keys)
        assert info.value.field == field
