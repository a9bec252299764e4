"""Real arms: an experiment's controller side on a Franka through libfranka (``phrikit robot run``).

Needs the ``[robot]`` extra (franky-control; franky-sim for a simulated robot). See docs/robot.md.
"""

from phrikit.hardware.franka import PreflightError, RobotRun, check_model, preflight, replay, run_on_robot
from phrikit.hardware.observer import MomentumObserver, ObserverState

__all__ = [
    "MomentumObserver",
    "ObserverState",
    "PreflightError",
    "RobotRun",
    "check_model",
    "preflight",
    "replay",
    "run_on_robot",
]
