"""Time functions: desired trajectories, disturbances and force profiles.

This room holds signals of time only. Anything that depends on the robot's
state (the admittance outer loop, inverse kinematics) lives in
:mod:`phrikit.interaction`.
"""

from phrikit.trajectories.signals import (
    SIGNALS,
    Constant,
    FunctionSignal,
    Polynomial,
    Signal,
    Sinusoid,
    minimum_jerk,
    paper_hri_path,
    paper_tracking_trajectory,
)

__all__ = [
    "SIGNALS",
    "Constant",
    "FunctionSignal",
    "Polynomial",
    "Signal",
    "Sinusoid",
    "minimum_jerk",
    "paper_hri_path",
    "paper_tracking_trajectory",
]
