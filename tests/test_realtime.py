"""RealtimeLoop: the sampled-data dual loop, one control period per call.

Checked: determinism of reset/step (a Gymnasium-style check for anything with
a reset), torque = U + tau_f, and first-order convergence of the sampled loop
(zero-order hold, Euler controller update) to the continuous loop that
``simulate`` integrates, as the period shrinks.
"""

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from phrikit.simulation.realtime import FirmwareLoopState, RealtimeLoop


@pytest.fixture(scope="module")
def arm():
    return pk.TwoLinkArm()


def _run_sampled(arm, controller, reference, period, t_final, q0):
    """Plant by RK4 sub-steps under a held torque; controller once per period."""
    loop = RealtimeLoop(arm, controller, reference, period)
    q, qd = np.asarray(q0, float), np.zeros(2)
    reset, step = loop.compile(q, qd, np.zeros(2))
    state = reset(0.0, q, qd, np.zeros(2))
    f = jax.jit(lambda x, tau: jnp.concatenate([x[2:], arm.forward_dynamics(x[:2], x[2:], tau)]))
    x = jnp.concatenate([jnp.asarray(q), jnp.asarray(qd)])
    sub = 4
    h = period / sub
    for _ in range(round(t_final / period)):
        tau, state, margin, fault = step(state, x[:2], x[2:], np.zeros(2))
        assert float(margin) > 0 and fault == pk.simulation.Fault.OK
        for _ in range(sub):
            k1 = f(x, tau)
            k2 = f(x + h / 2 * k1, tau)
            k3 = f(x + h / 2 * k2, tau)
            k4 = f(x + h * k3, tau)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.asarray(x)


def test_reset_and_step_are_deterministic(arm):
    loop = RealtimeLoop(arm, pk.ARINNSE(), pk.JointReference(pk.paper_tracking_trajectory()), 1e-3)
    q, qd, F = np.array([0.0, 1.0]), np.zeros(2), np.zeros(2)
    reset, step = loop.compile(q, qd, F)
    a, b = reset(0.0, q, qd, F), reset(0.0, q, qd, F)
    np.testing.assert_array_equal(a, b)
    a_copy = np.array(a)
    tau_a, next_a, _, _ = step(a, q, qd, F)
    tau_b, next_b, _, _ = step(b, q, qd, F)
    np.testing.assert_array_equal(tau_a, tau_b)
    np.testing.assert_array_equal(next_a, next_b)
    assert float(loop.time(loop.unflatten(next_a, q, qd))) == pytest.approx(1e-3)
    # Stepping does not mutate the state it was given.
    np.testing.assert_array_equal(a, a_copy)
    # The compiled flat step is the same function as the pytree one.
    tau_tree, next_tree, _, _ = loop.step(loop.unflatten(a, q, qd), q, qd, F)
    np.testing.assert_allclose(tau_a, tau_tree, rtol=1e-13)
    np.testing.assert_allclose(loop.unflatten(next_a, q, qd).controller.W_hat, next_tree.controller.W_hat, rtol=1e-13)


def test_torque_adds_interaction_feedforward(arm):
    ref = pk.CartesianAdmittance(pk.paper_hri_path(), Md=10, Cd=10, Gd=1)
    loop = RealtimeLoop(arm, pk.RISE(), ref, 1e-3)
    q, qd, F = jnp.array([0.5, 0.9]), jnp.zeros(2), jnp.array([3.0, -1.0])
    state = loop.reset(0.0, q, qd, F)
    tau = loop.step(state, q, qd, F).tau
    tau0 = loop.step(state, q, qd, jnp.zeros(2)).tau
    # The controller's U depends on F only through the admittance state, which
    # starts at rest, so the difference at the first tick is tau_f = -J^T F.
    np.testing.assert_allclose(tau - tau0, -arm.jacobian(q).T @ F, rtol=1e-12, atol=1e-12)


def test_sampled_loop_converges_to_continuous_loop(arm):
    reference = pk.JointReference(pk.paper_tracking_trajectory())
    controller = pk.PDGravity()
    t_final, q0 = 1.0, [0.0, 1.0]
    cont = pk.simulate(arm, controller, reference, q0=q0, t_final=t_final, dt=1e-4)
    x_cont = np.concatenate([cont.q[-1], cont.qdot[-1]])
    errors = [
        np.max(np.abs(_run_sampled(arm, controller, reference, p, t_final, q0) - x_cont))
        for p in (4e-3, 2e-3)
    ]
    assert errors[1] < 1e-2
    # Zero-order hold is first order in the period: halving it halves the error.
    assert 1.6 < errors[0] / errors[1] < 2.5


