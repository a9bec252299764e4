"""``phrikit sandbox``: serve the push-the-arm page (see :mod:`phrikit.sandbox`)."""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.text import Text

#: WebSocket frames above this size close the connection (uvicorn's limit, bytes); the application
#: refuses any message above phrikit.sandbox.messages.MAX_MESSAGE_BYTES with an error reply first.
WS_MAX_SIZE = 65536


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def sandbox(
    host: Annotated[str, typer.Option("--host", help="Address to listen on (default 127.0.0.1: this machine only).")]
    = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="TCP port (default 8000).")] = 8000,
    experiment: Annotated[
        str, typer.Option("--experiment", metavar="NAME_OR_FILE",
                          help="Experiment whose arm, path, admittance, disturbance and gains a session starts "
                          "from: a shipped name or a file (two_link robot, cartesian_admittance reference).")
    ] = "paper_hri",
    max_sessions: Annotated[int, typer.Option("--max-sessions", min=1, max=200,
                                              help="Most concurrent sessions (default 16).")] = 16,
    record_dir: Annotated[Path, typer.Option("--record-dir", help="Folder of the saved recordings (.npz).")]
    = Path("sandbox-records"),
) -> None:
    """Serve a page where you push the simulated arm with the mouse and feel the controller respond.

    One real-time simulation (1 kHz loop) per browser tab; "Record" saves a
    result file that `phrikit audit` and SimulationResult.load read.
    """
    import jax

    # Before JAX's first use: every frame program then runs in the calling thread, without the
    # thread hand-off that JAX's CPU runtime adds to a program over 1000 flops (RealtimeLoop.compile).
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    import uvicorn

    from phrikit.sandbox.server import create_app

    app = create_app(experiment=experiment, max_sessions=max_sessions, record_dir=record_dir)
    console = Console(stderr=True, highlight=False)
    if not _loopback(host):
        console.print(Text(f"warning: listening on {host}: the sandbox page has no authentication; anyone who can "
                           "reach this port can drive a simulation on this machine.", style="bold yellow"),
                      soft_wrap=True)
    shown = f"[{host}]" if ":" in host else host
    typer.echo(f"phrikit sandbox: open http://{shown}:{port}/ (Ctrl-C stops)")
    uvicorn.run(app, host=host, port=port, log_level="warning", ws_max_size=WS_MAX_SIZE)
