"""The digital loop: the controllers as they run on real hardware.

Sampling at a period ``T_s`` with a zero-order hold, the controller states
advanced once per period, encoders, velocity estimation, force sensing and
filtering, delays, jitter, packet loss, torque limits and anti-windup, each
a small validated component (:mod:`phrikit.digital.components`) that can be
left out. :class:`DigitalLoop` holds them; pass it to :func:`phrikit.simulate`
or :func:`phrikit.simulate_batch` as ``digital=``.

The controller side (:class:`Firmware`, a pure ``init``/``step``) is kept
apart from what the simulation adds (:mod:`phrikit.digital.core`, the
digital loop's stepper), so the same step can run beside a real arm.
:class:`MujocoPlant` (``plant=`` of :func:`phrikit.simulate`; it lives in
:mod:`phrikit.simulation.mujoco_plant`) steps the arm in MuJoCo instead of
the JAX plant, with optional contact planes (:class:`ContactPlane`).
"""

from phrikit.digital.components import (
    Actuator,
    AntiWindup,
    Encoder,
    ForceFilter,
    ForceSensor,
    Jitter,
    PacketLoss,
    Parameter,
    VelocityEstimator,
)
from phrikit.digital.core import SIGNALS, STREAMS, DigitalSignals, DigitalStepper
from phrikit.digital.firmware import Firmware, FirmwareOutput, FirmwareState
from phrikit.digital.loop import DigitalLoop

# Re-exported where users have always found them: the MuJoCo plant lives beside the JAX plant
# (phrikit.simulation.mujoco_plant) and the result type with the others (phrikit.simulation.result);
# imported on first use, as they sit above this package.
_MOVED = {"ContactPlane": "mujoco_plant", "MujocoPlant": "mujoco_plant", "DigitalResult": "result"}


def __getattr__(name: str):
    if name in _MOVED:
        from importlib import import_module

        return getattr(import_module(f"phrikit.simulation.{_MOVED[name]}"), name)
    raise AttributeError(f"module 'phrikit.digital' has no attribute {name!r}")


__all__ = [
    "SIGNALS",
    "STREAMS",
    "Actuator",
    "AntiWindup",
    "ContactPlane",
    "DigitalLoop",
    "DigitalResult",
    "DigitalSignals",
    "DigitalStepper",
    "Encoder",
    "Firmware",
    "FirmwareOutput",
    "FirmwareState",
    "ForceFilter",
    "ForceSensor",
    "Jitter",
    "MujocoPlant",
    "PacketLoss",
    "Parameter",
    "VelocityEstimator",
]
