"""Cooperation modes and the emergency stop (docs/model.md section 13): exact hysteresis, continuity, the laws.

One simulated run visits every mode and the stop: its recorded ``mode`` and
``estop`` must equal, sample for sample, the takeover policy replayed in plain
Python on the recorded ``|F_h|`` (so each switch is at the first sample at or
after its threshold crossing, neither before nor after). The reference
position and velocity stay continuous at every switch, and each mode's law
agrees with its closed form where it runs alone.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from conftest import assert_clean_failure, invoke
from phrikit.errors import ParameterError
from phrikit.experiments import load_experiment, shipped_experiments
from phrikit.experiments.figure_plan import figure_plan
from phrikit.experiments.runner import build
from phrikit.interaction.forces import HalfSinePulse, HalfSinePulses
from phrikit.interaction.latch import DWELL_TOLERANCE
from phrikit.interaction.modes import ASSISTIVE, AUTONOMOUS, MANUAL, CooperationModes
from phrikit.safety.estop import EmergencyStop
from phrikit.simulation.realtime import RealtimeLoop
from test_admittance import X_HOME

DT, T = 1e-3, 2.0
MD, CD, GD = 10.0, 10.0, 1.0  # the paper's admittance (kg, N s/m, N/m)
MODES = dict(F_assist=0.5, F_manual=2.0, F_release=0.2, T_dwell=0.1, T_blend=0.05, omega=20.0)
STOP = dict(F_stop=6.0, F_release=1.0, T_stop=0.05, T_dwell=0.0)
# Assistive, then a takeover to manual, then a push through the stop threshold; quiet gaps release each.
PUSHES = HalfSinePulses([[1.0, 0.0], [0.0, 3.0], [8.0, 0.0]], [0.1, 0.6, 1.4], [0.4, 0.9, 1.8])


def _shapers():
    return [CooperationModes(**MODES), EmergencyStop(**STOP)]


@pytest.fixture(scope="module")
def q_home(robot):
    return np.asarray(robot.inverse_kinematics(X_HOME, 1.0)[0])


@pytest.fixture(scope="module")
def run(robot, q_home):
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME), MD, CD, GD, shapers=_shapers())
    return pk.simulate(robot, pk.SMC(boundary_layer=0.05), adm, q0=q_home, t_final=T, dt=DT,
                       interaction=pk.Interaction(human_force=PUSHES))


@pytest.fixture(scope="module")
def xdot_r(robot, run):
    """``xdot_r = J(q_r) qdot_r`` at every sample, m/s."""
    return np.asarray(jax.jit(jax.vmap(lambda q, qd: robot.jacobian(q) @ qd))(run.q_r, run.qdot_r))


def policy(force, dt, modes=MODES, stop=STOP):
    """The takeover policy and the stop, replayed sample by sample in plain Python: ``(mode, estop)``."""
    def released_after(dwell):
        return round(dwell / dt)

    mode, engaged, manual, quiet_m = AUTONOMOUS, False, False, 0
    stopped, quiet_s = False, 0
    modes_out, stop_out = [], []
    for f in force:
        quiet_m = quiet_m + 1 if f <= modes["F_release"] else 0  # quiet samples in a row, this one included
        if engaged:
            engaged = not (quiet_m and quiet_m - 1 >= released_after(modes["T_dwell"]))
        else:
            engaged = f >= modes["F_assist"]
        manual = engaged and (manual or f >= modes["F_manual"])
        mode = (MANUAL if manual else ASSISTIVE) if engaged else AUTONOMOUS
        quiet_s = quiet_s + 1 if f <= stop["F_release"] else 0
        if stopped:
            stopped = not (quiet_s and quiet_s - 1 >= released_after(stop["T_dwell"]))
        else:
            stopped = f >= stop["F_stop"]
        modes_out.append(mode)
        stop_out.append(float(stopped))
    return np.array(modes_out, dtype=float), np.array(stop_out)


def test_switches_follow_the_hysteresis_sample_for_sample(run):
    force = np.linalg.norm(run.F_h, axis=1)
    mode, estop = policy(force, DT)
    np.testing.assert_array_equal(run.outer["mode"], mode)
    np.testing.assert_array_equal(run.outer["estop"], estop)
    # The run visits every mode and the stop, each more than once or released again.
    assert set(mode) == {MANUAL, ASSISTIVE, AUTONOMOUS} and estop.max() == 1.0 and estop[-1] == 0.0
    # First assistive sample: the first at or above F_assist, not one before.
    k = int(np.argmax(mode == ASSISTIVE))
    assert force[k] >= MODES["F_assist"] > force[k - 1]
    k = int(np.argmax(estop == 1.0))
    assert force[k] >= STOP["F_stop"] > force[k - 1]


def test_one_copy_layout_latches_the_same(robot, q_home, run, monkeypatch):
    """The integrator's other layout (one copy of the loop for all four stages, used for large loops)."""
    from phrikit.simulation import integrate

    monkeypatch.setattr(integrate, "ONE_COPY_EQUATIONS", 0)
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME), MD, CD, GD, shapers=_shapers())
    # One more sample: a new program (the compiled one of `run` is cached by its shapes).
    one = pk.simulate(robot, pk.SMC(boundary_layer=0.05), adm, q0=q_home, t_final=T + DT, dt=DT,
                      interaction=pk.Interaction(human_force=PUSHES))
    n = len(run.t)
    for name in ("mode", "estop", "blend"):
        np.testing.assert_array_equal(one.outer[name][:n], run.outer[name])
    np.testing.assert_allclose(one.x_r[:n], run.x_r, rtol=0, atol=1e-12)


