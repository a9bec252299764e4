"""The simulator: the closed loop as one ODE, RK4 in ``lax.scan``, results.

:func:`simulate` is the entry point for one run, :func:`simulate_batch` for
many. Both are float64 JAX; the core is one code path for a single run, a
``vmap`` batch and, later, a GPU. :class:`RealtimeLoop` is the same control
law one sampled period at a time, for a loop beside a real arm.
"""

from phrikit.simulation.realtime import Fault, LoopState, RealtimeLoop, Tick
from phrikit.simulation.result import CHANNELS, BatchResult, SimulationResult
from phrikit.simulation.simulate import SimulationWarning, simulate, simulate_batch
from phrikit.simulation.system import ClosedLoop, Sample, SimState

__all__ = [
    "CHANNELS",
    "BatchResult",
    "ClosedLoop",
    "Fault",
    "LoopState",
    "RealtimeLoop",
    "Sample",
    "SimState",
    "SimulationResult",
    "SimulationWarning",
    "Tick",
    "simulate",
    "simulate_batch",
]
