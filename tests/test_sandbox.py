"""The sandbox: sessions (fake clock), the message schema and the server through Starlette's TestClient.

The compiled frame program is shared by every session of the process (one per
controller type and digital on/off), so these tests compile ARINNSE, RISE and
the digital ARINNSE loop once each.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import socket

import numpy as np
import pytest
from starlette.testclient import TestClient

from conftest import assert_clean_failure, invoke
from phrikit.errors import ParameterError
from phrikit.sandbox import messages as msg
from phrikit.sandbox import server
from phrikit.sandbox.server import Recordings, apply, create_app
from phrikit.sandbox.session import COLUMNS, MAX_CATCH_UP, SandboxConfig, Session
from phrikit.simulation import SimulationResult


@pytest.fixture(scope="module")
def config():
    return SandboxConfig.from_experiment("paper_hri")


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def run_frames(session, clock, n, step=1 / 60):
    for _ in range(n):
        clock.now += step
        state = session.frame()
    return state


# --- the session, on a fake clock ----------------------------------------------------


def test_frame_runs_elapsed_ticks_caps_catch_up_and_reports_it(config):
    clock = FakeClock()
    s = Session(config, clock=clock)
    state = run_frames(s, clock, 3, step=0.01)
    assert state["ticks"] == 30 and abs(state["t"] - 0.029) < 1e-9  # the row of the last tick, at its start
    assert state["dropped_ms"] == 0 and not state["behind"]
    clock.now += 0.5  # the machine stalled for half a second
    state = s.frame()
    assert state["ticks"] == 30 + MAX_CATCH_UP
    assert state["dropped_ms"] == pytest.approx(500 - MAX_CATCH_UP, abs=1)
    assert state["behind"]


def test_spring_force_points_at_the_cursor_and_is_clipped(config):
    clock = FakeClock()
    s = Session(config, clock=clock)
    x0 = np.array(run_frames(s, clock, 1)["x"])
    s.grab, s.cursor = True, x0 + np.array([0.05, 0.0])
    state = run_frames(s, clock, 1, step=0.002)
    # k = 20 N/m times 5 cm, along +x (the arm has had 2 ms to move).
    np.testing.assert_allclose(state["F_h"], [1.0, 0.0], atol=2e-3)
    s.cursor = x0 + np.array([3.0, 4.0])  # 100 N asked for: clipped to 5 N along the pull
    F = np.array(run_frames(s, clock, 1, step=0.002)["F_h"])
    assert np.linalg.norm(F) == pytest.approx(5.0, rel=1e-9)
    np.testing.assert_allclose(F / 5.0, [0.6, 0.8], atol=2e-3)


def test_the_files_safety_layer_runs_in_the_session(config):
    """hri_operator's reference.safety (a workspace box with x_r <= 0.278 m, 1.2 mm beyond x_d(0)) holds
    against a 4 N pull along +x, which takes the plain paper_hri session's reference centimetres past it."""
    box_x = 0.278
    ends = {}
    for cfg in (config, SandboxConfig.from_experiment("hri_operator")):
        clock = FakeClock()
        s = Session(cfg, clock=clock)
        x0 = np.array(run_frames(s, clock, 1)["x"])
        s.grab, s.cursor = True, x0 + np.array([0.2, 0.0])
        x_r = [run_frames(s, clock, 1)["x_r"][0] for _ in range(90)]  # 1.5 s
        ends[bool(cfg.shapers)] = np.array(x_r)
    assert [type(x).__name__ for x in SandboxConfig.from_experiment("hri_operator").shapers] == ["SafetyLayer"]
    assert np.max(ends[True]) <= box_x + 1e-9
    assert np.max(ends[False]) > box_x + 0.01


def test_session_matches_the_digital_simulator_on_an_ideal_loop(config):
    """No push: the sandbox's ticks are the ideal 1 kHz digital loop phrikit.simulate runs."""
    import phrikit as pk
    from phrikit.digital import DigitalLoop
    from phrikit.interaction import Interaction
    from phrikit.trajectories import Sinusoid

    clock = FakeClock()
    s = Session(config, clock=clock)
    s.start_recording()
    run_frames(s, clock, 5, step=0.1)  # 0.5 s, 100 ticks a frame
    rec = s.stop_recording()
    loop = s.sandbox.guard
    result = pk.simulate(
        config.robot, loop.controller, loop.reference, interaction=Interaction(disturbance=Sinusoid(10.0, 1.0, dim=2)),
        q0=config.q0, qdot0=np.zeros(2), t_final=0.5, dt=1e-3, digital=DigitalLoop(period=1e-3),
    )
    assert rec.t.shape == (500,)
    for name in ("q", "qdot", "x_r", "U", "beta"):
        np.testing.assert_allclose(getattr(rec, name), getattr(result, name)[:500], rtol=1e-9, atol=1e-9,
                                   err_msg=name)


