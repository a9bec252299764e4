"""The passivity layers on the admittance port (phrikit.interaction.passivity) and the measured state the
shapers see.

The loop: the one-mass arm of tests/test_stability.py under a PD inner loop, a 1-D admittance and an
operator whose arm is stiff enough that the oracle (phrikit.stability) calls the plain loop unstable.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from phrikit import stability
from phrikit.controllers.base import ControlInfo, Controller
from phrikit.experiments import ExperimentFileError, build, parse_experiment, resolve_experiment
from phrikit.interaction import ReferenceShaper
from phrikit.interaction.passivity import EnergyTank, PassivityObserver
from phrikit.interaction.variable import VariableAdmittance
from phrikit.safety import SafetyLayer
from test_stability import PointMass

K_HAND = 2e4  # N/m: the operator's arm stiffness
OFFSET = 0.01  # m: the operator's intent, off the path
T_FINAL = 1.0  # s
TANK = EnergyTank(initial=1.0, lower=0.1, band=0.1, max_damping=1000.0)
OBSERVER = PassivityObserver(max_damping=1000.0)


class PD(Controller):
    """``U = Kp (q_r - q) + Kd (qdot_r - qdot)``, N: an inner loop that lags its reference."""

    Kp: float = 4000.0
    Kd: float = 100.0

    @property
    def n_joints(self):
        return 1

    def init(self, t0, measurement, reference):
        return ()

    def __call__(self, t, state, measurement, reference, switching=None):
        U = self.Kp * (reference.q_r - measurement.q) + self.Kd * (reference.qdot_r - measurement.qdot)
        return U, (), ControlInfo(jnp.zeros(()), jnp.zeros(()))


class Measured(ReferenceShaper):
    """Records the measured joint state it is handed."""

    def init(self, t0, robot, admittance):
        return ()

    def __call__(self, ctx, state, xddot_r):
        return xddot_r, (), {"q_seen": ctx.q, "qdot_seen": ctx.qdot}


def admittance(shapers=()):
    return pk.CartesianAdmittance(pk.Constant([0.0]), 1.0, 5.0, 0.0, shapers=list(shapers))


def operator():
    return pk.Interaction(operator=pk.ImpedanceOperator(pk.Constant([OFFSET]), stiffness=K_HAND))


def run(shapers=()):
    return pk.simulate(PointMass(), PD(), admittance(shapers), q0=[0.0], interaction=operator(), t_final=T_FINAL,
                       on_failure="ignore")


@pytest.fixture(scope="module")
def runs():
    return {"plain": run(), "tank": run([TANK]), "observer": run([OBSERVER]),
            "variable": run([VariableAdmittance(), TANK])}


def port_energy(r):
    """``int F_h . xdot dt`` (J) by the trapezoidal rule on the record (the path is still: ``xdot_d = 0``)."""
    return integral(r.t, np.asarray(r.F_h)[:, 0] * np.asarray(r.qdot)[:, 0])


def test_shapers_see_the_measured_joint_state():
    r = pk.simulate(PointMass(), PD(), admittance([Measured()]), q0=[0.0], interaction=operator(), t_final=0.05)
    np.testing.assert_allclose(r.outer["q_seen"], r.q, atol=1e-12)
    np.testing.assert_allclose(r.outer["qdot_seen"], r.qdot, atol=1e-12)


def test_the_operator_destabilises_the_plain_loop(runs):
    lin = stability.analyse(PointMass(), PD(), admittance(), q0=[0.0], interaction=operator(), settle=1.0)
    assert lin.margin() > 1.0
    assert np.max(np.abs(runs["plain"].q)) > 100 * OFFSET


@pytest.mark.parametrize("layer", ["tank", "observer", "variable"])
def test_the_stiff_operator_stays_bounded_with_the_layer_on(runs, layer):
    r = runs[layer]
    assert np.all(np.isfinite(r.q))
    assert np.max(np.abs(r.q)) < 5 * OFFSET
    # Settled: the last quarter moves less than a millimetre.
    q = np.asarray(r.q)[3 * len(r.t) // 4:, 0]
    assert np.ptp(q) < 1e-3


def test_tank_energy_balance(runs):
    o = runs["tank"].outer
    filled, drained = o["tank_filled"][-1], o["tank_drained"][-1]
    assert filled > 0.1 * TANK.initial and drained > TANK.initial  # both flows are far from rounding
    balance = o["tank_level"] + o["tank_drained"] - o["tank_filled"]
    np.testing.assert_allclose(balance, TANK.initial, rtol=1e-9)
    # The tank emptied, and its gain and damping switched by its level, (T1) and (T3).
    assert np.min(o["tank_gain"]) < 0.5 and np.max(o["tank_damping"]) > 0
    empty = o["tank_level"] < float(TANK.lower)
    np.testing.assert_array_equal(o["tank_gain"][empty], 0.0)
    np.testing.assert_allclose(o["tank_damping"][empty], float(TANK.max_damping))


def test_observer_energy_is_the_integral_of_the_port_power(runs):
    r = runs["observer"]
    expected = port_energy(r)
    scale = np.max(np.abs(expected))
    assert scale > 0.1
    np.testing.assert_allclose(r.outer["observer_port_energy"], expected, atol=1e-3 * scale)
    # E_obs = E_port - H (O2), H >= 0 the admittance's storage (P1).
    assert np.all(r.outer["observer_energy"] <= r.outer["observer_port_energy"] + 1e-12)


def test_the_observer_acts_only_on_a_deficit_beyond_its_initial_energy():
    """(O2)-(O4) at one instant: ``E_obs = E_0 + E_port - H``; no damping while ``E_obs >= 0``, else
    ``alpha = -E_obs / (tau (|v|^2 + v0^2))`` (below the cap)."""
    from phrikit.interaction.passivity import V_FLOOR
    from phrikit.interaction.shaping import ShapingContext

    adm = admittance()  # Md = 1 kg, Gd = 0: H = v^2 / 2
    zero, v = jnp.zeros(1), 0.1
    ctx = ShapingContext(0.0, zero, zero, zero, zero, jnp.array([v]), zero, jnp.array([v]), jnp.array([2.0]), zero,
                         PointMass(), adm)
    H = 0.5 * v**2
    for E0, E_port in ((0.0, 0.0), (0.02, 0.0), (0.02, -0.02), (0.0, 0.01)):
        obs = PassivityObserver(time_constant=0.01, max_damping=1e6, initial_energy=E0)
        out, power, signals = obs(ctx, jnp.asarray(E_port), jnp.array([0.3]))
        E_obs = E0 + E_port - H
        assert float(signals["observer_energy"]) == pytest.approx(E_obs, abs=1e-15)
        alpha = max(0.0, -E_obs) / (0.01 * (v**2 + V_FLOOR**2))
        assert float(signals["observer_damping"]) == pytest.approx(alpha, rel=1e-12, abs=1e-12), (E0, E_port)
        np.testing.assert_allclose(out, [0.3 - alpha * v], rtol=1e-12)  # (O4), Md = 1 kg
        assert float(power) == pytest.approx(2.0 * v)  # (O1): F . w, w = v without a measured state


def pushing_hand(intent=0.0, push=0.025, stiffness=300.0):
    """hri_operator's operator (1.5 kg hand, 300 N/m, 25 N s/m) with its half-sine push of ``push`` (m), shortened
    to 0.1-1.1 s, its intent ``intent`` (m) off the path."""
    return pk.Interaction(operator=pk.ImpedanceOperator(pk.Constant([intent]), stiffness=stiffness,
                                                        intent_offset=pk.HalfSinePulse([push], 0.1, 1.1)))


def integral(t, p):
    """``int p dt`` (trapezoidal rule) at every sample."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])


