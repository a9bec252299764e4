"""Inner-loop controllers: ARINNSE (the paper's), RISE, SMC and PD + gravity.

All share the :class:`Controller` interface: explicit state, initialised
from the first measurement; each call returns the control output ``U``
(``tau = U + tau_f``), the state derivative and diagnostics. A controller
sees a :class:`Measurement` (``q``, ``qdot``, ``tau_f``) and the outer loop's
:class:`~phrikit.interaction.Reference`; no joint acceleration reaches it.
:data:`CONTROLLERS` names them for experiment files, sweeps and the sandbox;
:func:`register` adds one (:mod:`phrikit.controllers.registry`).
"""

from phrikit.controllers.arinnse import ARINNSE, ARINNSEState
from phrikit.controllers.base import ControlInfo, Controller, Measurement
from phrikit.controllers.pd import PDGravity
from phrikit.controllers.rbf import RBFNetwork
from phrikit.controllers.registry import CONTROLLERS, register
from phrikit.controllers.rise import RISE, RISEState
from phrikit.controllers.smc import SMC

__all__ = [
    "ARINNSE",
    "CONTROLLERS",
    "RISE",
    "SMC",
    "ARINNSEState",
    "ControlInfo",
    "Controller",
    "Measurement",
    "PDGravity",
    "RBFNetwork",
    "RISEState",
    "register",
]
