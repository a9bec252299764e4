"""The real-time loop's fault contract beyond NaN and inf: implausible readings, the torque clamp (docs/faults.md).

Each case is a reading a loop beside a real arm can get (a sensor that
saturates or glitches, an encoder that overflows, a corrupted state); each
must give the named fault, the safe torque and a latched state, never a
torque computed from the reading.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import two_hinge_xml
from phrikit.errors import ParameterError
from phrikit.simulation.realtime import DEFAULT_FORCE_LIMIT, Fault, RealtimeLoop

Q0, QD0 = np.array([0.5, 0.9]), np.zeros(2)


@pytest.fixture(scope="module")
def hri():
    """The issue's loop: the paper's arm, ARINNSE, the Cartesian admittance of Section 4.2."""
    reference = pk.CartesianAdmittance(pk.paper_hri_path(), 10, 10, 1)
    return RealtimeLoop(pk.TwoLinkArm(), pk.ARINNSE(ks=100, xi=100), reference)


@pytest.fixture(scope="module")
def hri_compiled(hri):
    return hri.compile(Q0, QD0, np.zeros(2))


@pytest.mark.parametrize("force", [1e6, 1e300, 1e4, 1.01 * DEFAULT_FORCE_LIMIT])
def test_force_above_the_sensor_range_faults_at_once(hri_compiled, force):
    """Before: 1e6 N sent 406,489 N m with fault 0; 1e300 N sent 4e299 N m; 1e4 N ran 14 ticks."""
    reset, step = hri_compiled
    x = reset(0.0, Q0, QD0)
    tick = step(x, Q0, QD0, np.array([force, 0.0]))
    assert tick.fault == Fault.FORCE_ABOVE_LIMIT
    np.testing.assert_array_equal(tick.tau, np.zeros(2))
    # Latched: a plausible reading afterwards still sends the safe torque.
    again = step(tick.state, Q0, QD0, np.array([0.05, 0.0]))
    assert again.fault == Fault.FORCE_ABOVE_LIMIT
    np.testing.assert_array_equal(again.tau, np.zeros(2))


def test_a_plausible_force_passes_and_its_torque_is_the_law(hri, hri_compiled):
    reset, step = hri_compiled
    tick = step(reset(0.0, Q0, QD0), Q0, QD0, np.array([0.05, 0.0]))
    assert tick.fault == Fault.OK
    ref = hri.step(hri.reset(0.0, Q0, QD0), Q0, QD0, np.array([0.05, 0.0]))
    np.testing.assert_allclose(tick.tau, np.asarray(ref.tau), rtol=1e-12)
    assert np.all(tick.tau != 0)


def test_a_force_step_faster_than_a_hand_faults(hri_compiled):
    """200 N in one 1 ms tick: inside the magnitude limit, 2e5 N/s above the rate limit (1e5 N/s)."""
    reset, step = hri_compiled
    x = reset(0.0, Q0, QD0, np.array([10.0, 0.0]))
    assert step(x, Q0, QD0, np.array([60.0, 0.0])).fault == Fault.OK  # 50 N in a tick: 5e4 N/s
    tick = step(x, Q0, QD0, np.array([210.0, 0.0]))
    assert tick.fault == Fault.FORCE_RATE_ABOVE_LIMIT
    np.testing.assert_array_equal(tick.tau, np.zeros(2))


def test_limits_are_settable():
    """force_limit raised: the same 1e4 N reading is accepted (and gives a large, finite torque)."""
    loop = RealtimeLoop(pk.TwoLinkArm(), pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()),
                        force_limit=2e4, force_rate_limit=1e8)
    tick = loop.step(loop.reset(0.0, Q0, QD0), Q0, QD0, jnp.array([1e4, 0.0]))
    assert tick.fault == Fault.OK and np.all(np.isfinite(tick.tau)) and np.max(np.abs(tick.tau)) > 100


def test_a_huge_finite_angle_is_named_as_implausible_not_as_nan(hri_compiled):
    """Before: q = 1e308 reported "q are NaN or inf" (the finiteness test summed q and overflowed)."""
    reset, step = hri_compiled
    tick = step(reset(0.0, Q0, QD0), np.array([1e308, 0.9]), QD0, np.zeros(2))
    assert tick.fault == Fault.Q_OUTSIDE_LIMITS
    assert "position limits" in Fault(tick.fault).reason
    np.testing.assert_array_equal(tick.tau, np.zeros(2))


def test_a_velocity_above_the_limit_faults(hri_compiled):
    reset, step = hri_compiled
    tick = step(reset(0.0, Q0, QD0), Q0, np.array([0.0, 1e3]), np.zeros(2))
    assert tick.fault == Fault.QDOT_ABOVE_LIMIT


def test_a_nan_state_is_not_reported_as_a_reference_margin(hri, hri_compiled):
    """A corrupted loop state makes the margin NaN too; before, the tick blamed the reference."""
    reset, step = hri_compiled
    x = reset(0.0, Q0, QD0)
    tick = step(np.full_like(x, np.nan), Q0, QD0, np.zeros(2))
    assert tick.fault == Fault.CONTROL_NOT_FINITE
    state = hri.reset(0.0, Q0, QD0)
    broken = state.with_loop(outer=(jnp.full(2, jnp.nan), *state.outer[1:]))
    assert hri.step(broken, Q0, QD0).fault == Fault.CONTROL_NOT_FINITE


def test_a_complex_reading_names_its_argument(hri, hri_compiled):
    """Before: a complex q raised "x = ... is invalid" (the state vector) from the compiled step."""
    reset, step = hri_compiled
    x = reset(0.0, Q0, QD0)
    for field, args in (("q", (Q0 + 1j, QD0)), ("qdot", (Q0, QD0 + 1j))):
        with pytest.raises(ParameterError) as err:
            step(x, *args, np.zeros(2))
        assert err.value.field == field
        with pytest.raises(ParameterError) as err:
            hri.step(hri.reset(0.0, Q0, QD0), *args)
        assert err.value.field == field


def test_every_torque_sent_is_clamped_to_the_torque_limit():
    """The clamped loop sends clip(tau) of the unclamped one, tick by tick, and never more than the limit."""
    arm, ref = pk.TwoLinkArm(), pk.JointReference(pk.paper_tracking_trajectory())
    free = RealtimeLoop(arm, pk.RISE(), ref)
    limit = np.array([20.0, 5.0])
    clamped = RealtimeLoop(arm, pk.RISE(), ref, torque_limit=limit)
    a, b = free.reset(0.0, Q0, QD0), clamped.reset(0.0, Q0, QD0)
    saturated = 0
    for k in range(5):
        q = Q0 + 0.2 * (k + 1)  # a growing error: the law's torque grows past the limit
        ta, tb = free.step(a, q, QD0), clamped.step(b, q, QD0)
        assert ta.fault == tb.fault == Fault.OK
        np.testing.assert_array_equal(np.asarray(tb.tau), np.clip(np.asarray(ta.tau), -limit, limit))
        saturated += int(np.any(np.abs(np.asarray(ta.tau)) > limit))
        a, b = ta.state, tb.state
    assert saturated >= 1


def test_an_arm_file_supplies_the_defaults(tmp_path):
    """Position, velocity and torque limits come from the arm: its range faults, its actuator range clamps."""
    path = tmp_path / "arm.xml"
    path.write_text(two_hinge_xml("-1 1", "-1.5 1.5", joint_extra='actuatorfrcrange="-5 5" actuatorfrclimited="true"'))
    arm = pk.from_mjcf(path, "tool", velocity_limit=[2.0, 2.0])
    loop = RealtimeLoop(arm, pk.PDGravity(kp=100.0, kd=10.0, model=arm), pk.JointReference(pk.Constant([0.0, 0.0])))
    np.testing.assert_array_equal(np.asarray(loop.position_limit), [[-1.0, 1.0], [-1.5, 1.5]])
    np.testing.assert_array_equal(np.asarray(loop.torque_limit), [5.0, 5.0])
    q = np.array([0.5, 0.5])
    state = loop.reset(0.0, q, np.zeros(2))
    tick = loop.step(state, q, np.zeros(2))
    assert tick.fault == Fault.OK and np.max(np.abs(np.asarray(tick.tau))) == 5.0  # kp * 0.5 = 50 N m, clamped
    assert loop.step(state, np.array([1.2, 0.0]), np.zeros(2)).fault == Fault.Q_OUTSIDE_LIMITS
    assert loop.step(state, q, np.array([0.0, 2.5])).fault == Fault.QDOT_ABOVE_LIMIT
    with pytest.raises(ParameterError, match=r"q\[0\] = 1.2 is outside the range of joint 0 \(j1\)"):
        loop.reset(0.0, [1.2, 0.0], np.zeros(2))


def test_the_digital_firmware_path_has_the_same_guard():
    loop = RealtimeLoop(pk.TwoLinkArm(), pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()),
                        digital=pk.DigitalLoop(), torque_limit=[1.0, 1.0])
    state = loop.reset(0.0, Q0, QD0)
    tick = loop.step(state, Q0 + 0.5, QD0)
    assert tick.fault == Fault.OK and np.max(np.abs(np.asarray(tick.tau))) == 1.0
    assert loop.step(state, Q0, QD0, jnp.array([1e6, 0.0])).fault == Fault.FORCE_ABOVE_LIMIT


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"force_limit": 0.0}, "force_limit"), ({"force_rate_limit": -1.0}, "force_rate_limit"),
    ({"velocity_limit": [1.0]}, "velocity_limit"), ({"torque_limit": [1.0, np.nan]}, "torque_limit"),
    ({"position_limit": [[1.0, -1.0], [0.0, 1.0]]}, "position_limit"),
])
def test_bad_limits_are_refused_with_their_name(kwargs, field):
    with pytest.raises(ParameterError) as err:
        RealtimeLoop(pk.TwoLinkArm(), pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()), **kwargs)
    assert err.value.field == field
