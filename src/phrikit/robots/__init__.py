"""Robot models: rigid-body dynamics and kinematics.

Each model implements the :class:`Robot` interface (the robotics-toolbox
vocabulary: ``mass_matrix``, ``coriolis_matrix``, ``gravity``, ``jacobian``)
and cites the source of its equations. Controllers never read a plant model
unless they are model-based by design (SMC, PD + gravity), and then they hold
their own copy, which may differ from the simulated plant.

:class:`TwoLinkArm` is the paper's planar arm (closed-form inverse
kinematics); :class:`Arm` is any fixed-base arm read from an MJCF file by
:func:`from_mjcf`, and :data:`ARMS` holds the four shipped ones
(:func:`franka_panda`, :func:`franka_fr3`, :func:`ur5e`, :func:`kuka_iiwa14`).
"""

from phrikit.robots.arm import FRICTION_VELOCITY, Arm
from phrikit.robots.base import Robot
from phrikit.robots.mjcf import ARMS, franka_fr3, franka_panda, from_mjcf, kuka_iiwa14, model_path, ur5e
from phrikit.robots.two_link import TwoLinkArm

__all__ = [
    "ARMS",
    "FRICTION_VELOCITY",
    "Arm",
    "Robot",
    "TwoLinkArm",
    "franka_fr3",
    "franka_panda",
    "from_mjcf",
    "kuka_iiwa14",
    "model_path",
    "ur5e",
]
