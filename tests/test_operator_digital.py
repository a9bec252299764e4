"""A simulated operator on the digital loop: the hand's state integrated with the plant, its force sensed.

The composition issue #21 asks for: a person (the impedance hand of
docs/model.md section 11) pulling on the arm that runs the controller as a
sampled loop. Checked against the continuous loop, which it must approach at
first order in the period (a zero-order hold), and through the force sensor.
"""

import numpy as np
import pytest

import phrikit as pk
from phrikit.digital import DigitalLoop, ForceSensor

Q0 = np.array([0.5, 0.9])
#: Periods with the same number of samples over their runs, so one compiled program serves both.
PERIODS = ((2e-3, 1.0), (1e-3, 0.5))


@pytest.fixture(scope="module")
def setup():
    arm = pk.TwoLinkArm()
    x0 = np.asarray(arm.forward_kinematics(Q0))
    interaction = pk.Interaction(operator=pk.ImpedanceOperator(pk.Constant(x0 + np.array([0.02, 0.0]))))
    reference = pk.CartesianAdmittance(pk.Constant(x0), Md=10, Cd=10, Gd=1)
    return arm, pk.RISE(), reference, interaction


@pytest.fixture(scope="module")
def continuous(setup):
    arm, controller, reference, interaction = setup
    return pk.simulate(arm, controller, reference, q0=Q0, t_final=0.5, dt=1e-4, interaction=interaction,
                       save_every=10)


def _digital(setup, period, t_final, **loop):
    arm, controller, reference, interaction = setup
    return pk.simulate(arm, controller, reference, q0=Q0, t_final=t_final, dt=period, interaction=interaction,
                       digital=DigitalLoop(period=period, **loop), key=0)


def test_the_sampled_loop_with_an_operator_converges_to_the_continuous_one_at_first_order(setup, continuous):
    errors = []
    for period, t_final in PERIODS:
        run = _digital(setup, period, t_final)
        assert run.completed
        # The pull is felt: the hand pulls the reference 2 cm toward its intent.
        assert np.max(np.abs(run.F_h)) > 1.0 and np.max(run.x_r[:, 0] - run.x_r[0, 0]) > 1e-4
        t = run.t <= 0.5
        on_grid = np.searchsorted(continuous.t, run.t[t])
        np.testing.assert_allclose(continuous.t[on_grid], run.t[t], atol=1e-12)
        errors.append(np.max(np.abs(run.x_r[t] - continuous.x_r[on_grid])))
    ratio = errors[0] / errors[1]
    assert errors[1] < 1e-3 and 1.6 < ratio < 2.5, (errors, ratio)


def test_the_force_sensor_samples_the_coupled_force(setup):
    """A sensor with a bias and no noise reads the hand's force plus the bias, period by period."""
    bias = np.array([0.3, -0.2])
    run = _digital(setup, 1e-3, 0.5, force_sensor=ForceSensor(noise_std=0.0, bias=bias))
    np.testing.assert_allclose(run.signals["F_meas"], run.F_h + bias, rtol=0, atol=1e-12)


def test_a_batch_of_operator_runs_equals_its_runs_one_by_one(setup):
    arm, controller, reference, interaction = setup
    q0 = np.stack([Q0, Q0 + np.array([0.01, -0.01])])
    loop = DigitalLoop(period=1e-3)
    batch = pk.simulate_batch(arm, controller, reference, q0=q0, t_final=0.5, dt=1e-3, interaction=interaction,
                              digital=loop, save_every=1)
    for i in range(2):
        one = pk.simulate(arm, controller, reference, q0=q0[i], t_final=0.5, dt=1e-3, interaction=interaction,
                          digital=loop)
        # vmap reorders a few float operations: agreement to rounding, amplified by the stiff grasp.
        np.testing.assert_allclose(batch.series["F_h"][i], one.F_h, rtol=1e-9, atol=1e-10)
