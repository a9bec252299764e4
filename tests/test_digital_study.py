"""Experiment files with an ``implementation:`` section, and the digital-loop study (``phrikit digital-study``)."""

from __future__ import annotations

import inspect
import json
import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest
from typer.testing import CliRunner

from phrikit.cli.main import app
from phrikit.digital import DigitalLoop, Encoder
from phrikit.digital.loop import COMPONENTS
from phrikit.experiments import (
    ExperimentFileError,
    build,
    load_experiment,
    parse_experiment,
    run_experiment,
    schema,
    shipped_experiments,
)
from phrikit.experiments.digital_study import StudyNumbers, summarise

SHIPPED = shipped_experiments()
TRACKING = SHIPPED["paper_tracking"].read_text()


def with_impl(text: str) -> str:
    return TRACKING + "\nimplementation:\n" + "".join(f"  {line}\n" for line in text.strip().splitlines())


# --- the schema --------------------------------------------------------------------


@pytest.mark.parametrize(("impl", "expected"), [
    ("mode: digital\nencodr: {}", "implementation.encodr = {} is invalid: unknown key; did you mean 'encoder'?"),
    ("mode: digital\nencoder: {count_per_rev: 3}",
     "implementation.encoder.count_per_rev = 3 is invalid: unknown key; did you mean 'counts_per_rev'?"),
    ("mode: digital\nencoder: {counts_per_rev: 0}",
     "implementation.encoder.counts_per_rev = 0 is invalid: an integer >= 1"),
    ("mode: digitl", "implementation.mode = 'digitl' is invalid: one of 'continuous' or 'digital'"),
    ("mode: digital\njitter: {amplitude: 1.5}", "implementation.jitter.amplitude = 1.5 is invalid: a number in [0, 1)"),
    ("mode: digital\nactuator: {torque_limit: '60'}", "implementation.actuator.torque_limit = '60' is invalid"),
    ("mode: digital\nactuator: {torque_limit: true}", "implementation.actuator.torque_limit = True is invalid"),
    ("mode: digital\nvelocity: {cutoff: 600.0}",
     "implementation.velocity.cutoff = 600.0 is invalid: a cutoff below the Nyquist frequency"),
    ("mode: digital\nsensing_delay: 1.5", "implementation.sensing_delay = 1.5 is invalid: an integer >= 0"),
    ("mode: digital\nperiod: 1.5e-3", "implementation.period = 0.0015 is invalid: a whole number (>= 1) of "
     "simulation.dt"),
    ("mode: digital\nactuator: {torque_limit: [1.0, 2.0, 3.0]}",
     "implementation.actuator.torque_limit = [1.0, 2.0, 3.0] is invalid: a scalar or 2 entries"),
])
def test_bad_implementation_sections_give_one_line(impl, expected):
    with pytest.raises(ExperimentFileError) as info:
        parse_experiment(with_impl(impl), source="f.yaml")
    message = str(info.value)
    assert message.startswith("f.yaml: ") and "\n" not in message
    assert expected in message, message


@pytest.mark.parametrize("name", sorted(COMPONENTS))
def test_section_keys_and_defaults_are_the_component_classes(name):
    # One home per parameter: the file's keys and defaults come from the class itself.
    cls = COMPONENTS[name]
    model = schema.ImplementationConfig.model_fields[name].annotation.__args__[0]
    assert set(model.model_fields) == {p.name for p in cls.PARAMETERS}
    signature = inspect.signature(cls.__init__).parameters
    for key, field in model.model_fields.items():
        assert field.default == signature[key].default, key
    built = parse_experiment(with_impl(f"mode: digital\n{name}: {{}}"), check_build=False).implementation.loop()
    assert getattr(built, name).describe() == cls().describe()


def test_a_file_without_the_section_runs_as_before():
    config = load_experiment(SHIPPED["paper_tracking"])
    assert config.implementation is None
    built = build(config)
    assert built.digital is None and built.key is None
    continuous = parse_experiment(with_impl("mode: continuous\nencoder: {}"))
    assert build(continuous).digital is None


