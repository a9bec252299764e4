"""A simulated operator on the MuJoCo plant: its hand integrated beside MuJoCo's steps, its force sensed.

The arm is a carriage on a rail (one slide joint, an MJCF file read by both
plants), pulled 3 cm along the rail and 2 cm across it by the impedance hand
of docs/model.md section 11 with its default, stiff grasp. The JAX digital
plant integrates the coupled state by RK4 (order 4); the MuJoCo plant steps
the arm in C and applies the grasp force by Heun's scheme (order 2), so their
difference falls four times per halving of the MuJoCo step.
"""

from __future__ import annotations

import numpy as np
import pytest

import phrikit as pk
from phrikit.digital import DigitalLoop, MujocoPlant

RAIL = """<mujoco model="rail">
  <option gravity="0 0 -9.8"/>
  <worldbody>
    <body name="carriage">
      <joint name="slide" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="2.0" diaginertia="0.01 0.01 0.01"/>
      <site name="tcp" pos="0 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""
PERIOD = 1e-3


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = tmp_path_factory.mktemp("mjcf") / "rail.xml"
    path.write_text(RAIL)
    arm = pk.robots.from_mjcf(path)
    q0 = np.zeros(1)
    x0 = np.asarray(arm.forward_kinematics(q0))
    pull = pk.Interaction(operator=pk.ImpedanceOperator(pk.Constant(x0 + np.array([0.03, 0.0, 0.02]))))
    args = (arm, pk.PDGravity(kp=100.0, kd=10.0, model=arm), pk.JointReference(pk.Constant(q0)))
    kw = dict(q0=q0, t_final=0.5, interaction=pull, digital=DigitalLoop(period=PERIOD))
    jax_run = pk.simulate(*args, dt=PERIOD, **kw)
    mujoco = {n: pk.simulate(*args, dt=PERIOD / n, **kw, plant=MujocoPlant(path)) for n in (1, 2)}
    return x0, jax_run, mujoco


def test_the_coupled_run_approaches_the_jax_plant_at_second_order_in_dt(runs):
    _, jax_run, mujoco = runs
    assert jax_run.completed and all(r.completed for r in mujoco.values())
    errors = [np.max(np.abs(mujoco[n].x - jax_run.x)) for n in (1, 2)]
    assert 3.2 < errors[0] / errors[1] < 5.5, errors


def test_a_free_space_operator_run_agrees_with_the_jax_plant(runs):
    """At dt = the 1 ms period: the carriage's motion within 2 % of the pull's, the force within 0.1 %."""
    x0, jax_run, mujoco = runs
    run = mujoco[1]
    moved = np.max(np.abs(jax_run.x - x0))
    peak = np.max(np.abs(jax_run.F_h))
    assert moved > 1e-4 and peak > 5.0  # the pull is felt
    assert np.max(np.abs(run.x - jax_run.x)) < 0.02 * moved
    assert np.max(np.abs(run.F_h - jax_run.F_h)) < 1e-3 * peak
    # What the controller saw is the coupled state's force, sampled (no sensor noise or filter here).
    np.testing.assert_array_equal(run.signals["F_meas"], run.F_h)