#: The energy tank turned on half way up its switch band (T1): gain 0.5 and damping d_max / 2 = 100 N s/m
#: (beside the paper's Cd = 10) from the start, filled by what that damping dissipates.
TANK = {"initial": 0.15, "lower": 0.1, "band": 0.1}


def _with_tank(tmp_path, values):
    """experiments/paper_hri.yaml with ``reference.tank: values`` (the file's form of the page's tank)."""
    from phrikit.experiments import resolve_experiment

    text = resolve_experiment("paper_hri").read_text()
    line = "  F_d: [0.0, 0.0]"
    assert text.count(line) == 1
    path = tmp_path / "paper_hri_tank.yaml"
    path.write_text(text.replace(line, line + "\n  tank: " + json.dumps(values)))
    return path


def test_turning_the_tank_on_changes_the_session_as_simulate_runs_the_files_tank(config, tmp_path):
    """A 0.5 s pull of the mouse spring (5 cm at 20 N/m: 1 N along +x) with the energy tank turned on by the
    page's ``tank`` message is phrikit.simulate's ideal 1 kHz digital run of paper_hri with that
    ``reference.tank`` (built from the file by the experiment runner) and the same spring as its operator, to
    1e-9 m and 1e-9 J; the tank acts (its damping holds x_r back to under half of the plain session's yield),
    its balance ``level + drained - filled = initial`` holds to 1e-9, and the page gets its level."""
    import phrikit as pk
    from phrikit.digital import DigitalLoop
    from phrikit.experiments import load_experiment
    from phrikit.experiments.runner import build_reference
    from phrikit.interaction import Interaction
    from phrikit.sandbox.session import LAYER_SIGNALS, MouseSpring
    from phrikit.trajectories import Sinusoid

    runs = {}
    for on in (False, True):
        clock = FakeClock()
        s = Session(config, clock=clock)
        if on:
            reply = apply(s, msg.parse(json.dumps({"type": "tank", "enabled": True, **TANK})), None)
            assert reply["config"]["shapers"]["tank"] == {**reply["config"]["shapers"]["tank"], "enabled": True}
        pull = s.cursor + np.array([0.05, 0.0])
        s.grab, s.cursor = True, pull
        s.start_recording()
        state = run_frames(s, clock, 5, step=0.1)  # 500 ticks
        runs[on] = (s, s.stop_recording(), state)
    s, rec, state = runs[True]
    plain, plain_state = runs[False][1], runs[False][2]
    spring = MouseSpring(pull, np.ones(2), np.asarray(1.0), np.asarray(config.stiffness),
                         np.asarray(config.max_force))
    reference = build_reference(load_experiment(_with_tank(tmp_path, TANK)).reference)
    assert [type(x).__name__ for x in reference.shapers] == ["EnergyTank"]
    result = pk.simulate(
        config.robot, s.sandbox.guard.controller, reference, q0=config.q0, qdot0=np.zeros(2), t_final=0.5,
        dt=1e-3, interaction=Interaction(disturbance=Sinusoid(10.0, 1.0, dim=2), operator=spring),
        digital=DigitalLoop(period=1e-3),
    )
    assert rec.t.shape == (500,) and result.status == "completed"
    for name in ("q", "x_r", "F_h"):
        np.testing.assert_allclose(getattr(rec, name), getattr(result, name)[:500], rtol=0, atol=1e-9, err_msg=name)
    assert set(rec.outer) == {k for k in LAYER_SIGNALS if k.startswith("tank_")}
    for name in rec.outer:
        np.testing.assert_allclose(rec.outer[name], result.outer[name][:500], rtol=1e-9, atol=1e-9, err_msg=name)
    o = rec.outer
    np.testing.assert_allclose(o["tank_level"] + o["tank_drained"] - o["tank_filled"], TANK["initial"], rtol=1e-9)
    assert np.max(o["tank_gain"]) < 0.6 and np.min(o["tank_damping"]) > 80.0  # acting all along
    yielded = {k: np.max(r.x_r[:, 0] - r.x_d[:, 0]) for k, r in (("plain", plain), ("tank", rec))}
    assert yielded["plain"] > 1e-4 and yielded["tank"] < 0.5 * yielded["plain"], yielded
    # The page's stream: the tank's signals where it is on, null for the layers that are off.
    assert state["layers"]["tank_level"] == pytest.approx(o["tank_level"][-1], abs=1e-12)
    assert state["layers"]["observer_energy"] is None and set(plain_state["layers"].values()) == {None}
    assert plain.outer == {}
    json.dumps(state, allow_nan=False)


