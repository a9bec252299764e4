"""The sandbox's web server: the page, one WebSocket per person, one simulation per WebSocket.

:func:`create_app` builds a Starlette application:

- ``GET /`` the page and ``/static/*`` its script and style (shipped in the
  package; nothing is fetched from elsewhere);
- ``WS /ws`` a session: the server sends ``hello`` (the settings and limits),
  then a ``state`` message at about ``frame_rate`` Hz; the page sends the
  messages of :mod:`phrikit.sandbox.messages`;
- ``GET /records/NAME`` a recording saved by ``{"type": "record", "action": "stop"}``
  (at most ``max_recordings`` per session, and none once the folder's
  recordings reach ``max_record_mb``);
- ``GET /health`` the number of sessions and the cap, as JSON.

Robustness: every client message is parsed by :func:`~phrikit.sandbox.messages.parse`
(size, JSON, schema, bounds); a refused one gets ``{"type": "error", ...}``
back and the session goes on. At most ``max_sessions`` sessions run at once
(the next connection gets an error and is closed with code 1013, "try again
later"); each connection may send ``rate_limit`` messages per second on
average (bursts of ``burst``), the excess is dropped with an error at most
once a second; a connection that closes frees its session.

The page has no authentication: anyone who can reach the port can drive a
simulation. ``phrikit sandbox`` binds to 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from phrikit import _validation as v
from phrikit.errors import ParameterError, PhrikitError
from phrikit.sandbox import messages as msg
from phrikit.sandbox.session import SHAPERS, SandboxConfig, Session, default_digital, shaper_defaults

__all__ = ["MAX_RECORDINGS", "MAX_RECORD_MB", "MAX_SESSIONS", "RATE_LIMIT", "create_app"]

STATIC = Path(__file__).parent / "static"
#: Default cap on concurrent sessions.
MAX_SESSIONS = 16
#: Default messages per second a connection may send (the page sends pointer moves at up to 60 Hz).
RATE_LIMIT = 120.0
#: Default burst of messages above the rate.
BURST = 240
#: Default cap on the recordings one session saves (a full 120 s recording is about 20 MB).
MAX_RECORDINGS = 20
#: Default cap on the size of the recordings in the folder, MB (1e6 bytes): about 50 full-length ones.
MAX_RECORD_MB = 1000.0

class _Bucket:
    """Token bucket: ``rate`` tokens per second, at most ``burst`` saved."""

    def __init__(self, rate: float, burst: int):
        self.rate, self.burst = float(rate), float(burst)
        self.tokens, self.stamp = float(burst), time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


@dataclasses.dataclass(frozen=True)
class Recordings:
    """Where recordings go and how many may be made: at most ``per_session`` saved by one session,
    none once the folder's ``sandbox-*.npz`` files (this and earlier servers') add up to ``max_mb`` MB."""

    folder: Path
    per_session: int = MAX_RECORDINGS
    max_mb: float = MAX_RECORD_MB

    def folder_mb(self) -> float:
        """Size of the recordings in the folder, MB (0 while there is no folder)."""
        total = 0
        for path in self.folder.glob("sandbox-*.npz"):  # nothing while there is no folder
            with contextlib.suppress(OSError):  # a file deleted meanwhile counts as gone
                total += path.stat().st_size if path.is_file() else 0
        return total / 1e6

    def refusal(self, session: Session) -> str | None:
        """Why ``session`` may not start a recording now (None if it may)."""
        if self.per_session == 0:
            return "record: recording is off on this server (--max-recordings 0)"
        if session.saved_recordings >= self.per_session:
            return (f"record: this session has saved {session.saved_recordings} recordings, the most a session "
                    f"may (--max-recordings {self.per_session})")
        used = self.folder_mb()
        if used >= self.max_mb:
            return (f"record: {self.folder} holds {used:.1f} MB of recordings, the most allowed "
                    f"(--max-record-mb {self.max_mb:g}); delete some there, or raise the cap")
        return None


def _sized(field: str, values, size: int, what: str) -> None:
    """Refuse a list ``values`` that is not ``size`` long (one per joint or per task axis of the session's arm)."""
    if isinstance(values, list) and len(values) != size:
        raise ParameterError(field, values, f"{size} numbers, one per {what} of the session's arm")


def _shaper(c: SandboxConfig, m) -> dict[str, Any] | None:
    """The shaper settings of a shaper's message (``modes``, ``variable_admittance``, ``tank``, ``observer``,
    ``safety``): the session's (or the class's defaults), updated with the fields given; None when it turns the
    shaper off. A value the class refuses is one :class:`ParameterError` naming ``type.field``, the value and
    what is allowed (the class's words, with the bound it broke)."""
    if not m.enabled:
        return None
    cls = SHAPERS[m.type]
    values = dict(getattr(c, m.type) or shaper_defaults(cls))
    given = m.model_dump(include=m.model_fields_set - {"type", "enabled"})
    n, d = c.robot.n_joints, c.robot.task_dim
    for name, value in given.items():
        per = "task axis" if name.startswith("box_") else "joint"
        _sized(f"{m.type}.{name}", value, d if per == "task axis" else n, per)
    values.update(given)
    try:
        cls(**values)
    except ParameterError as err:  # named as the message's field
        raise ParameterError(f"{m.type}.{err.field}", err.value, err.allowed) from None
    return values


def apply(session: Session, m, recordings: Recordings) -> dict[str, Any] | None:
    """Carry out one parsed message; the reply to send (None for none). Raises :class:`PhrikitError` if refused."""
    c = session.config
    n, d = c.robot.n_joints, c.robot.task_dim
    if isinstance(m, msg.Pointer):
        session.point(m.position())
        session.grab = m.down
        return None
    if isinstance(m, msg.ControllerMessage):
        gains = {k: dict(g) for k, g in c.gains.items()}
        if m.gains is not None:
            gains[m.name] = m.gains.model_dump()
            for name, value in gains[m.name].items():
                _sized(f"controller.{m.name}.gains.{name}", value, n, "joint")
        session.configure(dataclasses.replace(c, controller=m.name, gains=gains))
    elif isinstance(m, msg.Admittance):
        for name in ("Md", "Cd", "Gd"):
            _sized(f"admittance.{name}", getattr(m, name), d, "task axis")
        session.configure(dataclasses.replace(c, Md=np.array(m.Md), Cd=np.array(m.Cd), Gd=np.array(m.Gd)))
    elif isinstance(m, msg.Disturbance):
        _sized("disturbance.amplitude", m.amplitude, n, "joint")
        session.configure(dataclasses.replace(c, amplitude=np.array(m.amplitude), omega=m.omega))
    elif isinstance(m, msg.Spring):
        session.configure(dataclasses.replace(c, stiffness=m.stiffness, max_force=m.max_force))
    elif isinstance(m, msg.Digital):
        digital = m.model_dump(exclude={"type"})
        if digital["torque_limit"] is None:
            digital["torque_limit"] = (c.digital or default_digital(c.robot))["torque_limit"]
        _sized("digital.torque_limit", digital["torque_limit"], n, "joint")
        session.configure(dataclasses.replace(c, digital=digital))
    elif isinstance(m, msg.ShaperMessage):
        session.configure(dataclasses.replace(c, **{m.type: _shaper(c, m)}))
    elif isinstance(m, msg.Pause | msg.Resume):
        session.paused = isinstance(m, msg.Pause)
    elif isinstance(m, msg.Reset):
        session.reset()
    elif isinstance(m, msg.Speed):
        session.speed = float(m.value)
    elif isinstance(m, msg.Record):
        return _record(session, m.action, recordings)
    elif isinstance(m, msg.Ping):
        return {"type": "pong"}
    return {"type": "config", "config": session.config.describe(), "paused": session.paused, "speed": session.speed}


_NAMES = itertools.count(1)


def _record(session: Session, action: str, recordings: Recordings) -> dict[str, Any]:
    if action == "start":
        refused = recordings.refusal(session)
        if refused is not None:
            return {"type": "error", "message": refused}
        session.start_recording()
        return {"type": "recording", "started_at_t": session.t}
    result = session.stop_recording()
    if result is None:
        return {"type": "error", "message": "record: nothing recorded (send action 'start' first)"}
    folder = recordings.folder
    folder.mkdir(parents=True, exist_ok=True)
    name = f"sandbox-{time.strftime('%Y%m%d-%H%M%S')}-{next(_NAMES)}.npz"
    path = result.save(folder / name)
    # Checked on the written file (its compressed size is known only then): one that takes the folder over
    # the cap is deleted again, so the folder exceeds it by at most one file for a moment.
    used = recordings.folder_mb()
    if used > recordings.max_mb:
        path.unlink()
        return {"type": "error", "message": f"record: not saved: it would take {folder} to {used:.1f} MB of "
                f"recordings, over the most allowed (--max-record-mb {recordings.max_mb:g})"}
    session.saved_recordings += 1
    return {"type": "recorded", "file": name, "url": f"/records/{name}", "path": str(path.resolve()),
            "samples": len(result.t), "status": result.status, "t": [float(result.t[0]), float(result.t[-1])],
            "saved": session.saved_recordings, "max_recordings": recordings.per_session}


def create_app(
    config: SandboxConfig | None = None,
    *,
    experiment: str | Path = "paper_hri",
    max_sessions: int = MAX_SESSIONS,
    rate_limit: float = RATE_LIMIT,
    burst: int = BURST,
    frame_rate: float = 60.0,
    record_dir: str | Path = "sandbox-records",
    max_recordings: int = MAX_RECORDINGS,
    max_record_mb: float = MAX_RECORD_MB,
    warm: bool = True,
) -> Starlette:
    """The sandbox application (see the module docstring).

    Parameters
    ----------
    config : SandboxConfig, optional
        The settings every new session starts from (default: built from ``experiment``).
    experiment : str or Path
        Name of a shipped experiment or an experiment file (any arm, a Cartesian admittance).
    max_sessions : int
        Cap on concurrent sessions (default :data:`MAX_SESSIONS`).
    rate_limit, burst : float, int
        Messages per second per connection, and the burst above it.
    frame_rate : float
        State messages per second, Hz (default 60).
    record_dir : str or Path
        Folder of the saved recordings (made on the first save).
    max_recordings : int
        Most recordings one session saves (default :data:`MAX_RECORDINGS`; 0 turns recording off).
    max_record_mb : float
        Most MB (1e6 bytes) of recordings (``sandbox-*.npz``) in ``record_dir``, those of earlier
        runs included (default :data:`MAX_RECORD_MB`); at the cap a recording is refused.
    warm : bool
        Build one session and compile its program now (a few seconds), so that the
        first page does not wait for them (default True).
    """
    if isinstance(max_recordings, bool) or not isinstance(max_recordings, int) or max_recordings < 0:
        raise ParameterError("max_recordings", max_recordings, "an integer >= 0 (0 turns recording off)")
    recordings = Recordings(Path(record_dir), max_recordings, v.number("max_record_mb", max_record_mb, positive=True))
    base = SandboxConfig.from_experiment(experiment) if config is None else config
    if warm:
        Session(base).program.compile()
    record_dir = recordings.folder
    sessions: dict[int, Session] = {}
    ids = itertools.count(1)
    period = 1.0 / float(frame_rate)

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    async def health(request: Request) -> Response:
        return JSONResponse({"sessions": len(sessions), "max_sessions": max_sessions})

    async def record_file(request: Request) -> Response:
        name = request.path_params["name"]
        path = record_dir / name
        # Only the names this server writes: no path separators, no way out of the folder.
        if not (name.startswith("sandbox-") and name.endswith(".npz") and "/" not in name and path.is_file()):
            return JSONResponse({"error": "no such recording"}, status_code=404)
        return FileResponse(path, media_type="application/octet-stream", filename=name)

    async def ws(websocket: WebSocket) -> None:
        await websocket.accept()
        if len(sessions) >= max_sessions:
            await websocket.send_json({"type": "error", "fatal": True,
                                       "message": f"the server is full: at most {max_sessions} sessions at once"})
            await websocket.close(code=1013)
            return
        sid = next(ids)
        sessions[sid] = None  # counted against the cap while it is built
        try:
            session = await asyncio.to_thread(Session, base)  # about 30 ms of eager JAX: off the event loop
        except BaseException:
            sessions.pop(sid, None)
            raise
        sessions[sid] = session
        lock = asyncio.Lock()  # one of: a frame, a message's change, a send
        bucket = _Bucket(rate_limit, burst)

        async def send(data: dict[str, Any]) -> None:
            async with lock:
                await websocket.send_json(data)

        async def stream() -> None:
            loop = asyncio.get_running_loop()
            due = loop.time()
            late_frames: list[float] = []
            while True:
                now = loop.time()
                late = max(now - due, 0.0)
                async with lock:
                    try:
                        if session.needs_compile:
                            # A loop structure this process has not compiled yet (1-4 s): in a worker
                            # thread, so the other sessions' frames go on meanwhile.
                            await asyncio.to_thread(session.program.compile)
                        data = session.frame()
                    except Exception as err:  # a bug, not the page's doing: say so rather than go quiet
                        await websocket.send_json({"type": "error", "fatal": True,
                                                   "message": f"the simulation stopped: {type(err).__name__}: {err}"})
                        return
                    if late > period:
                        late_frames.append(now)
                    while late_frames and late_frames[0] < now - 1.0:
                        late_frames.pop(0)
                    data["late_ms"] = round(1e3 * late, 2)
                    data["late_frames"] = len(late_frames)
                    data["behind"] = bool(data["behind"] or late_frames)
                    await websocket.send_json(data)
                due += period
                if due < loop.time():  # more than a frame behind: start again from now, counted as late
                    due = loop.time()
                await asyncio.sleep(max(due - loop.time(), 0.0))

        streamer = None
        try:
            await send({"type": "hello", "session": sid, "config": session.config.describe(),
                        "limits": {"max_sessions": max_sessions, "rate_limit": rate_limit, "burst": burst,
                                   "max_message_bytes": msg.MAX_MESSAGE_BYTES, "frame_rate": frame_rate,
                                   "max_recordings": recordings.per_session, "max_record_mb": recordings.max_mb},
                        "types": list(msg.TYPES)})
            streamer = asyncio.create_task(stream())
            warned = 0.0
            while True:
                event = await websocket.receive()
                if event["type"] == "websocket.disconnect":
                    break
                if not bucket.take():
                    if time.monotonic() - warned > 1.0:
                        warned = time.monotonic()
                        await send({"type": "error", "message": f"rate limit: at most {rate_limit:g} messages per "
                                    f"second (bursts of {burst}); messages dropped"})
                    continue
                text = event.get("text")
                if text is None:
                    await send({"type": "error", "message": "binary message: send JSON text"})
                    continue
                try:
                    m = msg.parse(text)
                    async with lock:
                        reply = apply(session, m, recordings)
                except ValueError as err:
                    reply = {"type": "error", "message": str(err)}
                except PhrikitError as err:
                    reply = {"type": "error", "message": str(err)}
                if reply is not None:
                    await send(reply)
        except WebSocketDisconnect:
            pass
        finally:
            if streamer is not None:
                streamer.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await streamer
            sessions.pop(sid, None)

    app = Starlette(routes=[
        Route("/", index),
        Route("/health", health),
        Route("/records/{name}", record_file),
        WebSocketRoute("/ws", ws),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ])
    app.state.sessions = sessions
    app.state.base = base
    return app