def test_blend_weight_is_recorded_and_runs_over_T_blend(run):
    w, mode = run.outer["blend"], run.outer["mode"]
    k = int(np.argmax(mode == ASSISTIVE))
    n = round(MODES["T_blend"] / DT)
    u = np.minimum(np.arange(n + 2) / n, 1.0)
    np.testing.assert_allclose(w[k : k + n + 2], 3 * u**2 - 2 * u**3, atol=1e-9)
    assert w[k - 1] == 1.0


def test_reference_is_continuous_through_every_switch(run, xdot_r):
    # A bound on |xddot_r| of every law over the run (the brake's |xdot_r| / T_stop, manual's
    # (|F_h| + Cd |xdot_r|) / Md, autonomous' 2 omega |dxdot| + omega^2 |dx|, the admittance's):
    # between two samples xdot_r moves at most that times dt, x_r at most max |xdot_r| dt.
    v, f, dev = np.abs(xdot_r).max(), np.abs(run.F_h).max(), np.abs(run.x_r - run.x_d).max()
    w = MODES["omega"]
    a_max = v / STOP["T_stop"] + (f + CD * v) / MD + 2 * w * v + w**2 * dev + GD * dev / MD
    steps = np.abs(np.diff(xdot_r, axis=0)).max(axis=1)
    assert steps.max() <= a_max * DT, f"xdot_r jumps by {steps.max():.3g} m/s (bound {a_max * DT:.3g})"
    dx = np.abs(np.diff(run.x_r, axis=0)).max()
    assert dx <= v * DT + a_max * DT**2 / 2


def test_manual_mode_does_not_return_to_x_d(run, xdot_r):
    """Released in manual mode, ``Md xddot_r + Cd xdot_r = 0``: the velocity decays, no pull to x_d."""
    mode, t = run.outer["mode"], run.t
    k1 = int(np.searchsorted(t, 0.9 - DT / 2))  # the takeover push ends: F_h = 0 from here
    k2 = int(np.argmax((t > t[k1]) & (mode != MANUAL)))
    assert (mode[k1:k2] == MANUAL).all() and k2 - k1 > 50
    s = t[k1:k2] - t[k1]
    c = CD / MD
    expected = run.x_r[k1] + xdot_r[k1] * (1 - np.exp(-c * s))[:, None] / c
    np.testing.assert_allclose(run.x_r[k1:k2], expected, atol=1e-9)
    away = np.linalg.norm(run.x_r[k1:k2] - run.x_d[k1:k2], axis=1)
    assert np.all(np.diff(away) >= -1e-12), "manual mode pulled the reference toward x_d"


