"""Dask worker preload of the ``LocalCluster`` a sweep starts (``phrikit sweep --workers N``).

A Ctrl-C in the terminal sends SIGINT to its whole process group, the
worker processes included; each would die printing a ``KeyboardInterrupt``
traceback while the client was already stopping them. The client alone
handles the interrupt (it closes the cluster, which stops the workers).
"""

from __future__ import annotations

import signal
from typing import Any


def dask_setup(worker: Any) -> None:
    """Called by Dask in each worker process, on its main thread, as the worker starts."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
