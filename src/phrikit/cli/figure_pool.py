"""Figures drawn in two worker processes while the main process simulates.

Drawing the paper's 14 figures costs matplotlib more CPU than the
simulations that feed them, and a 2-core machine has one core idle while
JAX simulates. The CLI therefore hands each figure group to a worker as soon
as its runs exist. Workers come from a ``forkserver`` that imports the
plotting code once, before JAX starts any thread, so starting one costs a
fork, never a second JAX import, and no process is forked from a
multithreaded one. Where ``forkserver`` does not exist (Windows) or
``workers=0``, the groups are drawn in this process, in order.

The workers import no JAX: the plotting code imports NumPy and matplotlib
only, and the commands hand them each run as a
:class:`~phrikit.experiments.figure_data.FigureRun` (plain arrays, made
here, by a :class:`Deferred`, in the thread that submits the group), never
the ``ExperimentRun`` whose pydantic config would import the schema and JAX
to unpickle. So the forkserver starts in a fraction of a second and leaves
the other core to this process's tracing (benchmarks/README.md, #26 third
stage; :func:`loaded_modules` lets tests/test_startup.py check it).

Ctrl-C reaches every process of the terminal's process group. The
forkserver is started with SIGINT ignored, so it and the workers it forks
ignore it too (an ignored signal stays ignored across ``exec`` and
``fork``); only the main process sees the interrupt, and leaving the pool
with an exception cancels what is queued and ends the workers.
"""

from __future__ import annotations

import importlib
import multiprocessing
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

# The last one makes the forkserver end without the interpreter's teardown (see its docstring).
PRELOAD = ["phrikit.cli.figure_pool", "phrikit.experiments.figures", "phrikit.cli._forkserver_exit"]


def _timed(target: str, args: tuple, kwargs: dict) -> tuple[list[Path], float]:
    start = time.perf_counter()
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)(*args, **kwargs), time.perf_counter() - start


def loaded_modules(names: list[str]) -> list[str]:
    """Those of ``names`` this process has imported (a figure "group" of no files, for tests and diagnostics)."""
    return [name for name in names if name in sys.modules]


class Deferred:
    """An argument of :meth:`FigurePool.submit` computed when the group is handed to a worker, once for all the
    groups that share it: ``fn(*args)``, in the submitting thread, so the command goes on meanwhile."""

    def __init__(self, fn: Callable[..., Any], *args: Any):
        self._fn, self._args = fn, args
        self._lock = threading.Lock()
        self._done = False
        self._value: Any = None

    def value(self) -> Any:
        with self._lock:
            if not self._done:
                self._value = self._fn(*self._args)
                self._done, self._fn, self._args = True, None, ()
            return self._value


def _resolved(args: tuple, kwargs: dict) -> tuple[tuple, dict]:
    def get(a: Any) -> Any:
        return a.value() if isinstance(a, Deferred) else a

    return tuple(get(a) for a in args), {k: get(v) for k, v in kwargs.items()}


def _ignore_sigint() -> None:
    # Also set in each worker: the forkserver may have been started by someone else.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def start_early() -> None:
    """Start the forkserver and its imports now, so they overlap this process's own (JAX's above all).

    A command that will draw calls this first thing; :class:`FigurePool` then finds the
    forkserver running. A no-op where there is no ``forkserver``.
    """
    _forkserver()


def _forkserver():
    """The ``forkserver`` context with :data:`PRELOAD`, its server started now with SIGINT ignored (so it and its
    children inherit that); None where there is no ``forkserver``."""
    from multiprocessing import forkserver

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return None
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    if threading.current_thread() is not threading.main_thread():
        return ctx  # signal handlers can only be changed here; the pool starts it later as usual
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)
    return ctx


class FigurePool:
    """``submit("module:function", *args)`` figure groups, then ``collect()`` their PNG paths in order.

    Functions are named, not passed, so this process never imports
    matplotlib: only the workers draw.

    A context manager; ``draw_s`` is the drawing time summed over groups
    (CPU time in the workers, which mostly overlaps the simulations).
    Leaving it with an exception (Ctrl-C included) cancels the queued groups
    and terminates the workers.
    """

    def __init__(self, workers: int = 2):
        self._pool: ProcessPoolExecutor | None = None
        self._jobs: list[Future | tuple[list[Path], float] | BaseException | None] = []
        self._submitters: list[threading.Thread] = []
        ctx = _forkserver() if workers > 0 else None
        if ctx is not None:
            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
            # Start the workers now, so the forkserver's imports overlap the first simulations.
            self._in_background(self._quiet(self._pool.submit), int)
        self.draw_s = 0.0

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if self._pool is None:
            return
        if exc_type is None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            return
        # Interrupted or failed: what the workers draw is not wanted any more.
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=5)
        # The pool notices its workers gone and closes its queues, so no semaphore is left for
        # multiprocessing's resource tracker to warn about when this process ends.
        self._pool.shutdown(wait=True, cancel_futures=True)

    @staticmethod
    def _quiet(fn: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            try:
                return fn(*args)
            except Exception:  # a pool shut down by an interrupt: nothing to start any more
                return None

        return call

    def _in_background(self, fn: Callable[..., Any], *args: Any) -> None:
        # Starting a worker waits for the forkserver's imports, and the pool's lock makes a
        # submit wait for that too: the simulations must not.
        thread = threading.Thread(target=fn, args=args, daemon=True)
        thread.start()
        self._submitters.append(thread)

    def submit(self, target: str, *args: Any, **kwargs: Any) -> None:
        """Draw ``target(*args, **kwargs)`` in a worker; a :class:`Deferred` argument is computed first."""
        if self._pool is None:
            self._jobs.append(_timed(target, *_resolved(args, kwargs)))
            return
        slot = len(self._jobs)
        self._jobs.append(None)

        def put() -> None:
            try:
                self._jobs[slot] = self._pool.submit(_timed, target, *_resolved(args, kwargs))
            except Exception as exc:  # raised by collect(), in the main thread, not printed by this one
                self._jobs[slot] = exc

        self._in_background(put)

    def collect(self, on_group: Callable[[list[Path]], None] | None = None) -> list[Path]:
        """Wait for every group; a worker's exception is raised here, as if drawn in this process.

        ``on_group`` (optional) is called with each group's PNG paths as they come, for progress displays.
        """
        for thread in self._submitters:
            thread.join()
        self._submitters.clear()
        paths: list[Path] = []
        for job in self._jobs:
            if isinstance(job, BaseException):
                raise job
            done, seconds = job.result() if isinstance(job, Future) else job
            paths += done
            self.draw_s += seconds
            if on_group is not None:
                on_group(done)
        self._jobs.clear()
        return paths
