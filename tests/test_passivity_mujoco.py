"""The passivity layers (phrikit.interaction.passivity) on the MuJoCo plant: the tank and the observer on a
gantry's MJCF file stepped by MuJoCo, against the JAX plant of the same arm.

The arm is a Cartesian gantry (three slide joints x, y, z carrying 3, 2 and 1 kg; the task is the joint
vector), written here twice: as an MJCF file for the MuJoCo plant and as a JAX ``Robot`` with its closed-form
dynamics ``M = diag(6, 3, 1) kg``, ``G = [0, 0, 9.8] N`` for the JAX plant (a JAX model of the file read by
``from_mjcf`` costs over a minute to compile on this machine). A 1 kg admittance (5 N s/m) with the tank and
the observer after it is held by an impedance hand (1,000 N/m) whose intent is 2.2 cm off the start; the
measured port's active part empties the tank within the 0.5 s, so its gain and damping switch
(docs/passivity.md (T1)-(T6)). The MuJoCo plant applies the grasp force by Heun's scheme (order 2), the JAX
plant integrates it by RK4: at dt = the 1 ms period their difference measured (2026-12-22) 0.33 mm of the
6.0 cm motion, 0.43 N of the 37 N force, 0.026 J of the tank's 0.94 J range and 0.014 J of the observer's
0.91 J (and fell 4.7x in x at dt = 0.5 ms); the tolerances below are about twice those.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from phrikit.digital import DigitalLoop, MujocoPlant
from phrikit.interaction.passivity import EnergyTank, PassivityObserver
from phrikit.robots.base import Robot

MASSES = (3.0, 2.0, 1.0)  # kg: the x, y and z carriages
GRAVITY = 9.8  # m/s^2
GANTRY = f"""<mujoco model="gantry">
  <option gravity="0 0 -{GRAVITY}"/>
  <worldbody>
    <body name="x">
      <joint name="x" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="{MASSES[0]}" diaginertia="0.01 0.01 0.01"/>
      <body name="y">
        <joint name="y" type="slide" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="{MASSES[1]}" diaginertia="0.01 0.01 0.01"/>
        <body name="z">
          <joint name="z" type="slide" axis="0 0 1"/>
          <inertial pos="0 0 0" mass="{MASSES[2]}" diaginertia="0.01 0.01 0.01"/>
          <site name="tcp" pos="0 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
T0 = 0.02  # J: the tank's initial level
TANK = EnergyTank(initial=T0, lower=T0 / 10, band=T0 / 10, upper=10 * T0, max_damping=1000.0)


class Gantry(Robot):
    """The MJCF file's arm in closed form: each carriage carries those after it; gravity acts on z."""

    @property
    def n_joints(self):
        return 3

    @property
    def task_dim(self):
        return 3

    def _mass(self):
        a, b, c = MASSES
        return jnp.array([a + b + c, b + c, c])

    def mass_matrix(self, q):
        return jnp.diag(self._mass())

    def coriolis_matrix(self, q, qdot):
        return jnp.zeros((3, 3))

    def gravity(self, q):
        return jnp.array([0.0, 0.0, MASSES[2] * GRAVITY])

    def potential_energy(self, q):
        return MASSES[2] * GRAVITY * q[2]

    def forward_dynamics(self, q, qdot, tau):
        return (tau - self.gravity(q)) / self._mass()

    def forward_kinematics(self, q):
        return q

    def jacobian(self, q):
        return jnp.eye(3)

    def jacobian_dot(self, q, qdot):
        return jnp.zeros((3, 3))

    def solve_jacobian(self, q, rhs):
        return rhs

    def inverse_kinematics(self, x, branch):
        return x, jnp.ones(())

    def branch_of(self, q):
        return jnp.ones(())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    path = tmp_path_factory.mktemp("mjcf") / "gantry.xml"
    path.write_text(GANTRY)
    arm = Gantry()
    ref = pk.CartesianAdmittance(
        pk.Constant(np.zeros(3)), 1.0, 5.0, 0.0, shapers=[TANK, PassivityObserver(max_damping=1000.0)]
    )
    hand = pk.Interaction(operator=pk.ImpedanceOperator(pk.Constant([0.02, 0.01, 0.0]), stiffness=1000.0))
    kw = dict(q0=np.zeros(3), t_final=0.5, dt=1e-3, interaction=hand, digital=DigitalLoop(period=1e-3))
    args = (arm, pk.PDGravity(kp=400.0, kd=40.0, model=arm), ref)
    return pk.simulate(*args, **kw), pk.simulate(*args, **kw, plant=MujocoPlant(path))


def test_the_tank_balances_and_switches_on_the_mujoco_plant(runs):
    _, mujoco = runs
    assert mujoco.completed and mujoco.info["plant"]["kind"] == "mujoco"
    o = mujoco.outer
    assert o["tank_filled"][-1] > 10 * T0 and o["tank_drained"][-1] > 10 * T0  # both flows far from rounding
    np.testing.assert_allclose(o["tank_level"] + o["tank_drained"] - o["tank_filled"], T0, rtol=1e-9)
    # The tank emptied: its gain faded to 0 and its damping engaged, (T1) and (T3).
    assert np.min(o["tank_gain"]) == 0.0 and np.max(o["tank_damping"]) == pytest.approx(float(TANK.max_damping))
    assert np.max(o["observer_damping"]) > 0.0  # the observer acted too


def test_the_layers_on_the_mujoco_plant_agree_with_the_jax_plant(runs):
    jax_run, mujoco = runs
    assert jax_run.completed and len(jax_run.t) == len(mujoco.t)
    moved, peak = np.max(np.abs(jax_run.x)), np.max(np.abs(jax_run.F_h))
    assert moved > 0.01 and peak > 10.0
    assert np.max(np.abs(mujoco.x - jax_run.x)) < 0.01 * moved
    assert np.max(np.abs(mujoco.F_h - jax_run.F_h)) < 0.025 * peak
    for name, tol in (("tank_level", 0.05), ("observer_energy", 0.03), ("observer_port_energy", 0.03)):
        a, b = jax_run.outer[name], mujoco.outer[name]
        assert np.max(np.abs(a - b)) < tol * np.ptp(a), name
