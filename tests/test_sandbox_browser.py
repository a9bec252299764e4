"""The sandbox on a 3-D arm (the Panda) through the protocol, and a real browser driving the page.

Headless Chromium drags the two-link arm's end-effector 5 cm in +x, and the
Panda's in its side (x-z) view. The Panda's protocol tests (in process, no
browser) are here too: this file's tests share one compiled Panda program
(about a minute to compile on a loaded 2-core machine), which a second file
would compile again in its own worker (``--dist loadfile``).

The Debian ``chromium`` package is driven by Playwright's Python package through
``executable_path`` (browsers cannot be downloaded here). ``.ci/run`` installs
Chromium when it is missing, so in CI (``CI=true``) a missing browser is a
failure; elsewhere the test skips with the reason.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
import threading
import time

import numpy as np
import pytest

from test_sandbox import next_reply, next_state

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]


def _need_browser():
    missing = []
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright Python package (pip install -e '.[test]')")
    if not os.path.exists(CHROMIUM):
        missing.append("the chromium browser (apt-get install -y chromium; .ci/run installs it)")
    if missing:
        reason = "needs " + " and ".join(missing)
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("in CI the browser test must run: " + reason)
        pytest.skip(reason)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def panda():
    """panda_hri with a workspace box 4 cm beyond x_d(0) in +x and the cooperation modes on, a spring that
    pushes with up to 10 N (the modes' F_assist is 5 N), and PD (the file's third controller)."""
    from phrikit.sandbox.session import SandboxConfig

    cfg = SandboxConfig.from_experiment("panda_hri")
    x0 = np.asarray(cfg.path.value(0.0))
    safety = {"box_lower": (x0 - 0.3).tolist(), "box_upper": (x0 + np.array([0.04, 0.3, 0.3])).tolist()}
    return dataclasses.replace(cfg, controller="PD", stiffness=200.0, max_force=10.0, safety=safety,
                               modes={"F_assist": 5.0, "F_manual": 15.0, "F_release": 2.0, "T_dwell": 0.5,
                                      "T_blend": 0.2, "omega": 10.0})


@pytest.fixture(scope="module")
def panda_client(panda, tmp_path_factory):
    from starlette.testclient import TestClient

    from phrikit.sandbox.server import create_app

    app = create_app(panda, rate_limit=1e6, burst=10**6, record_dir=tmp_path_factory.mktemp("rec"))
    with TestClient(app) as c:
        yield c, app


def test_a_panda_session_streams_its_3d_arm_and_is_pushed_in_the_side_views_plane(panda_client):
    client, _ = panda_client
    with client.websocket_connect("/ws") as ws:
        hello = ws.receive_json()
        arm = hello["config"]["arm"]
        assert arm["task_dim"] == 3 and arm["n_joints"] == 7 and arm["views"] == ["xy", "xz"]
        box = hello["config"]["box"]
        state = next_state(ws)
        # The arm as 3-D points from its forward kinematics: the base first, the end-effector last.
        points = np.array(state["points"])
        assert points.shape[1] == 3 and points.shape[0] >= 8
        np.testing.assert_allclose(points[-1], state["x"], atol=1e-3)
        assert state["mode"] == "autonomous" and state["fault"] == 0
        x = state["x"]
        # A drag in the x-z view, 10 cm in +x: y is held at the end-effector's, so F_h has no y part.
        ws.send_text(json.dumps({"type": "pointer", "x": x[0] + 0.1, "z": x[2], "down": True}))
        pushed = next_state(ws, skip=40)
        assert pushed["F_h"][0] > 5.0 and abs(pushed["F_h"][1]) < 1e-9 and pushed["axes"] == [1.0, 0.0, 1.0]
        assert pushed["mode"] == "assistive"  # |F_h| >= F_assist: the modes yield to the person
        assert pushed["x_r"][0] > pushed["x_d"][0] + 5e-3
        # The safety layer's box holds x_r inside it.
        assert pushed["x_r"][0] <= box["upper"][0] + 1e-4 and pushed["fault"] == 0
        json.dumps(pushed, allow_nan=False)


def test_panda_safety_and_modes_controls_are_validated_and_keep_the_program(panda_client):
    client, app = panda_client
    with client.websocket_connect("/ws") as ws:
        ws.receive_json()
        next_state(ws)
        session = next(s for s in app.state.sessions.values() if s is not None)
        program = session.program

        def send(obj):
            ws.send_text(json.dumps(obj))
            return next_reply(ws)

        for bad, said in (({"speed_limit": -1}, "safety.speed_limit = -1"), ({"box_upper": [1, 1]}, "safety.box_upper"),
                          ({"nope": 1}, "safety.nope")):
            reply = send({"type": "safety", "enabled": True, **bad})
            assert reply["type"] == "error" and said in reply["message"], reply
        reply = send({"type": "modes", "enabled": True, "F_assist": 20.0})  # above F_manual: the class refuses it
        assert reply["type"] == "error" and reply["message"].startswith("modes.F_") and "F_assist = 20" in \
            reply["message"], reply
        reply = send({"type": "controller", "name": "PD", "gains": {"kp": [1, 1], "kd": [1, 1]}})
        assert reply["type"] == "error" and "controller.PD.gains.kp" in reply["message"], reply
        # New values, same structure: the same compiled program carries on.
        upper = [0.7, 0.4, 0.9]
        reply = send({"type": "safety", "enabled": True, "box_upper": upper})
        assert reply["config"]["box"]["upper"] == upper and reply["config"]["shapers"]["safety"]["enabled"]
        reply = send({"type": "modes", "enabled": True, "F_assist": 8.0, "F_manual": 20.0})
        assert reply["config"]["shapers"]["modes"]["values"]["F_assist"] == 8.0
        assert session.program is program and next_state(ws, skip=3)["fault"] == 0


@pytest.fixture(scope="module")
def server(tmp_path_factory, panda):
    from phrikit.sandbox.server import create_app

    servers = {}
    for name, config in (("two_link", None), ("panda", panda)):
        servers[name] = _serve(create_app(config, record_dir=tmp_path_factory.mktemp("records")))
    yield {name: url for name, (url, _, _) in servers.items()}
    for _, srv, thread in servers.values():
        srv.should_exit = True
        thread.join(10)


def _serve(app):
    import uvicorn

    port = _free_port()
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not srv.started:
        assert time.monotonic() < deadline, "the sandbox server did not start"
        time.sleep(0.05)
    return f"http://127.0.0.1:{port}/", srv, thread


def _drag(url, tmp_path, view, metres, setup=None, hold_after_ms=3000, chart=None):
    """Open the page at ``url``, drag the end-effector ``metres`` in +x in ``view`` ("xy" or "xz"), release.

    ``setup(page)`` runs once the state streams. Returns the states before, during (1.5 s into the drag)
    and after (``hold_after_ms`` after the release) and the page's errors; a screenshot is taken mid-drag.
    With ``chart`` (a chart canvas's id), ``during["chart_pixels"]`` counts its pixels drawn in the first
    series' colour (#1565c0) mid-drag.
    """
    _need_browser()
    from playwright.sync_api import sync_playwright

    canvas, b = ("#arm", 1) if view == "xy" else ("#arm-side", 2)
    with sync_playwright() as p:
        # A fresh profile folder (the --user-data-dir of Chromium) per run.
        browser = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport={"width": 1500, "height": 1000},
        )
        try:
            page = browser.new_page()
            page.goto(url)
            # The first frame compiles the loop; wait for streamed state.
            page.wait_for_function("window.phrikit.state && window.phrikit.state.ticks > 50", timeout=120_000)
            if setup is not None:
                setup(page)
            page.evaluate("window.scrollTo(0, 0)")  # clicking Apply may have scrolled the canvas away
            page.wait_for_timeout(500)
            box = page.locator(canvas).bounding_box()
            dx = page.evaluate(f"window.phrikit.toPixelsIn('{view}', {metres}, 0)[0] - "
                               f"window.phrikit.toPixelsIn('{view}', 0, 0)[0]")
            scale = box["width"] / 640  # canvas pixels to CSS pixels
            # The arm follows its reference while the page is read: on a loaded machine the end-effector can
            # move off the pixel read a moment before the press, and the press then grabs nothing. So press
            # where the latest state has it and, if the page did not grab, release and press again there.
            for _attempt in range(5):
                before = page.evaluate("window.phrikit.state")
                ex, ey = page.evaluate(f"(x) => window.phrikit.toPixelsIn('{view}', x[0], x[{b}])", before["x"])
                x0, y0 = box["x"] + ex * scale, box["y"] + ey * scale
                page.mouse.move(x0, y0)
                page.mouse.down()
                page.mouse.move(x0 + 0.5, y0)
                try:
                    page.wait_for_function("window.phrikit.state.grab", timeout=2_000)
                    break
                except Exception:  # playwright's TimeoutError: not grabbed, try again where the arm is now
                    page.mouse.up()
                    page.wait_for_timeout(200)
            for k in range(1, 11):
                page.mouse.move(x0 + dx * scale * k / 10, y0)
                page.wait_for_timeout(30)
            page.wait_for_timeout(1500)
            during = page.evaluate("window.phrikit.state")
            if chart is not None:
                during["chart_pixels"] = page.evaluate(
                    f"(() => {{ const c = document.getElementById('{chart}'); "
                    "const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0; "
                    "for (let i = 0; i < d.length; i += 4) if (d[i] < 60 && d[i + 2] > 150 && d[i + 3] > 0) n++; "
                    "return n; })()")
            page.screenshot(path=str(tmp_path / "sandbox.png"))
            page.mouse.up()
            page.wait_for_function("!window.phrikit.state.grab", timeout=10_000)
            page.wait_for_timeout(hold_after_ms)
            after = page.evaluate("window.phrikit.state")
            errors = page.evaluate("window.phrikit.errors")
        finally:
            browser.close()
    assert (tmp_path / "sandbox.png").stat().st_size > 10_000
    assert errors == []
    assert during["grab"] and not after["grab"], (before, during, after)
    return before, during, after


def test_drag_moves_x_r_and_release_returns_it(server, tmp_path):
    def stiffer(page):
        # A stiffer admittance than the paper's (Gd = 10 N/m, Md = 1 kg: x_r returns in about 1 s instead of
        # 10 s), set through the page's own controls.
        for name, value in (("Md", 1), ("Cd", 10), ("Gd", 10)):
            for i in (0, 1):
                page.fill(f"#admittance-{name}-{i}", str(value))
        page.click("#apply-admittance")
        page.wait_for_function("window.phrikit.config.admittance.Gd[0] === 10", timeout=10_000)
        # The energy tank, on by its own generated control (its defaults: T(0) = 1 J, which a 5 cm pull does
        # not empty: gain 1, no damping, so the drag below is the plain one); its level is streamed and drawn.
        assert page.locator("#tank-set legend").inner_text().startswith("Energy tank")
        assert page.input_value("#tank-initial") == "1" and page.input_value("#tank-port") == '"measured"'
        page.check("#tank-enabled")
        page.click("#apply-tank")
        page.wait_for_function("window.phrikit.state.layers.tank_level !== null", timeout=120_000)

    before, during, after = _drag(server["two_link"], tmp_path, "xy", 0.05, setup=stiffer,
                                  chart="chart-layers")
    # The tank's level streamed (T(0) = 1 J plus what the admittance's damping dissipated during the pull, less
    # the active part it drained: it moved, below its upper bound of 5 J) and drawn in its chart.
    level = during["layers"]["tank_level"]
    assert 1e-4 < abs(level - 1.0) and 0.5 < level < 5.0 and during["layers"]["observer_energy"] is None, level
    assert during["chart_pixels"] > 50
    # The spring pulls +x: F_h along +x, and the admittance yields: x_r moved +x from where x_d has it.
    assert during["F_h"][0] > 0.1
    pushed = during["x_r"][0] - during["x_d"][0]
    assert pushed > 0.01, (before, during)
    assert during["x_r"][0] - before["x_r"][0] > 0.01
    # Released: F_h is zero and x_r has come back toward x_d.
    assert after["F_h"] == [0.0, 0.0]
    assert abs(after["x_r"][0] - after["x_d"][0]) < 0.5 * pushed, (during, after)
    assert after["fault"] == 0


def test_drag_a_panda_in_its_side_view(server, tmp_path):
    before, during, after = _drag(server["panda"], tmp_path, "xz", 0.1, hold_after_ms=500)
    # The x-z view's drag: y held at the end-effector's (no force along y), the modes yield to the push.
    assert during["axes"] == [1.0, 0.0, 1.0] and during["F_h"][0] > 1.0 and during["F_h"][1] == 0.0, during
    assert during["x_r"][0] - before["x_r"][0] > 5e-3, (before, during)
    assert during["mode"] in ("assistive", "manual") and during["fault"] == 0
    assert after["F_h"] == [0.0, 0.0, 0.0]
