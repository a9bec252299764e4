"""Classical RISE, Xian et al. (2004), as the paper's Section 4.1 baseline.

docs/model.md section 5, with ``e = q - q_r`` and ``gamma = edot + eta e`` (11)-(12):

    U(t) = U(0) - (ks + 1)(gamma(t) - gamma(0))
           - integral_0^t [(ks + 1) xi gamma + beta sign(gamma)] ds

Implemented in this integrated form so no acceleration is needed; the state
is the integral. Paper gains (Section 4.1): ``ks = 20, beta = 5.8, xi = 20,
eta = diag(1.5, 1.5)``. ``beta sign(gamma)`` is a term of ``Udot`` (``U`` in
N m), so ``beta`` is in N m/s.

``sign(gamma)`` is re-evaluated at every RK4 stage, not held over the step
(:meth:`~phrikit.controllers.Controller.switching` is None): it enters ``U``
only through the integral, so ``U`` is continuous and the switch has relative
degree 2 to ``gamma``; no sliding mode forms and RK4 integrates the
discontinuous integrand like any piecewise-smooth one. Measured on the
Section 4.1 run (dt = 2e-3 ... 2.5e-4 s), the metrics then move by at most
1.4e-5 rad with dt, where holding the sign over each step adds a first-order
error up to 8e-5 rad.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from phrikit import _validation as v
from phrikit._math import sign
from phrikit._validation import Parameter
from phrikit.controllers.base import ControlInfo, Controller

__all__ = ["RISE", "RISEState", "filtered_error"]


class RISEState(NamedTuple):
    """``integral``: the integral term of U (N m); ``gamma0``: ``gamma(0)`` (rad/s)."""

    integral: jax.Array
    gamma0: jax.Array


def filtered_error(measurement, reference, eta):
    """``(e, gamma)`` with ``e = q - q_r`` (11) and ``gamma = edot + eta e`` (12)."""
    e = measurement.q - reference.q_r
    return e, measurement.qdot - reference.qdot_r + eta * e


class RISE(Controller):
    """Robust integral of the sign of the error.

    Parameters
    ----------
    ks : float
        Proportional gain on the filtered error, > 0 (N m s/rad, paper ``ks1 = 20``).
    beta : float
        Constant robust gain, >= 0 (N m/s: ``beta sign(gamma)`` is a term of ``Udot``; paper ``beta_c1 = 5.8``).
    xi : float
        Integral rate, > 0 (1/s, paper ``xi1 = 20``).
    eta : array_like
        Error filter ``diag(eta)``, > 0 (1/s, paper ``1.5``).
    n_joints : int
        Number of joints (default 2).
    """

    ks: jax.Array
    beta: jax.Array
    xi: jax.Array
    eta: jax.Array
    _n: int = eqx.field(static=True)
    windup_integral: ClassVar[str] = "integral"
    PARAMETERS: ClassVar = (
        Parameter("ks", "N m s/rad", description="feedback gain", gt=0, ui_max=1000),
        Parameter("beta", "N m/s", description="constant robust gain", ge=0, ui_max=100),
        Parameter("xi", "1/s", description="integral rate", gt=0, ui_max=1000),
        Parameter("eta", "1/s", description="error filter diag(eta)", kind="per_joint", gt=0, ui_max=100),
    )

    def __init__(self, ks=20.0, beta=5.8, xi=20.0, eta=1.5, *, n_joints: int = 2):
        self.ks = v.scalar("ks", ks, positive=True)
        self.beta = v.scalar("beta", beta, nonnegative=True)
        self.xi = v.scalar("xi", xi, positive=True)
        self.eta = v.vector("eta", eta, n_joints, positive=True)
        self._n = n_joints

    @property
    def n_joints(self) -> int:
        return self._n

    def init(self, t0, measurement, reference):
        _, gamma = filtered_error(measurement, reference, self.eta)
        return RISEState(jnp.zeros_like(gamma), gamma)

    def __call__(self, t, state, measurement, reference):
        _, gamma = filtered_error(measurement, reference, self.eta)
        k = self.ks + 1
        U = -k * (gamma - state.gamma0) - state.integral
        d_integral = k * self.xi * gamma + self.beta * sign(gamma)
        info = ControlInfo(jnp.zeros(()), self.beta)
        return U, RISEState(d_integral, jnp.zeros_like(gamma)), info