def test_intent_damping_lowers_the_human_effort_and_the_tank_still_balances():
    """hri_operator's hand and push on the one-mass arm with the paper's admittance (Md = 10 kg, Cd = 10 N s/m,
    Gd = 1 N/m), tank after it."""
    hand = pushing_hand()
    tank = EnergyTank()
    runs = {}
    # min_ratio = max_ratio = 1 is the fixed admittance, in the same program (one compilation for both).
    for name, ratios in (("fixed", (1.0, 1.0)), ("intent", (0.2, 2.0))):
        ref = pk.CartesianAdmittance(pk.Constant([0.0]), 10.0, 10.0, 1.0,
                                     shapers=[VariableAdmittance(0.1, *ratios), tank])
        runs[name] = pk.simulate(PointMass(), PD(), ref, q0=[0.0], interaction=hand, t_final=1.5)
    effort = {k: np.trapezoid(np.abs(r.F_h[:, 0]), r.t) for k, r in runs.items()}  # N s
    intent = runs["intent"].outer["damping_ratio"]
    assert np.all(runs["fixed"].outer["damping_ratio"] == 1.0)
    assert np.min(intent) < 0.5 and np.max(intent) > 1.5  # lowered while speeding up, raised while braking
    assert effort["intent"] < 0.95 * effort["fixed"]
    for r in runs.values():
        o = r.outer
        np.testing.assert_allclose(o["tank_level"] + o["tank_drained"] - o["tank_filled"], tank.initial, rtol=1e-9)