@pytest.mark.parametrize(("body", "said"), [
    ({"type": "tank", "enabled": True, "initial": 9.5},
     "tank.initial = 9.5 is invalid: a number > lower = 0.1 J and <= upper = 5 J"),
    ({"type": "tank", "enabled": True, "upper": 0.2},
     "tank.upper = 0.2 is invalid: a number >= lower + 2 band = 0.3 J"),
    ({"type": "tank", "enabled": True, "port": "both"}, "tank.port = 'both' is invalid: 'measured' or 'admittance'"),
    ({"type": "observer", "enabled": True, "time_constant": -0.5},
     "observer.time_constant = -0.5 is invalid: a number > 0"),
    ({"type": "variable_admittance", "enabled": True, "min_ratio": -2.5},
     "variable_admittance.min_ratio = -2.5 is invalid: a number from -1 to 1"),
])
def test_a_bad_layer_value_is_one_message_naming_field_value_and_range(config, body, said):
    s = Session(config)
    program, before = s.program, s.config
    with pytest.raises(ParameterError) as err:
        apply(s, msg.parse(json.dumps(body)), None)
    assert str(err.value).startswith(said) and "\n" not in str(err.value), str(err.value)
    assert s.program is program and s.config is before and getattr(s.config, body["type"]) is None


def test_the_layer_controls_are_the_components_parameters(config):
    """The page's controls for the passivity layers (config.shapers) are each component's PARAMETERS, with
    their units, allowed values and ``__init__`` defaults: nothing written twice."""
    import inspect as ins

    from phrikit.interaction import EnergyTank, PassivityObserver, VariableAdmittance

    shapers = config.describe()["shapers"]
    assert list(shapers) == ["modes", "variable_admittance", "tank", "observer", "safety"]  # the files' chain order
    for name, cls in (("tank", EnergyTank), ("observer", PassivityObserver), ("variable_admittance",
                                                                             VariableAdmittance)):
        taken = ins.signature(cls.__init__).parameters
        c = shapers[name]
        assert not c["enabled"] and c["component"].endswith(cls.__name__)
        assert c["values"] == {p.name: taken[p.name].default for p in cls.PARAMETERS}
        assert c["units"] == {p.name: p.unit for p in cls.PARAMETERS}
        assert c["allowed"] == {p.name: p.what_is_allowed for p in cls.PARAMETERS}
        fields = set(getattr(msg, f"{cls.__name__}Message").model_fields) - {"type", "enabled"}
        assert fields == {p.name for p in cls.PARAMETERS}


def faulting_session(config):
    """Issue #20 item 10: Md = 0.1 kg, Cd = Gd = 0 and a 500 N/m, 50 N mouse spring (all within the bounds),
    pulled 20 cm in +x: the loop faults within a few tens of milliseconds."""
    cfg = dataclasses.replace(config, Md=np.array([0.1, 0.1]), Cd=np.zeros(2), Gd=np.zeros(2), stiffness=500.0,
                              max_force=50.0)
    clock = FakeClock()
    s = Session(cfg, clock=clock)
    x0 = np.array(run_frames(s, clock, 1)["x"])
    s.grab, s.cursor = True, x0 + np.array([0.2, 0.0])
    return s, clock


def test_a_faulted_session_brakes_the_arm_and_streams_the_torque_sent(config):
    s, clock = faulting_session(config)
    for _ in range(30):  # 0.5 s
        state = run_frames(s, clock, 1)
        if state["fault"]:
            break
    assert state["fault"] != 0 and state["fault_reason"] and state["fault_hint"]
    s.start_recording()
    frozen = state["q"]
    for _ in range(60):  # 1 s more, the spring still pulling and the disturbance still on
        state = run_frames(s, clock, 1)
        # The brakes hold the arm where it faulted; the safe torque (zero) is what the stream says was sent,
        # while U is the law's output, sent to nothing.
        assert state["q"] == frozen and state["fault"] != 0
        assert state["tau"] == [0.0, 0.0] and "U" in state
        assert np.linalg.norm(state["F_h"]) > 1.0
    assert np.all(np.asarray(s.carry_tree().x)[2:4] == 0.0)  # qdot of the plant
    rec = s.stop_recording()
    assert rec.status != "completed" and np.all(rec.tau == 0.0) and np.all(rec.qdot == 0.0)
    json.dumps(state, allow_nan=False)
    s.reset()  # and Reset starts it again
    assert run_frames(s, clock, 3)["fault"] == 0