def test_bad_period_is_rejected(arm):
    with pytest.raises(pk.ParameterError, match="dt"):
        RealtimeLoop(arm, pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()), dt=0.0)


def test_default_arinnse_step_runs_in_the_calling_thread(arm):
    """JAX's CPU runtime runs a program inline only under 1000 estimated flops (RealtimeLoop.compile).

    Above it every call pays a thread hand-off, several times the step itself,
    so the paper's loop must stay under; a 200-node network shows the estimate
    grows with the work and crosses it.
    """
    ref = pk.JointReference(pk.paper_tracking_trajectory())
    q, qd = np.array([0.0, 1.0]), np.zeros(2)
    default = RealtimeLoop(arm, pk.ARINNSE(), ref).estimated_flops(q, qd)
    large = RealtimeLoop(arm, pk.ARINNSE(network=pk.RBFNetwork.grid(200, 2)), ref).estimated_flops(q, qd)
    assert 0 < default < 1000
    assert large > 1000


def test_every_effect_firmware_step_runs_in_the_calling_thread(arm):
    """The digital loop's tick with every controller-side component on stays under the same 1000 flops.

    benchmarks/run.py's ``digital_tick`` compares this tick with the continuous
    one; over the limit it paid the thread hand-off (3.5x the continuous p99).
    """
    D = pk.digital
    loop = D.DigitalLoop(
        period=1e-3, velocity=D.VelocityEstimator("butterworth", 100.0),
        force_filter=D.ForceFilter("exponential", 0.05),
        actuator=D.Actuator(torque_limit=30.0, rate_limit=1000.0, cutoff=100.0), anti_windup=D.AntiWindup("clamping"),
    )
    ref = pk.JointReference(pk.paper_tracking_trajectory())
    q, qd = np.array([0.0, 1.0]), np.zeros(2)
    assert 0 < RealtimeLoop(arm, pk.ARINNSE(), ref, digital=loop).estimated_flops(q, qd, np.zeros(2)) < 1000


# --- faults and input checks ------------------------------------------------------------------------------------
#
# A loop beside a real arm must never send a non-finite torque, and must refuse
# a malformed first measurement with one ParameterError naming the argument.

Fault = pk.simulation.Fault
Q, QD, F = np.array([0.0, 1.0]), np.zeros(2), np.array([2.0, -1.0])


@pytest.fixture(scope="module")
def tracking(arm):
    return RealtimeLoop(arm, pk.ARINNSE(), pk.JointReference(pk.paper_tracking_trajectory()), 1e-3)


@pytest.fixture(scope="module")
def compiled(tracking):
    return tracking.compile(Q, QD, F)


@pytest.fixture(params=["uncompiled", "compiled"])
def loop_calls(request, tracking):
    """``(reset, step)`` of the pytree form or of the compiled flat form."""
    if request.param == "compiled":
        return request.getfixturevalue("compiled")
    return tracking.reset, tracking.step


def _tree(loop, state):
    return state if isinstance(state, pk.simulation.LoopState) else loop.unflatten(state, Q, QD)


def _assert_held(loop, before, after):
    """The controller and outer-loop states did not move; only the clock did."""
    before, after = _tree(loop, before), _tree(loop, after)
    leaves = jax.tree.leaves((before.controller, before.outer)), jax.tree.leaves((after.controller, after.outer))
    for a, b in zip(*leaves, strict=True):
        np.testing.assert_array_equal(a, b)
    assert float(loop.time(after)) == pytest.approx(float(loop.time(before)) + 1e-3)


def _with(index, value):
    """The good measurement ``(Q, QD, F)`` with its ``index``-th argument's first entry set to ``value``."""
    meas = [Q.copy(), QD.copy(), F.copy()]
    meas[index][0] = value
    return meas