def test_the_observer_with_an_initial_energy_leaves_a_passive_loop_alone():
    """The one-mass push (stable): the port returns a little of what the PD's lag stored (E_obs of (O2) with
    E_0 = 0 dips, measured -0.26 mJ), so Hannaford and Ryu's controller acts and costs effort (measured +1.5 %);
    with E_0 = 10 mJ it never acts and the run is the plain one (docs/passivity.md, "Transparency")."""
    hand = pushing_hand()
    runs = {}
    # One structure (max_damping and initial_energy are leaves): one compilation for the three.
    for name, (cap, E0) in {"plain": (0.0, 0.0), "E0 = 0": (1e4, 0.0), "E0 = 10 mJ": (1e4, 0.01)}.items():
        ref = pk.CartesianAdmittance(pk.Constant([0.0]), 10.0, 10.0, 1.0,
                                     shapers=[PassivityObserver(max_damping=cap, initial_energy=E0)])
        runs[name] = pk.simulate(PointMass(), PD(), ref, q0=[0.0], interaction=hand, t_final=1.5)
    effort = {k: np.trapezoid(np.abs(r.F_h[:, 0]), r.t) for k, r in runs.items()}  # N s
    dip = np.min(runs["plain"].outer["observer_energy"])
    assert -1e-3 < dip < -1e-4  # J: a deficit, far below the 10 mJ reserve
    assert np.max(runs["E0 = 0"].outer["observer_damping"]) > 100.0 and effort["E0 = 0"] > 1.01 * effort["plain"]
    assert np.all(runs["E0 = 10 mJ"].outer["observer_damping"] == 0.0)
    assert effort["E0 = 10 mJ"] == pytest.approx(effort["plain"], rel=1e-12)
    seen = {k: runs[k].outer["observer_energy"] for k in ("plain", "E0 = 10 mJ")}
    np.testing.assert_allclose(seen["E0 = 10 mJ"], seen["plain"] + 0.01, atol=1e-12)  # (O2): E_0 + E_port - H


def test_the_force_derivative_law_lowers_the_damping_while_force_and_its_rate_agree():
    """Duchaine and Gosselin's law (V4)-(V5), (V2)-(V3) at one instant: ``lambda = 1 - F Fdot / (|F| Fdot_ref)``
    with ``Fdot = (F - z) / tau_f``, whatever the motion's direction."""
    from phrikit.interaction.shaping import ShapingContext

    law = VariableAdmittance(law="force_derivative", force_rate=10.0, force_filter=0.02)
    adm = pk.CartesianAdmittance(pk.Constant([0.0]), 10.0, 10.0, 1.0)
    zero = jnp.zeros(1)
    # (F, z, expected lambda): |Fdot| = 0.1 N / 0.02 s = 5 N/s, so lambda = 1 -+ 5 / 10.
    cases = [(2.0, 1.9, 0.5), (2.0, 2.1, 1.5), (-2.0, -1.9, 0.5), (-2.0, -2.1, 1.5)]
    for F, z, expected in cases:
        for v in (0.05, -0.05):
            ctx = ShapingContext(0.0, zero, zero, zero, zero, jnp.array([v]), zero, jnp.array([v]),
                                 jnp.array([F]), zero, PointMass(), adm)
            a_in = jnp.array([0.3])
            out, rate, signals = law(ctx, jnp.array([z]), a_in)
            assert float(signals["damping_ratio"]) == pytest.approx(expected, abs=1e-6), (F, z, v)
            np.testing.assert_allclose(rate, [(F - z) / 0.02], rtol=1e-12)  # dz/dt = Fdot (V4)
            # (V3): the damping Cd -> lambda Cd, i.e. (1 - lambda) Cd v / Md added to the acceleration.
            np.testing.assert_allclose(out, a_in + (1.0 - float(signals["damping_ratio"])) * 10.0 * v / 10.0,
                                       rtol=1e-12)
    assert law.init(0.0, PointMass(), adm).shape == (1,)  # z(0) = 0: the run starts unloaded