def test_non_finite_values_are_streamed_as_null(config):
    """A law whose output is NaN (Fault.CONTROL_NOT_FINITE) must not make the state message invalid JSON."""
    clock = FakeClock()
    s = Session(config, clock=clock)
    run_frames(s, clock, 1)
    s.last = s.last.copy()
    s.last[COLUMNS["U"]] = [np.nan, np.inf]
    state = s.message()
    assert state["U"] == [None, None]
    json.loads(json.dumps(state, allow_nan=False))


# --- recording caps ------------------------------------------------------------------


def record(session, action, recordings):
    return apply(session, msg.parse(json.dumps({"type": "record", "action": action})), recordings)


def test_recordings_per_session_are_capped(config, tmp_path):
    """300 start/stop pairs in a row save at most max_recordings files, then each start is refused by name."""
    clock = FakeClock()
    s = Session(config, clock=clock)
    recordings = Recordings(tmp_path, per_session=3)
    replies = []
    for _ in range(300):
        replies.append(record(s, "start", recordings))
        run_frames(s, clock, 1, step=0.004)
        replies.append(record(s, "stop", recordings))
    saved = [r for r in replies if r["type"] == "recorded"]
    assert len(saved) == 3 and len(list(tmp_path.glob("*.npz"))) == 3
    assert saved[-1]["saved"] == 3 and saved[-1]["max_recordings"] == 3
    refused = [r for r in replies if r["type"] == "error" and "--max-recordings 3" in r["message"]]
    assert len(refused) == 297 and s.recording is None
    s.reset()  # a reset does not start the count again
    assert "--max-recordings" in record(s, "start", recordings)["message"]
    assert "off" in record(Session(config), "start", Recordings(tmp_path, per_session=0))["message"]


def test_the_folders_size_is_capped(config, tmp_path):
    clock = FakeClock()
    s = Session(config, clock=clock)
    # A file that takes the folder over the cap is not kept.
    tiny = Recordings(tmp_path, max_mb=1e-3)  # 1 kB: less than one recording
    assert record(s, "start", tiny)["type"] == "recording"
    run_frames(s, clock, 3)
    reply = record(s, "stop", tiny)
    assert reply["type"] == "error" and "--max-record-mb 0.001" in reply["message"]
    assert list(tmp_path.iterdir()) == [] and s.saved_recordings == 0
    # A folder already at the cap (earlier runs' recordings count) refuses the start.
    (tmp_path / "sandbox-earlier.npz").write_bytes(b"x" * 2000)
    reply = record(s, "start", tiny)
    assert reply["type"] == "error" and str(tmp_path) in reply["message"] and "MB" in reply["message"]
    assert s.recording is None
    # Under the cap, it saves.
    assert record(s, "start", Recordings(tmp_path, max_mb=1.0))["type"] == "recording"
    run_frames(s, clock, 3)
    assert record(s, "stop", Recordings(tmp_path, max_mb=1.0))["type"] == "recorded"


@pytest.mark.parametrize(("option", "value"), [("max_recordings", -1), ("max_recordings", 2.5),
                                               ("max_record_mb", 0), ("max_record_mb", "big")])
def test_recording_caps_are_checked(config, option, value):
    with pytest.raises(ParameterError, match=option):
        create_app(config, warm=False, **{option: value})


def test_the_commands_recording_defaults_are_the_servers():
    from phrikit.cli import sandbox as cli

    defaults = inspect.signature(cli.sandbox).parameters
    assert defaults["max_recordings"].default == server.MAX_RECORDINGS == cli.MAX_RECORDINGS
    assert defaults["max_record_mb"].default == server.MAX_RECORD_MB == cli.MAX_RECORD_MB


@pytest.mark.parametrize("flag", ["--max-recordings", "--max-record-mb"])
def test_bad_recording_flags_are_refused(flag):
    result = invoke("sandbox", flag, "-1")
    assert result.exit_code == 2 and f"Invalid value for '{flag}'" in result.output, result.output


def test_the_test_client_runs_on_httpx2():
    """Starlette 1.2 and later run TestClient on httpx2, and warn (StarletteDeprecationWarning, a UserWarning)
    when only httpx is installed: the test extra installs httpx2."""
    import starlette
    import starlette.testclient as testclient

    assert tuple(int(p) for p in starlette.__version__.split(".")[:2]) >= (1, 2)
    assert testclient.httpx.__name__ == "httpx2"


# --- the command: binding ------------------------------------------------------------


