"""Differential inverse kinematics: joint references for any arm, integrated as an outer-loop state.

The closed-loop law (Siciliano, Sciavicco, Villani and Oriolo, *Robotics: Modelling, Planning and
Control*, Springer 2009, section 3.7; Liegeois 1977 for the null-space term):

    qdot_r = J^#(q_r) (v_r - J(q_r) z) + z,    z = k0 (q_posture - q_r)
    v_r    = xdot_r + K (x_r - FK(q_r))         (position task)
    v_r    = [xdot_r + K (x_r - p(q_r)); K e_o(R_target, R(q_r))]   (pose task)

which is ``J^# v_r + (I - J^# J) z`` with one solve. ``J^# = J^T (J J^T + lambda^2 I)^-1`` is the
damped least-squares inverse (Nakamura and Hanafusa 1986, Wampler 1986); ``lambda`` is zero away
from singularities, so there ``J^#`` is the Moore-Penrose pseudo-inverse, ``J J^# = I``, the task
error obeys ``e' = -K e`` and the posture term moves the arm in the null space of ``J`` only.
``qddot_r`` is the exact time derivative of ``qdot_r`` along the outer state's own motion
(``jax.jvp`` with tangents ``(qdot_r, xdot_r, xddot_r)``), so the inner loop's ``qddot_r`` is
consistent with its ``qdot_r`` and ``q_r``. No SVD: one LDL^T factorization of ``J J^T`` (for the
manipulability) and one of ``J J^T + lambda^2 I``, each unrolled for ``m <= 6`` task rows.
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
from phrikit.robots.base import Robot

__all__ = ["DifferentialIK", "damped_solve", "manipulability_squared", "orientation_error"]

#: A pivot of ``J J^T`` below this (m^2) is treated as zero when computing the manipulability:
#: ``sigma < 1e-15 m`` is singular to rounding anyway, and dividing by it would overflow.
_PIVOT_FLOOR = 1e-30

#: Largest Cartesian step (m) one start-up Newton iteration takes, so a far start moves steadily.
_INIT_STEP = 0.05


class DifferentialIK(eqx.Module):
    """Parameters of the differential inverse kinematics (closed-loop, damped, with a posture task).

    Units: s, m, rad. ``m`` is the number of task rows (``robot.task_dim`` for the position
    task, 6 for the pose task); the manipulability ``w = sqrt(det(J J^T))`` then has units of
    ``m^task_dim`` (angular rows are dimensionless).

    Parameters
    ----------
    gain : float
        ``K``, 1/s (default 50): the rate at which ``FK(q_r)`` converges onto ``x_r`` (and the
        orientation onto its target). Only start-up residuals, integration error and the error
        left by damping are fed back: away from singularities it is ``e' = -K e`` with ``e = 0``.
        In a digital loop with forward-Euler outer states it must satisfy ``K T_s < 2``.
    damping : float
        ``lambda_max``, m (default 0.05): the damping at an exact singularity. The damping law
        (Nakamura and Hanafusa 1986, in the variable form of Chiaverini 1997):
        ``lambda^2 = lambda_max^2 (1 - (w / threshold)^2)^2`` for ``w < threshold``, else 0; it is
        continuous with its first derivative at ``w = threshold``, so ``qddot_r`` stays
        continuous. Near a singularity ``|qdot_r| <= |v_r| / (2 lambda)``: bounded.
    threshold : float
        Manipulability ``w_0`` below which damping engages (default 1e-2; two-link arm of the
        paper: ``w = l1 l2 |sin q2| = 0.0744 |sin q2| m^2``, so ``|sin q2| < 0.134``; Panda
        position task at its ready pose: ``w = 0.08 m^3``).
    stop : float
        Manipulability ``w_stop`` at or below which the margin is ``<= 0`` and the run stops as
        singular (default 1e-4; must be below ``threshold``).
    tolerance : float
        Largest position error ``|x_r - FK(q_r)|`` (m, default 1e-2) before the margin is
        ``<= 0``: the reference lags the admittance's ``x_r`` by more than this (a start the
        arm cannot reach, or damping held too long).
    posture : array_like, optional
        ``q_posture``, rad, the null-space target for redundant arms (default: ``q_r(0)``, the
        initial configuration after the start-up correction).
    posture_gain : float
        ``k0``, 1/s (default 1; 0 turns the posture task off). Used only where the arm is
        redundant for the task (``n > m``).
    orientation : bool or array_like
        False (default): position task only. True: also hold the end-effector orientation at
        its initial one ``R(q_r(0))``; a ``(3, 3)`` rotation matrix: hold that orientation.
        Needs ``robot.pose`` and ``robot.spatial_jacobian`` and a 3-D position.
    iterations : int
        Damped Newton iterations at start-up from ``q0`` onto ``x_d(0)`` (default 20; each
        moves the end-effector at most 5 cm). Where ``FK(q0) = x_d(0)`` exactly (and the
        orientation is the initial one) every step is exactly zero and ``q_r(0) = q0``.

    Notes
    -----
    Orientation error: twice the vector part, ``2 eps = 2 sin(theta/2) u``, of the unit quaternion
    of ``R_e = R_target R^T`` (world frame), computed as ``vee(R_e - R_e^T) / (2 eta)`` with
    ``eta = sqrt(1 + tr R_e) / 2`` (twice: ``theta u`` to first order, so the orientation
    converges at the rate ``K`` as the position does). Chosen over the rotation vector ``theta u`` because it is
    smooth at ``theta = 0`` (the rotation vector's ``theta / sin theta`` is ``0/0`` there, which
    ``jax.jvp`` would have to be guarded against) and over ``sin(theta) u`` because
    ``omega = K eps`` converges for every ``|theta| < pi`` (Siciliano et al. 2009, section 3.7.3;
    Yuan 1988), not only for ``|theta| < pi/2``.
    """

    PARAMETERS: ClassVar = (
        Parameter("gain", "1/s", "a number > 0"),
        Parameter("damping", "m", "a number > 0"),
        Parameter("threshold", "m^task_dim", "a number > 0"),
        Parameter("stop", "m^task_dim", "a number > 0, below threshold"),
        Parameter("tolerance", "m", "a number > 0"),
        Parameter("posture", "rad", "null (the initial configuration) or one number per joint"),
        Parameter("posture_gain", "1/s", "a number >= 0"),
        Parameter("orientation", "", "false (position only) or true (hold the initial orientation)"),
        Parameter("iterations", "", "an integer >= 0"),
    )

    gain: jax.Array
    damping: jax.Array
    threshold: jax.Array
    stop: jax.Array
    tolerance: jax.Array
    posture: jax.Array | None
    posture_gain: jax.Array
    orientation_target: jax.Array | None
    hold_orientation: bool = eqx.field(static=True)
    iterations: int = eqx.field(static=True)

    def __init__(
        self,
        gain: float = 50.0,
        damping: float = 0.05,
        threshold: float = 1e-2,
        stop: float = 1e-4,
        tolerance: float = 1e-2,
        posture=None,
        posture_gain: float = 1.0,
        orientation=False,
        iterations: int = 20,
    ):
        self.gain = v.scalar("gain", gain, positive=True)
        self.damping = v.scalar("damping", damping, positive=True)
        self.threshold = v.scalar("threshold", threshold, positive=True)
        self.stop = v.scalar("stop", stop, positive=True)
        # On the arguments: the fields are staged arrays where the default is built inside a trace.
        if not v.is_traced((stop, threshold)) and not v.number("stop", stop) < v.number("threshold", threshold):
            raise ParameterError("stop", stop, f"a number below threshold = {v.number('threshold', threshold):g}")
        self.tolerance = v.scalar("tolerance", tolerance, positive=True)
        self.posture = None if posture is None else v.vector("posture", posture)
        self.posture_gain = v.scalar("posture_gain", posture_gain, nonnegative=True)
        if isinstance(orientation, bool | np.bool_):
            self.hold_orientation, self.orientation_target = bool(orientation), None
        else:
            self.hold_orientation, self.orientation_target = True, _rotation("orientation", orientation)
        if isinstance(iterations, bool) or not isinstance(iterations, int | np.integer) or iterations < 0:
            raise ParameterError("iterations", iterations, "an integer >= 0")
        self.iterations = int(iterations)

    # --- set-up -------------------------------------------------------------------

    def check(self, robot: Robot) -> None:
        """Raise :class:`ParameterError` if these settings do not fit ``robot``."""
        if self.posture is not None and self.posture.shape != (robot.n_joints,):
            raise ParameterError(
                "ik.posture", f"<vector of length {self.posture.shape[0]}>", f"a vector of length {robot.n_joints}"
            )
        if self.hold_orientation:
            if robot.task_dim != 3 or not (hasattr(robot, "pose") and hasattr(robot, "spatial_jacobian")):
                raise ParameterError(
                    "ik.orientation", True,
                    "False for this robot (holding the orientation needs a 3-D arm with pose and spatial_jacobian)",
                )
        if self.task_rows(robot) > 6:
            raise ParameterError("robot.task_dim", robot.task_dim, "at most 6 task rows for differential IK")

    def task_rows(self, robot: Robot) -> int:
        """``m``: 6 for the pose task, ``robot.task_dim`` otherwise."""
        return 6 if self.hold_orientation else robot.task_dim

    def init(self, x0, q0, robot: Robot):
        """``(q_r(0), posture, R_target)`` from ``q0`` for the end-effector at ``x0`` (m).

        ``q_r(0)`` is ``q0`` moved by :attr:`iterations` damped Newton steps onto ``x0`` (and
        the orientation target); ``posture`` and ``R_target`` are ``()`` where unused.
        """
        R_target = ()
        if self.hold_orientation:
            R_target = robot.pose(q0)[1] if self.orientation_target is None else self.orientation_target

        def newton(_, q):
            J, e = self._task(q, robot, x0, R_target)
            norm = jnp.sqrt(jnp.sum(e[: robot.task_dim] ** 2))
            # Scaled, not clipped per axis, so the step keeps its direction.
            scale = jnp.where(norm > _INIT_STEP, _INIT_STEP / jnp.where(norm > 0, norm, 1.0), 1.0)
            lam2 = self._damping_squared(J)
            return q + J.T @ damped_solve(J @ J.T, lam2, e * scale)

        q_r = jax.lax.fori_loop(0, self.iterations, newton, jnp.asarray(q0, dtype=float))
        posture = ()
        if self._redundant(robot):
            posture = q_r if self.posture is None else self.posture
        return q_r, posture, R_target

    # --- the law --------------------------------------------------------------------

    def rates(self, q_r, x_r, xd_r, xdd_r, aux_state, robot: Robot):
        """``(qdot_r, qddot_r, margin)`` for the reference ``x_r`` (m) and its rates (m/s, m/s^2).

        ``aux_state = (posture, R_target)`` from :meth:`init`.
        """
        law = self._law(aux_state, robot)
        qd_r, (w2, e_pos) = law(q_r, x_r, xd_r)
        _, qdd_r = jax.jvp(lambda q, x, xd: law(q, x, xd)[0], (q_r, x_r, xd_r), (qd_r, xd_r, xdd_r))
        w = jnp.sqrt(jnp.maximum(w2, 0.0))
        margin = jnp.minimum(w / self.stop - 1.0, 1.0 - jnp.sqrt(jnp.sum(e_pos**2)) / self.tolerance)
        return qd_r, qdd_r, margin

    def velocity(self, q_r, x_r, xd_r, aux_state, robot: Robot):
        """``qdot_r`` alone (rad/s): the law without its derivative or margin."""
        return self._law(aux_state, robot)(q_r, x_r, xd_r)[0]

    def _law(self, aux_state, robot: Robot):
        """``law(q, x, xdot) -> (qdot, (w^2, position error))``."""
        posture, R_target = aux_state

        def law(q, x, xd):
            J, e = self._task(q, robot, x, R_target)
            m = robot.task_dim
            v_r = (self.gain * e).at[:m].add(xd)
            A = J @ J.T
            w2 = manipulability_squared(A)
            lam2 = _damping_law(w2, self.threshold, self.damping)
            if self._redundant(robot):
                z = self.posture_gain * (posture - q)
                return J.T @ damped_solve(A, lam2, v_r - J @ z) + z, (w2, e[:m])
            return J.T @ damped_solve(A, lam2, v_r), (w2, e[:m])

        return law

    # --- pieces ---------------------------------------------------------------------

    def _redundant(self, robot: Robot) -> bool:
        return robot.n_joints > self.task_rows(robot)

    def _task(self, q, robot: Robot, x, R_target):
        """``(J, e)``: the task Jacobian and the task error (position; orientation appended for a pose task)."""
        if not self.hold_orientation:
            return robot.jacobian(q), x - robot.forward_kinematics(q)
        p, R = robot.pose(q)
        return robot.spatial_jacobian(q), jnp.concatenate([x - p, orientation_error(R_target, R)])

    def _damping_squared(self, J):
        return _damping_law(manipulability_squared(J @ J.T), self.threshold, self.damping)


def _damping_law(w2, threshold, damping):
    """``lambda^2 = lambda_max^2 (1 - w^2 / w_0^2)^2`` below ``w_0``, else 0 (C^1 at ``w_0``)."""
    s = jnp.clip(1.0 - w2 / threshold**2, 0.0, 1.0)
    return (damping * s) ** 2


def _ldl(A, floor=None):
    """Unrolled ``A = L D L^T`` of a small symmetric matrix: ``(L rows as lists, D list)``.

    ``floor``: pivots below it are divided as ``floor`` (kept as they are in ``D``), for a
    semidefinite ``A``. Scalar operations only: a LAPACK call costs more than the whole
    factorization at these sizes, and the result differentiates with ``jax.jvp``.
    """
    m = A.shape[0]
    L = [[None] * m for _ in range(m)]
    D = [None] * m
    inv = [None] * m
    for j in range(m):
        d = A[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j] = d
        inv[j] = 1.0 / (d if floor is None else jnp.where(d > floor, d, floor))
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * D[k]
            L[i][j] = s * inv[j]
    return L, D, inv


def manipulability_squared(A):
    """``w^2 = det(A)`` for ``A = J J^T`` (Yoshikawa's manipulability squared), by an unrolled LDL^T."""
    _, D, _ = _ldl(A, floor=_PIVOT_FLOOR)
    w2 = jnp.maximum(D[0], 0.0)
    for d in D[1:]:
        w2 = w2 * jnp.maximum(d, 0.0)
    return w2


def damped_solve(A, lam2, *rhs):
    """``(A + lam2 I)^-1 b`` for each ``b`` in ``rhs`` (one factorization); one array for one ``b``.

    ``A = J J^T`` is symmetric positive semidefinite and ``lam2 >= 0``; with ``lam2 = 0`` it must be
    positive definite (the damping law guarantees that down to the stop threshold).
    """
    m = A.shape[0]
    L, _, inv = _ldl(A + lam2 * jnp.eye(m))
    out = []
    for b in rhs:
        y = [None] * m
        for i in range(m):
            s = b[i]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s
        x = [None] * m
        for i in reversed(range(m)):
            s = y[i] * inv[i]
            for k in range(i + 1, m):
                s = s - L[k][i] * x[k]
            x[i] = s
        out.append(jnp.stack(x))
    return out[0] if len(out) == 1 else tuple(out)


def orientation_error(R_target, R):
    """Twice the quaternion vector part, ``2 sin(theta/2) u``, of ``R_target R^T`` (world frame), ``|theta| < pi``.

    Twice, so that it is ``theta u`` to first order and ``omega = K e`` closes the orientation at
    the rate ``K`` near the target, as the position; ``vee(R_e - R_e^T) = 2 sin(theta) u`` and
    ``sqrt(1 + tr R_e) = 2 cos(theta/2)`` give it without a branch.
    """
    Re = R_target @ R.T
    skew = jnp.stack([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
    return skew / jnp.sqrt(jnp.maximum(1.0 + jnp.trace(Re), 1e-300))


def _rotation(field: str, value):
    arr = v.np_array(field, value)
    if arr.shape != (3, 3):
        raise ParameterError(field, value, "True, False or a 3x3 rotation matrix")
    if not (np.allclose(arr @ arr.T, np.eye(3), atol=1e-9) and np.linalg.det(arr) > 0):
        raise ParameterError(field, value, "a rotation matrix (orthonormal, determinant +1)")
    return jnp.asarray(arr)
