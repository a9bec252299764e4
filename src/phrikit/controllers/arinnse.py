"""ARINNSE: adaptive RISE with RBF neural-network compensation (Chen et al. 2025, Sec. 3).

The control law (24),

    Udot = -(ks + 1) gammadot - W_hat^T Psi(alpha) - (ks + 1) xi gamma - beta sign(gamma),

needs ``gammadot`` and hence ``qddot``. It is implemented integrated once
(docs/model.md section 4), so no acceleration is read anywhere:

    U(t) = U(0) - (ks + 1)(gamma(t) - gamma(0))
           - integral_0^t [W_hat^T Psi(alpha) + (ks + 1) xi gamma + beta sign(gamma)] ds

with ``U(0) = 0``. The NN input is ``alpha = [q, qdot, q_r, qdot_r, qddot_r, U]``
(the paper's (20)); ``U`` there is the current output, computed from the
state before the network is evaluated, so there is no algebraic loop. Weight
law (26) and adaptive gain (29)-(30):

    W_hat_dot = kn xi Psi gamma^T - kn kw ||gamma||_1 W_hat
    beta(t)   = ||gamma(t)||_1 - ||gamma(0)||_1 + xi integral_0^t ||Z[gamma]||_1 ds
    Z[gamma]  = 0 if ||gamma||_1 <= epsilon else gamma

``beta`` is not monotone (its first two terms move with ``gamma``); only its
integral term is, as the paper's derivation implies. Units: ``beta sign(gamma)``
is a term of ``Udot`` (``U`` in N m), so ``beta`` is in N m/s, while (29)
builds it from ``||gamma||_1`` in rad/s: the paper's law carries an implicit
unit gain of 1 N m/rad, which phrikit keeps.

``sign(gamma)`` is re-evaluated at every RK4 stage, not held over the step,
for the reason given in :mod:`phrikit.controllers.rise`: it enters ``U`` only
through the integral (measured on the Section 4.1 run: re-evaluated, the
metrics move by at most 6e-6 rad between dt = 2e-3 and 2.5e-4 s; held, they
move by up to 3e-4 rad at dt = 2e-3 s, a first-order error).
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
from phrikit.controllers.rbf import RBFNetwork
from phrikit.controllers.rise import filtered_error
from phrikit.errors import ParameterError

__all__ = ["ARINNSE", "ARINNSEState"]


class ARINNSEState(NamedTuple):
    """Integrated states of ARINNSE.

    Attributes
    ----------
    integral : (n,) the integral term of U, N m
    W_hat : (p, n) network weights
    beta_integral : () integral of ``||Z[gamma]||_1``, rad (times the implicit 1 N m/rad of (29))
    gamma0 : (n,) ``gamma(0)``, rad/s (constant)
    """

    integral: jax.Array
    W_hat: jax.Array
    beta_integral: jax.Array
    gamma0: jax.Array


class ARINNSE(Controller):
    """The paper's inner loop.

    Parameters
    ----------
    ks : float
        Feedback gain, > 0 (paper: 20 in Sec. 4.1, 100 in Sec. 4.2).
    kw : float
        Weight-leakage gain, >= 0 (paper: 1).
    kn : float
        Learning rate, >= 0 (paper: 1). ``kn = 0`` freezes the network.
    xi : float
        Integral rate, > 0, 1/s (paper: 20 / 100).
    eta : array_like
        Error filter ``diag(eta)``, > 0, 1/s (paper: 1.5).
    epsilon : float
        Dead zone of the adaptive gain (30), >= 0, rad/s (default 1e-3).
    network : RBFNetwork, optional
        Default ``RBFNetwork.grid(9, n_joints)``.
    n_joints : int
        Number of joints (default 2).
    """

    ks: jax.Array
    kw: jax.Array
    kn: jax.Array
    xi: jax.Array
    eta: jax.Array
    epsilon: jax.Array
    network: RBFNetwork
    _n: int = eqx.field(static=True)
    windup_integral: ClassVar[str] = "integral"
    windup_adaptation: ClassVar[tuple[str, ...]] = ("W_hat", "beta_integral")
    PARAMETERS: ClassVar = (
        Parameter("ks", "N m s/rad", description="feedback gain", gt=0, ui_max=1000),
        Parameter("kw", "", description="weight-leakage gain", ge=0, ui_max=100),
        Parameter("kn", "", description="learning rate (0 freezes the network)", ge=0, ui_max=100),
        Parameter("xi", "1/s", description="integral rate", gt=0, ui_max=1000),
        Parameter("eta", "1/s", description="error filter diag(eta)", kind="per_joint", gt=0, ui_max=100),
        Parameter("epsilon", "rad/s", description="dead zone of the adaptive gain", ge=0, ui_max=1),
        Parameter("rbf", "", "a mapping of RBFNetwork.grid's arguments", description="the RBF network grid "
                  "(RBFNetwork.grid): centres on the diagonal of the scaled input cube", kind="section",
                  section=RBFNetwork.GRID_PARAMETERS),
    )

    @classmethod
    def for_robot(cls, robot, *, rbf: dict | None = None, **values) -> ARINNSE:
        """ARINNSE for ``robot``; ``rbf``: the arguments of :meth:`RBFNetwork.grid` but ``n_joints``
        (default: its defaults), or pass a built ``network``."""
        if rbf is not None:
            try:
                values["network"] = RBFNetwork.grid(n_joints=robot.n_joints, **rbf)
            except ParameterError as exc:
                raise ParameterError(f"rbf.{exc.field}", exc.value, exc.allowed) from None
        return cls(**values, n_joints=robot.n_joints)

    def __init__(
        self,
        ks=20.0,
        kw=1.0,
        kn=1.0,
        xi=20.0,
        eta=1.5,
        epsilon=1e-3,
        network: RBFNetwork | None = None,
        *,
        n_joints: int = 2,
    ):
        self.ks = v.scalar("ks", ks, positive=True)
        self.kw = v.scalar("kw", kw, nonnegative=True)
        self.kn = v.scalar("kn", kn, nonnegative=True)
        self.xi = v.scalar("xi", xi, positive=True)
        self.eta = v.vector("eta", eta, n_joints, positive=True)
        self.epsilon = v.scalar("epsilon", epsilon, nonnegative=True)
        network = RBFNetwork.grid(9, n_joints) if network is None else network
        if not isinstance(network, RBFNetwork):
            raise ParameterError("network", network, "an RBFNetwork")
        if network.input_dim != 6 * n_joints:
            raise ParameterError(
                "network", f"<RBFNetwork input_dim={network.input_dim}>",
                f"input_dim = 6 * n_joints = {6 * n_joints} (alpha = [q, qdot, q_r, qdot_r, qddot_r, U])",
            )
        self.network = network
        self._n = n_joints

    @property
    def n_joints(self) -> int:
        return self._n

    def init(self, t0, measurement, reference):
        _, gamma = filtered_error(measurement, reference, self.eta)
        n, p = self._n, self.network.n_nodes
        return ARINNSEState(jnp.zeros(n), jnp.zeros((p, n)), jnp.zeros(()), gamma)

    def __call__(self, t, state, measurement, reference):
        _, gamma = filtered_error(measurement, reference, self.eta)
        k = self.ks + 1
        U = -k * (gamma - state.gamma0) - state.integral
        alpha = jnp.concatenate(
            [measurement.q, measurement.qdot, reference.q_r, reference.qdot_r, reference.qddot_r, U]
        )
        Psi = self.network(alpha)
        W_hat = state.W_hat
        gamma_l1 = jnp.sum(jnp.abs(gamma))
        beta = gamma_l1 - jnp.sum(jnp.abs(state.gamma0)) + self.xi * state.beta_integral
        d_integral = W_hat.T @ Psi + k * self.xi * gamma + beta * sign(gamma)
        d_W = self.kn * (self.xi * jnp.outer(Psi, gamma) - self.kw * gamma_l1 * W_hat)
        d_beta = jnp.where(gamma_l1 > self.epsilon, gamma_l1, 0.0)
        info = ControlInfo(jnp.sqrt(jnp.sum(W_hat**2)), beta)
        return U, ARINNSEState(d_integral, d_W, d_beta, jnp.zeros_like(gamma)), info
