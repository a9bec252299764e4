"""simulate(): integration order, recorded channels, failure handling, save/load, determinism.

- With no torque the simulator's RK4 conserves energy to O(dt^4).
- The recorded channels are consistent with the models (x = Psi(q),
  tau = U + tau_f, the plant sees U - f_d), and decimation or loop unrolling
  do not change the trajectory.
- A reference that leaves the workspace raises ReferenceSingularityError, a
  blow-up raises DivergenceError (or warns, or is ignored); both carry the cut,
  finite result and say where and when.
"""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import DT, L1, L2, T_SHORT, ZeroTorque, assert_results_close
from phrikit.errors import ParameterError
from phrikit.simulation import CHANNELS, ClosedLoop

Q0 = [0.0, 1.0]


def energy(robot, q, qdot):
    return np.asarray(jax.vmap(lambda a, b: robot.kinetic_energy(a, b) + robot.potential_energy(a))(q, qdot))


@pytest.fixture(scope="module")
def arinnse_run(robot, tracking_reference):
    return pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=Q0, t_final=T_SHORT)


@pytest.fixture(scope="module")
def flipped_arinnse():
    ctrl = pk.ARINNSE()
    return eqx.tree_at(lambda c: c.ks, ctrl, -ctrl.ks - 2)


# --- integration ---------------------------------------------------------------------


def test_unforced_energy_drift_is_fourth_order(robot):
    """The simulator's RK4 on the plant alone (zero torque, no disturbance).

    Drift of 1/2 qd^T M qd + P over 5 s; at dt = 1e-3 it is ~1e-9 J (rounding
    ~1e-11 J), so halving dt divides it by 2^4 = 16 for RK4 (4 for a
    second-order scheme, 2 for Euler). Two step sizes keep this to two
    compilations; tests/test_robot.py fits the slope over three.
    """
    ref = pk.JointReference(pk.Constant(Q0))
    dts = np.array([2e-3, 1e-3])
    drifts = []
    for dt in dts:
        res = pk.simulate(robot, ZeroTorque(), ref, q0=Q0, qdot0=[1.0, -2.0], t_final=5.0, dt=dt)
        assert res.completed
        E = energy(robot, res.q, res.qdot)
        drifts.append(np.max(np.abs(E - E[0])))
        np.testing.assert_array_equal(res.U, 0.0)
        assert np.max(np.abs(res.qdot)) > 3.0  # it swings
    assert drifts[-1] < 1e-8, f"energy drift {drifts[-1]:.3g} J at dt = 1e-3"
    slope = np.log(drifts[0] / drifts[1]) / np.log(dts[0] / dts[1])
    assert 3.5 <= slope <= 4.5, f"energy drift ~ dt^{slope:.2f} (drifts {drifts})"


def test_joint_disturbance_enters_the_plant_with_spec_sign(robot):
    """docs/model.md eq. (3): M qdd + C qd + G + f_d = tau - tau_f. f_d = -G(q0) holds the unactuated arm at rest."""
    hold = -np.asarray(robot.gravity(jnp.asarray(Q0)))
    ref = pk.JointReference(pk.Constant(Q0))
    rest = pk.simulate(robot, ZeroTorque(), ref, q0=Q0, t_final=1.0,
                       interaction=pk.Interaction(disturbance=pk.Constant(hold)))
    np.testing.assert_allclose(rest.q, np.broadcast_to(Q0, rest.q.shape), atol=1e-12)
    fall = pk.simulate(robot, ZeroTorque(), ref, q0=Q0, t_final=1.0,
                       interaction=pk.Interaction(disturbance=pk.Constant(-hold)))
    assert np.max(np.abs(fall.q - Q0)) > 0.5


def test_rhs_plant_sees_control_output_minus_disturbance(robot, tracking_reference):
    """tau = U + tau_f, tau_f = -J^T F_h: the actuators cancel the interaction torque (docs/model.md sections 1-3)."""
    inter = pk.Interaction(disturbance=pk.Constant([0.4, -0.3]), human_force=pk.Constant([2.0, -1.0]))
    system = ClosedLoop(robot, pk.SMC(), tracking_reference, inter)
    q, qd = jnp.array([0.3, 0.9]), jnp.array([0.2, -0.4])
    dX, s, _ = system.rhs(0.5, system.init(0.5, q, qd))
    tau_f = -np.asarray(robot.jacobian(q)).T @ np.array([2.0, -1.0])
    np.testing.assert_allclose(np.asarray(s.tau), np.asarray(s.U) + tau_f, rtol=1e-14)
    np.testing.assert_array_equal(np.asarray(dX.q), np.asarray(qd))
    expected = np.asarray(robot.forward_dynamics(q, qd, s.U - jnp.array([0.4, -0.3])))
    np.testing.assert_allclose(np.asarray(dX.qdot), expected, rtol=1e-13)