def test_autonomous_mode_tracks_x_d_stiffly(run):
    mode, t = run.outer["mode"], run.t
    k = int(np.argmax((t > 0.9) & (mode == AUTONOMOUS)))  # back from the takeover
    dev0 = np.linalg.norm(run.x_r[k] - run.x_d[k])
    k_end = int(np.searchsorted(t, 1.4))  # the next push starts
    assert (mode[k:k_end] == AUTONOMOUS).all()
    dev = np.linalg.norm(run.x_r[k_end] - run.x_d[k_end])
    # Critically damped at omega = 20 rad/s for 0.4 s (less the blend); the paper's admittance
    # alone (time constant Cd / Gd = 10 s) would keep about 96 % of the deviation.
    assert dev0 > 1e-3 and dev < 2e-2 * dev0, (dev0, dev)


def test_emergency_stop_brakes_the_reference_to_rest(run, xdot_r):
    estop, t = run.outer["estop"], run.t
    k1 = int(np.argmax(estop == 1.0))
    k2 = k1 + int(np.argmax(estop[k1:] == 0.0))
    s = t[k1:k2] - t[k1]
    T_stop = STOP["T_stop"]
    expected = run.x_r[k1] + xdot_r[k1] * (T_stop * (1 - np.exp(-s / T_stop)))[:, None]
    np.testing.assert_allclose(run.x_r[k1:k2], expected, atol=1e-9)
    assert k2 > k1 and np.abs(xdot_r[k2 - 1]).max() < 1e-2 * np.abs(xdot_r[k1]).max()  # braked to rest


@pytest.mark.parametrize("digital", [False, True], ids=["realtime", "firmware"])
def test_realtime_loop_latches_at_the_first_tick(robot, q_home, digital):
    """A tick sequence through every mode and the stop, with forces hovering between thresholds.

    With ``digital`` the same through the digital firmware (:mod:`phrikit.digital.firmware`).
    """
    modes = dict(MODES, T_dwell=2 * DT)
    adm = pk.CartesianAdmittance(pk.Constant(X_HOME), MD, CD, GD,
                                 shapers=[CooperationModes(**modes), EmergencyStop(**STOP)])
    loop = RealtimeLoop(robot, pk.SMC(boundary_layer=0.05), adm, digital=pk.DigitalLoop() if digital else None)
    zero = np.zeros(2)
    reset, step = loop.compile(q_home, zero, zero)
    levels = [0.0, 0.49, 0.5, 0.3, 1.9, 2.0, 1.0, 5.9, 6.0, 3.0, 5.0, 1.01, 1.0, 0.2, 0.1, 0.0, 0.0, 0.3, 0.0]
    x = reset(0.0, q_home, zero, zero)
    mode, estop = [], []
    for f in levels:
        x = step(x, q_home, zero, np.array([f, 0.0])).state
        state = loop.unflatten(x, q_home, zero)
        outer = state.firmware.loop[1] if digital else state.outer
        mode.append(float(outer[-1][0].mode))
        estop.append(float(outer[-1][1].on))
    want_mode, want_stop = policy(levels, DT, modes=modes)
    assert mode == list(want_mode) and estop == list(want_stop)
    assert set(mode) == {MANUAL, ASSISTIVE, AUTONOMOUS} and max(estop) == 1.0 and estop[-1] == 0.0


