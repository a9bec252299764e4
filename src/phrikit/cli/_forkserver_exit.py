"""Imported by the figure workers' forkserver only, as its last preload: it ends without the interpreter's teardown.

The forkserver ends when the command does (its pipe from the command closes). Its
ordinary exit would then tear down the matplotlib (and, before the workers stopped
importing it, the JAX) it imported, 0.4-1 s during
which it still holds the command's stdout and stderr open, so whoever reads the
command's output (a pipe, ``subprocess.run(capture_output=True)``) waits for it
(benchmarks/README.md, #26 second stage). This handler, registered after every
other one, runs first at exit and ends the process at once: the forkserver has
nothing to write or flush. The workers it forks end with ``os._exit`` already.
"""

import atexit
import os
import sys


def _exit_now() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0)


atexit.register(_exit_now)
