"""phrikit.hardware.franka against franky-sim (libfranka's protocol on loopback, MuJoCo physics, an FR3).

Each test starts its own simulated robot in a child process and checks that
no child process is left when it is stopped. Without the ``[robot]`` extra the
tests skip; in CI (``CI=true``) they fail instead, as .ci/run installs it.
These runs are real time (about 2 s of robot time each, slower on a loaded
machine since franky-sim steps in Python), so the default test run leaves
them out and .ci/run runs them alone after it (``-m realtime -n 0``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.realtime  # run alone: `python -m pytest -m realtime -n 0` (pyproject.toml says why)

DATA = Path(__file__).parent / "data"
HOLD, ADMITTANCE = DATA / "fr3_hold.yaml", DATA / "fr3_admittance.yaml"


@pytest.fixture(scope="module")
def franky():
    try:
        import franky
        import franky_sim  # noqa: F401
    except ImportError as exc:
        reason = f"the [robot] extra is not installed ({exc})"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("in CI the robot tests must run: " + reason)
        pytest.skip(reason)
    return franky


def children() -> list[int]:
    """Process ids whose parent is this process (from /proc)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                status = Path("/proc", entry, "status").read_text()
            except OSError:
                continue
            ppid = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("PPid:"))
            if ppid == os.getpid():
                found.append(int(entry))
    return found


@pytest.fixture
def sim_robot(franky, request):
    """A started simulated FR3 (``request.param``: SimulatedFranka's keyword arguments); no child left after."""
    from phrikit.hardware.franka_sim import SimulatedFranka

    before = set(children())
    sim = SimulatedFranka(**getattr(request, "param", {}))
    try:
        yield sim
    finally:
        sim.close()
        assert sim.process.poll() is not None
        assert set(children()) <= before, "a child process was left behind"


def run(sim, file, **kw):
    from phrikit.hardware import run_on_robot

    # A 0.5 s watchdog, not the robot's 20 ms: franky-sim and this process share the CI machine's two cores,
    # where a 20 ms gap between states is the machine's load, not a lost robot.
    return run_on_robot(file, sim.host, realtime=False, watchdog=0.5, **kw)


def test_joint_hold_tracks_and_matches_its_replay(sim_robot, tmp_path):
    """2 s joint-space hold with ARINNSE: bounded error; the log is a DigitalResult; the replay agrees."""
    from phrikit.hardware import replay
    from phrikit.simulation import DigitalResult

    done = run(sim_robot, HOLD, out=tmp_path)
    assert done.stop == "" and done.result.status == "completed", done.stop
    log = DigitalResult.load(done.path)
    # 2 s on the robot's clock; one tick per period while the loop keeps up (a loaded machine misses some).
    assert 1.998 <= log.t[-1] < 2.0 and len(log.t) + log.info["timing"]["missed"] == 2000
    np.testing.assert_allclose(log.t, log.signals["t_true"])
    # Holding still: the error stays under 5 mrad (the controller's own resolution on this arm).
    assert np.abs(log.q - log.q_r).max() < 5e-3
    timing = log.info["timing"]
    assert {"compute_p50_us", "compute_p99_us", "compute_p999_us", "compute_max_us", "period_mean_us"} <= set(timing)
    assert log.signals["compute_s"].shape == log.t.shape
    assert log.info["gravity"].startswith("model-free")
    _, report = replay(done.path)
    # Same metric within 5 mrad: friction (franky-sim's, not in phrikit's model) and timing are the differences.
    assert abs(report["tracking_max_robot"] - report["tracking_max_replay"]) < 5e-3
    assert report["q_rms_difference"] < 5e-3
    # The log is a result phrikit audit reads: its TCP speed is |J(q) qdot| of the logged samples, computed here
    # with the FR3 model on its own.
    import jax
    from typer.testing import CliRunner

    import phrikit as pk
    from phrikit.cli.main import app

    audited = CliRunner().invoke(app, ["audit", str(done.path), "--robot", str(HOLD), "--out", str(tmp_path / "audit"),
                                       "--no-figures"])
    assert audited.exit_code == 0, audited.output
    audit = json.loads((tmp_path / "audit" / "audit.json").read_text())["runs"]["ARINNSE"]
    assert audit["status"] == "completed"
    arm = pk.franka_fr3()
    speed = np.linalg.norm(np.einsum("kij,kj->ki", np.asarray(jax.vmap(arm.jacobian)(log.q)), log.qdot), axis=1)
    np.testing.assert_allclose(audit["audit"]["peak_speed_m_s"], speed.max(), rtol=1e-9)
    # And the figures and the report's indices (on the robot's clock, which a missed period leaves uneven).
    from phrikit.analysis.metrics import performance_indices
    from phrikit.analysis.plots import plot_result

    assert len(plot_result(log, "overview").axes) > 1
    for joint in performance_indices(log, window=1.0).values():
        assert np.isfinite(list(joint.values())).all() and joint["E2a_e"] <= joint["max_e"]