@pytest.mark.parametrize(
    ("index", "value", "code"),
    [(0, np.nan, Fault.Q_NOT_FINITE), (1, np.inf, Fault.QDOT_NOT_FINITE), (2, np.nan, Fault.FORCE_NOT_FINITE)],
    ids=["nan-q", "inf-qdot", "nan-force"],
)
def test_non_finite_measurement_sends_zero_torque_until_reset(tracking, loop_calls, index, value, code):
    reset, step = loop_calls
    healthy = step(reset(0.0, Q, QD, F), Q, QD, F)
    assert healthy.fault == Fault.OK
    assert np.all(np.isfinite(healthy.tau)) and np.any(healthy.tau != 0)

    faulted = step(healthy.state, *_with(index, value))
    assert faulted.fault == code
    assert ("F_h" if index == 2 else ("qdot" if index == 1 else "q")) in tracking.fault_reason(faulted.fault)
    np.testing.assert_array_equal(faulted.tau, np.zeros(2))
    _assert_held(tracking, healthy.state, faulted.state)

    # Latched: good measurements (or another bad one) do not clear it, nor change its reason.
    for meas in ([Q, QD, F], _with((index + 1) % 3, np.nan)):
        later = step(faulted.state, *meas)
        assert later.fault == code
        np.testing.assert_array_equal(later.tau, np.zeros(2))
        _assert_held(tracking, faulted.state, later.state)

    # reset clears it: the first tick is the healthy one again, bit for bit.
    again = step(reset(0.0, Q, QD, F), Q, QD, F)
    assert again.fault == Fault.OK
    np.testing.assert_array_equal(again.tau, healthy.tau)


def test_hold_sends_the_last_torque_before_the_fault(arm):
    loop = RealtimeLoop(arm, pk.ARINNSE(), pk.JointReference(pk.paper_tracking_trajectory()), 1e-3, on_fault="hold")
    healthy = loop.step(loop.reset(0.0, Q, QD, F), Q, QD, F)
    healthy = loop.step(healthy.state, Q, QD, F)
    held = loop.step(healthy.state, *_with(0, np.nan))
    assert held.fault == Fault.Q_NOT_FINITE
    np.testing.assert_array_equal(held.tau, healthy.tau)
    held = loop.step(held.state, Q, QD, F)
    assert held.fault == Fault.Q_NOT_FINITE
    np.testing.assert_array_equal(held.tau, healthy.tau)


def test_non_finite_controller_output_faults(tracking, loop_calls):
    """A controller state gone to inf gives a non-finite torque: the tick sends zero instead."""
    reset, step = loop_calls
    good = tracking.reset(0.0, Q, QD, F)
    broken = good.with_loop(controller=good.controller._replace(W_hat=jnp.full_like(good.controller.W_hat, jnp.inf)))
    if not isinstance(reset(0.0, Q, QD, F), pk.simulation.LoopState):
        broken = np.asarray(jax.flatten_util.ravel_pytree(broken)[0])
    tick = step(broken, Q, QD, F)
    assert tick.fault == Fault.CONTROL_NOT_FINITE
    np.testing.assert_array_equal(tick.tau, np.zeros(2))
    _assert_held(tracking, broken, tick.state)


def test_unreachable_reference_faults(arm):
    """An admittance deviation that puts the reference outside the workspace (margin <= 0) faults the tick."""
    ref = pk.CartesianAdmittance(pk.paper_hri_path(), Md=10, Cd=10, Gd=1)
    loop = RealtimeLoop(arm, pk.RISE(), ref, 1e-3)
    q = jnp.array([0.5, 0.9])
    state = loop.reset(0.0, q, QD)
    assert loop.step(state, q, QD).fault == Fault.OK
    far = state.with_loop(outer=(jnp.array([10.0, 0.0]), *state.outer[1:]))
    tick = loop.step(far, q, QD)
    assert float(tick.margin) <= 0
    assert tick.fault == Fault.REFERENCE_MARGIN
    np.testing.assert_array_equal(tick.tau, np.zeros(2))


@pytest.mark.parametrize(
    ("args", "field"),
    [
        ((0.0, [np.nan, 0.9], QD, F), "q"),
        ((0.0, Q, [0.0, np.inf], F), "qdot"),
        ((0.0, [0.0, 1.0, 2.0], QD, F), "q"),
        ((0.0, Q, ["a", "b"], F), "qdot"),
        ((0.0, Q, QD, [1.0]), "human_force"),
        ((0.0, Q, QD, [np.nan, 0.0]), "human_force"),
        ((np.nan, Q, QD, F), "t0"),
    ],
    ids=["nan-q", "inf-qdot", "long-q", "text-qdot", "short-force", "nan-force", "nan-t0"],
)
def test_reset_refuses_a_bad_first_measurement(loop_calls, args, field):
    reset, _ = loop_calls
    with pytest.raises(pk.ParameterError) as err:
        reset(*args)
    assert err.value.field == field


