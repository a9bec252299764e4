"""Robot models: rigid-body dynamics and kinematics.

Each model implements the :class:`Robot` interface (the robotics-toolbox
vocabulary: ``mass_matrix``, ``coriolis_matrix``, ``gravity``, ``jacobian``)
and cites the source of its equations. Controllers never read a plant model
unless they are model-based by design (SMC, PD + gravity), and then they hold
their own copy, which may differ from the simulated plant.
"""

from phrikit.robots.base import Robot
from phrikit.robots.two_link import TwoLinkArm

__all__ = ["Robot", "TwoLinkArm"]
