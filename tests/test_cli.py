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

from conftest import assert_clean_failure, invoke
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
    assert list(doc) == ["settings", "tracking", "hri", "status"]
    assert doc["settings"] == {"dt": 0.001, "tracking_Tf": 2.0, "hri_Tf": 3.0}
    assert doc["status"]["tracking"]["RISE"] == {"status": "completed", "message": "completed", "t_end": 2.0}
    assert list(doc["status"]["hri"]) == ["ARINNSE"]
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


def test_tables_md_words_the_step_check_as_its_numbers_and_beta_in_its_unit(reproduced):
    text = (reproduced[0] / "tables.md").read_text()
    assert "means Ema scales with dt" not in text  # the old wording, contradicted by the ratios it listed
    assert "a ratio near 1 means Ema is proportional to dt (first order)" in text  # --check-dt = dt here
    # beta is a term of dU/dt: N m/s, set beside the rate of the disturbance, not its 10 N m amplitude.
    assert "N m/s at Tf" in text and "10 N m amplitude" not in text
    assert "|dd/dt| up to 10 N m/s" in text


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
    assert doc["settings"] == {"experiment": "paper_hri", "dt": 0.001, "t_final": 3.0, "save_every": 1}
    assert list(doc["paper_hri"]["ARINNSE"]["joint1"]) == ["E2a_e", "Ema", "E2a_U", "E2a_tau"]
    pngs = sorted(out.glob("paper_hri_*.png"))
    assert [p.stem.removeprefix("paper_hri_") for p in pngs] == [
        "beta", "cartesian_x1", "cartesian_x2", "control", "errors", "joint1", "joint2", "nn_weights"]
    assert all(p.stat().st_size > 10_000 for p in pngs)
    assert (out / "tables.md").read_text().startswith("# Section 4.2")


def test_run_a_file_by_path_with_check(tmp_path, cache_dir, reproduced):
    path = tmp_path / "mine.yaml"
    path.write_text(shipped_experiments()["paper_tracking"].read_text())
    result = invoke("run", path, "--out", tmp_path / "o", "--t-final", "2", "--no-figures", "--check",
                    "--check-dt", "0.001", "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    assert not list((tmp_path / "o").glob("*.png"))
    assert "| ARINNSE | 2 |" in (tmp_path / "o" / "tables.md").read_text()


def test_run_figures_follow_what_the_experiment_contains(tmp_path, cache_dir, reproduced):
    """A joint-space tracking test: every controller in the comparison figures, no admittance or Cartesian
    figures, and the adaptation figures only for the controller that adapts."""
    out = tmp_path / "run"
    result = invoke("run", "paper_tracking", "--out", out, "--t-final", "2", "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    stems = sorted(p.stem.removeprefix("paper_tracking_") for p in out.glob("*.png"))
    assert stems == sorted([*(f"{kind}_joint{j}" for kind in ("tracking", "error", "control") for j in (1, 2)),
                            "ARINNSE_nn_weights", "ARINNSE_beta"])
    # The summary's count and the progress bar's: 3 runs + 8 figures + the tables = 12 steps.
    assert "Wrote 8 figures" in result.stdout and "(3 runs;" in result.stdout
    assert "12/12" in result.output


def test_version():
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.output.strip() == "phrikit 0.1.0"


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
        ("run", ["--out", "--dt", "--t-final", "--check", "--check-dt", "--save-every", "--figures", "--cache-dir",
                 "--no-cache"]),
        ("list", []),
        ("audit", ["--out", "--payload", "--regions", "--contact", "--robot", "--t-final", "--figures", "--cache-dir",
                   "--no-cache"]),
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
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--dt", "1e-7"), "--dt", "fit in memory")


def test_bad_scale_and_check_dt(tmp_path):
    assert_clean_failure(invoke("reproduce", "--out", tmp_path, "--t-final-scale", "0"), "--t-final-scale = 0.0")
    assert_clean_failure(invoke("reproduce", "--out", tmp_path, "--check-dt", "0.0007"), "--check-dt = 0.0007")
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--t-final", "1.0005"), "--t-final")


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_clean_failure(invoke("run", "paper_hri", "--out", blocker / "sub"), str(blocker))


def test_check_dt_coarser_than_dt_is_refused(tmp_path):
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--check", "--check-dt", "0.002"),
                         "--check-dt = 0.002", "no coarser than the run's dt = 0.001 s")


def test_too_long_a_run_names_the_setting_the_user_gave(tmp_path):
    long = tmp_path / "long.yaml"
    long.write_text(shipped_experiments()["paper_hri"].read_text().replace("t_final: 30.0", "t_final: 1.0e9", 1))
    assert_clean_failure(invoke("run", long, "--out", tmp_path / "o"), f"simulation.t_final in {long} = 1000000000.0",
                         "1,000,000,000,000 steps")
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path / "o", "--t-final", "1e9"),
                         "--t-final = 1000000000.0")
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path / "o", "--dt", "1e-7"), "--dt = 1e-07")


