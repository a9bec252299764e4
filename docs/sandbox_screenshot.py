"""Redraw docs/img/sandbox.png: the sandbox page in headless Chromium, mid-push.

Run by hand from the repository root (``python docs/sandbox_screenshot.py``);
needs the ``chromium`` Debian package and the ``playwright`` Python package
(the test extra). It serves the page on a free 127.0.0.1 port, pulls the
end-effector 5 cm in +x with the mouse, and saves the page 0.4 s into the
push, with the spring force arrow drawn.
"""

from __future__ import annotations

import shutil
import socket
import tempfile
import threading
import time
from pathlib import Path

import uvicorn
from playwright.sync_api import sync_playwright

from phrikit.sandbox.server import create_app

OUT = Path(__file__).resolve().parent / "img" / "sandbox.png"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync"]


def main() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        server = uvicorn.Server(uvicorn.Config(create_app(record_dir=tmp), host="127.0.0.1", port=port,
                                               log_level="warning"))
        threading.Thread(target=server.run, daemon=True).start()
        while not server.started:
            time.sleep(0.05)
        with sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(
                str(Path(tmp) / "profile"), executable_path=shutil.which("chromium") or "/usr/bin/chromium",
                headless=True, args=ARGS, viewport={"width": 1600, "height": 900},
            )
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_function("window.phrikit.state && window.phrikit.state.t > 8", timeout=60_000)
            box = page.locator("#arm").bounding_box()
            x = page.evaluate("window.phrikit.state.x")
            ex, ey = page.evaluate("(x) => window.phrikit.toPixels(x[0], x[1])", x)
            dx = page.evaluate("window.phrikit.toPixels(0.05, 0)[0] - window.phrikit.toPixels(0, 0)[0]")
            scale = box["width"] / 640
            x0, y0 = box["x"] + ex * scale, box["y"] + ey * scale
            page.mouse.move(x0, y0)
            page.mouse.down()
            page.mouse.move(x0 + dx * scale, y0, steps=5)
            page.wait_for_timeout(400)
            page.screenshot(path=str(OUT))
            page.mouse.up()
            browser.close()
        server.should_exit = True
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
