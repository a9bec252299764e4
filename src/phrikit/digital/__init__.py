"""The digital loop: the controllers as they run on real hardware.

Sampling at a period ``T_s`` with a zero-order hold, the controller states
advanced once per period, encoders, velocity estimation, force sensing and
filtering, delays, jitter, packet loss, torque limits and anti-windup, each
a small validated component (:mod:`phrikit.digital.components`) that can be
left out. :class:`DigitalLoop` holds them; pass it to :func:`phrikit.simulate`
or :func:`phrikit.simulate_batch` as ``digital=``.

The controller side (:class:`Firmware`, a pure ``init``/``step``) is kept
apart from what the simulation adds (:mod:`phrikit.digital.core`), so the
same step can run beside a real arm. :class:`MujocoPlant` (``plant=`` of
:func:`phrikit.simulate`) steps the arm in MuJoCo instead of the JAX plant,
with optional contact planes (:class:`ContactPlane`).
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
from phrikit.digital.core import SIGNALS, STREAMS, DigitalSignals
from phrikit.digital.firmware import Firmware, FirmwareOutput, FirmwareState
from phrikit.digital.loop import DigitalLoop
from phrikit.digital.mujoco_plant import ContactPlane, MujocoPlant
from phrikit.digital.run import DigitalResult

__all__ = [
    "SIGNALS",
    "STREAMS",
    "Actuator",
    "AntiWindup",
    "ContactPlane",
    "DigitalLoop",
    "DigitalResult",
    "DigitalSignals",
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
