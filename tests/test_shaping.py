"""The reference-shaping chain of CartesianAdmittance (phrikit.interaction.shaping).

A shaper acts on the reference acceleration only, so with a shaper that adds a
known constant acceleration the reference must follow the closed form of the
admittance driven by that extra term, and what shapers record must reach the
result, its file and a batch's runs.
"""

from __future__ import annotations

import re

import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from phrikit.errors import ParameterError
from phrikit.interaction import ReferenceShaper
from test_admittance import CD_DIAG, GD_DIAG, MD_DIAG, RK4_TOL, X_HOME, diag_step_response

T = 1.0
PUSH = np.array([0.5, -0.4])  # m/s^2 added to xddot_r: the same response as a force Md * PUSH


class ConstantPush(ReferenceShaper):
    """Adds ``a`` to the reference acceleration and records a counter of its own (state ``s' = 1``)."""

    a: jnp.ndarray

    def init(self, t0, robot, admittance):
        return jnp.zeros(())

    def __call__(self, ctx, state, xddot_r):
        return xddot_r + self.a, jnp.ones(()), {"clock": state, "x_r_seen": ctx.x_r}


@pytest.fixture(scope="module")
def q_home(robot):
    return np.asarray(robot.inverse_kinematics(X_HOME, 1.0)[0])


@pytest.fixture(scope="module")
def pushed(robot, q_home):
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME), MD_DIAG, CD_DIAG, GD_DIAG, shapers=[ConstantPush(PUSH)])
    return pk.simulate(robot, pk.SMC(boundary_layer=0.05), adm, q0=q_home, t_final=T)


def test_shaper_acceleration_enters_the_admittance_as_a_force(pushed):
    z, _, _ = diag_step_response(pushed.t, F=MD_DIAG * PUSH)
    err = np.max(np.abs(pushed.x_r - pushed.x_d - z))
    assert err < RK4_TOL, f"x_r deviates from the closed form by {err:.3g} m"


def test_shaper_state_and_signals_are_recorded(pushed, tmp_path):
    np.testing.assert_allclose(pushed.outer["clock"], pushed.t, atol=1e-12)
    np.testing.assert_allclose(pushed.outer["x_r_seen"], pushed.x_r, atol=1e-12)
    back = pk.SimulationResult.load(pushed.save(tmp_path / "run.npz"))
    assert set(back.outer) == {"clock", "x_r_seen"}
    np.testing.assert_array_equal(back.outer["clock"], pushed.outer["clock"])


def test_batch_runs_keep_the_signals(robot, q_home):
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME), MD_DIAG, CD_DIAG, GD_DIAG, shapers=[ConstantPush(PUSH)])
    batch = pk.simulate_batch(robot, pk.SMC(boundary_layer=0.05), adm, q0=np.stack([q_home] * 2), t_final=0.1)
    run = batch.run(1)
    np.testing.assert_allclose(run.outer["clock"], run.t, atol=1e-12)


def test_without_shapers_nothing_is_recorded(robot, q_home):
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME), MD_DIAG, CD_DIAG, GD_DIAG)
    assert adm.shapers == ()
    res = pk.simulate(robot, pk.SMC(boundary_layer=0.05), adm, q0=q_home, t_final=0.1)
    assert res.outer == {}


@pytest.mark.parametrize(("shapers", "field"), [(ConstantPush(PUSH), "shapers"), ([1.0], "shapers[0]")])
def test_bad_shapers_are_refused(shapers, field):
    with pytest.raises(ParameterError, match="^" + re.escape(field) + " "):
        pk.CartesianAdmittance(pk.Constant(X_HOME), MD_DIAG, CD_DIAG, GD_DIAG, shapers=shapers)
