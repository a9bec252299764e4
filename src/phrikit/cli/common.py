"""What the ``phrikit`` command files share: options, error handling, the cache switch, the stderr console,
the notices of long compilations.

Every command file (``cli/main.py``, ``cli/sweep.py``, ``cli/operator_study.py``,
``cli/sandbox.py``) imports from here and from no other command file;
``cli/main.py`` builds the app and registers the others' commands on it.
Nothing here imports JAX at import time, so ``phrikit --help`` does not wait
for more than ``import phrikit`` already costs.
"""

from __future__ import annotations

import _thread
import contextlib
import functools
import os
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.text import Text

__all__ = [
    "CacheDirOption",
    "CompileNotices",
    "NoCacheOption",
    "OutOption",
    "check_out",
    "default_cache_dir",
    "enable_cache",
    "errors_to_exit",
    "print_interrupted",
    "resolve_experiment_file",
    "stderr",
]

#: ``--out``: the folder a command writes into (created if missing); each command gives its default.
OutOption = Annotated[Path, typer.Option("--out", "-o", help="Folder to write into (created if missing).")]
#: ``--cache-dir``: the folder of JAX's persistent compilation cache (``None``: :func:`default_cache_dir`).
CacheDirOption = Annotated[
    Path | None,
    typer.Option(
        "--cache-dir",
        help="Folder of JAX's persistent compilation cache (default: $PHRIKIT_CACHE_DIR, else "
        "$XDG_CACHE_HOME/phrikit/jax, else ~/.cache/phrikit/jax).",
    ),
]
#: ``--no-cache``: neither read nor write the persistent compilation cache.
NoCacheOption = Annotated[
    bool, typer.Option("--no-cache", help="Do not read or write the persistent compilation cache.")
]


def default_cache_dir() -> Path:
    """Where compiled simulators are kept: ``$PHRIKIT_CACHE_DIR``, ``$XDG_CACHE_HOME/phrikit/jax`` or ``~/.cache``."""
    if os.environ.get("PHRIKIT_CACHE_DIR"):
        return Path(os.environ["PHRIKIT_CACHE_DIR"])
    base = Path(os.environ["XDG_CACHE_HOME"]) if os.environ.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "phrikit" / "jax"


def enable_cache(cache_dir: Path | None, enabled: bool) -> Path | None:
    """Switch JAX's persistent compilation cache on (small programs included) or off.

    Returns the cache folder in use (``cache_dir``, else :func:`default_cache_dir`), or ``None`` when off.
    """
    import jax

    from phrikit._xla import enable_compilation_cache

    if not enabled:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    return enable_compilation_cache(Path(cache_dir) if cache_dir is not None else default_cache_dir())


#: jax.monitoring's events around one program's compilation: lowering ends, then (with the persistent cache
#: on) a cache request is recorded and, if the cache holds the program, a hit; then the backend "compile"
#: (the cache read, or XLA) ends. A miss is only recorded once the compiled program is written.
_LOWERED = "/jax/core/compile/jaxpr_to_mlir_module_duration"
_COMPILED = "/jax/core/compile/backend_compile_duration"
_REQUEST, _HIT = "/jax/compilation_cache/compile_requests_use_cache", "/jax/compilation_cache/cache_hits"
_SAVED = "/jax/compilation_cache/compile_time_saved_sec"


class _Pending:
    """One program between its lowering and the end of its compilation, on the thread compiling it."""

    def __init__(self, label: str):
        self.label, self.cache, self.said, self.done = label, None, False, False
        self.lock = threading.Lock()
        self.timer: threading.Timer | None = None