def test_reset_accepts_lists(loop_calls):
    reset, step = loop_calls
    from_lists = step(reset(0.0, [0.0, 1.0], [0.0, 0.0], [2.0, -1.0]), [0.0, 1.0], [0.0, 0.0], [2.0, -1.0])
    from_arrays = step(reset(0.0, Q, QD, F), Q, QD, F)
    np.testing.assert_array_equal(from_lists.tau, from_arrays.tau)
    np.testing.assert_array_equal(
        jax.flatten_util.ravel_pytree(from_lists.state)[0], jax.flatten_util.ravel_pytree(from_arrays.state)[0]
    )


@pytest.mark.parametrize(
    ("meas", "field"),
    [
        (([0.0, 1.0, 2.0], QD, F), "q"),
        ((Q, np.zeros(1), F), "qdot"),
        ((Q, QD, np.zeros((2, 1))), "human_force"),
        ((Q, ["a", "b"], F), "qdot"),
    ],
    ids=["long-q", "short-qdot", "2d-force", "text-qdot"],
)
def test_step_refuses_a_wrong_shape(loop_calls, meas, field):
    reset, step = loop_calls
    state = reset(0.0, Q, QD, F)
    with pytest.raises(pk.ParameterError) as err:
        step(state, *meas)
    assert err.value.field == field


def test_fault_options_and_reasons_are_checked(arm):
    ref = pk.JointReference(pk.paper_tracking_trajectory())
    with pytest.raises(pk.ParameterError, match="on_fault"):
        RealtimeLoop(arm, pk.ARINNSE(), ref, on_fault="brake")
    reasons = [RealtimeLoop.fault_reason(code) for code in Fault]
    assert len(set(reasons)) == len(Fault)
    with pytest.raises(pk.ParameterError, match="code"):
        RealtimeLoop.fault_reason(99)


# --- the digital loop's firmware: one code path for the simulated and the deployed loop ---------------------------

D = pk.digital


def _firmware_loop(discretization="euler"):
    """Every controller-side effect, plus the encoder (its counts are in q_meas, so the tick sees them too)."""
    return D.DigitalLoop(
        encoder=D.Encoder(), velocity=D.VelocityEstimator("butterworth", 100.0),
        force_filter=D.ForceFilter("exponential", 0.05), actuator=D.Actuator(torque_limit=20.0),
        anti_windup=D.AntiWindup("clamping"), discretization=discretization,
    )


@pytest.mark.parametrize("discretization", ["euler", "trapezoid"])
def test_digital_tick_sends_the_simulated_digital_loops_torques(arm, discretization):
    """Fed what a simulated digital run's controller read, the deployed loop sends what that run sent.

    The run has no sensor noise, delay, jitter or loss, so the controller read
    the encoder's q (``q_meas``), the true qdot (ignored: the velocity is
    estimated from q) and the true F_h. The torque limit acts (the run is
    saturated at the start) and the force filter and anti-windup with it.
    Both sides run Firmware.step, compiled into two different programs (a scan
    body and a one-tick program) that XLA fuses differently, so they agree to
    rounding (measured 3e-14 N m over 500 ticks), not bit for bit.
    """
    ref, ctrl = pk.JointReference(pk.paper_tracking_trajectory()), pk.ARINNSE()
    loop = _firmware_loop(discretization)
    inter = pk.Interaction(human_force=pk.HalfSinePulse([2.0, -1.0], t_start=0.1, t_end=0.4))
    run = pk.simulate(arm, ctrl, ref, q0=[0.0, 1.0], t_final=0.5, dt=1e-3, save_every=1, interaction=inter,
                      digital=loop)
    assert run.completed and np.any(run.signals["excess"] != 0)
    q, qdot, F = run.signals["q_meas"], run.qdot, run.F_h
    reset, step = RealtimeLoop(arm, ctrl, ref, digital=loop).compile(q[0], qdot[0], F[0])
    state, sent = reset(0.0, q[0], qdot[0], F[0]), []
    for k in range(len(run.t)):
        tau, state, margin, fault = step(state, q[k], qdot[k], F[k])
        assert fault == Fault.OK and margin > 0
        sent.append(np.array(tau))
    np.testing.assert_allclose(np.array(sent), run.signals["tau_command"], rtol=0, atol=1e-11)
    assert np.max(np.abs(np.array(sent))) == pytest.approx(20.0)