def test_the_force_derivative_law_on_the_push_against_the_fixed_admittance():
    """The one-mass push of the test above with Duchaine and Gosselin's law at its defaults (Fdot_ref = 1 N/s,
    tau_f = 20 ms, lambda in [0.2, 2]): the effort measured 1.0 % below the fixed admittance's (2026-12-22);
    the tank balances."""
    hand = pushing_hand()
    tank = EnergyTank()
    runs = {}
    for name, ratios in (("fixed", (1.0, 1.0)), ("intent", (0.2, 2.0))):
        law = VariableAdmittance(0.1, *ratios, law="force_derivative")
        ref = pk.CartesianAdmittance(pk.Constant([0.0]), 10.0, 10.0, 1.0, shapers=[law, tank])
        runs[name] = pk.simulate(PointMass(), PD(), ref, q0=[0.0], interaction=hand, t_final=1.5)
    effort = {k: np.trapezoid(np.abs(r.F_h[:, 0]), r.t) for k, r in runs.items()}  # N s
    o = runs["intent"].outer
    assert np.min(o["damping_ratio"]) == pytest.approx(0.2) and np.max(o["damping_ratio"]) == pytest.approx(2.0)
    assert effort["intent"] < 0.995 * effort["fixed"]
    for r in runs.values():
        o = r.outer
        np.testing.assert_allclose(o["tank_level"] + o["tank_drained"] - o["tank_filled"], tank.initial, rtol=1e-9)


def test_the_admittance_port_tank_bounds_that_port_only():
    """Ferraguti's tank (port="admittance") keeps T >= T_min and -int F.v dt <= T(0) + H(0), also while an active
    stage (negative damping) drains it; the measured port is not bounded by it."""
    tank = EnergyTank(initial=0.002, lower=0.001, band=0.0005, port="admittance")
    paper = pk.CartesianAdmittance(pk.Constant([0.0]), 10.0, 10.0, 1.0,
                                   shapers=[VariableAdmittance(0.1, -1.0, 1.0), tank])
    stiff = pk.CartesianAdmittance(pk.Constant([0.0]), 1.0, 5.0, 0.0,
                                   shapers=[VariableAdmittance(0.1, 1.0, 1.0), tank])
    # One structure (the stiff loop's push is 0), so both share one compiled program.
    cases = {"assisted push": (paper, pushing_hand()),
             "stiff operator": (stiff, pushing_hand(OFFSET, 0.0, K_HAND))}
    runs = {name: pk.simulate(PointMass(), PD(), ref, q0=[0.0], interaction=hand, t_final=1.2, on_failure="ignore")
            for name, (ref, hand) in cases.items()}
    for name, r in runs.items():
        adm, o = cases[name][0], r.outer
        F, v, dx = (np.asarray(y)[:, 0] for y in (r.F_h, r.qdot_r, r.x_r))  # the path is still: v = xdot_r
        H = 0.5 * float(adm.Md[0, 0]) * v**2 + 0.5 * float(adm.Gd[0, 0]) * dx**2
        port_v = integral(r.t, F * v)
        assert np.min(o["tank_level"]) >= float(tank.lower) - 1e-9, name
        # (T7): H + T <= T(0) + int F.v dt, to the trapezoidal rule's error.
        slack = port_v - (H + o["tank_level"] - float(tank.initial))
        assert np.min(slack) >= -1e-5 * np.max(np.abs(port_v)), name
    # The negative damping drained the tank into its band, where the fade (T1) and the damping (T3) engage.
    assert np.min(runs["assisted push"].outer["tank_level"]) < float(tank.lower + tank.band)
    assert np.min(runs["assisted push"].outer["tank_gain"]) < 0.99
    # The stiff operator: the admittance port stays passive while the loop diverges and the measured port
    # delivers far more than T(0) to the operator.
    r = runs["stiff operator"]
    assert np.max(np.abs(r.q)) > 100 * OFFSET
    assert np.min(integral(r.t, np.asarray(r.F_h)[:, 0] * np.asarray(r.qdot)[:, 0])) < -1e3 * float(tank.initial)


