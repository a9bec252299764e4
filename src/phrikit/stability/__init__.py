"""The analytic stability oracle: the coupled closed loop linearized by ``jax.jacfwd`` (docs/passivity.md)."""

from phrikit.stability.oracle import (
    Linearization,
    analyse,
    eigenvalues,
    linearize,
    operating_point,
    spectral_radius,
    stable,
)

__all__ = ["Linearization", "analyse", "eigenvalues", "linearize", "operating_point", "spectral_radius", "stable"]