def test_a_run_length_refused_by_the_simulator_names_the_setting_the_user_gave(tmp_path, monkeypatch):
    """The simulator's own memory check (a ParameterError on t_final) is reported like the CLI's."""
    import phrikit.experiments
    from phrikit.errors import ParameterError

    def refuse(config, **_):
        raise ParameterError("t_final", config.simulation.t_final, "a run whose samples fit in memory")

    monkeypatch.setattr(phrikit.experiments, "run_experiment", refuse)
    path = shipped_experiments()["paper_hri"]
    for flags, named in (([], f"simulation.t_final in {path} = 30.0"), (["--t-final", "3"], "--t-final = 3.0")):
        result = invoke("run", "paper_hri", "--out", tmp_path, "--no-figures", *flags)
        assert result.exit_code == 2 and "Traceback" not in result.output
        errors = [line for line in result.output.splitlines() if line.startswith("error:")]  # after the progress bar
        assert len(errors) == 1 and named in errors[0] and "fit in memory" in errors[0], result.output


def _no_run(monkeypatch):
    import phrikit.experiments

    def run(*_, **__):
        raise AssertionError("ran before checking --out")

    monkeypatch.setattr(phrikit.experiments, "run_experiment", run)


def test_out_pointing_at_a_file_is_refused_before_running(tmp_path, monkeypatch):
    _no_run(monkeypatch)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_clean_failure(invoke("run", "paper_hri", "--out", blocker), f"--out = '{blocker}'", "this path is a file")
    assert_clean_failure(invoke("reproduce", "--out", blocker), f"--out = '{blocker}'", "this path is a file")
    assert_clean_failure(invoke("reproduce", "--out", blocker / "sub"), f"{blocker} is a file")


@pytest.mark.skipif(not os.path.isdir("/sys"), reason="needs sysfs: a folder that refuses new files, even to root")
def test_out_that_cannot_be_written_is_refused_before_running(monkeypatch):
    _no_run(monkeypatch)
    probe = Path("/sys") / "phrikit-probe"
    try:
        probe.write_bytes(b"")
    except OSError:
        pass
    else:
        probe.unlink()
        pytest.skip("/sys is writable here")
    assert_clean_failure(invoke("reproduce", "--out", "/sys", "--no-figures"), "--out = '/sys'",
                         "a folder this user can write to")


FAILING = """
  - type: PD           # gains far beyond what RK4 at dt = 1e-3 s can integrate: diverges at once
    name: PD
    kp: [100.0, 100.0]
    kd: [1.0e5, 1.0e5]

"""


def test_a_failed_run_writes_every_run_and_exits_2(tmp_path, cache_dir, reproduced):
    """A controller that diverges does not lose the one that finished: both are written, the cut one marked."""
    text = shipped_experiments()["paper_tracking"].read_text()
    start, rise, arinnse = text.index("  - type: SMC"), text.index("  - type: RISE"), text.index("  - type: ARINNSE")
    path = tmp_path / "failing.yaml"
    path.write_text(text[:start] + FAILING + text[rise:arinnse])
    out = tmp_path / "o"
    result = invoke("run", path, "--out", out, "--t-final", "2", "--cache-dir", cache_dir)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "paper_tracking, PD" in errors[0] and "diverged" in errors[0], result.output
    doc = json.loads((out / "results.json").read_text())
    assert doc["status"]["PD"]["status"] == "diverged" and doc["status"]["PD"]["t_end"] < 0.01
    assert doc["status"]["RISE"] == {"status": "completed", "message": "completed", "t_end": 2.0}
    assert all(isinstance(v, float) for v in doc["paper_tracking"]["RISE"]["joint1"].values())
    tables = (out / "tables.md").read_text()
    assert "‡ paper_tracking PD stopped early (diverged)" in tables
    assert "| RISE | 1 | completed |" in tables and "| PD | 1 | diverged at t = " in tables
    # The figures compare both; the cut run's curves just end early.
    assert sorted(p.stem for p in out.glob("*.png")) == sorted(
        f"paper_tracking_{kind}_joint{j}" for kind in ("tracking", "error", "control") for j in (1, 2))
    assert (out / "timings.json").exists()