def test_model_based_law_gets_the_robot_gravity_subtracted(sim_robot):
    """PD + gravity holds only if its model gravity is not added twice (the robot adds its own).

    Run without the momentum observer (``observer=False``): its channels are NaN, the rest is as always.
    """
    from phrikit.errors import ParameterError
    from phrikit.hardware import run_on_robot

    with pytest.raises(ParameterError, match="observer"):
        run_on_robot(HOLD, sim_robot.host, force="observer", observer=False)
    done = run(sim_robot, HOLD, controller="PD", duration=1.0, observer=False)
    assert done.result.status == "completed", done.stop
    assert done.result.info["gravity"].startswith("model-based")
    assert np.abs(done.result.q - done.result.q_r).max() < 5e-3
    sent, tau, g = (done.result.signals[k] for k in ("tau_sent", "tau_command", "g_robot"))
    np.testing.assert_allclose(sent, tau - g, atol=1e-9)
    assert done.result.info["observer"] is False
    assert np.isnan(done.result.signals["F_observer"]).all() and np.isnan(done.result.signals["tau_ext"]).all()


def test_admittance_tracks_and_robot_compare_replays_it(sim_robot, tmp_path):
    """2 s task-space admittance with ARINNSE, no push: bounded errors; `phrikit robot compare`'s replay agrees."""
    from typer.testing import CliRunner

    from phrikit.cli.main import app

    done = run(sim_robot, ADMITTANCE, out=tmp_path)
    r = done.result
    assert r.status == "completed", done.stop
    # franky-sim's O_F_ext_hat_K is zero: the reference stays at the path, the TCP within 1 mm of it.
    assert np.abs(r.x_r - r.x_d).max() < 1e-9
    assert np.abs(r.x - r.x_d).max() < 1e-3 and np.abs(r.q - r.q_r).max() < 2e-3
    compared = CliRunner().invoke(app, ["robot", "compare", str(done.path)])
    assert compared.exit_code == 0, compared.output
    report = {k: float(x) for k, x in (line.split(": ") for line in compared.output.strip().splitlines())}
    # The same metrics within 1 mrad (measured 0.13 mrad on the robot, 0.06 in the replay, 0.03 mrad RMS apart:
    # franky-sim's joint friction, not in phrikit's model, and its missed periods are the difference), and the
    # control effort within 0.5 N m RMS (measured 0.08 N m).
    assert report["samples"] == len(r.t)  # every logged tick compared
    assert abs(report["tracking_max_robot"] - report["tracking_max_replay"]) < 1e-3
    assert report["q_rms_difference"] < 1e-3 and report["U_rms_difference"] < 0.5
    # The report carries the robot run's timing: compute p50 to max, the achieved period, the missed periods.
    for key in ("compute_p50_us", "compute_p99_us", "compute_p999_us", "compute_max_us", "period_mean_us",
                "period_std_us", "missed"):
        assert report[f"{key}_robot"] == pytest.approx(r.info["timing"][key], rel=1e-5)


PUSH = ([0.0, 15.0, 0.0], 0.5, 1.5)


@pytest.mark.parametrize("sim_robot", [{"host": "127.0.0.3", "push": PUSH}], indirect=True)
def test_push_yields_and_the_observer_sees_it(sim_robot, tmp_path):
    """A half-sine 15 N push along +y in the simulator's physics: x_r yields along +y, the observer sees it."""
    done = run(sim_robot, ADMITTANCE, force="observer", duration=2.0, out=tmp_path)
    r = done.result
    assert r.status == "completed", done.stop
    yielded = r.x_r[:, 1] - r.x_d[:, 1]
    assert yielded.max() > 0.02 and yielded.min() > -0.01
    # The applied push at the observer's time (the robot's clock: motion time), compared around the pulse's peak.
    t = r.t
    amplitude, t0, t1 = np.asarray(PUSH[0]), PUSH[1], PUSH[2]
    applied = np.where(((t >= t0) & (t <= t1))[:, None], amplitude * np.sin(np.pi * (t - t0) / (t1 - t0))[:, None], 0.0)
    peak = (t > 0.8) & (t < 1.2)
    error = np.linalg.norm(r.signals["F_observer"][peak] - applied[peak], axis=1)
    # What the observer cannot know, computed independently: franky-sim's joint friction (the FR3 file's
    # frictionloss f_j, 0.25-1.14 N m) is not in its model; at the TCP a joint's loss is at most
    # f_j |pinv(J^T) e_j| (N), all at once in the worst case (about 7.5 N at this pose). Its first-order lag
    # (gain 50 1/s) adds at most |dF/dt|max / gain = 15 pi / 50 = 0.94 N.
    import phrikit as pk

    arm = pk.franka_fr3()
    loss = np.asarray(arm.frictionloss)
    bound = [np.sum(loss * np.linalg.norm(np.linalg.pinv(np.asarray(arm.jacobian(q)).T), axis=0))
             for q in r.q[peak][::20]]
    lag = np.pi * np.linalg.norm(amplitude) / (t1 - t0) / 50.0
    assert error.max() < max(bound) + lag
    # And the push is seen where it acts: along +y, most of its 15 N at the peak.
    assert np.mean(r.signals["F_observer"][peak][:, 1]) > amplitude[1] - max(bound)