HRI_TEXT = resolve_experiment("paper_hri").read_text()
PATH_KEY = "  path:  "


def test_file_sections_build_the_chain_in_order():
    text = HRI_TEXT.replace(PATH_KEY, "  tank:\n    initial: 2.0\n  observer: {}\n  safety:\n    speed_limit: 0.1\n"
                            "  variable_admittance:\n    min_ratio: 0.5\n" + PATH_KEY, 1)
    variable, tank, observer, safety = build(parse_experiment(text, "passive.yaml")).reference.shapers
    assert isinstance(variable, VariableAdmittance) and float(variable.min_ratio) == 0.5
    assert isinstance(tank, EnergyTank) and float(tank.initial) == 2.0
    assert isinstance(observer, PassivityObserver) and isinstance(safety, SafetyLayer)


def test_a_file_with_a_tank_plots_its_level(runs, tmp_path):
    import matplotlib.pyplot as plt
    from matplotlib.image import imread

    from phrikit.analysis.plots import new_figure
    from phrikit.experiments import load_experiment
    from phrikit.experiments.figure_plan import figure_plan
    from phrikit.experiments.figures import hri_figures
    from phrikit.experiments.passivity_figure import draw_passivity
    from phrikit.experiments.runner import ExperimentRun

    text = HRI_TEXT.replace(PATH_KEY, "  tank:\n    initial: 1.0\n" + PATH_KEY, 1)
    config = parse_experiment(text, "tank.yaml")
    assert any("passivity" in g.parts for g in figure_plan(config))
    assert not any("passivity" in g.parts for g in figure_plan(load_experiment(resolve_experiment("paper_hri"))))
    # The figure of the tank run above, drawn as `phrikit run` draws the file's.
    run = ExperimentRun(config, {"ARINNSE": runs["tank"]}, 0.0, 0.0)
    (path,) = hri_figures(run, tmp_path, first_number=None, parts=("passivity",))
    assert path.name.endswith("_passivity.png") and imread(path).shape[0] > 100
    fig = new_figure((11, 6))
    bounds = config.reference.tank.model_dump()
    top = draw_passivity(fig, runs["tank"], bounds)
    level = np.asarray(runs["tank"].outer["tank_level"])
    drawn = top.get_lines()[0].get_ydata()
    assert (drawn.min(), drawn.max()) == (level.min(), level.max())  # the overdraft below 0 is on the figure
    assert sorted(line.get_ydata()[0] for line in top.get_lines()[1:3]) == [bounds["lower"], bounds["upper"]]
    plt.close(fig)


@pytest.mark.parametrize(("section", "expected"), [
    ("  tank:\n    lower: -1\n", ["reference.tank.lower = -1", ">= 0"]),
    ("  tank:\n    initial: 9\n", ["reference.tank.initial = 9", "upper"]),
    ("  tank:\n    port: joint\n", ["reference.tank.port = 'joint'", "'measured' or 'admittance'"]),
    ("  observer:\n    time_constant: 0\n", ["reference.observer.time_constant = 0", "> 0"]),
    ("  observer:\n    initial_energy: -1\n", ["reference.observer.initial_energy = -1", ">= 0"]),
    ("  variable_admittance:\n    max_ratio: 0.5\n", ["reference.variable_admittance.max_ratio = 0.5", ">= 1"]),
    ("  variable_admittance:\n    min_ratio: 2\n", ["reference.variable_admittance.min_ratio = 2", "-1 to 1"]),
    ("  variable_admittance:\n    law: jerk\n",
     ["reference.variable_admittance.law = 'jerk'", "'acceleration' or 'force_derivative'"]),
    ("  variable_admittance:\n    force_filter: 0\n", ["reference.variable_admittance.force_filter = 0", "> 0"]),
])
def test_bad_file_values_name_the_key(section, expected):
    with pytest.raises(ExperimentFileError) as info:
        parse_experiment(HRI_TEXT.replace(PATH_KEY, section + PATH_KEY, 1), "passive.yaml")
    message = str(info.value)
    assert "\n" not in message
    for part in expected:
        assert part in message, message


