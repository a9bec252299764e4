"""phrikit: physical human-robot interaction control.

The dual-loop controller of Chen et al. (2025): an admittance outer loop
that reshapes the reference from the human's force, and ARINNSE, a neural
adaptive RISE inner loop, with the paper's baselines and a float64 JAX
simulator. See ``docs/design.md`` for the map of the package.

Importing phrikit switches JAX to float64 (``jax_enable_x64``): the paper's
chattering-limited metrics and the energy tests need it, and JAX reads the
flag once, before the first array is made. For the same reason it adds one
compile option for its simulation loops to ``XLA_FLAGS`` if JAX has not yet
started (see ``phrikit/_xla.py``; ``PHRIKIT_XLA_DEFAULTS=1`` turns it off):
results are identical with or without it, only the speed differs.
"""

import jax

from phrikit import _xla

jax.config.update("jax_enable_x64", True)
_xla.configure_small_loops()

from phrikit.analysis.metrics import performance_indices  # noqa: E402
from phrikit.controllers import ARINNSE, RISE, SMC, PDGravity, RBFNetwork  # noqa: E402
from phrikit.digital import ContactPlane, DigitalLoop, MujocoPlant  # noqa: E402
from phrikit.errors import (  # noqa: E402
    DivergenceError,
    JointLimitError,
    PacketLossError,
    ParameterError,
    PhrikitError,
    ReferenceSingularityError,
    SimulationError,
)
from phrikit.interaction import (  # noqa: E402
    CartesianAdmittance,
    ConstantPulse,
    CooperationModes,
    DifferentialIK,
    HalfSinePulse,
    HalfSinePulses,
    ImpedanceOperator,
    Interaction,
    JointAdmittance,
    JointReference,
)
from phrikit.robots import ARMS, Arm, Robot, TwoLinkArm, franka_fr3, franka_panda, from_mjcf, kuka_iiwa14, ur5e  # noqa: E402
from phrikit.safety import (  # noqa: E402
    AuditResult,
    EmergencyStop,
    SafetyIndices,
    SafetyLayer,
    audit,
    safety_indices,
)
from phrikit.simulation import (  # noqa: E402
    BatchResult,
    RealtimeLoop,
    SimulationResult,
    SimulationWarning,
    simulate,
    simulate_batch,
)
from phrikit.trajectories import (  # noqa: E402
    Constant,
    FunctionSignal,
    Polynomial,
    Sinusoid,
    minimum_jerk,
    paper_hri_path,
    paper_tracking_trajectory,
)

__version__ = "0.1.0"

__all__ = [
    "ARINNSE",
    "ARMS",
    "RISE",
    "SMC",
    "Arm",
    "AuditResult",
    "BatchResult",
    "CartesianAdmittance",
    "Constant",
    "ConstantPulse",
    "ContactPlane",
    "CooperationModes",
    "DifferentialIK",
    "DigitalLoop",
    "DivergenceError",
    "EmergencyStop",
    "FunctionSignal",
    "HalfSinePulse",
    "HalfSinePulses",
    "ImpedanceOperator",
    "Interaction",
    "JointAdmittance",
    "JointLimitError",
    "JointReference",
    "MujocoPlant",
    "PDGravity",
    "PacketLossError",
    "ParameterError",
    "PhrikitError",
    "Polynomial",
    "RBFNetwork",
    "RealtimeLoop",
    "ReferenceSingularityError",
    "Robot",
    "SafetyIndices",
    "SafetyLayer",
    "SimulationError",
    "SimulationResult",
    "SimulationWarning",
    "Sinusoid",
    "TwoLinkArm",
    "audit",
    "franka_fr3",
    "franka_panda",
    "from_mjcf",
    "kuka_iiwa14",
    "minimum_jerk",
    "paper_hri_path",
    "paper_tracking_trajectory",
    "performance_indices",
    "safety_indices",
    "simulate",
    "simulate_batch",
    "ur5e",
]
