"""A real browser drives the sandbox page: headless Chromium drags the end-effector 5 cm in +x.

The Debian ``chromium`` package is driven by Playwright's Python package through
``executable_path`` (browsers cannot be downloaded here). ``.ci/run`` installs
Chromium when it is missing, so in CI (``CI=true``) a missing browser is a
failure; elsewhere the test skips with the reason.
"""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time

import pytest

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
def server(tmp_path_factory):
    import uvicorn

    from phrikit.sandbox.server import create_app

    port = _free_port()
    app = create_app(record_dir=tmp_path_factory.mktemp("records"))
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not srv.started:
        assert time.monotonic() < deadline, "the sandbox server did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}/"
    srv.should_exit = True
    thread.join(10)


def test_drag_moves_x_r_and_release_returns_it(server, tmp_path):
    _need_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        # A fresh profile folder (the --user-data-dir of Chromium) per run.
        browser = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport={"width": 1500, "height": 1000},
        )
        try:
            page = browser.new_page()
            page.goto(server)
            # The first frame compiles the loop; wait for streamed state.
            page.wait_for_function("window.phrikit.state && window.phrikit.state.ticks > 50", timeout=60_000)
            # A stiffer admittance than the paper's (Gd = 10 N/m, Md = 1 kg: x_r returns in about 1 s instead of
            # 10 s), set through the page's own controls.
            for name, value in (("Md", 1), ("Cd", 10), ("Gd", 10)):
                for i in (0, 1):
                    page.fill(f"#admittance-{name}-{i}", str(value))
            page.click("#apply-admittance")
            page.wait_for_function("window.phrikit.config.admittance.Gd[0] === 10", timeout=10_000)
            page.evaluate("window.scrollTo(0, 0)")  # clicking Apply may have scrolled the canvas away
            page.wait_for_timeout(500)
            box = page.locator("#arm").bounding_box()
            before = page.evaluate("window.phrikit.state")
            ex, ey = page.evaluate("(x) => window.phrikit.toPixels(x[0], x[1])", before["x"])
            dx = page.evaluate("window.phrikit.toPixels(0.05, 0)[0] - window.phrikit.toPixels(0, 0)[0]")
            scale = box["width"] / 640  # canvas pixels to CSS pixels
            x0, y0 = box["x"] + ex * scale, box["y"] + ey * scale
            page.mouse.move(x0, y0)
            page.mouse.down()
            for k in range(1, 11):
                page.mouse.move(x0 + dx * scale * k / 10, y0)
                page.wait_for_timeout(30)
            page.wait_for_timeout(1500)
            during = page.evaluate("window.phrikit.state")
            page.screenshot(path=str(tmp_path / "sandbox.png"))
            page.mouse.up()
            page.wait_for_timeout(3000)
            after = page.evaluate("window.phrikit.state")
            errors = page.evaluate("window.phrikit.errors")
        finally:
            browser.close()
    assert (tmp_path / "sandbox.png").stat().st_size > 10_000
    assert errors == []
    assert during["grab"] and not after["grab"], (before, during, after)
    # The spring pulls +x: F_h along +x, and the admittance yields: x_r moved +x from where x_d has it.
    assert during["F_h"][0] > 0.1
    pushed = during["x_r"][0] - during["x_d"][0]
    assert pushed > 0.01, (before, during)
    assert during["x_r"][0] - before["x_r"][0] > 0.01
    # Released: F_h is zero and x_r has come back toward x_d.
    assert after["F_h"] == [0.0, 0.0]
    assert abs(after["x_r"][0] - after["x_d"][0]) < 0.5 * pushed, (during, after)
    assert after["fault"] == 0