# --- the operator-study map with each layer (phrikit.experiments.operator_study.layer_study) ---------

LAYER_MD, LAYER_K = [1.0, 10.0], [300.0, 1.0e4]  # kg, N/m: the stiff cell at 1 kg is lost by the plain loop


@pytest.fixture(scope="module")
def layer_maps():
    """The map with and without the tank on a 2 x 2 grid of paper_hri, 3 s: the plain map is tests/test_operators.py's
    ``stiff_map`` (one program, compiled once where both run in one process)."""
    from phrikit.experiments.operator_study import layer_study

    return layer_study(LAYER_MD, LAYER_K, layers=["tank"], t_final=3.0, analytic=False, workers=1)


def test_a_cell_the_plain_map_loses_stays_bounded_with_the_tank(layer_maps):
    plain, tank = layer_maps.maps[("none", None)], layer_maps.maps[("tank", None)]
    assert plain.status[0, 1] != "completed" and plain.unstable[0, 1]  # 1 kg against 10 kN/m: thrown out
    assert tank.status[0, 1] == "completed" and not tank.unstable[0, 1]
    assert tank.peak_late[0, 1] < 5.0  # N: the hand's force settles instead of growing
    assert layer_maps.counts("none") == (int(plain.unstable.sum()), int((plain.status != "completed").sum()), 4)
    assert layer_maps.counts("tank")[0] < layer_maps.counts("none")[0]


def test_the_side_by_side_maps_are_the_single_maps(layer_maps, tmp_path):
    from phrikit.experiments.operator_study import stability_map, write_layer_study

    # The same program as the study's tank map (one structure), run on its own.
    single = stability_map(LAYER_MD, LAYER_K, layer="tank", t_final=3.0, workers=1)
    study = layer_maps.maps[("tank", None)]
    np.testing.assert_array_equal(single.unstable, study.unstable)
    np.testing.assert_allclose(single.effort, study.effort, rtol=1e-12)
    # The transparency against an independent computation from the two maps' records.
    plain = layer_maps.maps[("none", None)]
    ok = ~plain.unstable & (study.status == "completed")
    cost = layer_maps.transparency("tank")
    assert cost["cells"] == int(ok.sum()) >= 2
    assert cost["effort_rise"] == pytest.approx(np.median(study.effort[ok] / plain.effort[ok] - 1.0), rel=1e-12)
    png, md = write_layer_study(layer_maps, tmp_path)
    assert png.stat().st_size > 10_000
    text = md.read_text()
    assert "| continuous loop | energy tank | " in text and f"{cost['effort_rise']:+.1%}" in text


@pytest.mark.parametrize(("flags", "expected"), [
    (("--layers", "none,damper"), "error: --layers = 'none,damper' is invalid: comma-separated names of none, "
                                  "tank, observer, variable"),
    (("--delays-ms", "0,7"), "error: --delays-ms = '0,7' is invalid: comma-separated delays from 0 to 5 ms"),
    (("--delays-ms", "two"), "error: --delays-ms = 'two' is invalid: comma-separated delays from 0 to 5 ms"),
])
def test_operator_study_refuses_bad_layer_flags_with_one_line(flags, expected, tmp_path):
    from conftest import invoke

    res = invoke("operator-study", "--out", tmp_path / "out", *flags)
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [expected]


def test_layer_names_and_delays_are_checked():
    from phrikit.experiments.operator_study import digital_loop, layer_shapers

    with pytest.raises(pk.ParameterError, match=r"^layer = 'damper' is invalid: one of none, tank"):
        layer_shapers("damper")
    with pytest.raises(pk.ParameterError, match=r"^delay = 0.01 is invalid: a delay from 0 to 0.005 s"):
        digital_loop(0.01)
    assert digital_loop(None) is None and digital_loop(3e-3).actuation_delay == 3