def test_digital_mode_builds_the_loop_and_runs_it_with_the_seed():
    text = with_impl("mode: digital\nseed: 3\nencoder: {counts_per_rev: 4096}\njitter: {amplitude: 0.1}")
    config = parse_experiment(text)
    built = build(config)
    assert isinstance(built.digital, DigitalLoop)
    assert built.digital.encoder.describe() == Encoder(4096).describe()
    run = run_experiment(config, t_final=0.05, controllers=["RISE"])
    result = run.results["RISE"]
    assert result.info["mode"] == "digital"
    assert result.info["digital"]["jitter"] == {"amplitude": 0.1}
    # q_meas is the encoder's reading: whole counts of 2 pi / 4096 rad.
    counts = np.asarray(result.signals["q_meas"]) * 4096 / (2 * np.pi)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    # The seed decides the jitter: another seed, other period lengths.
    other = run_experiment(parse_experiment(text.replace("seed: 3", "seed: 4")), t_final=0.05, controllers=["RISE"])
    assert not np.allclose(result.signals["t_true"], other.results["RISE"].signals["t_true"])
    again = run_experiment(config, t_final=0.05, controllers=["RISE"])
    np.testing.assert_array_equal(result.signals["t_true"], again.results["RISE"].signals["t_true"])


def test_anti_windup_is_left_out_for_a_controller_without_an_integral():
    config = parse_experiment(with_impl("mode: digital\nactuator: {torque_limit: 60.0}\nanti_windup: {}"))
    built = build(config)
    assert built.loop_for("SMC").anti_windup is None
    assert built.loop_for("RISE").anti_windup is not None


# --- the paragraph -----------------------------------------------------------------


def _m(e2a, ema=(0.1, 0.0), status="completed"):
    return {"E2a_e": list(e2a), "Ema": list(ema), "E2a_U": [1.0, 1.0], "max_U": [1.0, 1.0], "saturation_s": 0.0,
            "status": status}


def synthetic(dominant: str, slow_bad: str, delay_bad: int) -> StudyNumbers:
    effects = ["encoder", "jitter", "packet_loss", "actuator"]
    row = {"continuous": _m([0.1, 0.0]), "ideal ZOH": _m([0.1, 0.0])}
    row.update({f"{e} alone": _m([0.3 if e == dominant else 0.11, 0.0]) for e in effects})
    row["all together"] = _m([0.35, 0.0])
    rates = {r: _m([0.5 if float(r) <= float(slow_bad) else 0.1, 0.0]) for r in ("100", "1000", "10000")}
    delays = {str(d): _m([0.5 if d >= delay_bad else 0.1, 0.0]) for d in range(4)}
    return StudyNumbers({"test": {"X": row}}, {"X": rates}, {"X": delays}, {}, {"period": 1e-3})


@pytest.mark.parametrize(("dominant", "slow_bad", "delay_bad"), [
    ("jitter", "100", 2), ("actuator", "1000", 3), ("packet_loss", "100", 3),
])
def test_the_paragraph_follows_the_numbers(dominant, slow_bad, delay_bad):
    text = summarise(synthetic(dominant, slow_bad, delay_bad))
    assert f"the dominant effect is {dominant} (E2a[e] is 3.0x the ideal loop's)" in text
    faster = {"100": "1000", "1000": "10000"}[slow_bad]
    assert f"degrades at {slow_bad} Hz and below (there E2a[e] is 5.0x its 10000 Hz value" in text
    assert f"so it needs {faster} Hz or faster" in text
    n = delay_bad - 1
    assert f"tolerates {n} period{'s' if n != 1 else ''} of actuation delay but not {delay_bad}" in text
    assert "all together E2a[e] is 3.5x" in text and "compound" not in text


