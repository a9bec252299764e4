"""Joint limits and starts that cannot run: refused before, or stopped like a divergence during, every run.

A real arm stops with a reflex when a joint leaves its range (the Franka's
joint-limit reflex); the JAX plant has no limit forces, so without a check
it lets the arm pass through. Also here: a safety-layer box that excludes
the start, and a digital delay longer than the run.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import two_hinge_xml
from phrikit.errors import JointLimitError, ParameterError
from phrikit.safety import SafetyLayer

T_FINAL = 0.5
#: A PD pulling joint 1 towards 3.5 rad, past its range of +-2.9 rad.
TARGET = [3.5, 0.0]


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "arm.xml"
    path.write_text(two_hinge_xml("-2.9 2.9", "-2.9 2.9"))
    return pk.from_mjcf(path, "tool")


def _loop(arm):
    return pk.PDGravity(kp=50.0, kd=10.0, model=arm), pk.JointReference(pk.Constant(TARGET))


def test_a_file_in_degrees_refuses_a_start_outside_its_ranges_with_a_hint(tmp_path):
    """MuJoCo reads range="-2.9 2.9" as degrees without <compiler angle="radian"/>: +-0.0506 rad."""
    path = tmp_path / "deg.xml"
    path.write_text(two_hinge_xml("-2.9 2.9", "-2.9 2.9", radian=False))
    arm = pk.from_mjcf(path, "tool")
    np.testing.assert_allclose(np.asarray(arm.position_limit)[0], np.radians([-2.9, 2.9]))
    with pytest.raises(ParameterError) as err:
        pk.simulate(arm, *_loop(arm), q0=[1.0, 0.5], t_final=T_FINAL)
    assert err.value.field == "q0"
    assert "q0[0] = 1 is outside the range of joint 0 (j1)" in str(err.value)
    assert 'angle="radian"' in str(err.value) and "[-2.9, 2.9] in the file" in str(err.value)


def test_a_run_that_leaves_the_range_stops_at_the_step_it_leaves(arm):
    """The stop is exact: the same run without limits first records q outside the range one step later."""
    with pytest.raises(JointLimitError) as err:
        pk.simulate(arm, *_loop(arm), q0=[2.0, 0.0], t_final=T_FINAL)
    result = err.value.result
    assert result.status == "joint_limit" and "joint 0 (j1)" in result.message
    assert np.all(np.abs(result.q) <= 2.9)
    free = eqx.tree_at(lambda a: a.position_limit, arm, jnp.array([[-np.inf, np.inf]] * 2))
    through = pk.simulate(free, *_loop(free), q0=[2.0, 0.0], t_final=T_FINAL)
    first_out = int(np.argmax(np.abs(through.q[:, 0]) > 2.9))
    assert first_out > 0 and through.q[first_out - 1, 0] <= 2.9
    np.testing.assert_allclose(err.value.time, through.t[first_out - 1], atol=1e-12)
    np.testing.assert_array_equal(result.q, through.q[:first_out])


def test_a_batch_stops_only_the_run_that_leaves(arm):
    controller, out = _loop(arm)
    stay = pk.JointReference(pk.Constant([-2.0, 0.0]))
    batch = pk.simulate_batch(arm, controller, [out, stay], q0=[[2.0, 0.0], [-2.0, 0.0]], t_final=T_FINAL)
    assert list(batch.status) == ["joint_limit", "completed"]
    assert "joint 0 (j1)" in batch.messages[0]
    with pytest.raises(ParameterError, match=r"1 of 2 runs outside.*q0\[1\]\[1\] = 3"):
        pk.simulate_batch(arm, *_loop(arm), q0=[[2.0, 0.0], [0.0, 3.0]], t_final=T_FINAL)


def test_the_digital_loop_stops_at_the_limit_too(arm):
    result = pk.simulate(arm, *_loop(arm), q0=[2.0, 0.0], t_final=T_FINAL, digital=pk.DigitalLoop(),
                         on_failure="ignore")
    assert result.status == "joint_limit"
    assert np.all(np.abs(result.q) <= 2.9) and result.t[-1] < T_FINAL


def test_a_safety_box_that_excludes_the_start_is_refused():
    """hri_operator with this box ran silently and broke ISO/TS 15066 in the layer's recovery."""
    arm = pk.TwoLinkArm()
    box = SafetyLayer(box_lower=[0.30, 0.45], box_upper=[0.40, 0.55])
    reference = pk.CartesianAdmittance(pk.paper_hri_path(), Md=10, Cd=10, Gd=1, shapers=[box])
    with pytest.raises(ParameterError) as err:
        pk.simulate(arm, pk.RISE(), reference, q0=[0.5, 0.9], t_final=T_FINAL)
    assert err.value.field.startswith("safety.box_") and "contains the reference's start" in str(err.value)
    with pytest.raises(ParameterError) as err:
        pk.RealtimeLoop(arm, pk.RISE(), reference).reset(0.0, [0.5, 0.9], [0.0, 0.0])
    assert err.value.field.startswith("safety.box_")
    x0 = np.asarray(pk.paper_hri_path().value(0.0))
    inside = SafetyLayer(box_lower=x0 - 0.01, box_upper=x0 + 0.01)
    pk.CartesianAdmittance(pk.paper_hri_path(), Md=10, Cd=10, Gd=1, shapers=[inside]).check_start(0.0, None, arm)


def test_a_delay_longer_than_the_run_is_refused():
    """Before: the run completed and its tables reported E2a[U] of a command that never reached the arm."""
    loop = pk.DigitalLoop(actuation_delay=100_000)
    with pytest.raises(ParameterError) as err:
        pk.simulate(pk.TwoLinkArm(), pk.RISE(), pk.JointReference(pk.paper_tracking_trajectory()),
                    q0=[0.0, 1.0], t_final=1.0, digital=loop)
    assert err.value.field == "digital.actuation_delay" and "1000" in str(err.value)