def test_pulse_sequence_is_the_sum_of_its_pulses():
    t = jnp.linspace(0.0, 2.0, 41)
    parts = [HalfSinePulse([1.0, 0.0], 0.1, 0.4), HalfSinePulse([0.0, 3.0], 0.3, 0.9)]
    both = HalfSinePulses([[1.0, 0.0], [0.0, 3.0]], [0.1, 0.3], [0.4, 0.9])

    @jax.jit
    def difference(t):
        got = jax.vmap(both.derivatives)(t)
        want = [sum(d) for d in zip(*(jax.vmap(p.derivatives)(t) for p in parts), strict=True)]
        return jnp.stack([jnp.max(jnp.abs(g - w)) for g, w in zip(got, want, strict=True)])

    assert float(jnp.max(difference(t))) < 1e-12


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: CooperationModes(F_assist=1.0, F_release=1.0), "F_assist"),
        (lambda: CooperationModes(F_manual=4.0, F_assist=5.0), "F_manual"),
        (lambda: CooperationModes(F_release=-1.0), "F_release"),
        (lambda: CooperationModes(T_dwell=-0.1), "T_dwell"),
        (lambda: CooperationModes(T_blend=float("nan")), "T_blend"),
        (lambda: CooperationModes(omega=0.0), "omega"),
        (lambda: CooperationModes(F_assist="5"), "F_assist"),
        (lambda: EmergencyStop(F_stop=10.0, F_release=10.0), "F_stop"),
        (lambda: EmergencyStop(F_release=-1.0), "F_release"),
        (lambda: EmergencyStop(T_stop=0.0), "T_stop"),
        (lambda: EmergencyStop(T_dwell=-1.0), "T_dwell"),
        (lambda: HalfSinePulses([1.0, 0.0], [0.1], [0.2]), "amplitudes"),
        (lambda: HalfSinePulses([[1.0, 0.0]], [0.1, 0.2], [0.3, 0.4]), "t_starts"),
        (lambda: HalfSinePulses([[1.0, 0.0]], [-0.1], [0.2]), "t_starts"),
        (lambda: HalfSinePulses([[1.0, 0.0]], [0.3], [0.2]), "t_ends"),
    ],
)
def test_bad_values_name_the_parameter(make, field):
    with pytest.raises(ParameterError, match="^" + re.escape(field) + r"(\[\d+\])? "):  # an entry: its index
        make()


def test_modes_figure_draws_force_thresholds_mode_and_path(run):
    from phrikit.analysis.plots import new_figure
    from phrikit.experiments.modes_figure import draw_modes

    fig = new_figure((11, 8))
    top = draw_modes(fig, run, MODES, STOP)
    axes = fig.get_axes()
    assert len(axes) == 3 and top is axes[0]
    levels = sorted(line.get_ydata()[0] for line in top.get_lines()[1:])
    assert levels == sorted([MODES["F_assist"], MODES["F_manual"], MODES["F_release"], STOP["F_stop"],
                             STOP["F_release"]])
    np.testing.assert_array_equal(axes[1].get_lines()[0].get_ydata(), run.outer["mode"])


def test_the_takeover_experiment_is_shipped_with_its_figure():
    config = load_experiment(shipped_experiments()["hri_takeover"])
    chain = build(config).reference.shapers
    assert [type(c) for c in chain] == [CooperationModes, EmergencyStop]
    groups = figure_plan(config)
    assert any("modes" in g.parts for g in groups)
    assert not any("modes" in g.parts for g in figure_plan(load_experiment(shipped_experiments()["paper_hri"])))


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("F_manual: 0.06 ", "F_manual: 0.01 ", "reference.modes.F_manual"),
        ("T_dwell: 1.0 ", "T_dwell: -1.0 ", "reference.modes.T_dwell"),
        ("omega: 5.0 ", "omega: true ", "reference.modes.omega"),
        ("  modes:", "  modes:\n    F_asist: 1.0", "reference.modes.F_asist"),
        ("F_stop: 0.2 ", "F_stop: 0.04 ", "reference.emergency_stop.F_stop"),
        ("T_stop: 0.2 ", "T_stop: 0.0 ", "reference.emergency_stop.T_stop"),
        ("t_ends: [6.0,", "t_ends: [2.0,", "interaction.human_force.t_ends[0]"),
        ("t_starts: [3.0, 9.0, 16.0, 24.0]", "t_starts: [3.0, 9.0]", "interaction.human_force.t_starts"),
    ],
)
def test_bad_values_in_the_experiment_file_name_the_key(tmp_path, old, new, expected):
    text = shipped_experiments()["hri_takeover"].read_text()
    assert old in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(old, new, 1))
    assert_clean_failure(invoke("run", bad, "--out", tmp_path / "out"), expected)


def test_dwell_tolerance_is_far_below_a_sample():
    assert DWELL_TOLERANCE <= 1e-6 * DT