@pytest.fixture(scope="module")
def digital_tracking(arm):
    return RealtimeLoop(arm, pk.ARINNSE(), pk.JointReference(pk.paper_tracking_trajectory()), digital=_firmware_loop())


@pytest.fixture(params=["uncompiled", "compiled"])
def digital_calls(request, digital_tracking):
    if request.param == "compiled":
        return digital_tracking.compile(Q, QD, F)
    return digital_tracking.reset, digital_tracking.step


def _firmware_leaves(loop, state):
    if not isinstance(state, FirmwareLoopState):
        state = loop.unflatten(state, Q, QD)
    fw = state.firmware
    return jax.tree.leaves((fw.loop, fw.rate, fw.velocity, fw.force, fw.command)), int(fw.k)


@pytest.mark.parametrize("index", [0, 1, 2], ids=["nan-q", "nan-qdot", "nan-force"])
def test_digital_non_finite_measurement_sends_zero_torque_until_reset(digital_tracking, digital_calls, index):
    """The firmware tick faults and latches like the plain one; every firmware state is held."""
    reset, step = digital_calls
    healthy = step(step(reset(0.0, Q, QD, F), Q, QD, F).state, Q, QD, F)
    assert healthy.fault == Fault.OK and np.any(healthy.tau != 0)
    faulted = step(healthy.state, *_with(index, np.nan))
    assert faulted.fault == (Fault.Q_NOT_FINITE, Fault.QDOT_NOT_FINITE, Fault.FORCE_NOT_FINITE)[index]
    np.testing.assert_array_equal(faulted.tau, np.zeros(2))
    later = step(faulted.state, Q, QD, F)
    assert later.fault == faulted.fault
    np.testing.assert_array_equal(later.tau, np.zeros(2))
    before, k0 = _firmware_leaves(digital_tracking, healthy.state)
    for state in (faulted.state, later.state):
        after, k = _firmware_leaves(digital_tracking, state)
        for a, b in zip(before, after, strict=True):
            np.testing.assert_array_equal(a, b)
        assert k > k0  # the clock runs on
    again = step(step(reset(0.0, Q, QD, F), Q, QD, F).state, Q, QD, F)
    assert again.fault == Fault.OK
    np.testing.assert_array_equal(again.tau, healthy.tau)


def test_digital_hold_sends_the_last_shaped_command(arm):
    loop = RealtimeLoop(arm, pk.ARINNSE(), pk.JointReference(pk.paper_tracking_trajectory()), on_fault="hold",
                        digital=_firmware_loop())
    healthy = loop.step(loop.reset(0.0, Q, QD, F), Q, QD, F)
    held = loop.step(healthy.state, *_with(2, np.inf))
    assert held.fault == Fault.FORCE_NOT_FINITE
    np.testing.assert_array_equal(held.tau, healthy.tau)


def test_digital_loop_arguments_are_checked(arm):
    ref = pk.JointReference(pk.paper_tracking_trajectory())
    with pytest.raises(pk.ParameterError) as err:
        RealtimeLoop(arm, pk.ARINNSE(), ref, digital="1 kHz")
    assert err.value.field == "digital"
    with pytest.raises(pk.ParameterError) as err:
        RealtimeLoop(arm, pk.ARINNSE(), ref, dt=2e-3, digital=D.DigitalLoop())
    assert err.value.field == "dt"
    with pytest.raises(pk.ParameterError) as err:
        RealtimeLoop(arm, pk.PDGravity(), ref, digital=D.DigitalLoop(anti_windup=D.AntiWindup()))
    assert err.value.field == "anti_windup"
    loop = RealtimeLoop(arm, pk.ARINNSE(), ref, dt=2e-3, digital=D.DigitalLoop(period=2e-3))
    assert float(loop.dt) == 2e-3
