"""The simulator: the closed loop, its steppers, the one harness they run through, and the entry points.

:func:`simulate` is the entry point for one run, :func:`simulate_batch` for
many. Both are float64 JAX; the core is one code path for a single run, a
``vmap`` batch and, later, a GPU. :class:`RealtimeLoop` is the same control
law one sampled period at a time, for a loop beside a real arm.

The rooms, bottom up: ``system`` (the closed loop as one ODE), ``harness``
(the stepper contract, the block scan, the failure replay and report),
``integrate`` (the continuous stepper), ``checks`` (input checks), then the
MuJoCo host stepper ``mujoco_plant`` and the entry points ``entry``
(:func:`simulate`, :func:`simulate_batch`) and ``realtime``. The entry points are imported on first use (PEP 562), so
that a lower room (the digital loop's stepper) can import ``harness`` without
importing the entry points that are built on it.
"""

from importlib import import_module

from phrikit.simulation.harness import Stepper
from phrikit.simulation.integrate import ContinuousStepper
from phrikit.simulation.result import CHANNELS, BatchResult, DigitalResult, SimulationResult
from phrikit.simulation.system import ClosedLoop, Sample, SimState

_LAZY = {
    "Fault": "realtime", "LoopState": "realtime", "RealtimeLoop": "realtime", "Tick": "realtime",
    "SimulationWarning": "entry", "simulate": "entry", "simulate_batch": "entry",
    "ContactPlane": "mujoco_plant", "MujocoPlant": "mujoco_plant",
}

__all__ = [
    "CHANNELS",
    "BatchResult",
    "ClosedLoop",
    "ContactPlane",
    "ContinuousStepper",
    "DigitalResult",
    "Fault",
    "LoopState",
    "MujocoPlant",
    "RealtimeLoop",
    "Sample",
    "SimState",
    "SimulationResult",
    "SimulationWarning",
    "Stepper",
    "Tick",
    "simulate",
    "simulate_batch",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(f"phrikit.simulation.{_LAZY[name]}"), name)
        globals()[name] = value  # found once; later reads do not come here
        return value
    raise AttributeError(f"module 'phrikit.simulation' has no attribute {name!r}")
