"""The ``phrikit`` command end to end, on shortened runs.

``reproduce --t-final-scale 0.1`` (2 s and 3 s runs) writes every file once
for the whole module; its step check uses ``--check-dt 0.001`` (the run's
own step), which exercises the check and its report without compiling a
second set of simulators. JAX's persistent compilation cache lives in
pytest's cache folder, so reruns of this file skip XLA compilation.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest
from typer.testing import CliRunner

from phrikit.cli.main import app
from phrikit.experiments import shipped_experiments

FIGURES = [
    "figure05_tracking_joint1", "figure06_tracking_joint2", "figure07_error_joint1", "figure08_error_joint2",
    "figure09_control_joint1", "figure10_control_joint2", "figure11_hri_joint1", "figure12_hri_joint2",
    "figure13_hri_cartesian_x1", "figure14_hri_cartesian_x2", "figure15_hri_errors", "figure16_hri_control",
    "figure17_hri_nn_weights", "figure18_hri_beta",
]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def cache_dir(request, tmp_path_factory) -> Path:
    cache = getattr(request.config, "cache", None)  # absent under -p no:cacheprovider
    if cache is None:
        return tmp_path_factory.mktemp("phrikit-jax-cache")
    return Path(cache.mkdir("phrikit-jax-cache"))


def invoke(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def assert_clean_failure(result, *expected: str) -> None:
    """Exit status 2, one red line naming the problem, no traceback."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    for part in expected:
        assert part in lines[0], lines[0]


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory, cache_dir):
    out = tmp_path_factory.mktemp("reproduce") / "results"
    result = invoke("reproduce", "--out", out, "--t-final-scale", "0.1", "--check-dt", "0.001",
                    "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    return out, result


def test_reproduce_writes_every_file(reproduced):
    out, result = reproduced
    for name in ("tables.md", "results.json", "timings.json"):
        assert (out / name).stat().st_size > 0
    assert sorted(p.stem for p in out.glob("*.png")) == FIGURES
    last = [line for line in result.stdout.splitlines() if line.strip()][-1]
    assert last.startswith("Wrote 14 figures") and str(out) in last


def test_reproduce_figures_are_real_pngs(reproduced):
    out, _ = reproduced
    for stem in FIGURES:
        data = (out / f"{stem}.png").read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 10_000, stem


def test_results_json_has_exactly_the_required_shape(reproduced):
    out, _ = reproduced
    doc = json.loads((out / "results.json").read_text())
    assert list(doc) == ["settings", "tracking", "hri"]
    assert doc["settings"] == {"dt": 0.001, "tracking_Tf": 2.0, "hri_Tf": 3.0}
    assert list(doc["tracking"]) == ["SMC", "RISE", "ARINNSE"]
    assert list(doc["hri"]) == ["ARINNSE"]
    for section in ("tracking", "hri"):
        for joints in doc[section].values():
            assert list(joints) == ["joint1", "joint2"]
            for metrics in joints.values():
                assert list(metrics) == ["E2a_e", "Ema", "E2a_U"]
                assert all(isinstance(v, float) for v in metrics.values())


def test_tables_md_has_the_three_tables_and_the_account(reproduced):
    text = (reproduced[0] / "tables.md").read_text()
    for n in (1, 2, 3):
        assert f"## Table {n}:" in text
    # Paper values beside ours, as printed: Table 1, Table 2 and Table 3 rows.
    assert "| ARINNSE | 0.0515 |" in text and "| ARINNSE | 0.0204 |" in text and "| joint 2 | 0.0151 |" in text
    assert "## Step-size check" in text
    assert "## What differs and why" in text and "within a factor 2" in text
    assert "shortened" in text


def test_timings_json(reproduced):
    timings = json.loads((reproduced[0] / "timings.json").read_text())
    assert list(timings) == ["compile_s", "simulate_s", "plot_s", "draw_s", "total_s"]
    assert all(isinstance(v, float) and v >= 0 for v in timings.values())
    assert timings["total_s"] >= timings["plot_s"]
    assert timings["draw_s"] > 0  # the figures were drawn (by the workers), and timed


def test_run_one_file(tmp_path, cache_dir, reproduced):
    out = tmp_path / "run"
    result = invoke("run", "paper_hri", "--out", out, "--t-final", "3", "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "results.json").read_text())
    assert doc["settings"] == {"experiment": "paper_hri", "dt": 0.001, "t_final": 3.0}
    assert list(doc["paper_hri"]["ARINNSE"]["joint1"]) == ["E2a_e", "Ema", "E2a_U"]
    pngs = sorted(out.glob("paper_hri_*.png"))
    assert len(pngs) == 8 and all(p.stat().st_size > 10_000 for p in pngs)
    assert (out / "tables.md").read_text().startswith("# Section 4.2")


def test_run_a_file_by_path_with_check(tmp_path, cache_dir, reproduced):
    path = tmp_path / "mine.yaml"
    path.write_text(shipped_experiments()["paper_tracking"].read_text())
    result = invoke("run", path, "--out", tmp_path / "o", "--t-final", "2", "--no-figures", "--check",
                    "--check-dt", "0.001", "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    assert not list((tmp_path / "o").glob("*.png"))
    assert "| ARINNSE | 2 |" in (tmp_path / "o" / "tables.md").read_text()


def test_list_names_the_shipped_experiments():
    result = invoke("list")
    assert result.exit_code == 0
    assert "paper_tracking" in result.output and "paper_hri" in result.output
    assert "[sin t," in result.output  # titles are text, not rich markup


@pytest.mark.parametrize(
    ("command", "flags"),
    [
        ("reproduce", ["--out", "--dt", "--t-final-scale", "--check", "--check-dt", "--figures", "--cache-dir",
                       "--no-cache"]),
        ("run", ["--out", "--dt", "--t-final", "--check", "--check-dt", "--figures", "--cache-dir", "--no-cache"]),
        ("list", []),
    ],
)
def test_help_explains_every_flag(command, flags):
    result = invoke(command, "--help")
    assert result.exit_code == 0
    for flag in flags:
        assert flag in result.output, flag
    assert len([line for line in result.output.splitlines() if line.strip()]) > 3


# --- failures: one red line, exit 2, no traceback ------------------------------------


def test_bad_experiment_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(shipped_experiments()["paper_tracking"].read_text().replace("ks: 20.0 ", "ks: -1.0 ", 1))
    assert_clean_failure(invoke("run", bad, "--out", tmp_path), str(bad), "controllers[1].ks = -1.0", "> 0")


def test_unknown_key_in_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(shipped_experiments()["paper_hri"].read_text() + "\nextra: 1\n")
    assert_clean_failure(invoke("run", bad, "--out", tmp_path), "extra = 1", "unknown key")


def test_yaml_syntax_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [1, 2\n")
    assert_clean_failure(invoke("run", bad, "--out", tmp_path), "not valid YAML")


def test_missing_file(tmp_path):
    assert_clean_failure(invoke("run", tmp_path / "nope.yaml"), "nope.yaml", "no such file")


def test_bad_dt(tmp_path):
    assert_clean_failure(invoke("reproduce", "--out", tmp_path, "--dt", "0.003"), "--dt = 0.003", "whole steps")
    assert_clean_failure(invoke("reproduce", "--out", tmp_path, "--dt", "0"), "--dt = 0.0", "> 0")
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--dt", "1e-7"), "--dt", "steps per run")


def test_bad_scale_and_check_dt(tmp_path):
    assert_clean_failure(invoke("reproduce", "--out", tmp_path, "--t-final-scale", "0"), "--t-final-scale = 0.0")
    assert_clean_failure(invoke("reproduce", "--out", tmp_path, "--check-dt", "0.0007"), "--check-dt = 0.0007")
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--t-final", "1.0005"), "--t-final")


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_clean_failure(invoke("run", "paper_hri", "--out", blocker / "sub"), str(blocker))


def test_the_installed_script_fails_cleanly(tmp_path):
    """A real process: the console script's error path prints no traceback."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [\n")
    proc = subprocess.run(
        [sys.executable, "-c", "from phrikit.cli.main import main; main()", "run", str(bad)],
        capture_output=True, text=True, timeout=120, env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    assert "not valid YAML" in proc.stderr
