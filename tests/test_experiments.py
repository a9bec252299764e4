"""Experiment files, their runner, the paper's numbers, the report writers and plot_result.

Runs are kept short (the shipped experiments cut to 2 s and 3 s, as
``phrikit reproduce --t-final-scale 0.1`` does) so the compiled simulators
are shared with tests/test_cli.py in one pytest process.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
import yaml

import phrikit as pk
from conftest import THREE_JOINT_XML
from phrikit.errors import ParameterError
from phrikit.experiments import (
    Experiment,
    ExperimentFileError,
    build,
    load_experiment,
    parse_experiment,
    report,
    resolve_experiment,
    run_experiment,
    schema,
    shipped_experiments,
)
from phrikit.experiments.figure_plan import FigureGroup, figure_plan
from phrikit.experiments.figures import experiment_figures
from phrikit.experiments.paper import TABLES, paper_text, paper_values
from phrikit.experiments.report import (
    StepCheck,
    results_document,
    run_document,
    run_markdown,
    step_checks,
    tables_markdown,
)
from phrikit.experiments.runner import ExperimentRun, scaled_t_final

REPO = Path(__file__).resolve().parents[1]
SHIPPED = shipped_experiments()
TRACKING_TEXT = SHIPPED["paper_tracking"].read_text()
HRI_TEXT = SHIPPED["paper_hri"].read_text()


# --- shipped files -------------------------------------------------------------------


def test_the_paper_experiments_are_shipped():
    assert {"paper_tracking", "paper_hri"} <= set(SHIPPED)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_every_shipped_experiment_validates_and_builds(name):
    config = load_experiment(SHIPPED[name])
    assert isinstance(config, Experiment)
    assert config.name == name
    built = build(config)
    assert list(built.controllers) == [c.label for c in config.controllers]


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_repo_root_experiments_folder_holds_the_same_files(name):
    path = REPO / "experiments" / f"{name}.yaml"
    assert path.exists()
    assert load_experiment(path) == load_experiment(SHIPPED[name])


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_files_spell_out_every_value(name):
    # Optional keys have defaults in the schema; the shipped files must not lean on them.
    raw = yaml.safe_load(SHIPPED[name].read_text())
    if raw["robot"]["type"] == "two_link":
        assert "singularity_margin" in raw["robot"]
    if raw["reference"]["type"] == "cartesian_admittance" and raw["robot"]["type"] != "two_link":
        assert set(schema.CartesianAdmittanceConfig.model_fields["ik"].annotation.__args__[0].model_fields) == set(
            raw["reference"]["ik"]
        )
    for c in raw["controllers"]:
        model = {"SMC": schema.SMCConfig, "RISE": schema.RISEConfig, "ARINNSE": schema.ARINNSEConfig,
                 "PD": schema.PDConfig}[c["type"]]
        assert set(model.model_fields) <= set(c)
        if c["type"] == "ARINNSE":
            assert set(schema.RBFConfig.model_fields) == set(c["rbf"])
    impl = raw.get("implementation")
    if impl is not None:
        assert set(schema.ImplementationConfig.model_fields) == set(impl)
        for key, section in impl.items():
            if isinstance(section, dict):
                model = schema.ImplementationConfig.model_fields[key].annotation.__args__[0]
                assert set(model.model_fields) == set(section), key


def test_paper_tracking_has_the_papers_values():
    cfg = load_experiment(SHIPPED["paper_tracking"])
    assert cfg.initial_state.q0 == [0.0, 1.0]
    assert cfg.simulation.t_final == 20.0 and cfg.simulation.dt == 1e-3
    gains = {c.label: c for c in cfg.controllers}
    assert gains["SMC"].lam == [5.0, 5.0] and gains["SMC"].beta == 1.5
    assert (gains["RISE"].ks, gains["RISE"].beta, gains["RISE"].xi) == (20.0, 5.8, 20.0)
    a = gains["ARINNSE"]
    assert (a.ks, a.kw, a.kn, a.xi, a.eta) == (20.0, 1.0, 1.0, 20.0, [1.5, 1.5])
    assert cfg.interaction.disturbance is None and cfg.interaction.human_force is None


def test_paper_hri_has_the_papers_values():
    cfg = load_experiment(SHIPPED["paper_hri"])
    assert cfg.initial_state.q0 == [0.5, 0.9] and cfg.simulation.t_final == 30.0
    ref = cfg.reference
    assert isinstance(ref, schema.CartesianAdmittanceConfig)
    assert (ref.Md, ref.Cd, ref.Gd) == ([10.0, 10.0], [10.0, 10.0], [1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(build(cfg).reference.path.coefficients),
                                  np.asarray(pk.paper_hri_path().coefficients))
    hf = cfg.interaction.human_force
    assert (hf.t_start, hf.t_end, hf.amplitude) == (10.0, 15.0, [0.05, 0.0])
    assert cfg.interaction.disturbance.amplitude == [10.0, 10.0]
    (a,) = cfg.controllers
    assert (a.ks, a.xi) == (100.0, 100.0)


def test_built_objects_match_the_file():
    built = build(load_experiment(SHIPPED["paper_tracking"]))
    smc = built.controllers["SMC"]
    assert smc.model is built.robot  # the model-based law uses the exact arm
    assert built.controllers["ARINNSE"].network.n_nodes == 9
    q_d = built.reference.trajectory.value(1.0)
    np.testing.assert_allclose(np.asarray(q_d), [np.sin(1.0), np.cos(1.0)], atol=1e-15)


def test_resolve_experiment_accepts_names_and_paths(tmp_path):
    assert resolve_experiment("paper_hri") == SHIPPED["paper_hri"]
    assert resolve_experiment("paper_hri.yaml") == SHIPPED["paper_hri"]
    own = tmp_path / "mine.yaml"
    own.write_text(TRACKING_TEXT)
    assert resolve_experiment(own) == own
    with pytest.raises(ExperimentFileError, match="not a shipped experiment"):
        resolve_experiment("no_such_experiment")


# --- bad files -----------------------------------------------------------------------

BAD = [
    # (name, text, substrings of the one-line message)
    ("unknown key", TRACKING_TEXT + "\ncolour: red\n", ["colour = 'red'", "unknown key", "allowed here: name"]),
    ("typo suggests", TRACKING_TEXT.replace("    kw: 1.0 ", "    kww: 1.0 "),
     ["controllers[2].kww = 1.0", "did you mean 'kw'"]),
    ("wrong type", TRACKING_TEXT.replace("ks: 20.0                 # paper", "ks: fast"),
     ["controllers[2].ks = 'fast'", "a number"]),
    ("bool is not a number", TRACKING_TEXT.replace("b1: 3.473", "b1: yes"), ["robot.b1 = True", "a number"]),
    ("quoted number", TRACKING_TEXT.replace("b1: 3.473", "b1: '3.473'"), ["robot.b1 = '3.473'", "a number"]),
    ("out of range", TRACKING_TEXT.replace("ks: 20.0                 # ks1", "ks: -20.0  # ks1"),
     ["controllers[1].ks = -20.0", "a number > 0"]),
    ("list length", TRACKING_TEXT.replace("lam: [5.0, 5.0]", "lam: [5.0, 5.0, 5.0]"),
     ["controllers[0].lam = [5.0, 5.0, 5.0]", "exactly 2"]),
    ("list item range", TRACKING_TEXT.replace("lam: [5.0, 5.0]", "lam: [5.0, -5.0]"),
     ["controllers[0].lam[1] = -5.0", "> 0"]),
    ("missing key", TRACKING_TEXT.replace("    xi: 20.0                 # 1/s, xi1, paper\n", ""),
     ["controllers[1].xi = <missing>", "required"]),
    ("unknown controller", TRACKING_TEXT.replace("- type: SMC", "- type: PID"),
     ["controllers[0].type = 'PID'", "'SMC', 'RISE', 'ARINNSE'"]),
    ("type in the wrong case", TRACKING_TEXT.replace("- type: RISE", "- type: rise"),
     ["controllers[1].type = 'rise'", "did you mean 'RISE'?"]),
    ("several problems, all listed", TRACKING_TEXT.replace("lam: [5.0, 5.0]", "lam: [5.0, -5.0]")
     .replace("b1: 3.473", "b1: yes"), ["robot.b1 = True is invalid: a number", "; controllers[0].lam[1] = -5.0"]),
    ("unknown signal", TRACKING_TEXT.replace("type: sinusoid", "type: sine"),
     ["reference.trajectory.type = 'sine'", "'sinusoid'"]),
    ("infinite", TRACKING_TEXT.replace("b2: 0.196", "b2: .inf"), ["robot.b2 = inf", "finite"]),
    ("integer", TRACKING_TEXT.replace("n_nodes: 9", "n_nodes: 9.5"), ["rbf.n_nodes = 9.5", "an integer"]),
    ("whole steps", TRACKING_TEXT.replace("dt: 1.0e-3 ", "dt: 3.0e-3 "),
     ["simulation.dt = 0.003", "whole steps"]),
    ("mass matrix", TRACKING_TEXT.replace("b3: 0.242", "b3: 0.9"), ["robot.b3 = 0.9", "positive definite"]),
    ("duplicate key", TRACKING_TEXT.replace("b2: 0.196", "b2: 0.196\n  b2: 0.2"), ["'b2' appears twice", "line"]),
    ("yaml syntax", TRACKING_TEXT.replace("b2: 0.196", "b2: [0.196"), ["not valid YAML at line"]),
    ("not a mapping", "- 1\n- 2\n", ["(top level) = [1, 2]", "a mapping"]),
    ("empty file", "", ["(top level) = None"]),
    ("duplicate label", TRACKING_TEXT.replace("name: RISE", "name: SMC"), ["controllers[1].name = 'SMC'"]),
    ("push window", HRI_TEXT.replace("t_end: 15.0", "t_end: 5.0"),
     ["interaction.human_force.t_end = 5.0", "t_start = 10.0"]),
    ("force dimension", HRI_TEXT.replace("amplitude: [0.05, 0.0]", "amplitude: [0.05, 0.0, 1.0]"),
     ["interaction.human_force = <half_sine_pulse of dimension 3>", "dimension 2"]),
    ("sinusoid lengths", HRI_TEXT.replace("phase: [0.0, 0.0]", "phase: [0.0]"),
     ["interaction.disturbance.phase = [0.0]", "like amplitude"]),
    ("rbf order", TRACKING_TEXT.replace("high: 2.0", "high: -3.0"), ["rbf.high = -3.0", "> low = -2.0"]),
    ("no type", TRACKING_TEXT.replace("- type: SMC", "- typ: SMC"), ["controllers[0].type = <missing>"]),
    ("section not a mapping", yaml.safe_dump({**yaml.safe_load(HRI_TEXT), "robot": 3}), ["robot = 3", "a mapping"]),
    ("list not a list", yaml.safe_dump({**yaml.safe_load(HRI_TEXT), "controllers": 3}),
     ["controllers = 3", "a list"]),
]


@pytest.mark.parametrize(("name", "text", "expected"), BAD, ids=[b[0] for b in BAD])
def test_each_bad_file_gives_one_clear_line(tmp_path, name, text, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ExperimentFileError) as info:
        load_experiment(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert "\n" not in message
    for part in expected:
        assert part in message, message
    assert isinstance(info.value, ParameterError)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ExperimentFileError, match="no such file"):
        load_experiment(tmp_path / "nope.yaml")
    with pytest.raises(ExperimentFileError, match="is a directory"):
        load_experiment(tmp_path)


def test_message_format_names_file_key_value_and_allowed():
    err = ExperimentFileError("f.yaml", "controllers[0].ks", -1.0, "a number > 0")
    assert str(err) == "f.yaml: controllers[0].ks = -1.0 is invalid: a number > 0"
    assert (err.file, err.field, err.value) == ("f.yaml", "controllers[0].ks", -1.0)


def test_yaml_exponent_without_dot_is_a_float():
    cfg = parse_experiment(TRACKING_TEXT.replace("dt: 1.0e-3 ", "dt: 1e-3 "))
    assert cfg.simulation.dt == 1e-3


def test_overrides_are_validated():
    cfg = load_experiment(SHIPPED["paper_tracking"])
    assert cfg.with_overrides(dt=1e-4).simulation.dt == 1e-4
    short = cfg.with_overrides(t_final=1.0)
    assert short.simulation.t_final == 1.0 and short.simulation.metrics_window == 1.0
    with pytest.raises(ParameterError, match="whole steps"):
        cfg.with_overrides(dt=3e-3)
    with pytest.raises(ParameterError, match="> 0"):
        cfg.with_overrides(dt=0.0)
    assert scaled_t_final(cfg, 0.1) == pytest.approx(2.0)
    with pytest.raises(ParameterError, match=r"\(0, 1\]"):
        scaled_t_final(cfg, 0.0)


# --- runs, reports and plots ----------------------------------------------------------


@pytest.fixture(scope="module")
def runs():
    """The two paper experiments, cut to 2 s and 3 s."""
    out = {}
    for section, stem, tf in (("tracking", "paper_tracking", 2.0), ("hri", "paper_hri", 3.0)):
        out[section] = run_experiment(load_experiment(SHIPPED[stem]), t_final=tf)
    return out


def test_run_experiment_runs_every_controller(runs):
    tr = runs["tracking"]
    assert list(tr.results) == ["SMC", "RISE", "ARINNSE"]
    assert all(r.completed for r in tr.results.values())
    assert tr.t_final == 2.0 and tr.results["SMC"].t[-1] == pytest.approx(2.0)
    assert tr.compile_s >= 0 and tr.simulate_s >= 0
    hri = runs["hri"].results["ARINNSE"]
    assert float(np.max(hri.W_hat_norm)) > 0  # the network learns


def test_run_experiment_can_pick_controllers_and_rejects_unknown_ones(runs):
    cfg = load_experiment(SHIPPED["paper_tracking"])
    one = run_experiment(cfg, t_final=2.0, controllers=["RISE"])
    assert list(one.results) == ["RISE"]
    np.testing.assert_array_equal(one.results["RISE"].q, runs["tracking"].results["RISE"].q)
    with pytest.raises(ParameterError, match="labels of this experiment"):
        run_experiment(cfg, t_final=2.0, controllers=["PID"])


def test_controllers_run_at_once_give_their_sequential_results(runs, monkeypatch):
    # run_experiment runs RUN_THREADS controllers at once; one at a time must give the same bits.
    from phrikit.experiments import runner
    from phrikit.simulation import CHANNELS

    assert runner.RUN_THREADS > 1
    monkeypatch.setattr(runner, "RUN_THREADS", 1)
    alone = run_experiment(load_experiment(SHIPPED["paper_tracking"]), t_final=2.0)
    together = runs["tracking"]
    assert list(alone.results) == list(together.results) == ["SMC", "RISE", "ARINNSE"]
    for name, result in alone.results.items():
        for channel in ("t", *CHANNELS):
            np.testing.assert_array_equal(getattr(result, channel), getattr(together.results[name], channel),
                                          err_msg=f"{name}.{channel}")


def test_a_compile_timer_counts_the_compilations_of_its_own_thread_only():
    import threading

    import jax
    import jax.numpy as jnp

    from phrikit.experiments.runner import CompileTimer

    with CompileTimer() as mine:
        other = threading.Thread(target=lambda: jax.jit(lambda x: 3.0 * x + 1.0)(jnp.ones(7)))
        other.start()
        other.join()
    assert mine.seconds == 0.0
    with CompileTimer() as mine:
        jax.jit(lambda x: 5.0 * x - 2.0)(jnp.ones(7))
    assert mine.seconds > 0.0


def test_results_document_has_exactly_the_required_shape(runs):
    doc = results_document(runs)
    assert set(doc) == {"settings", "tracking", "hri", "status"}
    assert doc["status"]["hri"] == {"ARINNSE": {"status": "completed", "message": "completed", "t_end": 3.0}}
    assert doc["settings"] == {"dt": 0.001, "tracking_Tf": 2.0, "hri_Tf": 3.0}
    assert set(doc["tracking"]) == {"SMC", "RISE", "ARINNSE"}
    assert set(doc["hri"]) == {"ARINNSE"}
    for section in ("tracking", "hri"):
        for joints in doc[section].values():
            assert set(joints) == {"joint1", "joint2"}
            for metrics in joints.values():
                assert set(metrics) == {"E2a_e", "Ema", "E2a_U"}
                assert all(type(v) is float and np.isfinite(v) for v in metrics.values())
    json.dumps(doc, allow_nan=False)


def test_run_document_and_markdown(runs):
    doc = run_document(runs["hri"])
    assert doc["settings"] == {"experiment": "paper_hri", "dt": 0.001, "t_final": 3.0, "save_every": 1}
    assert set(doc["paper_hri"]["ARINNSE"]) == {"joint1", "joint2"}
    assert "limited_s" not in doc  # a continuous loop has no actuator limits
    text = run_markdown(runs["tracking"])
    assert "| SMC | 1 |" in text and "E2a[e] (rad)" in text


def _perturbed(run: ExperimentRun, factor: float) -> ExperimentRun:
    """The same run with every error scaled, standing in for a run at another step."""
    results = {k: dataclasses.replace(r, q=r.q_r + factor * (r.q - r.q_r)) for k, r in run.results.items()}
    return dataclasses.replace(run, results=results, config=run.config.with_overrides(dt=run.dt / 2))


def test_tables_markdown_sets_paper_beside_ours(runs):
    checks = {"tracking": _perturbed(runs["tracking"], 1.5), "hri": _perturbed(runs["hri"], 1.0)}
    text = tables_markdown(runs, checks, version="0.1.0", shortened=True)
    for table in TABLES:
        assert f"## Table {table.number}: {table.caption}" in text
    printed = paper_text()
    assert f"| SMC | {printed['tracking']['SMC']['joint1']['E2a_e']} |" in text
    assert "| joint 1 | 0.0120 |" in text  # the paper's digits, as printed
    assert "## Step-size check" in text and "## What differs and why" in text
    assert "shortened" in text
    assert "†" in text  # the perturbed tracking errors moved
    assert "within a factor 2" in text
    # The HRI errors did not move in the stand-in check: its Ema is called converged.
    assert "Converged Ema values (a property of the closed loop): hri ARINNSE joint1" in text


def test_step_checks_classify_by_relative_change(runs):
    same = step_checks({"hri": runs["hri"]}, {"hri": runs["hri"]})
    assert same and all(c.converged for c in same)
    c = StepCheck("tracking", "SMC", "joint1", "Ema", 2e-5, 1e-5, 1e-3, 5e-4)
    assert not c.converged and c.ratio == pytest.approx(2.0) and c.rel_change == pytest.approx(0.5)
    assert StepCheck("t", "R", "joint1", "E2a_e", 1.0, 1.0 + 1e-5, 1e-3, 5e-4).converged


@pytest.mark.parametrize(("ratio", "wording"), [
    (2.0, "about proportional to dt (first order)"),
    (3.1, "shrinking faster than dt (order 2 or more)"),
    (0.22, "larger at the finer step (not converging at these steps)"),
    (1.15, "nearly independent of dt"),
])
def test_the_step_check_words_each_ratio_as_what_it_means(runs, ratio, wording):
    """A ratio near 2 for a halved step is first order; 0.22 and 3.1 are not "scaling with dt"."""
    checks = {"tracking": _perturbed(runs["tracking"], 1 / ratio)}
    text = tables_markdown({**runs}, checks)
    section = text[text.index("## Step-size check"):text.index("## What differs")]
    assert "a ratio near 2 means Ema is proportional to dt (first order)" in section
    line = next(x for x in section.splitlines() if x.startswith("Step-limited Ema values"))
    assert f"{wording}: tracking SMC joint1 ({ratio:.2g}, p = " in line
    for _, _, other in report._ORDERS:
        assert other == wording or other not in line


def test_figure_plan_follows_what_the_experiment_contains():
    tracking = figure_plan(load_experiment(SHIPPED["paper_tracking"]))
    # Every controller in the comparison figures; only ARINNSE adapts; no admittance, so no yield figures.
    assert tracking == [FigureGroup(None, (), 6), FigureGroup("ARINNSE", ("nn_weights", "beta"), 2)]
    hri = figure_plan(load_experiment(SHIPPED["paper_hri"]))
    assert hri == [FigureGroup("ARINNSE", ("joint", "cartesian", "errors", "control", "nn_weights", "beta"), 8,
                               prefixed=False)]
    joint_admittance = yaml.safe_load(HRI_TEXT)
    joint_admittance["reference"] = {"type": "joint_admittance", "trajectory": yaml.safe_load(TRACKING_TEXT)[
        "reference"]["trajectory"], "Md": [1.0, 1.0], "Cd": [10.0, 10.0], "Gd": [100.0, 100.0],
        "tau_d": [0.0, 0.0]}
    joint_admittance["controllers"].insert(0, yaml.safe_load(TRACKING_TEXT)["controllers"][1])  # RISE
    plan = figure_plan(Experiment.model_validate(joint_admittance))
    assert plan == [FigureGroup(None, (), 6), FigureGroup("RISE", ("joint",), 2),
                    FigureGroup("ARINNSE", ("joint", "nn_weights", "beta"), 4)]


def test_paper_values_are_the_papers_tables():
    values = paper_values()
    assert values["tracking"]["ARINNSE"]["joint1"] == {"E2a_e": 0.0515, "Ema": 2.2e-3, "E2a_U": 28.0857}
    assert values["tracking"]["SMC"]["joint2"]["E2a_e"] == 0.0003
    assert values["hri"]["ARINNSE"]["joint2"] == {"E2a_e": 0.0151, "Ema": 1.2661e-4, "E2a_U": 7.2041}
    values["hri"]["ARINNSE"]["joint2"]["Ema"] = 0.0  # a fresh copy each time
    assert paper_values()["hri"]["ARINNSE"]["joint2"]["Ema"] == 1.2661e-4


@pytest.mark.parametrize("kind", ["overview", "joints", "errors", "control", "cartesian", "adaptation"])
def test_plot_result_kinds(runs, kind):
    result = runs["hri"].results["ARINNSE"]
    fig = result.plot(kind)
    try:
        assert fig.axes
        assert all(ax.get_xlabel() in ("", "time t (s)") for ax in fig.axes)
    finally:
        plt.close(fig)


def test_plot_result_into_given_axes_and_bad_arguments(runs):
    result = runs["tracking"].results["RISE"]
    fig, ax = plt.subplots()
    try:
        assert result.plot("errors", ax=ax) is fig
        assert ax.get_ylabel() == "e (rad)"
        with pytest.raises(ParameterError, match="kind"):
            result.plot("nonsense")
        with pytest.raises(ParameterError, match="overview"):
            result.plot("overview", ax=ax)
    finally:
        plt.close(fig)


# --- real arms ------------------------------------------------------------------------

ARM_EXPERIMENTS = sorted(n for n in SHIPPED if yaml.safe_load(SHIPPED[n].read_text())["robot"]["type"] != "two_link")


def test_the_arm_experiments_are_shipped():
    assert {"panda_hri", "ur5e_tracking"} <= set(ARM_EXPERIMENTS)


@pytest.mark.parametrize("name", ARM_EXPERIMENTS)
def test_arm_experiments_run_on_a_short_horizon_and_draw_their_figures(name, tmp_path):
    from phrikit.experiments.arm_figures import ARM_FIGURES

    config = load_experiment(SHIPPED[name])
    # The file's first controller: each controller is one more 7-joint program to compile (20-40 s here),
    # and every controller type runs on these arms elsewhere (test_arms.py, test_matrix.py).
    config = config.model_copy(update={"controllers": config.controllers[:1]})
    run = run_experiment(config, t_final=0.02)
    robot = build(config).robot
    for label, r in run.results.items():
        assert r.status == "completed", label
        # Both files start the arm on its path: the desired end-effector point is where the arm is.
        np.testing.assert_allclose(r.x[0], r.x_d[0], atol=1e-5, err_msg=label)
        np.testing.assert_allclose(r.q[0], config.initial_state.q0, atol=0, err_msg=label)
        assert np.all(np.abs(r.tau) <= np.asarray(robot.torque_limit)), label
    paths = experiment_figures(run, tmp_path)
    assert set(ARM_FIGURES) <= {p.stem for p in paths}
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert len(paths) == sum(g.count for g in figure_plan(config))


PANDA_TEXT = SHIPPED["panda_hri"].read_text()


@pytest.mark.parametrize(("old", "new", "expected"), [
    ("type: franka_panda", "type: franka_pand", ["robot.type = 'franka_pand'", "did you mean 'franka_panda'?"]),
    ("type: franka_panda           #", "type: mjcf\n  file: nope.xml\n  end_effector: tcp\n  #",
     ["robot.file = ", "nope.xml", "an existing MJCF file"]),
    ("  Md: [5.0, 5.0, 5.0]", "  Md: [5.0, 5.0]",
     ["reference.Md = [5.0, 5.0]", "exactly 3 items", "end-effector coordinate of the franka_panda arm"]),
    ("  q0: [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853]", "  q0: [0.0, 0.0]",
     ["initial_state.q0 = [0.0, 0.0]", "exactly 7 items", "one per joint"]),
    ("    gain: 50.0", "    gain: -50.0", ["reference.ik.gain = -50.0", "a number > 0"]),
    ("    gain: 50.0", "    gainn: 50.0", ["reference.ik.gainn = 50.0", "did you mean 'gain'?"]),
    ("    stop: 1.0e-4", "    stop: 0.1", ["reference.ik.stop = 0.1", "below threshold"]),
])
def test_bad_arm_files_name_the_key(old, new, expected):
    assert old in PANDA_TEXT
    with pytest.raises(ExperimentFileError) as info:
        parse_experiment(PANDA_TEXT.replace(old, new, 1), "panda_hri.yaml")
    message = str(info.value)
    assert "\n" not in message
    for part in expected:
        assert part in message, message


# --- issue #20: what reached the arm, save_every, an arm of any size ---------------------


def test_run_tables_report_the_torque_the_arm_received_and_the_time_at_a_limit():
    """digital_loop with torque limits of 1e-9 N m: the law asks for tens of N m, the arm gets nothing;
    the tables say so (E2a[tau] beside E2a[U]) and the command is limited for the whole run."""
    text = SHIPPED["digital_loop"].read_text()
    old = "torque_limit: [60.0, 16.0]"
    assert old in text
    config = parse_experiment(text.replace(old, "torque_limit: [1.0e-9, 1.0e-9]", 1), "digital_loop.yaml")
    run = run_experiment(config, t_final=0.05, controllers=["RISE"])
    doc = run_document(run)
    for joint in ("joint1", "joint2"):
        m = doc["digital_loop"]["RISE"][joint]
        assert m["E2a_tau"] <= 1.001e-9 and m["E2a_U"] > 1.0
    assert doc["limited_s"] == {"RISE": pytest.approx(0.05)}  # every period of the run, and no more
    table = run_markdown(run)
    assert "E2a[tau] (N m)" in table and "limited (s)" in table
    row = next(line for line in table.splitlines() if line.startswith("| RISE | 1 |"))
    assert row.rstrip(" |").endswith("0.05")


def test_save_every_is_a_file_key_checked_against_the_steps():
    cfg = load_experiment(SHIPPED["paper_tracking"])
    assert cfg.simulation.save_every == 1
    assert cfg.with_overrides(t_final=1.0, save_every=10).simulation.save_every == 10
    with pytest.raises(ParameterError, match=r"save_every = 7 .*dividing the 1,000 steps") as err:
        cfg.with_overrides(t_final=1.0, save_every=7)
    assert err.value.field == "save_every"
    text = TRACKING_TEXT.replace("  metrics_window: 2.0", "  save_every: 0\n  metrics_window: 2.0", 1)
    with pytest.raises(ExperimentFileError, match=r"simulation\.save_every = 0"):
        parse_experiment(text, "paper_tracking.yaml")


def test_run_experiment_records_every_save_every_steps_of_the_file():
    cfg = load_experiment(SHIPPED["paper_tracking"]).with_overrides(t_final=0.5, save_every=10)
    run = run_experiment(cfg, controllers=["RISE"])
    r = run.results["RISE"]
    assert r.t.size == 51 and r.t[1] == pytest.approx(0.01)


THREE_JOINT_FILE = """
name: three_joint
title: "ARINNSE and RISE on a 3-joint arm; neither says how many joints"
robot: {type: mjcf, file: arm3.xml, end_effector: tool}
simulation: {t_final: 0.05, dt: 1.0e-3, metrics_window: 0.05}
initial_state: {q0: [0.0, 0.3, 0.6], qdot0: [0.0, 0.0, 0.0]}
reference:
  type: joint
  trajectory: {type: sinusoid, amplitude: [0.2, 0.2, 0.2], omega: [1.0, 1.0, 1.0], phase: [0.0, 0.0, 0.0],
               offset: [0.0, 0.3, 0.6]}
interaction: {disturbance: null, human_force: null}
controllers:
  - {type: ARINNSE, ks: 5.0, kw: 1.0, kn: 1.0, xi: 5.0, eta: [2.0, 2.0, 2.0], epsilon: 1.0e-3,
     rbf: {n_nodes: 9, low: -2.0, high: 2.0, sigma: 3.0, u_scale: 20.0}}
  - {type: RISE, ks: 5.0, beta: 1.0, xi: 5.0, eta: [2.0, 2.0, 2.0]}
"""


def test_an_experiment_file_builds_its_controllers_for_its_arm(tmp_path):
    """In a file the controllers take their size from robot: (the Python API needs n_joints=)."""
    (tmp_path / "arm3.xml").write_text(THREE_JOINT_XML)
    path = tmp_path / "three.yaml"
    path.write_text(THREE_JOINT_FILE)
    run = run_experiment(load_experiment(path))
    assert [c.n_joints for c in build(run.config).controllers.values()] == [3, 3]
    assert all(r.completed and r.q.shape == (51, 3) for r in run.results.values())
