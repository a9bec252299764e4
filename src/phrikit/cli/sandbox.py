"""``phrikit sandbox``: serve the push-the-arm page (see :mod:`phrikit.sandbox`).

:func:`register` adds the command to the ``phrikit`` app.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
from pathlib import Path
from typing import Annotated

import typer
from rich.text import Text

from phrikit.cli.common import CompileNotices, errors_to_exit, stderr
from phrikit.errors import ParameterError

__all__ = ["MAX_RECORDINGS", "MAX_RECORD_MB", "WS_MAX_SIZE", "bind", "register", "sandbox"]

#: phrikit.sandbox.server's MAX_RECORDINGS and MAX_RECORD_MB (not imported: that module imports JAX, and
#: `phrikit --help` should not wait for it; tests/test_sandbox.py checks that they agree).
MAX_RECORDINGS, MAX_RECORD_MB = 20, 1000.0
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


def bind(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``(host, port)``, as uvicorn binds one; a failure is one
    :class:`~phrikit.errors.ParameterError` naming ``--port`` (in use, not allowed) or ``--host``."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        reason = err.strerror or str(err)
        if err.errno in (errno.EADDRINUSE, errno.EACCES):
            raise ParameterError("--port", port, f"a free port on {host} ({reason}; 0 picks a free one)") from None
        raise ParameterError("--host", host, f"an address of this machine to listen on ({reason})") from None
    sock.set_inheritable(True)
    return sock


def sandbox(
    host: Annotated[str, typer.Option("--host", help="Address to listen on (default 127.0.0.1: this machine only).")]
    = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="TCP port (default 8000; 0: a free one).")]
    = 8000,
    experiment: Annotated[
        str, typer.Option("--experiment", metavar="NAME_OR_FILE",
                          help="Experiment whose arm, path, admittance, disturbance and gains a session starts "
                          "from: a shipped name or a file (two_link robot, cartesian_admittance reference).")
    ] = "paper_hri",
    max_sessions: Annotated[int, typer.Option("--max-sessions", min=1, max=200,
                                              help="Most concurrent sessions (default 16).")] = 16,
    record_dir: Annotated[Path, typer.Option("--record-dir", help="Folder of the saved recordings (.npz).")]
    = Path("sandbox-records"),
    max_recordings: Annotated[int, typer.Option(
        "--max-recordings", min=0, max=10_000,
        help=f"Most recordings one session saves (default {MAX_RECORDINGS}; 0 turns recording off).")]
    = MAX_RECORDINGS,
    max_record_mb: Annotated[float, typer.Option(
        "--max-record-mb", min=1.0, max=1e6,
        help=f"Most MB of recordings in --record-dir, earlier runs' included; at the cap recording is refused "
        f"(default {MAX_RECORD_MB:g}).")]
    = MAX_RECORD_MB,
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

    # Bound first, so that a port in use is said at once (not after the compile) and before any URL is printed.
    sock = bind(host, port)
    try:
        console = stderr()
        with CompileNotices(console, "the sandbox's first session"):
            app = create_app(experiment=experiment, max_sessions=max_sessions, record_dir=record_dir,
                             max_recordings=max_recordings, max_record_mb=max_record_mb)
        if not _loopback(host):
            console.print(Text(f"warning: listening on {host}: the sandbox page has no authentication; anyone who "
                               "can reach this port can drive a simulation on this machine.", style="bold yellow"),
                          soft_wrap=True)
        sock.listen(2048)  # uvicorn's backlog: a browser that opens the URL now waits in the queue, not refused
        shown = f"[{host}]" if ":" in host else host
        typer.echo(f"phrikit sandbox: open http://{shown}:{sock.getsockname()[1]}/ (Ctrl-C stops)")
        config = uvicorn.Config(app, log_level="warning", ws_max_size=WS_MAX_SIZE)
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        sock.close()


def register(app: typer.Typer) -> None:
    """Add ``phrikit sandbox`` to ``app``, with the commands' error handling."""
    app.command(name="sandbox")(errors_to_exit(sandbox))
