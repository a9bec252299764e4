"""Figures drawn in two worker processes while the main process simulates.

Drawing the paper's 14 figures costs matplotlib more CPU than the
simulations that feed them, and a 2-core machine has one core idle while
JAX simulates. The CLI therefore hands each figure group to a worker as soon
as its runs exist. Workers come from a ``forkserver`` that imports the
plotting code once, before JAX starts any thread, so starting one costs a
fork, never a second JAX import, and no process is forked from a
multithreaded one. Where ``forkserver`` does not exist (Windows) or
``workers=0``, the groups are drawn in this process, in order.
"""

from __future__ import annotations

import importlib
import multiprocessing
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

PRELOAD = ["phrikit.cli.figure_pool", "phrikit.experiments.figures"]


def _timed(target: str, args: tuple, kwargs: dict) -> tuple[list[Path], float]:
    start = time.perf_counter()
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)(*args, **kwargs), time.perf_counter() - start


class FigurePool:
    """``submit("module:function", *args)`` figure groups, then ``collect()`` their PNG paths in order.

    Functions are named, not passed, so this process never imports
    matplotlib: only the workers draw.

    A context manager; ``draw_s`` is the drawing time summed over groups
    (CPU time in the workers, which mostly overlaps the simulations).
    """

    def __init__(self, workers: int = 2):
        self._pool: ProcessPoolExecutor | None = None
        self._jobs: list[Future | tuple[list[Path], float] | None] = []
        self._submitters: list[threading.Thread] = []
        if workers > 0 and "forkserver" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(PRELOAD)
            self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
            # Start the forkserver now, so its imports overlap the first simulations.
            self._in_background(self._pool.submit, int)
        self.draw_s = 0.0

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def _in_background(self, fn: Callable[..., Any], *args: Any) -> None:
        # Starting a worker waits for the forkserver's imports, and the pool's lock makes a
        # submit wait for that too: the simulations must not.
        thread = threading.Thread(target=fn, args=args, daemon=True)
        thread.start()
        self._submitters.append(thread)

    def submit(self, target: str, *args: Any, **kwargs: Any) -> None:
        if self._pool is None:
            self._jobs.append(_timed(target, args, kwargs))
            return
        slot = len(self._jobs)
        self._jobs.append(None)

        def put() -> None:
            self._jobs[slot] = self._pool.submit(_timed, target, args, kwargs)

        self._in_background(put)

    def collect(self) -> list[Path]:
        """Wait for every group; a worker's exception is raised here, as if drawn in this process."""
        for thread in self._submitters:
            thread.join()
        self._submitters.clear()
        paths: list[Path] = []
        for job in self._jobs:
            done, seconds = job.result() if isinstance(job, Future) else job
            paths += done
            self.draw_s += seconds
        self._jobs.clear()
        return paths