class CompileNotices:
    """While active, say on ``console`` what a long compilation is for and whether the persistent cache served it.

    A program whose compilation (or cache read) is still going after ``after_s`` seconds prints
    "compiling LABEL [not in the compilation cache] ..." at that moment (or "[compilation cache
    off]", "[reading the compilation cache]"), and "compiled LABEL in X s" once done; a cache
    read that saved at least ``after_s`` of compiling prints "LABEL: read from the compilation
    cache (saved X s of compiling)". ``label`` is what the command is doing
    (set it as it moves on; per thread, so runs compiling at once keep their own). The signals are
    JAX's ``jax.monitoring`` events (the cache's request and hit events, the lowering and
    backend-compile durations); they come from the thread that compiles, so several threads may
    compile at once.
    """

    def __init__(self, console: Console, label: str = "", after_s: float = 1.0):
        self._local = threading.local()  # .pending: the compiling thread's program in flight; .label its task
        self.console, self.label, self.after_s = console, label, after_s
        self._timers: set[threading.Timer] = set()
        self._timers_lock = threading.Lock()

    @property
    def label(self) -> str:
        """What this thread set last, else what any thread set last."""
        return getattr(self._local, "label", self._label)

    @label.setter
    def label(self, text: str) -> None:
        self._local.label = self._label = text

    def _event(self, event: str, **_: Any) -> None:
        pending = getattr(self._local, "pending", None)
        if pending is not None and event in (_REQUEST, _HIT):
            pending.cache = "hit" if event == _HIT else "miss"  # asked, and (so far) not found

    def _duration(self, event: str, duration: float, **_: Any) -> None:
        pending = getattr(self._local, "pending", None)
        if event == _LOWERED:
            if pending is not None:  # lowered but never compiled here (jax.export's lowering of a stored program)
                self._drop(pending)
            pending = self._local.pending = _Pending(self.label)
            pending.timer = threading.Timer(self.after_s, self._compiling, args=(pending,))
            pending.timer.daemon = True
            with self._timers_lock:
                self._timers.add(pending.timer)
            pending.timer.start()
        elif pending is None:
            return
        elif event == _SAVED and duration >= self.after_s:
            self._say(f"{pending.label}: read from the compilation cache (saved {duration:.1f} s of compiling)")
        elif event == _COMPILED:
            self._drop(pending)
            with pending.lock:
                said, pending.done = pending.said, True
            if said:
                verb = "read" if pending.cache == "hit" else "compiled"
                self._say(f"{verb} {pending.label} in {duration:.1f} s")

    def _drop(self, pending: _Pending) -> None:
        """``pending`` is no longer this thread's program in flight: its notice is not due."""
        pending.timer.cancel()
        with self._timers_lock:
            self._timers.discard(pending.timer)
        self._local.pending = None

    def _compiling(self, pending: _Pending) -> None:
        with pending.lock:
            if pending.done:
                return
            pending.said = True
        where = {"miss": "not in the compilation cache", "hit": "reading the compilation cache"}.get(
            pending.cache, "compilation cache off")
        self._say(f"compiling {pending.label} [{where}] ...")

    def _say(self, text: str) -> None:
        self.console.print(Text(text, style="dim"), soft_wrap=True)

    def __enter__(self) -> CompileNotices:
        import jax

        jax.monitoring.register_event_listener(self._event)
        jax.monitoring.register_event_duration_secs_listener(self._duration)
        return self

    def __exit__(self, *exc) -> None:
        import jax

        with self._timers_lock:  # nothing said after the command is over (or interrupted)
            for timer in self._timers:
                timer.cancel()
        jax.monitoring.unregister_event_duration_listener(self._duration)
        jax.monitoring.unregister_event_listener(self._event)


def stderr() -> Console:
    """A rich console on standard error, without syntax highlighting, for progress, notes and errors."""
    # Built per call, not at import, so a test runner's swapped streams are the ones written to.
    return Console(stderr=True, highlight=False)


def print_interrupted() -> None:
    """The one line a command prints on Ctrl-C (it then exits with status 130)."""
    stderr().print(Text("interrupted", style="red"), soft_wrap=True)


def errors_to_exit(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a command: every expected failure becomes one red line and exit status 2, Ctrl-C status 130.

    Expected failures are a :class:`~phrikit.errors.PhrikitError` (its message is the line) and an
    ``OSError`` (the file and the reason). Anything else keeps its traceback: it is a bug.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from phrikit.errors import PhrikitError

        try:
            with _interrupt_in_main_thread():
                return fn(*args, **kwargs)
        except PhrikitError as exc:
            message = str(exc)
        except OSError as exc:
            target = exc.filename if exc.filename is not None else ""
            message = f"{target}: {exc.strerror or exc}" if target else str(exc)
        except KeyboardInterrupt:
            print_interrupted()
            raise typer.Exit(130) from None
        stderr().print(Text(f"error: {message}", style="bold red"), soft_wrap=True)
        raise typer.Exit(2)

    return wrapper


@contextlib.contextmanager
def _interrupt_in_main_thread() -> Iterator[None]:
    """A Ctrl-C that lands inside a garbage-collector callback (JAX's ``_xla_gc_callback`` runs
    Python on every collection) cannot propagate from there: Python prints it as "Exception
    ignored" and goes on. Interrupt the main thread again instead, shortly after, once the
    callback is over, so the command ends cleanly. (Not at once: raised inside this hook, the
    new interrupt would be lost the same way.)"""
    previous = sys.unraisablehook

    def hook(unraisable) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            timer = threading.Timer(0.05, _thread.interrupt_main)
            timer.daemon = True
            timer.start()
        else:
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous


def check_out(out: Path) -> None:
    """Create ``out`` if missing and make sure files can be written in it, before anything runs.

    A path that is a file, cannot be created or cannot be written is one
    :class:`~phrikit.errors.ParameterError` naming ``--out``.
    """
    from phrikit.errors import ParameterError

    if out.exists() and not out.is_dir():
        raise ParameterError("--out", str(out), "a folder to write into; this path is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parent = next((p for p in out.parents if p.exists()), None)
        why = f"{parent} is a file" if parent is not None and not parent.is_dir() else (exc.strerror or str(exc))
        raise ParameterError("--out", str(out), f"a folder that can be created ({why})") from None
    probe = out / f".phrikit-write-test-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ParameterError("--out", str(out), f"a folder this user can write to ({exc.strerror or exc})") from None


def resolve_experiment_file(source: str) -> Path:
    """``resolve_experiment(source)``, except that a folder named like a shipped experiment falls back to it.

    ``phrikit run hri_takeover --out hri_takeover`` leaves such a folder behind, and the next
    ``phrikit run hri_takeover`` means the shipped file, not the folder: say so in one line.
    """
    from phrikit.experiments import resolve_experiment, shipped_experiments

    path = Path(source)
    shipped = shipped_experiments().get(path.name) if path.is_dir() and path.parent == Path(".") else None
    if shipped is None:
        return resolve_experiment(source)
    stderr().print(Text(f"note: {source} is a folder here, not an experiment file; running the shipped "
                        f"experiment {path.name} ({shipped})", style="yellow"), soft_wrap=True)
    return shipped