def test_nan_reading_faults_and_stops_within_one_tick(sim_robot):
    def source(state, k):
        return np.full(3, np.nan) if k >= 300 else np.zeros(3)

    done = run(sim_robot, HOLD, force=source, duration=2.0)
    r = done.result
    assert r.status == "fault" and "F_h is NaN" in done.stop
    assert len(r.t) == 301  # the faulted tick is the last one
    assert r.signals["fault"][-1] != 0 and np.all(r.signals["fault"][:-1] == 0)
    assert np.all(r.signals["tau_sent"][-1] == 0)


def test_force_above_the_emergency_stop_stops_the_arm(sim_robot):
    def source(state, k):
        return np.array([0.0, 60.0, 0.0]) if k >= 200 else np.zeros(3)

    done = run(sim_robot, ADMITTANCE, force=source, duration=2.0)
    assert done.result.status == "stopped" and done.stop.startswith("emergency stop"), done.stop
    assert len(done.result.t) < 260


@pytest.mark.parametrize("sim_robot", [{"host": "127.0.0.4", "q0": [0.0, 0.0, 0.0, -0.2, 0.0, 1.57, 0.785]}],
                         indirect=True)
def test_preflight_refuses_a_start_outside_the_limits(sim_robot, tmp_path):
    from typer.testing import CliRunner

    from phrikit.cli.main import app

    result = CliRunner().invoke(app, ["robot", "run", str(HOLD), "--robot-ip", sim_robot.host, "--no-realtime",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "start pose: joint 4 at -0.200 rad" in result.output
    assert "error: preflight failed" in result.output
    assert not list(tmp_path.glob("*.npz"))  # no motion, so no log


def test_missed_states_trip_the_watchdog(sim_robot):
    """The robot's states stop (the simulator frozen, as a cut cable): the watchdog ends the run with its line."""
    resume = threading.Timer(1.5, sim_robot.resume)  # libfranka's own stop needs the robot back to answer

    def source(state, k):
        if k == 200:
            sim_robot.pause()
            resume.start()
        return np.zeros(3)

    try:
        done = run(sim_robot, HOLD, force=source, duration=3.0)
    finally:
        resume.cancel()
    r = done.result
    assert done.stop.startswith("watchdog: no robot state for") and "after tick 201" in done.stop, done.stop
    assert r.status == "fault" and len(r.t) == 201  # the run so far, up to the last state the robot sent
    assert r.info["tau_at_stop"] == [0.0] * 7


def test_a_lost_connection_is_libfranka_s_stop(sim_robot):
    """The robot's server dies mid-run: libfranka ends the motion and its reason is the stop line."""

    def source(state, k):
        if k == 200:
            os.kill(sim_robot.pid, signal.SIGKILL)
        return np.zeros(3)

    # A watchdog longer than libfranka's own reaction, so the connection's loss is libfranka's to report.
    from phrikit.hardware import run_on_robot

    done = run_on_robot(HOLD, sim_robot.host, realtime=False, watchdog=5.0, force=source, duration=3.0)
    r = done.result
    assert done.stop.startswith("libfranka: ") and r.status == "fault", done.stop
    assert 201 <= len(r.t) < 260 and r.info["tau_at_stop"] == [0.0] * 7


def test_ctrl_c_stops_the_robot_saves_the_run_and_leaves_no_process(sim_robot, tmp_path):
    """SIGINT to `phrikit robot run`: zero torque, the robot's stop, the log so far, one line, exit 130."""
    proc = subprocess.Popen(
        [sys.executable, "-c", "from phrikit.cli.main import main; main()", "robot", "run", str(HOLD),
         "--robot-ip", sim_robot.host, "--no-realtime", "--controller", "PD", "--duration", "60", "--out",
         str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        lines = []
        while not any("runs for 60 s on the robot" in line for line in lines):
            line = proc.stderr.readline()
            assert line, "".join(lines) + proc.stderr.read()
            lines.append(line)
        time.sleep(0.5)  # half a second of motion
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = "".join(lines) + rest
    assert proc.returncode == 130, err
    assert err.count("stopped by Ctrl-C") == 1 and "Traceback" not in err, err
    from phrikit.simulation import DigitalResult

    log = DigitalResult.load(tmp_path / "robot_PD.npz")
    assert log.status == "stopped" and log.message == "stopped by Ctrl-C" and 0.1 < log.t[-1] < 30
    assert log.info["tau_at_stop"] == [0.0] * 7
