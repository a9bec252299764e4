"""``phrikit sandbox``: a browser page where a person pushes the simulated arm with the mouse.

:mod:`~phrikit.sandbox.session` runs one isolated real-time simulation per
connection (the two-link arm, a :class:`~phrikit.simulation.RealtimeLoop` at
1 kHz, a mouse spring as the human force); :mod:`~phrikit.sandbox.messages`
validates what a page sends; :mod:`~phrikit.sandbox.server` is the
Starlette application (WebSocket stream, static page, session cap, rate
limit). See docs/sandbox.md.
"""

from phrikit.sandbox.session import MAX_FORCE, SPRING_STIFFNESS, SandboxConfig, Session

__all__ = ["MAX_FORCE", "SPRING_STIFFNESS", "SandboxConfig", "Session", "create_app"]


def create_app(*args, **kwargs):
    """:func:`phrikit.sandbox.server.create_app` (imported on use: Starlette is needed only for the server)."""
    from phrikit.sandbox.server import create_app as create

    return create(*args, **kwargs)
