"""Robustness campaigns: sweep files, their execution on Dask or in-process, the store, the report.

- :mod:`~phrikit.sweeps.spec`: the sweep file (pydantic) and its samples (:func:`load_sweep`).
- :mod:`~phrikit.sweeps.store`: the SQLite store (WAL, one row per run and controller, resumable).
- :mod:`~phrikit.sweeps.runner`: chunks through :func:`phrikit.simulate_batch`, on a Dask cluster,
  a ``LocalCluster`` or in this process (:func:`run_sweep`).
- :mod:`~phrikit.sweeps.report`: distributions, paired bootstrap differences, sensitivities, failures.

See ``docs/sweeps.md``.
"""

from phrikit.sweeps.runner import run_sweep
from phrikit.sweeps.spec import Sweep, load_sweep, parse_sweep
from phrikit.sweeps.store import Store, StoreError

__all__ = ["Store", "StoreError", "Sweep", "load_sweep", "parse_sweep", "run_sweep"]