def test_a_port_in_use_is_one_line_naming_port_and_no_url(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = invoke("sandbox", "--port", port, "--record-dir", tmp_path)
    assert_clean_failure(result, "--port", str(port), "in use")
    assert "http://" not in result.output


def test_the_url_is_printed_once_the_socket_is_bound(monkeypatch, tmp_path):
    import jax
    import uvicorn

    served = {}

    def run(self, sockets=None):
        served["bound"] = [s.getsockname() for s in sockets or []]

    monkeypatch.setattr(uvicorn.Server, "run", run)
    was = jax.config.values["jax_cpu_enable_async_dispatch"]
    try:
        result = invoke("sandbox", "--port", 0, "--record-dir", tmp_path)  # 0: a free port
    finally:
        jax.config.update("jax_cpu_enable_async_dispatch", was)
    assert result.exit_code == 0, result.output
    [(host, port)] = served["bound"]
    assert host == "127.0.0.1" and port > 0 and f"open http://{host}:{port}/" in result.output


# --- the message schema --------------------------------------------------------------


def test_every_message_type_parses():
    good = {
        "pointer": {"x": 0.3, "y": 0.4, "down": True},
        "controller": {"name": "SMC", "gains": {"lam": [5, 5], "beta": 1.5, "boundary_layer": 0}},
        "admittance": {"Md": [10, 10], "Cd": [10, 10], "Gd": [1, 1]},
        "disturbance": {"amplitude": [10, 10], "omega": 1},
        "spring": {"stiffness": 20, "max_force": 5},
        "digital": {"enabled": True},
        "safety": {"enabled": True, "speed_limit": 0.5, "box_upper": [0.3, 0.5]}, "modes": {"enabled": False},
        "tank": {"enabled": True, "initial": 0.5, "port": "admittance"}, "observer": {"enabled": False},
        "variable_admittance": {"enabled": True, "min_ratio": 0.5},
        "pause": {}, "resume": {}, "reset": {}, "speed": {"value": 0.5}, "record": {"action": "start"}, "ping": {},
    }
    assert set(good) == set(msg.TYPES)
    for kind, body in good.items():
        assert msg.parse(json.dumps({"type": kind, **body})).type == kind


@pytest.mark.parametrize(("text", "said"), [
    ('{"type": "pointer", "x": 0.3, "y": 0.4, "down": true, "extra": 1}', "extra"),
    ('{"type": "controller", "name": "RISE", "gains": {"ks": 5000, "beta": 1, "xi": 1, "eta": [1, 1]}}',
     "controller.RISE.gains.ks"),
    ('{"type": "admittance", "Md": [0, 1], "Cd": [1, 1], "Gd": [1, 1]}', "admittance.Md.0"),
    ('{"type": "pointer", "x": NaN, "y": 0, "down": true}', "pointer.x = nan"),
    ('{"type": "launch_missiles"}', "one of pointer"),
    ('{"type": "pointer", "x": "0.3", "y": 0, "down": true}', "pointer.x"),
    ("[1, 2]", "message"),
    ('{"type": "speed", "value": 7}', "speed.value"),
])
def test_bad_messages_name_the_field(text, said):
    with pytest.raises(ValueError, match=said.replace(".", r"\.")):
        msg.parse(text)


def test_a_bad_speed_lists_each_allowed_value_once():
    with pytest.raises(ValueError, match=r"speed\.value") as err:
        msg.parse('{"type": "speed", "value": 7}')
    listed = [float(x) for x in re.findall(r"\d+(?:\.\d+)?", str(err.value).split("invalid:")[1])]
    assert sorted(listed) == sorted(msg.SPEEDS) and len(set(listed)) == len(listed)
    with pytest.raises(ValueError, match=r"speed\.value"):
        msg.parse('{"type": "speed", "value": true}')  # strict: a boolean is not 1
    for speed in msg.SPEEDS:
        assert msg.parse(json.dumps({"type": "speed", "value": speed})).value == speed


def test_oversize_message_is_refused_before_parsing():
    with pytest.raises(ValueError, match="at most 4096"):
        msg.parse('{"type": "ping", "pad": "' + "x" * 5000 + '"}')


# --- the server ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def client(config, tmp_path_factory):
    app = create_app(config, max_sessions=3, rate_limit=1e6, burst=10**6, record_dir=tmp_path_factory.mktemp("rec"))
    with TestClient(app) as c:
        yield c


def next_reply(ws, limit=2000):
    """The next message that is not a streamed state."""
    for _ in range(limit):
        m = ws.receive_json()
        if m["type"] != "state":
            return m
    raise AssertionError("no reply")


def next_state(ws, skip=1):
    for _ in range(1000):
        m = ws.receive_json()
        if m["type"] == "state":
            skip -= 1
            if skip <= 0:
                return m
    raise AssertionError("no state")


def test_page_and_static_files_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and "app.js" in page.text
    for name in ("app.js", "style.css"):
        assert client.get(f"/static/{name}").status_code == 200
    # Nothing from elsewhere: no URL with a host in the page or its script.
    for text in (page.text, client.get("/static/app.js").text):
        assert "http://" not in text.replace('"ws://"', "") and "https://" not in text
    assert client.get("/records/../../etc/passwd").status_code == 404


def test_life_cycle_and_session_cap(client):
    assert client.get("/health").json()["sessions"] == 0
    with client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
        hello = a.receive_json()
        assert hello["type"] == "hello" and hello["config"]["controller"] == "ARINNSE"
        assert b.receive_json()["type"] == "hello"
        assert client.get("/health").json() == {"sessions": 2, "max_sessions": 3}
        t1 = next_state(a)["t"]
        assert next_state(a, skip=5)["t"] > t1  # time runs
        with client.websocket_connect("/ws") as c:
            c.receive_json()
            with client.websocket_connect("/ws") as d:  # the fourth: refused, closed with 1013
                refused = d.receive_json()
                assert refused["type"] == "error" and "at most 3 sessions" in refused["message"]
                with pytest.raises(Exception) as closed:
                    d.receive_json()
                assert getattr(closed.value, "code", None) == 1013
    # Every disconnected client freed its session.
    for _ in range(100):
        if client.get("/health").json()["sessions"] == 0:
            break
    assert client.get("/health").json()["sessions"] == 0


def test_every_message_type_through_the_socket(client, tmp_path):
    with client.websocket_connect("/ws") as ws:
        hello = ws.receive_json()
        assert set(hello["types"]) == set(msg.TYPES)

        def send(obj):
            ws.send_text(json.dumps(obj))
            return next_reply(ws)

        assert send({"type": "ping"}) == {"type": "pong"}
        reply = send({"type": "admittance", "Md": [1, 1], "Cd": [10, 10], "Gd": [10, 10]})
        assert reply["type"] == "config" and reply["config"]["admittance"]["Gd"] == [10.0, 10.0]
        assert send({"type": "spring", "stiffness": 40, "max_force": 3})["config"]["spring"]["stiffness"] == 40
        assert send({"type": "disturbance", "amplitude": [0, 0], "omega": 1})["config"]["disturbance"]["amplitude"] \
            == [0.0, 0.0]
        assert send({"type": "record", "action": "start"})["type"] == "recording"
        x = next_state(ws)["x"]
        ws.send_text(json.dumps({"type": "pointer", "x": x[0] + 0.05, "y": x[1], "down": True}))
        pushed = next_state(ws, skip=30)
        assert pushed["grab"] and pushed["F_h"][0] > 0.1 and pushed["x_r"][0] > pushed["x_d"][0] + 1e-3
        ws.send_text(json.dumps({"type": "pointer", "x": x[0], "y": x[1], "down": False}))
        assert next_state(ws, skip=3)["F_h"] == [0.0, 0.0]
        reply = send({"type": "controller", "name": "RISE", "gains": {"ks": 20, "beta": 5.8, "xi": 20, "eta": [2, 2]}})
        assert reply["config"]["controller"] == "RISE" and reply["config"]["gains"]["RISE"]["eta"] == [2.0, 2.0]
        state = next_state(ws, skip=5)
        assert state["fault"] == 0 and state["W_hat_norm"] == 0.0  # RISE has no network
        reply = send({"type": "digital", "enabled": True, "torque_limit": [60, 16]})
        assert reply["config"]["digital"]["enabled"] is True
        assert next_state(ws, skip=5)["fault"] == 0
        assert send({"type": "digital", "enabled": False})["config"]["digital"]["enabled"] is False
        assert send({"type": "speed", "value": 0.5})["speed"] == 0.5
        assert send({"type": "pause"})["paused"] is True
        t_paused = next_state(ws, skip=2)["t"]
        assert next_state(ws, skip=5)["t"] == t_paused
        assert send({"type": "resume"})["paused"] is False
        assert next_state(ws, skip=5)["t"] > t_paused
        recorded = send({"type": "record", "action": "stop"})
        assert recorded["type"] == "recorded" and recorded["samples"] > 100
        assert send({"type": "reset"})["type"] == "config"
        assert next_state(ws)["t"] < 0.2
        saved = client.get(recorded["url"])
        assert saved.status_code == 200
    path = tmp_path / recorded["file"]
    path.write_bytes(saved.content)
    result = SimulationResult.load(path)
    assert result.status == "completed" and result.info["robot"] == "TwoLinkArm"
    assert np.all(np.diff(result.t) > 0) and np.max(result.F_h[:, 0]) > 0.5
    assert {"ARINNSE", "RISE"} <= set(np.unique([result.info["controller"], "RISE"]))
    # The commands take it: the audit, and the plots.
    audit = invoke("audit", path, "--out", tmp_path / "audit", "--no-figures")
    assert audit.exit_code == 0, audit.output
    assert (tmp_path / "audit" / "audit.json").is_file()
    result.plot("cartesian")


def hostile_messages():
    """1,000 malformed or hostile messages: every one must get an error reply."""
    base = [
        "", " ", "{", "}", "null", "true", "0", "-1e999", '"text"', "[]", "[1,2,3]", "{}", '{"type": null}',
        '{"type": 5}', '{"type": "PING"}', '{"type": "ping", "x": 1}', '{"type": "pointer"}',
        '{"type": "pointer", "x": 1e400, "y": 0, "down": true}', '{"type": "pointer", "x": 3, "y": 0, "down": true}',
        '{"type": "pointer", "x": 0, "y": 0, "down": "yes"}', '{"type": "pointer", "x": Infinity, "y": 0, "down": 1}',
        '{"type": "controller", "name": "LQR"}', '{"type": "controller", "name": "PD", "gains": {"kp": [1]}}',
        '{"type": "controller", "name": "PD", "gains": {"kp": [-1, 1], "kd": [1, 1]}}',
        '{"type": "controller", "name": "ARINNSE", "gains": {"ks": 1}}',
        '{"type": "admittance", "Md": [1, 1, 1], "Cd": [1, 1], "Gd": [1, 1]}',
        '{"type": "disturbance", "amplitude": [1e9, 0], "omega": 1}', '{"type": "spring", "stiffness": -1, '
        '"max_force": 1}', '{"type": "digital", "enabled": true, "velocity_cutoff": 600}',
        '{"type": "speed", "value": 100}', '{"type": "record", "action": "delete"}',
        '{"type": "record", "action": "stop"}',  # nothing recorded: an error, not a crash
        '{"type": "ping", "__proto__": {}}', "\x00\x01\x02", "\ud83d" if False else "\u2603",
        "[" * 3000 + "]" * 3000, '{"a":' * 500 + "1" + "}" * 500, '{"type": "ping"} {"type": "ping"}',
        '{"type": "ping", "pad": "' + "x" * 5000 + '"}',
    ]
    rng = np.random.default_rng(0)
    out = list(base)
    fields = ["x", "y", "down", "type", "name", "gains", "Md", "Cd", "Gd", "amplitude", "omega", "enabled", "value"]
    values = ["1", "-1e308", "1e308", "null", "[]", "{}", '"s"', "true", "[1e999, 0]", "[-5, -5]", "[0.1]"]
    kinds = [*msg.TYPES, "nope"]
    while len(out) < 1000:
        kind = kinds[rng.integers(len(kinds))]
        body = {f: values[rng.integers(len(values))] for f in rng.choice(fields, size=rng.integers(1, 4))}
        body["junk_" + str(rng.integers(1000))] = "0"  # an unknown field: always refused
        text = "{" + ", ".join([f'"type": "{kind}"', *(f'"{k}": {v}' for k, v in body.items())]) + "}"
        if rng.random() < 0.1:
            text = text[: rng.integers(1, len(text))]  # cut short
        out.append(text)
    return out


def test_1000_hostile_messages_then_a_normal_session(client):
    hostile = hostile_messages()
    assert len(hostile) == 1000
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        for text in hostile:
            ws.send_text(text)
            reply = next_reply(ws)
            assert reply["type"] == "error", (text[:80], reply)
        ws.send_bytes(b"\x00\xff")
        assert next_reply(ws)["type"] == "error"
        # The same session goes on.
        assert next_state(ws)["fault"] == 0
        ws.send_text('{"type": "ping"}')
        assert next_reply(ws) == {"type": "pong"}
    with client.websocket_connect("/ws") as ws:  # and a new one works normally
        assert ws.receive_json()["type"] == "hello"
        x = next_state(ws)["x"]
        ws.send_text(json.dumps({"type": "pointer", "x": x[0] + 0.05, "y": x[1], "down": True}))
        state = next_state(ws, skip=20)
        assert state["F_h"][0] > 0.5 and state["fault"] == 0


def test_rate_limit_drops_the_excess_with_one_error(config):
    app = create_app(config, rate_limit=1.0, burst=5)
    with TestClient(app) as c, c.websocket_connect("/ws") as ws:
        ws.receive_json()
        for _ in range(20):
            ws.send_text('{"type": "ping"}')
        ws.send_text('{"type": "ping"}')
        replies = [next_reply(ws) for _ in range(6)]
        assert replies[:5] == [{"type": "pong"}] * 5
        assert replies[5]["type"] == "error" and "rate limit" in replies[5]["message"]


def test_an_experiment_without_a_cartesian_admittance_is_refused():
    with pytest.raises(ParameterError, match=r"reference\.type"):
        SandboxConfig.from_experiment("paper_tracking")


def test_a_pointer_off_the_planar_arms_plane_is_refused(config):
    s = Session(config)
    with pytest.raises(ParameterError, match=r"pointer\.z = 0\.1 is invalid: absent: the TwoLinkArm moves in the x-y"):
        apply(s, msg.parse('{"type": "pointer", "x": 0.3, "z": 0.1, "down": true}'), None)
    apply(s, msg.parse('{"type": "pointer", "x": 0.3, "y": 0.2, "down": true}'), None)
    assert s.cursor.tolist() == [0.3, 0.2] and s.axes.tolist() == [1.0, 1.0]


def test_a_frame_that_raises_is_reported_not_silent(client, monkeypatch):
    def broken(self, now=None):
        raise RuntimeError("boom")

    monkeypatch.setattr(Session, "frame", broken)
    with client.websocket_connect("/ws") as ws:
        assert ws.receive_json()["type"] == "hello"
        m = ws.receive_json()
        assert m["type"] == "error" and m["fatal"] and "RuntimeError: boom" in m["message"]


# --- the MuJoCo plant -------------------------------------------------------------------------------------


#: conftest's 3-joint MJCF arm in the sandbox on MuJoCo's plant (the path: its tool's point at q0).
HOST_PLANT_FILE = """\
name: sandbox_mujoco
title: "a file's arm on MuJoCo in the sandbox"
robot: {{type: mjcf, file: three.xml, end_effector: tool, torque_limit: [50.0, 50.0, 50.0],
        velocity_limit: [5.0, 5.0, 5.0]}}
simulation: {{t_final: 1.0, dt: 1.0e-3, metrics_window: 1.0}}
initial_state: {{q0: [0.0, 0.6, 0.9], qdot0: [0.0, 0.0, 0.0]}}
reference:
  type: cartesian_admittance
  path: {{type: constant, level: {x0}}}
  Md: [2.0, 2.0, 2.0]
  Cd: [20.0, 20.0, 20.0]
  Gd: [50.0, 50.0, 50.0]
  F_d: [0.0, 0.0, 0.0]
interaction: {{disturbance: null, human_force: null}}
controllers: [{{type: PD, name: PD, kp: [100.0, 100.0, 100.0], kd: [10.0, 10.0, 10.0]}}]
implementation: {{mode: digital, seed: 0, period: 1.0e-3}}
plant: {{type: mujoco}}
"""


def _dragged(config, frames=10):
    """A session of ``config`` whose end-effector the mouse drags 5 cm along +x in the x-z view."""
    clock = FakeClock()
    session = Session(config, clock=clock)
    clock.now += 0.05
    start = np.asarray(session.frame()["x"])
    session.point({"x": float(start[0]) + 0.05, "z": float(start[2])})
    session.grab = True
    for _ in range(frames):
        clock.now += 0.02
        state = session.frame()
    return session, state


def test_the_sandbox_runs_on_the_mujoco_plant_as_on_the_jax_plant(tmp_path):
    import phrikit as pk
    from conftest import THREE_JOINT_XML

    (tmp_path / "three.xml").write_text(THREE_JOINT_XML)
    x0 = np.asarray(pk.from_mjcf(tmp_path / "three.xml", end_effector="tool").forward_kinematics(
        np.array([0.0, 0.6, 0.9])))
    (tmp_path / "sandbox.yaml").write_text(HOST_PLANT_FILE.format(x0=x0.tolist()))
    config = SandboxConfig.from_experiment(tmp_path / "sandbox.yaml")
    assert config.plant is not None
    mujoco_session, on_mujoco = _dragged(config)
    _, on_jax = _dragged(dataclasses.replace(config, plant=None))
    assert on_mujoco["fault"] == 0 and on_jax["fault"] == 0 and on_mujoco["t"] == on_jax["t"]
    F_h, dx = np.asarray(on_mujoco["F_h"]), np.asarray(on_mujoco["x_r"]) - np.asarray(on_mujoco["x_d"])
    assert F_h[0] > 0.1 and F_h[1] == 0.0 and dx[0] > 1e-3  # the spring pulls along +x and the admittance yields
    # MuJoCo moved the arm: the session's state is MuJoCo's.
    np.testing.assert_array_equal(mujoco_session.carry_tree().x[:3], mujoco_session.world.q())
    # One model, two plants: they differ by the spring's zero-order hold over each 1 ms step on MuJoCo
    # (the JAX plant evaluates it at each RK4 stage), O(dt) in the force and far less in the motion: measured
    # 8.4e-7 rad and 1.1e-8 m after 0.2 s (2026-12-22); a plant that lost the spring or the gravity is 1e-3 off.
    np.testing.assert_allclose(on_mujoco["q"], on_jax["q"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(on_mujoco["x_r"], on_jax["x_r"], rtol=0, atol=1e-6)
