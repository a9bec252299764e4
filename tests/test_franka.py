"""phrikit.hardware.franka against franky-sim (libfranka's protocol on loopback, MuJoCo physics, an FR3).

Each test starts its own simulated robot in a child process and checks that
no child process is left when it is stopped. Without the ``[robot]`` extra the
tests skip; in CI (``CI=true``) they fail instead, as .ci/run installs it.
These runs are real time (about 2 s of robot time each, slower on a loaded
machine since franky-sim steps in Python), so the default test run leaves
them out and .ci/run runs them alone after it (``-m realtime -n 0``).
"""

from __future__ import annotations

import os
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


def test_model_based_law_gets_the_robot_gravity_subtracted(sim_robot):
    """PD + gravity holds only if its model gravity is not added twice (the robot adds its own)."""
    done = run(sim_robot, HOLD, controller="PD", duration=1.0)
    assert done.result.status == "completed", done.stop
    assert done.result.info["gravity"].startswith("model-based")
    assert np.abs(done.result.q - done.result.q_r).max() < 5e-3
    sent, tau, g = (done.result.signals[k] for k in ("tau_sent", "tau_command", "g_robot"))
    np.testing.assert_allclose(sent, tau - g, atol=1e-9)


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