def _descendants(pid: int) -> set[int]:
    """Processes below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _group_members(pgid: int) -> set[int]:
    members = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                members.add(int(entry.name))
    return members


def test_an_interrupt_inside_a_gc_callback_still_ends_the_command(capfd):
    """JAX runs Python in a garbage-collector callback; a Ctrl-C landing there is not lost, nor printed."""
    import gc
    import time

    import typer

    from phrikit.cli.main import _errors_to_exit

    fired = []

    def callback(phase, info):
        if not fired:
            fired.append(phase)
            raise KeyboardInterrupt

    @_errors_to_exit
    def command():
        gc.callbacks.append(callback)
        try:
            gc.collect()
            for _ in range(500):  # the interrupt is raised again here, in ordinary code
                time.sleep(0.01)
        finally:
            gc.callbacks.remove(callback)
        return "finished"

    with pytest.raises(typer.Exit) as exc:
        command()
    assert fired and exc.value.exit_code == 130
    err = capfd.readouterr().err
    assert "interrupted" in err and "Exception ignored" not in err and "Traceback" not in err


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")
def test_ctrl_c_prints_one_line_and_leaves_no_process(tmp_path, cache_dir, reproduced):
    """Ctrl-C goes to the whole process group (the figure workers included), as a terminal sends it."""
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-c", "from phrikit.cli.main import main; main()", "reproduce", "--out", str(tmp_path),
         "--t-final-scale", "0.1", "--check-dt", "0.001", "--cache-dir", str(cache_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    # Interrupt once the workers draw the first figures while the main process simulates on.
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob("*.png")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None, "finished before it could be interrupted"
    assert _descendants(proc.pid), "no figure workers to interrupt"
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "Exception ignored" not in stderr and "Warning" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].strip() == "interrupted", stderr
    deadline = time.monotonic() + 10  # the forkserver leaves once it sees its parent gone
    while _group_members(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _group_members(proc.pid)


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


# --- issue #20 -------------------------------------------------------------------------


def test_a_folder_named_like_a_shipped_experiment_falls_back_to_it(tmp_path, monkeypatch, cache_dir):
    """`phrikit run hri_takeover --out hri_takeover` leaves such a folder; the next run means the shipped file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper_tracking").mkdir()
    result = invoke("run", "paper_tracking", "--out", "o", "--t-final", "2", "--no-figures", "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "paper_tracking is a folder" in notes[0]
    assert str(shipped_experiments()["paper_tracking"]) in notes[0]
    assert json.loads((tmp_path / "o" / "results.json").read_text())["settings"]["experiment"] == "paper_tracking"
    # A folder of another name is still not an experiment file.
    (tmp_path / "mine").mkdir()
    assert_clean_failure(invoke("run", "mine", "--out", "o"), "mine", "is a directory")


def _small_memory(monkeypatch, samples: int) -> None:
    """The simulator's memory limit set to ``samples`` recorded samples of the two-link arm."""
    import importlib

    checks = importlib.import_module("phrikit.simulation.checks")
    monkeypatch.setattr(checks, "memory_limit", lambda: samples * checks.sample_bytes(2, 2))


def test_the_save_every_a_refusal_suggests_can_be_set_and_runs(tmp_path, monkeypatch, cache_dir):
    import re

    _small_memory(monkeypatch, 100)
    args = ("run", "paper_hri", "--t-final", "1", "--no-figures", "--cache-dir", cache_dir)
    refused = invoke(*args, "--out", tmp_path / "a")
    assert_clean_failure(refused, "--t-final = 1.0", "fit in memory")
    k = int(re.search(r"or save_every = (\d+) ", refused.output).group(1))
    assert k > 1
    # By flag ...
    result = invoke(*args, "--out", tmp_path / "a", "--save-every", k)
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "a" / "results.json").read_text())
    assert doc["settings"]["save_every"] == k and doc["status"]["ARINNSE"]["status"] == "completed"
    # ... and by the file's key.
    path = tmp_path / "mine.yaml"
    text = shipped_experiments()["paper_hri"].read_text()
    path.write_text(text.replace("  metrics_window:", f"  save_every: {k}\n  metrics_window:", 1))
    result = invoke("run", path, "--out", tmp_path / "b", "--t-final", "1", "--no-figures", "--cache-dir", cache_dir)
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "b" / "results.json").read_text())["settings"]["save_every"] == k


def test_a_bad_save_every_names_where_it_was_set(tmp_path):
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--save-every", "0"), "--save-every = 0")
    assert_clean_failure(invoke("run", "paper_hri", "--out", tmp_path, "--t-final", "1", "--save-every", "7"),
                         "--save-every = 7", "dividing the 1,000 steps")
    bad = tmp_path / "bad.yaml"
    bad.write_text(shipped_experiments()["paper_hri"].read_text().replace("  metrics_window:", "  save_every: 7\n"
                                                                          "  metrics_window:", 1))
    assert_clean_failure(invoke("run", bad, "--out", tmp_path), str(bad), "simulation.save_every = 7")
