"""SMC's switching term is held over each RK4 step (a sample-and-hold at rate 1/dt).

Re-evaluated at every RK4 stage, ``sign(s)`` flips between the stages of a
step once ``|s|`` is within about ``beta dt / m`` of the surface, the stage
weights cancel the alternating signs and ``s`` freezes off the surface: it
then never changes sign, which no solution of ``M sdot = -beta sign(s)``
does. Held, ``s`` crosses the surface and chatters in a band ``O(dt)``.
Runs start on the sliding surface (``q0 = q_d(0)``, ``qdot0 = qdot_d(0)``)
so a short horizon shows it; both step sizes record 2000 samples, so they
share one compiled program.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import phrikit as pk
from phrikit.simulation import ClosedLoop
from phrikit.simulation.integrate import rk4_step

LAM = 5.0  # 1/s, the paper's lambda_smc
Q0, QDOT0 = [0.0, 1.0], [1.0, 0.0]  # q_d(0) and qdot_d(0) of q_d = [sin t, cos t]: s(0) = 0


def surface(res):
    return (res.qdot - res.qdot_r) + LAM * (res.q - res.q_r)


@pytest.fixture(scope="module")
def runs(robot, tracking_reference):
    """SMC from the sliding surface at dt and dt / 2, 2000 samples each."""
    return {
        dt: pk.simulate(robot, pk.SMC(), tracking_reference, q0=Q0, qdot0=QDOT0, t_final=2000 * dt, dt=dt)
        for dt in (1e-3, 5e-4)
    }


@pytest.mark.parametrize("dt", [1e-3, 5e-4])
def test_smc_surface_variable_changes_sign(runs, dt):
    """On the surface, s crosses zero in both joints (at every step: a period-2 chatter)."""
    res = runs[dt]
    s = surface(res)[res.t >= 0.25 * res.t[-1]]
    changes = np.sum(np.diff(np.sign(s), axis=0) != 0, axis=0)
    assert np.all(changes >= 0.5 * len(s)), changes


def test_smc_chatter_band_shrinks_with_dt(runs):
    """max |s| after the start is O(dt): halving dt halves the band (to 25 %), in both joints."""
    band = {dt: np.max(np.abs(surface(r)[r.t >= 0.25 * r.t[-1]]), axis=0) for dt, r in runs.items()}
    ratio = band[1e-3] / band[5e-4]
    assert np.all((ratio > 1.5) & (ratio < 2.5)), (band, ratio)
    # And the band is the one the held sign predicts: |ds| per step ~ beta dt |M^-1 sign|, ~10 dt rad/s here.
    assert np.all(band[1e-3] < 20 * 1e-3), band


def test_rk4_step_holds_the_stage_one_switching(robot, tracking_reference):
    """One RK4 step of SMC equals the step of the same law with the switching frozen at its stage-1 value.

    The state sits just off the surface, so the sign flips within the step if re-evaluated.
    """
    system = ClosedLoop(robot, pk.SMC(), tracking_reference, pk.Interaction())
    t, dt = 0.3, 1e-3
    q_d, qdot_d, _ = tracking_reference.trajectory.derivatives(t)
    X = system.init(t, q_d, qdot_d - 1e-4)  # s = -1e-4 rad/s in both joints
    x, unravel = ravel_pytree(X)
    x_held, sample, _ = rk4_step(system, unravel, t, x, dt)
    now = np.sign(np.asarray(sample.qdot - sample.qdot_r + LAM * (sample.q - sample.q_r)))
    assert np.all(now == -1)

    smooth = pk.SMC(beta=0.0)  # the law's continuous part

    class Frozen(pk.SMC):
        """SMC with ``sign(s)`` replaced by the constant ``now``."""

        def __call__(self, t, state, measurement, reference, switching=None):
            U, d, info = smooth(t, state, measurement, reference)
            return U - self.beta * jnp.asarray(now), d, info

    frozen = ClosedLoop(robot, Frozen(), tracking_reference, pk.Interaction())
    x_frozen, _, _ = rk4_step(frozen, unravel, t, x, dt)
    np.testing.assert_array_equal(np.asarray(x_held), np.asarray(x_frozen))
    # The test means something: at the stage-2 state the sign has flipped in some joint.
    k1 = ravel_pytree(system.rhs(t, X)[0])[0]
    _, mid, _ = system.rhs(t + dt / 2, unravel(x + (dt / 2) * k1))
    assert np.any(np.sign(np.asarray(mid.qdot - mid.qdot_r + LAM * (mid.q - mid.q_r))) != now)


def test_rhs_uses_a_held_switching_value(robot, tracking_reference):
    """ClosedLoop.rhs(t, X, switching=h) applies U's switching term from h: U(+1) - U(-1) = -2 beta."""
    system = ClosedLoop(robot, pk.SMC(beta=1.5), tracking_reference, pk.Interaction())
    X = system.init(0.4, jnp.array([0.3, 0.8]), jnp.array([0.1, -0.2]))
    _, up, _ = system.rhs(0.4, X, jnp.ones(2))
    _, down, _ = system.rhs(0.4, X, -jnp.ones(2))
    np.testing.assert_allclose(np.asarray(up.U - down.U), [-3.0, -3.0], rtol=1e-12)


def test_rise_and_arinnse_hold_nothing(robot, tracking_reference):
    """Their sign enters only through an integral (U is continuous): nothing is held."""
    from phrikit.controllers import Measurement
    from phrikit.interaction import Reference

    meas = Measurement(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))
    ref = Reference(*(jnp.zeros(2) for _ in range(6)))
    for ctrl in (pk.RISE(), pk.ARINNSE(), pk.PDGravity()):
        assert ctrl.switching(0.0, ctrl.init(0.0, meas, ref), meas, ref) is None
