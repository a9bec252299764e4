"""Gaussian radial-basis-function network, Section 2.4 of Chen et al. (2025).

    psi_i(alpha) = exp(-||z - mu_i||^2 / (2 sigma^2)),   z = alpha / input_scale   (10)

The paper leaves centres, width and scaling open (SPEC 8). The default grid
puts ``n_nodes`` centres on the diagonal of the scaled input cube,
``mu_i = c_i [1, ..., 1]`` with ``c_i`` evenly spaced in ``[low, high]`` (the
layout of Liu's RBF-control textbook examples that the paper's benchmark
arm comes from). Input scaling divides joint signals by 1 (rad, rad/s,
rad/s^2) and the control input by ``u_scale`` N m, so no entry of ``alpha``
swamps the distance.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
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
    """

    centers: jax.Array
    sigma: jax.Array
    input_scale: jax.Array

    def __init__(self, centers, sigma: float, input_scale):
        c = np.asarray(centers, dtype=float)
        if c.ndim != 2 or c.shape[0] < 1:
            raise ParameterError("centers", centers, "an array of shape (n_nodes, input_dim)")
        self.centers = jnp.asarray(c)
        self.sigma = v.scalar("sigma", sigma, positive=True)
        self.input_scale = v.vector("input_scale", input_scale, c.shape[1], positive=True)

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
        return self.centers.shape[0]

    @property
    def input_dim(self) -> int:
        return self.centers.shape[1]

    def __call__(self, alpha):
        z = alpha / self.input_scale
        d2 = jnp.sum((z[None, :] - self.centers) ** 2, axis=-1)
        return jnp.exp(-d2 / (2 * self.sigma**2))
