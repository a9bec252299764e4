"""Gaussian radial-basis-function network, Section 2.4 of Chen et al. (2025).

    psi_i(alpha) = exp(-||z - mu_i||^2 / (2 sigma^2)),   z = alpha / input_scale   (10)

The paper leaves centres, width and scaling open (docs/model.md section 8). The default grid
puts ``n_nodes`` centres on the diagonal of the scaled input cube,
``mu_i = c_i [1, ..., 1]`` with ``c_i`` evenly spaced in ``[low, high]`` (the
layout of Liu's RBF-control textbook examples that the paper's benchmark
arm comes from). Input scaling divides joint signals by 1 (rad, rad/s,
rad/s^2) and the control input by ``u_scale`` N m, so no entry of ``alpha``
swamps the distance.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit._validation import Parameter
from phrikit.errors import ParameterError

__all__ = ["RBFNetwork"]


class RBFNetwork(eqx.Module):
    """``Psi(alpha)`` for ``p`` Gaussian nodes on a ``d``-dimensional input.

    Parameters
    ----------
    centers : array_like, shape (p, d)
        Node centres ``mu_i`` in scaled-input units.
    sigma : float
        Common width (scaled-input units), > 0.
    input_scale : array_like, shape (d,)
        Divisor applied to ``alpha`` before the distance, > 0.

    Notes
    -----
    Centres whose coordinates are all equal, ``mu_i = c_i [1, ..., 1]`` (the
    default grid), are stored as the column ``mu`` of shape ``(p, 1)``, and
    the distance is expanded as
    ``||z - c_i 1||^2 = ||z||^2 - 2 c_i sum(z) + d c_i^2``: ``O(p + d)``
    arithmetic instead of ``O(p d)``, the same value to rounding (about
    ``1e-16 (||z||^2 + d c_i^2)``; tests/test_controllers.py). Which form is
    used follows from the shape of ``mu``, so a network rebuilt with other
    centres (``eqx.tree_at``, a batch) can never take the wrong one.
    """

    mu: jax.Array
    sigma: jax.Array
    input_scale: jax.Array
    #: The arguments of :meth:`grid` but ``n_joints`` (ARINNSE's ``rbf:`` section of an experiment file).
    GRID_PARAMETERS: ClassVar = (
        Parameter("n_nodes", "", description="number of Gaussian nodes", kind="integer", ge=1),
        Parameter("low", "", description="first centre level (scaled input)"),
        Parameter("high", "", "a number > low", description="last centre level (scaled input)"),
        Parameter("sigma", "", description="node width (scaled input)", gt=0),
        Parameter("u_scale", "N m", description="divisor of the control-input entries of alpha", gt=0),
    )

    def __init__(self, centers, sigma: float, input_scale):
        c = np.asarray(centers, dtype=float)
        if c.ndim != 2 or c.shape[0] < 1:
            raise ParameterError("centers", centers, "an array of shape (n_nodes, input_dim)")
        self.sigma = v.scalar("sigma", sigma, positive=True)
        self.input_scale = v.vector("input_scale", input_scale, c.shape[1], positive=True)
        diagonal = bool(np.all(c == c[:, :1]))
        self.mu = jnp.asarray(c[:, :1] if diagonal else c)

    @classmethod
    def grid(
        cls,
        n_nodes: int = 9,
        n_joints: int = 2,
        *,
        low: float = -2.0,
        high: float = 2.0,
        sigma: float = 3.0,
        u_scale: float = 20.0,
    ) -> RBFNetwork:
        """The default network for ARINNSE's input ``alpha = [q, qdot, q_r, qdot_r, qddot_r, U]``."""
        if not isinstance(n_nodes, int | np.integer) or n_nodes < 1:
            raise ParameterError("n_nodes", n_nodes, "an integer >= 1")
        if not high > low:
            raise ParameterError("high", high, f"a number > low = {low}")
        d = 6 * n_joints
        levels = np.linspace(low, high, n_nodes) if n_nodes > 1 else np.zeros(1)
        centers = np.repeat(levels[:, None], d, axis=1)
        scale = np.concatenate([np.ones(5 * n_joints), np.full(n_joints, float(u_scale))])
        return cls(centers, sigma, scale)

    @property
    def n_nodes(self) -> int:
        return self.mu.shape[0]

    @property
    def input_dim(self) -> int:
        return self.input_scale.shape[-1]

    @property
    def centers(self) -> jax.Array:
        """The centres ``mu_i`` as a ``(p, d)`` array, whichever way they are stored."""
        return jnp.broadcast_to(self.mu, (*self.mu.shape[:-1], self.input_dim))

    def __call__(self, alpha):
        z = alpha / self.input_scale
        if self.mu.shape[-1] == 1:
            c = self.mu[:, 0]
            d2 = jnp.sum(z * z) - 2 * c * jnp.sum(z) + z.shape[-1] * (c * c)
            d2 = jnp.maximum(d2, 0.0)  # the expansion may round a zero distance to -1e-16
        else:
            d2 = jnp.sum((z[None, :] - self.mu) ** 2, axis=-1)
        return jnp.exp(-d2 / (2 * self.sigma**2))