# --- recorded channels ------------------------------------------------------------------


def test_result_grid_shapes_and_info(arinnse_run):
    res = arinnse_run
    n = round(T_SHORT / DT) + 1
    assert res.completed and res.status == "completed"
    np.testing.assert_allclose(res.t, DT * np.arange(n), rtol=1e-15, atol=1e-15)
    for name in CHANNELS:
        arr = getattr(res, name)
        assert arr.shape[0] == n, name
        assert arr.shape[1:] == (() if name in ("W_hat_norm", "beta") else (2,)), name
        assert np.all(np.isfinite(arr)), name
    np.testing.assert_array_equal(res.q[0], Q0)
    np.testing.assert_array_equal(res.qdot[0], [0.0, 0.0])
    np.testing.assert_array_equal(res.error, res.q - res.q_r)
    assert res.info["controller"] == "ARINNSE"
    assert res.info["dt"] == DT and res.info["t_final"] == pytest.approx(T_SHORT)


def test_channels_consistent_with_models(robot):
    """x = Psi(q) and tau = U - J(q)^T F_h at every sample, with a human force acting."""
    x0 = np.array([0.3, 0.3])
    q0 = np.asarray(robot.inverse_kinematics(x0, 1.0)[0])
    adm = pk.CartesianAdmittance(pk.Constant(x0), [1.0, 2.0], [2.0, 24.0], [25.0, 40.0])
    force = pk.ConstantPulse([0.5, -0.4], 0.0, 4.0)
    res = pk.simulate(robot, pk.SMC(), adm, q0=q0, t_final=3.0, interaction=pk.Interaction(human_force=force))
    np.testing.assert_allclose(res.x, np.asarray(jax.vmap(robot.forward_kinematics)(res.q)), atol=1e-15)
    J = np.asarray(jax.vmap(robot.jacobian)(res.q))
    np.testing.assert_allclose(res.tau, res.U - np.einsum("tji,tj->ti", J, res.F_h), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(res.F_h, np.broadcast_to([0.5, -0.4], res.F_h.shape))


def test_decimation_keeps_the_trajectory(robot, tracking_reference, arinnse_run):
    """save_every = 10 records every 10th sample of the same trajectory."""
    dec = pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=Q0, t_final=T_SHORT, save_every=10)
    assert dec.t.size == round(T_SHORT / DT) // 10 + 1
    sub = type(arinnse_run)(**{k: getattr(arinnse_run, k)[::10] for k in ("t", *CHANNELS)})
    assert_results_close(dec, sub, rtol=1e-12)


def test_unroll_does_not_change_results(robot, tracking_reference, arinnse_run):
    res = pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=Q0, t_final=T_SHORT, unroll=2)
    assert_results_close(res, arinnse_run, rtol=1e-12)


def test_one_copy_layout_is_the_same_arithmetic(robot, tracking_reference, monkeypatch):
    """Large closed loops (a 7-joint arm) step their four RK4 stages as one loop: same numbers, bit for bit.

    SMC holds its switching term over a step, the part of the layout most easily got wrong.
    """
    import phrikit.simulation.integrate as integrate

    class SameSMC(pk.SMC):
        """A new pytree type, so the simulator traces (and takes the layout) again instead of reusing a program."""

    run = dict(t_final=0.3, dt=DT, q0=[0.0, 1.0])
    two = pk.simulate(robot, pk.SMC(), tracking_reference, **run)
    monkeypatch.setattr(integrate, "ONE_COPY_EQUATIONS", 0)
    one = pk.simulate(robot, SameSMC(), tracking_reference, **run)
    for name in ("q", "qdot", "U", "tau"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)


def test_determinism_bit_identical(robot, tracking_reference, arinnse_run):
    again = pk.simulate(robot, pk.ARINNSE(), tracking_reference, q0=Q0, t_final=T_SHORT)
    for name in ("t", *CHANNELS):
        np.testing.assert_array_equal(getattr(again, name), getattr(arinnse_run, name), err_msg=name)
    assert again.status == arinnse_run.status and again.message == arinnse_run.message


# --- the reference leaves the workspace ------------------------------------------------


def _outbound(robot):
    """x_d(t) = [0.3 + 0.1 t, 0.3] m: leaves the reach l1 + l2 = 0.546 m at t ~ 1.56 s."""
    x0 = np.array([0.3, 0.3])
    q0 = np.asarray(robot.inverse_kinematics(x0, 1.0)[0])
    # Written as a degree-5 polynomial so it shares its compilation with the
    # minimum-jerk path of tests/test_admittance.py.
    path = pk.Polynomial([[0.3, 0.1, 0.0, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]])
    # No force: x_r = x_d, so the crossing time is known in closed form. IK stops
    # the run where |sin q2| reaches singularity_margin = 1e-2:
    # |x|^2 = l1^2 + l2^2 + 2 l1 l2 cos q2, cos q2 = sqrt(1 - 1e-4).
    r_stop = np.sqrt(L1**2 + L2**2 + 2 * L1 * L2 * np.sqrt(1 - 1e-4))
    t_stop = (np.sqrt(r_stop**2 - 0.3**2) - 0.3) / 0.1
    return pk.CartesianAdmittance(path, 10.0, 10.0, 1.0), q0, t_stop


