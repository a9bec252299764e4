"""The human and the environment, and the outer loop that yields to them.

- :mod:`~phrikit.interaction.forces`: force profiles of the human on the
  end-effector and the joint disturbance ``f_d(t)``, bundled in
  :class:`Interaction`.
- :mod:`~phrikit.interaction.operators`: simulated operators (an impedance
  hand pulling toward its own intended path) whose force on the end-effector
  comes out of the coupled state (docs/model.md section 11).
- :mod:`~phrikit.interaction.admittance`: the reference generators (outer
  loop): no admittance (``q_r = q_d``), joint-space admittance and Cartesian
  admittance with inverse kinematics (docs/model.md sections 2-3).
- :mod:`~phrikit.interaction.diffik`: differential inverse kinematics, the
  Cartesian admittance's joint references for an arm without a closed form.
- :mod:`~phrikit.interaction.shaping`: the interface of the stages (modes, the
  safety layer) that act on the admittance's reference acceleration;
  :mod:`~phrikit.interaction.latch` their discrete states (exact hysteresis) and
  :mod:`~phrikit.interaction.modes` the cooperation modes with takeover;
  :mod:`~phrikit.interaction.passivity` the energy tank and the passivity observer,
  :mod:`~phrikit.interaction.variable` the variable admittance (docs/passivity.md).
"""

from phrikit.interaction.admittance import (
    CartesianAdmittance,
    JointAdmittance,
    JointReference,
    Reference,
    ReferenceGenerator,
)
from phrikit.interaction.diffik import DifferentialIK
from phrikit.interaction.forces import ConstantPulse, HalfSinePulse, HalfSinePulses, Interaction
from phrikit.interaction.modes import CooperationModes
from phrikit.interaction.operators import ImpedanceOperator, Operator, OperatorState
from phrikit.interaction.passivity import EnergyTank, PassivityObserver
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext
from phrikit.interaction.variable import VariableAdmittance

__all__ = [
    "CartesianAdmittance",
    "ConstantPulse",
    "CooperationModes",
    "DifferentialIK",
    "EnergyTank",
    "HalfSinePulse",
    "HalfSinePulses",
    "ImpedanceOperator",
    "Interaction",
    "JointAdmittance",
    "JointReference",
    "Operator",
    "OperatorState",
    "PassivityObserver",
    "Reference",
    "ReferenceGenerator",
    "ReferenceShaper",
    "ShapingContext",
    "VariableAdmittance",
]
