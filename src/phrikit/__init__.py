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

Importing phrikit imports none of its parts, nor JAX: each public name below
is imported on first use (PEP 562 ``__getattr__``), so ``phrikit --help``
and the commands that never simulate start in a fraction of a second
(benchmarks/README.md, "Start-up"). The float64 switch still happens before
JAX makes its first array: if JAX is already imported it is set here, else
the moment JAX's own ``__init__`` has run (:class:`_ConfigureJaxOnImport`).
"""

import importlib
import importlib.abc
import importlib.util
import sys

from phrikit import _lazy, _xla

#: Public name -> the module that defines it; imported on first access.
_EXPORTS = {
    "performance_indices": "phrikit.analysis.metrics",
    **dict.fromkeys(("ARINNSE", "RISE", "SMC", "PDGravity", "RBFNetwork"), "phrikit.controllers"),
    **dict.fromkeys(("ContactPlane", "DigitalLoop", "MujocoPlant"), "phrikit.digital"),
    **dict.fromkeys(
        (
            "DivergenceError",
            "JointLimitError",
            "PacketLossError",
            "ParameterError",
            "PhrikitError",
            "ReferenceSingularityError",
            "SimulationError",
        ),
        "phrikit.errors",
    ),
    **dict.fromkeys(
        (
            "CartesianAdmittance",
            "ConstantPulse",
            "CooperationModes",
            "DifferentialIK",
            "HalfSinePulse",
            "HalfSinePulses",
            "ImpedanceOperator",
            "Interaction",
            "JointAdmittance",
            "JointReference",
        ),
        "phrikit.interaction",
    ),
    **dict.fromkeys(
        ("ARMS", "Arm", "Robot", "TwoLinkArm", "franka_fr3", "franka_panda", "from_mjcf", "kuka_iiwa14", "ur5e"),
        "phrikit.robots",
    ),
    **dict.fromkeys(
        ("AuditResult", "EmergencyStop", "SafetyIndices", "SafetyLayer", "audit", "safety_indices"), "phrikit.safety"
    ),
    **dict.fromkeys(
        ("BatchResult", "RealtimeLoop", "SimulationResult", "SimulationWarning", "simulate", "simulate_batch"),
        "phrikit.simulation",
    ),
    **dict.fromkeys(
        (
            "Constant",
            "FunctionSignal",
            "Polynomial",
            "Sinusoid",
            "minimum_jerk",
            "paper_hri_path",
            "paper_tracking_trajectory",
        ),
        "phrikit.trajectories",
    ),
}


def _configure_jax(jax) -> None:
    jax.config.update("jax_enable_x64", True)


class _ConfigureJaxOnImport(importlib.abc.MetaPathFinder):
    """Sets ``jax_enable_x64`` as soon as JAX's ``__init__`` has run, whoever imports JAX first.

    Finds ``jax`` with the ordinary finders (it is removed from ``sys.meta_path`` first, so it
    acts once) and wraps its loader; every other name is left to the ordinary finders.
    """

    def find_spec(self, name, path=None, target=None):
        if name != "jax":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec("jax")
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_configure(module) -> None:
            exec_module(module)
            _configure_jax(module)

        spec.loader.exec_module = exec_and_configure
        return spec


if "jax" in sys.modules:
    _configure_jax(sys.modules["jax"])
else:
    sys.meta_path.insert(0, _ConfigureJaxOnImport())
_xla.configure_small_loops()


__getattr__, __dir__ = _lazy.lazy_attributes(__name__, _EXPORTS, globals())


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