def test_the_paragraph_on_a_final_error_a_stopped_run_and_compounding_effects():
    numbers = synthetic("jitter", "0", 99)
    row = numbers.tests["test"]["X"]
    row["packet_loss alone"] = _m([np.nan, 0.0], status="packet_loss")
    assert "the dominant effect is packet_loss (the run stops)" in summarise(numbers)
    row["packet_loss alone"] = _m([0.1, 0.0], ema=[0.1, 0.004])  # joint 2's final error 40x, floored at 1e-4 rad
    row["all together"] = _m([0.1, 0.0], ema=[0.1, 0.5])
    numbers.delays["X"]["1"] = _m([0.1, 0.0], ema=[0.1, 0.01])
    text = summarise(numbers)
    assert "keeps E2a[e] and Ema within 2x of their 10000 Hz values down to 100 Hz" in text
    assert "tolerates no actuation delay (1 period: Ema is 100.0x that without delay)" in text
    assert "the dominant effect is packet_loss (Ema is 40.0x the ideal loop's)" in text
    assert "all together Ema is 5000.0x, so the effects compound" in text
    # Below the floor (0.1 mrad) errors count as equal: micro-radian noise decides nothing.
    row["packet_loss alone"] = _m([0.1, 0.0], ema=[0.1, 5e-5])
    assert "the dominant effect is jitter" in summarise(numbers)


# --- the study end to end ----------------------------------------------------------


@pytest.fixture(scope="module")
def cache_dir(request, tmp_path_factory) -> Path:
    cache = getattr(request.config, "cache", None)
    if cache is None:
        return tmp_path_factory.mktemp("phrikit-jax-cache")
    return Path(cache.mkdir("phrikit-jax-cache"))


def test_the_study_writes_its_table_figures_and_paragraph(tmp_path, cache_dir):
    out = tmp_path / "study"
    result = CliRunner().invoke(app, [
        "digital-study", str(SHIPPED["digital_loop"]), "--out", str(out), "--t-final", "0.5", "--rates", "500,1000",
        "--delays", "0,2", "--controllers", "RISE", "--cache-dir", str(cache_dir),
    ], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    for name in ("table4.md", "table4.json", "summary.md", "digital_rate.png", "digital_delay.png",
                 "digital_torque.png"):
        assert (out / name).stat().st_size > 0, name
    table = (out / "table4.md").read_text()
    loop = load_experiment(SHIPPED["digital_loop"]).implementation
    effects = [k for k in ("encoder", "velocity", "jitter", "packet_loss", "force_sensor", "force_filter", "actuator")
               if getattr(loop, k) is not None] + ["actuation_delay"] * (loop.actuation_delay > 0)
    for variant in ["continuous", "ideal ZOH", "all together", *(f"{e} alone" for e in effects)]:
        assert f"| RISE | {variant} |" in table, variant
    data = json.loads((out / "table4.json").read_text())
    row = data["tests"]["digital_loop"]["RISE"]
    assert set(data["rates"]["RISE"]) == {"500", "1000"} and set(data["delays"]["RISE"]) == {"0", "2"}
    # The limits act during the start-up transient (78 N m requested on joint 1, 60 N m allowed).
    assert row["actuator alone"]["saturation_s"] > 0 and row["ideal ZOH"]["saturation_s"] == 0
    assert row["actuator alone"]["max_U"][0] < row["ideal ZOH"]["max_U"][0]
    assert summarise(StudyNumbers(data["tests"], data["rates"], data["delays"], {}, data["settings"])) in table


def test_the_study_refuses_a_file_without_a_digital_loop(tmp_path):
    result = CliRunner().invoke(app, ["digital-study", str(SHIPPED["paper_tracking"]), "--out", str(tmp_path)],
                                catch_exceptions=False)
    assert result.exit_code == 2
    assert "implementation.mode" in result.output and "Traceback" not in result.output


def test_a_digital_config_pickles():
    # `phrikit run` sends the run (its config included) to the figure workers.
    import pickle

    config = load_experiment(SHIPPED["digital_loop"])
    assert pickle.loads(pickle.dumps(config)) == config


def test_phrikit_run_runs_a_digital_file_and_says_so(tmp_path, cache_dir):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, [
        "run", "digital_loop", "--out", str(out), "--t-final", "0.5", "--cache-dir", str(cache_dir),
    ], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    tables = (out / "tables.md").read_text()
    assert "Digital loop: period 0.001 s (euler)" in tables and "actuation delay 1 periods" in tables
    assert (out / "digital_loop_control_joint1.png").stat().st_size > 0
    document = json.loads((out / "results.json").read_text())
    assert set(document["digital_loop"]) == {"SMC", "RISE", "ARINNSE"}
