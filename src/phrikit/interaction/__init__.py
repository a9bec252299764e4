"""The human and the environment, and the outer loop that yields to them.

- :mod:`~phrikit.interaction.forces`: force profiles of the human on the
  end-effector and the joint disturbance ``f_d(t)``, bundled in
  :class:`Interaction`.
- :mod:`~phrikit.interaction.admittance`: the reference generators (outer
  loop): no admittance (``q_r = q_d``), joint-space admittance and Cartesian
  admittance with inverse kinematics (docs/model.md sections 2-3).
"""

from phrikit.interaction.admittance import (
    CartesianAdmittance,
    JointAdmittance,
    JointReference,
    Reference,
    ReferenceGenerator,
)
from phrikit.interaction.forces import ConstantPulse, HalfSinePulse, Interaction

__all__ = [
    "CartesianAdmittance",
    "ConstantPulse",
    "HalfSinePulse",
    "Interaction",
    "JointAdmittance",
    "JointReference",
    "Reference",
    "ReferenceGenerator",
]