def test_reference_leaving_workspace_raises(robot):
    adm, q0, t_stop = _outbound(robot)
    with pytest.raises(pk.ReferenceSingularityError) as info:
        pk.simulate(robot, pk.SMC(), adm, q0=q0, t_final=3.0)
    err = info.value
    msg = str(err)
    m = re.search(r"between t = (\S+) s and t = (\S+) s", msg)
    assert m, msg
    t_a, t_b = float(m.group(1)), float(m.group(2))
    assert t_a <= t_stop <= t_b + DT, f"stopped at [{t_a}, {t_b}] s, the reference leaves at {t_stop:.4f} s"
    assert re.search(r"x_r = \[[-\d.e, ]+\] m", msg) and re.search(r"q_r = \[[-\d.e, ]+\] rad", msg)
    assert re.search(r"arm at q = \[[-\d.e, ]+\] rad", msg)
    res = err.result
    assert res is not None and res.status == "singular_reference"
    assert res.t[-1] < t_stop and res.t[-1] <= err.time
    assert err.time == pytest.approx(t_a, abs=1e-9) and res.t[-1] <= t_a + 1e-12
    for name in ("t", *CHANNELS):
        assert np.all(np.isfinite(getattr(res, name))), name
        assert getattr(res, name).shape[0] == res.t.shape[0]
    assert np.all(np.linalg.norm(res.x_r, axis=1) < L1 + L2)
    assert isinstance(err, pk.SimulationError) and isinstance(err, pk.PhrikitError)


def test_reference_leaving_workspace_warn_returns_cut_result(robot):
    adm, q0, t_stop = _outbound(robot)
    with pytest.warns(pk.SimulationWarning, match="reachable workspace"):
        res = pk.simulate(robot, pk.SMC(), adm, q0=q0, t_final=3.0, on_failure="warn")
    assert res.status == "singular_reference" and not res.completed
    assert res.t[-1] < t_stop


def test_unreachable_reference_at_start_raises_before_running(robot):
    adm = pk.CartesianAdmittance(pk.Constant([0.6, 0.0]), 10.0, 10.0, 1.0)
    with pytest.raises(pk.ReferenceSingularityError, match=r"t0 = 0\.0 s .*q0 = \[0\.1, 0\.5\]") as info:
        pk.simulate(robot, pk.SMC(), adm, q0=[0.1, 0.5], t_final=1.0)
    assert info.value.time == 0.0 and info.value.result is None


# --- divergence ---------------------------------------------------------------------------

DIVERGED = re.compile(
    r"state '(?P<leaf>[\w.\[\]']+)' became non-finite between t = (?P<ta>\S+) s and t = (?P<tb>\S+) s; "
    r"last finite state q = \[.+\] rad, qdot = \[.+\] rad/s"
)


def _check_cut(res, t_final):
    assert res.status == "diverged" and not res.completed
    assert res.t[-1] < t_final
    for name in ("t", *CHANNELS):
        arr = getattr(res, name)
        assert arr.shape[0] == res.t.shape[0], name
        assert np.all(np.isfinite(arr)), name


def test_divergence_raises_with_cut_result(robot, tracking_reference, flipped_arinnse):
    with pytest.raises(pk.DivergenceError) as info:
        pk.simulate(robot, flipped_arinnse, tracking_reference, q0=Q0, t_final=T_SHORT)
    err = info.value
    m = DIVERGED.search(str(err))
    assert m, str(err)
    assert m.group("leaf") in {"q", "qdot"} or m.group("leaf").startswith("controller")
    t_a, t_b = float(m.group("ta")), float(m.group("tb"))
    assert t_b - t_a == pytest.approx(DT)
    _check_cut(err.result, T_SHORT)
    assert err.time == pytest.approx(t_a, abs=1e-9) and err.result.t[-1] <= t_a + 1e-12
    assert err.result.message == str(err)


def test_divergence_warn_and_ignore(robot, tracking_reference, flipped_arinnse):
    with pytest.warns(pk.SimulationWarning, match="non-finite"):
        warned = pk.simulate(robot, flipped_arinnse, tracking_reference, q0=Q0, t_final=T_SHORT, on_failure="warn")
    _check_cut(warned, T_SHORT)
    ignored = pk.simulate(robot, flipped_arinnse, tracking_reference, q0=Q0, t_final=T_SHORT, on_failure="ignore")
    _check_cut(ignored, T_SHORT)
    for name in ("t", *CHANNELS):
        np.testing.assert_array_equal(getattr(warned, name), getattr(ignored, name))


def test_stiff_gain_with_large_step_diverges(robot, tracking_reference):
    """kd / M ~ 5e4 1/s with dt = 1e-2: far outside RK4's stability region."""
    with pytest.raises(pk.DivergenceError) as info:
        pk.simulate(robot, pk.PDGravity(kp=1e6, kd=1e4), tracking_reference, q0=Q0, t_final=T_SHORT, dt=1e-2)
    _check_cut(info.value.result, T_SHORT)
    assert DIVERGED.search(str(info.value))


# --- save and load ------------------------------------------------------------------------


def _assert_same_result(a, b):
    for name in ("t", *CHANNELS):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.status == b.status and a.message == b.message and a.info == b.info


def test_save_load_round_trip(tmp_path, arinnse_run):
    path = arinnse_run.save(tmp_path / "run.npz")
    assert path.exists()
    _assert_same_result(pk.SimulationResult.load(path), arinnse_run)


def test_save_load_round_trip_of_a_cut_result(tmp_path, robot, tracking_reference, flipped_arinnse):
    cut = pk.simulate(robot, flipped_arinnse, tracking_reference, q0=Q0, t_final=T_SHORT, on_failure="ignore")
    path = cut.save(tmp_path / "cut")  # numpy appends .npz
    assert path.name == "cut.npz" and path.exists()
    loaded = pk.SimulationResult.load(path)
    _assert_same_result(loaded, cut)
    assert loaded.status == "diverged" and not loaded.completed


def test_load_missing_file_raises(tmp_path):
    with pytest.raises(ParameterError, match=r"^path = "):
        pk.SimulationResult.load(tmp_path / "nope.npz")


@pytest.mark.parametrize(("n_saved", "save_every"), [(20000, 1), (1000, 20), (125, 8), (97, 1), (30, 1000)])
def test_block_samples_divides_the_record(n_saved, save_every):
    from phrikit.simulation.harness import block_samples

    block = block_samples(n_saved, save_every)
    assert n_saved % block == 0
    assert block * save_every <= max(256, save_every)


def test_a_finer_step_with_the_same_samples_reuses_the_compiled_program(robot, tracking_reference):
    """dt and save_every are traced: dt/2 with save_every=2 runs the dt program, not a new one."""
    import importlib

    sim_module = importlib.import_module("phrikit.simulation.entry")

    core = sim_module._single_arrays
    kw = dict(q0=Q0, t_final=0.2)
    coarse = pk.simulate(robot, pk.RISE(), tracking_reference, dt=1e-3, **kw)
    n_programs = core._cache_size()
    fine = pk.simulate(robot, pk.RISE(), tracking_reference, dt=5e-4, save_every=2, **kw)
    assert core._cache_size() == n_programs
    np.testing.assert_array_equal(fine.t, coarse.t)
    # A different step, not a copy, on the same sample grid (RISE's sign term keeps the gap above dt^4).
    assert 0 < np.max(np.abs(fine.q - coarse.q)) < 1e-4


class _PythonFloatSine(pk.trajectories.Signal):
    """A user's signal whose parameter is a plain Python float: a pytree leaf that is not an array."""

    gain: float

    @property
    def dim(self) -> int:
        return 2

    def value(self, t):
        return self.derivatives(t)[0]

    def derivatives(self, t):
        s, c = jnp.sin(t), jnp.cos(t)
        g = self.gain
        return g * jnp.stack([s, c]), g * jnp.stack([c, -s]), -g * jnp.stack([s, c])


def test_a_module_with_non_array_leaves_is_simulated_like_an_all_array_one(robot):
    """Such a system takes equinox.filter_jit (its float held static), phrikit's own take jax.jit: same run."""
    import importlib

    sim_module = importlib.import_module("phrikit.simulation.entry")
    as_float = pk.JointReference(_PythonFloatSine(1.0))
    as_array = pk.JointReference(_PythonFloatSine(jnp.asarray(1.0)))
    assert any(isinstance(x, float) for x in jax.tree.leaves(as_float))
    n_filtered = sim_module._single_filtered._cached._cache_size()
    n_arrays = sim_module._single_arrays._cache_size()
    a = pk.simulate(robot, pk.RISE(), as_float, q0=Q0, t_final=0.5)
    assert sim_module._single_filtered._cached._cache_size() == n_filtered + 1
    b = pk.simulate(robot, pk.RISE(), as_array, q0=Q0, t_final=0.5)
    assert sim_module._single_arrays._cache_size() == n_arrays + 1
    np.testing.assert_allclose(a.q, b.q, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(a.U, b.U, rtol=1e-12, atol=1e-12)
