"""The safety layer: limits on the admittance's reference, enforced on its acceleration (docs/model.md section 12).

:class:`SafetyLayer` is a :class:`~phrikit.interaction.shaping.ReferenceShaper`:
it sits between the admittance law and the inverse kinematics and replaces
the nominal reference acceleration ``a_nom = xddot_r`` (m/s^2) by the closest
acceleration that keeps every configured limit, so ``x_r`` and ``xdot_r`` stay
continuous when a limit engages or releases. Every limit is optional:

- velocity type (a relative-degree-1 barrier ``h = limit - g(v) >= 0`` with
  ``dh/dt >= -alpha_velocity h``, ``v = xdot_r``): Cartesian speed ``|v|``,
  exchanged power ``|F_h . v|``, kinetic energy (through ``sqrt(E)``) with the
  arm's effective mass along the motion ``m_u = (u^T J M^-1 J^T u)^-1`` at
  ``q_r`` plus a payload, joint velocities ``|qdot_r,j|``;
- position type (a relative-degree-2 barrier: ``h >= 0``,
  ``h2 = hdot + alpha1 h >= 0``, ``h2dot + alpha2 h2 >= 0``): joint positions of
  ``q_r`` and a workspace box on ``x_r``.

Each limit is one or more linear rows ``g_i . a <= b_i``; the acceleration is
the solution of ``min |a - a_nom|^2`` subject to the rows, found exactly by
enumerating the active sets of at most ``task_dim`` rows (the closed-form
projection where one row is active). Units: SI (m, s, kg, N, W, J, rad).
"""

from __future__ import annotations

import itertools
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit._linalg import adjugate_scalars, spd_solve
from phrikit._validation import Parameter
from phrikit.errors import ParameterError
from phrikit.interaction.shaping import ReferenceShaper, ShapingContext

__all__ = ["GROUPS", "SafetyLayer", "project"]

#: The constraint groups, in the order their rows are stacked; ``safety_active_<group>`` and
#: ``safety_h_<group>`` are recorded for each configured one.
GROUPS = ("speed", "power", "energy", "joint_velocity", "joint_position", "box")
_VELOCITY_GROUPS = ("speed", "power", "energy", "joint_velocity")
#: Groups whose rows :meth:`SafetyLayer._rows` builds of unit length (or zero, with ``b > 0``).
_UNIT_GROUPS = ("speed", "box")

#: Below this norm (m/s) the velocity is treated as zero: the direction ``u = v / |v|`` is undefined there
#: and the velocity-type rows are inert (each limit holds with margin at rest).
_V_FLOOR = 1e-12
#: A row whose coefficient norm is below this cannot act on the acceleration and is left out.
_ROW_FLOOR = 1e-12
#: Feasibility and sign tolerances of the active-set solution (rows are normalised to unit length).
_TOL = 1e-9
#: Smallest Gram determinant of an active set of unit rows (rows closer to parallel are one constraint).
_GRAM_FLOOR = 1e-10


def _optional(field: str, value, **kw):
    return None if value is None else v.scalar(field, value, **kw)


def _optional_vector(field: str, value):
    return None if value is None else v.vector(field, value)


class SafetyLayer(ReferenceShaper):
    """Safety limits on the Cartesian admittance's reference (every one optional; docs/model.md section 12).

    Parameters
    ----------
    speed_limit : float, optional
        Largest Cartesian reference speed ``|xdot_r|``, m/s (> 0).
    power_limit : float, optional
        Largest exchanged power ``|F_h . xdot_r|``, W (> 0).
    energy_limit : float, optional
        Largest kinetic energy ``E = (m_u + payload) |xdot_r|^2 / 2`` along the motion, J (> 0).
    payload : float
        Mass carried at the end-effector, kg (>= 0, default 0), added to ``m_u``.
    joint_velocity_limit : float or array_like, optional
        Largest ``|qdot_r,j|`` per joint, rad/s (> 0; a scalar applies to every joint). Default: the
        arm's own ``velocity_limit`` where it has one (finite entries only) and ``use_arm_limits`` is
        True; the two-link arm has none.
    joint_position_lower, joint_position_upper : array_like, optional
        Joint range of ``q_r``, rad, one number per joint (lower < upper where both are given).
        Default: the arm's own ``position_limit`` where it has one (finite entries only) and
        ``use_arm_limits`` is True; the two-link arm has none.
    box_lower, box_upper : array_like, optional
        Workspace box on ``x_r``, m, one number per task coordinate (lower < upper).
    use_arm_limits : bool
        Take the joint limits the arm itself states where none are given here (default True).
    alpha_velocity : float
        ``alpha_v``, 1/s (> 0, default 20): the rate at which a velocity-type limit may be
        approached, ``dh/dt >= -alpha_v h``.
    alpha1, alpha2 : float
        1/s (> 0, default 10 each): the position barrier's rates, ``h2 = hdot + alpha1 h``,
        ``h2dot >= -alpha2 h2``. A position limit is approached no faster than
        ``hdot >= -alpha1 h``.

    Notes
    -----
    Recorded per sample (:attr:`~phrikit.simulation.SimulationResult.outer`):
    ``factor_speed``, ``factor_power``, ``factor_energy``, ``factor_joint_velocity`` (those configured):
    OpenPHRI's scaling factor ``min(1, limit / g(v_nom))`` of ``v_nom``, the velocity the
    admittance would give without this layer (an unshaped copy of its law (1), the layer's state;
    a shaper earlier in the chain is not in it), and ``safety_factor``, their minimum (1 where
    none is configured), for comparison with OpenPHRI's velocity scaling;
    ``safety_h_<group>`` the smallest barrier value ``h`` of a group (its
    unit: m/s, W, J, rad/s, rad, m); ``safety_active_<group>`` 1 where a row of that group is in
    the active set; ``safety_rows`` the number of active rows (0 nothing acts, 1 the closed-form
    projection, 2 or more the QP); ``safety_fallback`` 0 when every row holds, 1 when the rows
    conflict and the velocity-type rows were dropped (position rows kept), 2 when even the
    position rows conflict and the reference brakes, ``a = -alpha_velocity xdot_r``.
    """

    PARAMETERS: ClassVar = (
        Parameter("speed_limit", "m/s", "null (off) or a number > 0"),
        Parameter("power_limit", "W", "null (off) or a number > 0"),
        Parameter("energy_limit", "J", "null (off) or a number > 0"),
        Parameter("payload", "kg", "a number >= 0"),
        Parameter("joint_velocity_limit", "rad/s", "null (the arm's own) or numbers > 0, one per joint"),
        Parameter("joint_position_lower", "rad", "null (the arm's own) or one number per joint"),
        Parameter("joint_position_upper", "rad", "null (the arm's own) or one number per joint"),
        Parameter("box_lower", "m", "null (off) or one number per task coordinate"),
        Parameter("box_upper", "m", "null (off) or one number per task coordinate"),
        Parameter("use_arm_limits", "", "true (the arm's own joint limits where none are given) or false"),
        Parameter("alpha_velocity", "1/s", "a number > 0"),
        Parameter("alpha1", "1/s", "a number > 0"),
        Parameter("alpha2", "1/s", "a number > 0"),
    )

    speed_limit: jax.Array | None
    power_limit: jax.Array | None
    energy_limit: jax.Array | None
    payload: jax.Array
    joint_velocity_limit: jax.Array | None
    joint_position_lower: jax.Array | None
    joint_position_upper: jax.Array | None
    box_lower: jax.Array | None
    box_upper: jax.Array | None
    use_arm_limits: bool = eqx.field(static=True)  # decides which rows exist, so static
    alpha_velocity: jax.Array
    alpha1: jax.Array
    alpha2: jax.Array

    def __init__(
        self,
        speed_limit: float | None = None,
        power_limit: float | None = None,
        energy_limit: float | None = None,
        payload: float = 0.0,
        joint_velocity_limit=None,
        joint_position_lower=None,
        joint_position_upper=None,
        box_lower=None,
        box_upper=None,
        use_arm_limits: bool = True,
        alpha_velocity: float = 20.0,
        alpha1: float = 10.0,
        alpha2: float = 10.0,
    ):
        self.speed_limit = _optional("speed_limit", speed_limit, positive=True)
        self.power_limit = _optional("power_limit", power_limit, positive=True)
        self.energy_limit = _optional("energy_limit", energy_limit, positive=True)
        self.payload = v.scalar("payload", payload, nonnegative=True)
        if joint_velocity_limit is not None and not v.is_traced(joint_velocity_limit):
            arr = v.np_array("joint_velocity_limit", joint_velocity_limit)
            if arr.ndim > 1 or not np.all(arr > 0):
                raise ParameterError("joint_velocity_limit", joint_velocity_limit, "numbers > 0, one per joint")
        self.joint_velocity_limit = None if joint_velocity_limit is None else jnp.asarray(
            joint_velocity_limit, dtype=jnp.float64)
        self.joint_position_lower = _optional_vector("joint_position_lower", joint_position_lower)
        self.joint_position_upper = _optional_vector("joint_position_upper", joint_position_upper)
        self.box_lower = _optional_vector("box_lower", box_lower)
        self.box_upper = _optional_vector("box_upper", box_upper)
        for lo, hi, name in ((self.joint_position_lower, self.joint_position_upper, "joint_position_upper"),
                             (self.box_lower, self.box_upper, "box_upper")):
            if lo is None or hi is None or v.is_traced((lo, hi)):
                continue
            if lo.shape != hi.shape:
                raise ParameterError(name, np.asarray(hi).tolist(), f"as many numbers as the lower bound ({lo.size})")
            if not np.all(np.asarray(hi) > np.asarray(lo)):
                raise ParameterError(name, np.asarray(hi).tolist(), "numbers above the lower bound, entry by entry")
        if not isinstance(use_arm_limits, bool):
            raise ParameterError("use_arm_limits", use_arm_limits, "true or false")
        self.use_arm_limits = use_arm_limits
        self.alpha_velocity = v.scalar("alpha_velocity", alpha_velocity, positive=True)
        self.alpha1 = v.scalar("alpha1", alpha1, positive=True)
        self.alpha2 = v.scalar("alpha2", alpha2, positive=True)

    # --- what is configured (static: decided from which leaves are None and the arm's type) ----

    def _joint_limits(self, robot):
        """``(velocity limit, lower, upper)`` per joint (inf where none), or None for each absent one."""
        n = robot.n_joints
        vel, lo, hi = self.joint_velocity_limit, self.joint_position_lower, self.joint_position_upper
        if self.use_arm_limits:
            if vel is None and hasattr(robot, "velocity_limit"):
                vel = robot.velocity_limit
            if lo is None and hi is None and hasattr(robot, "position_limit"):
                lo, hi = robot.position_limit[:, 0], robot.position_limit[:, 1]
        if vel is not None:
            vel = jnp.broadcast_to(vel, (n,))
        if lo is not None or hi is not None:
            lo = jnp.full(n, -jnp.inf) if lo is None else lo
            hi = jnp.full(n, jnp.inf) if hi is None else hi
        return vel, lo, hi

    def check(self, robot, admittance) -> None:
        n, m = robot.n_joints, robot.task_dim
        if m > 3:
            raise ParameterError("safety", f"<a task of dimension {m}>", "a 2-D or 3-D Cartesian position task")
        for name in ("box_lower", "box_upper"):
            value = getattr(self, name)
            if value is not None and value.shape != (m,):
                raise ParameterError(f"safety.{name}", np.asarray(value).tolist(), f"a list of exactly {m} numbers (m)")
        for name in ("joint_position_lower", "joint_position_upper"):
            value = getattr(self, name)
            if value is not None and value.shape != (n,):
                raise ParameterError(f"safety.{name}", np.asarray(value).tolist(),
                                     f"a list of exactly {n} numbers (rad)")
        vel = self.joint_velocity_limit
        if vel is not None and vel.shape not in ((), (n,)):
            raise ParameterError("safety.joint_velocity_limit", np.asarray(vel).tolist(),
                                 f"a number or {n} numbers > 0")

    def check_start(self, t0, x_r0, robot, admittance) -> None:
        """Refuse a workspace box that excludes the reference's start ``x_r0`` (m): it names the face and the distance.

        Such a box is violated from the first instant, and the layer's recovery
        (the position barrier's ``h2dot + alpha2 h2 >= 0`` row pulling ``x_r``
        back to the box at a rate set by ``alpha1``, ``alpha2``, bounded only by
        the velocity-type limits configured) is a motion no one asked for:
        hri_operator with such a box moved faster than ISO/TS 15066 permits.
        """
        for name, bound, outside in (("box_lower", self.box_lower, lambda b: b - x_r0),
                                     ("box_upper", self.box_upper, lambda b: x_r0 - b)):
            if bound is None:
                continue
            gap = outside(np.asarray(bound, dtype=float))
            if np.any(gap > 0):
                j = int(np.argmax(gap))
                raise ParameterError(
                    f"safety.{name}", np.asarray(bound).tolist(),
                    f"a workspace box that contains the reference's start x_r(t0) = x_d(t0) = "
                    f"{np.round(x_r0, 6).tolist()} m (it lies {gap[j]:.4g} m beyond {name}[{j}]); a box that "
                    "excludes the start is active from t0, and the layer's recovery would drive the reference "
                    "back into it, a motion the person did not ask for",
                )

    def init(self, t0, robot, admittance):
        # The deviation of an unshaped copy of the admittance, whose velocity the OpenPHRI factors scale.
        m = robot.task_dim
        return (jnp.zeros(m), jnp.zeros(m))

    def _nominal(self, ctx: ShapingContext, state):
        """``(xdot_r of the admittance without this layer, d state / dt)``: the law (1) on its own deviation."""
        dx, dxdot = state
        return ctx.xdot_d + dxdot, (dxdot, ctx.admittance.law(ctx.F_h, dx, dxdot))

    # --- the rows --------------------------------------------------------------------------

    def _rows(self, ctx: ShapingContext, v_nom):
        """Group -> ``(G, b, h, factor)``: rows ``G a <= b``, barrier values, OpenPHRI factor (None: none).

        The factor is OpenPHRI's ``min(1, limit / g(v_nom))`` of the velocity ``v_nom`` the
        admittance would have without the layer; the rows act on the reference itself.
        """
        robot, q, x, vel_r, F = ctx.robot, ctx.q_r, ctx.x_r, ctx.xdot_r, ctx.F_h
        m = vel_r.shape[0]
        av, a1, a2 = self.alpha_velocity, self.alpha1, self.alpha2
        speed = jnp.sqrt(jnp.sum(vel_r**2))
        moving = speed > _V_FLOOR
        v_safe = jnp.where(moving, vel_r, jnp.ones(m))
        rows: dict[str, tuple] = {}  # group -> (G (k, m), b (k,), h (k,), factor or None)
        vel_lim, lo, hi = self._joint_limits(robot)
        joints = vel_lim is not None or lo is not None
        if joints or self.energy_limit is not None:
            qdot = robot.solve_jacobian(q, vel_r)
        if joints:
            # P = J^+(q_r): qdot_r = P xdot_r, qddot_r = P (a - Jdot qdot_r), as the admittance computes it.
            P = jax.vmap(lambda e: robot.solve_jacobian(q, e), out_axes=1)(jnp.eye(m))
            c = P @ (robot.jacobian_dot(q, qdot) @ qdot)
        if self.speed_limit is not None:
            u = jnp.where(moving, vel_r / jnp.where(moving, speed, 1.0), 0.0)
            h = self.speed_limit - speed
            rows["speed"] = (u[None], (av * h)[None], h[None], _factor(self.speed_limit, jnp.linalg.norm(v_nom)))
        if self.power_limit is not None:
            power = jnp.dot(F, vel_r)
            # F_h is taken as constant over the instant: dh/dt = -sign(P) F . a (see docs/model.md 12.2).
            h = self.power_limit - jnp.abs(power)
            rows["power"] = ((jnp.sign(power) * F)[None], (av * h)[None], h[None],
                             _factor(self.power_limit, jnp.abs(jnp.dot(F, v_nom))))
        if self.energy_limit is not None:
            payload = self.payload

            def root_energy(qq, vv):
                J = robot.jacobian(qq)
                lam_inv = J @ spd_solve(robot.mass_matrix(qq), J.T)
                v2 = jnp.sum(vv**2)
                return jnp.sqrt(0.5 * (v2 * v2 / (vv @ lam_inv @ vv) + payload * v2))

            g_val, dg_q = jax.jvp(lambda qq: root_energy(qq, v_safe), (q,), (qdot,))
            grad_v = jax.grad(root_energy, argnums=1)(q, v_safe)
            g_val, dg_q, grad_v = jnp.where(moving, g_val, 0.0), jnp.where(moving, dg_q, 0.0), jnp.where(
                moving, grad_v, 0.0)
            root_lim = jnp.sqrt(self.energy_limit)
            nom_speed = jnp.linalg.norm(v_nom)
            g_nom = jnp.where(nom_speed > _V_FLOOR, root_energy(q, jnp.where(nom_speed > _V_FLOOR, v_nom, 1.0)), 0.0)
            rows["energy"] = (grad_v[None], (av * (root_lim - g_val) - dg_q)[None],
                              (self.energy_limit - g_val**2)[None], _factor(root_lim, g_nom))
        if vel_lim is not None:
            finite = jnp.isfinite(vel_lim)
            lim = jnp.where(finite, vel_lim, 1.0)
            s = jnp.sign(qdot)
            h = jnp.where(finite, lim - jnp.abs(qdot), jnp.inf)
            G = jnp.where(finite[:, None], s[:, None] * P, 0.0)
            b = jnp.where(finite, av * h + s * c, 1.0)
            fac = jnp.min(jnp.where(finite, _factor(lim, jnp.abs(P @ v_nom)), 1.0))
            rows["joint_velocity"] = (G, b, h, fac)
        if lo is not None:
            k1, k0 = a1 + a2, a1 * a2
            G, b, h = [], [], []
            for bound, sign in ((lo, 1.0), (hi, -1.0)):
                finite = jnp.isfinite(bound)
                hj = jnp.where(finite, sign * (q - jnp.where(finite, bound, 0.0)), jnp.inf)
                # sign (P a - c) + k1 sign qdot + k0 h >= 0  ->  -sign P a <= -sign c + k1 sign qdot + k0 h
                G.append(jnp.where(finite[:, None], -sign * P, 0.0))
                b.append(jnp.where(finite, -sign * c + k1 * sign * qdot + k0 * jnp.where(finite, hj, 0.0), 1.0))
                h.append(hj)
            rows["joint_position"] = (jnp.concatenate(G), jnp.concatenate(b), jnp.concatenate(h), None)
        if self.box_lower is not None or self.box_upper is not None:
            k1, k0 = a1 + a2, a1 * a2
            G, b, h = [], [], []
            # The box's rows are the axes, constants: the QP's arithmetic on them is done when the loop is
            # traced (x 0 and x 1 left out, a pair of opposite faces never a candidate).
            eye = np.eye(m)
            for bound, sign in ((self.box_lower, 1.0), (self.box_upper, -1.0)):
                if bound is None:
                    continue
                hk = sign * (x - bound)
                G.append(-sign * eye)
                b.append(k1 * sign * vel_r + k0 * hk)
                h.append(hk)
            rows["box"] = (np.concatenate(G), jnp.concatenate(b), jnp.concatenate(h), None)
        return rows

    def __call__(self, ctx: ShapingContext, state, xddot_r) -> tuple[jax.Array, Any, dict]:
        v_nom, d_state = self._nominal(ctx, state)
        rows = self._rows(ctx, v_nom)
        if not rows:
            return xddot_r, d_state, {"safety_factor": jnp.ones(()), "safety_rows": jnp.zeros(()),
                                      "safety_fallback": jnp.zeros(())}
        names = [g for g in GROUPS if g in rows]
        brake = -self.alpha_velocity * ctx.xdot_r
        hard = [g not in _VELOCITY_GROUPS for g in names for _ in range(rows[g][1].shape[0])]
        if _unrolled(len(hard), xddot_r.shape[0]):
            # Rows of unit length, each group's own way: the speed row (the direction of motion, or zero at
            # rest with b > 0) and the box rows (the axes) are unit already; the others are divided by their norm.
            unit, bl, live = [], [], []
            for name in names:
                G, b = rows[name][0], rows[name][1]
                if name not in _UNIT_GROUPS:
                    norm = jnp.sqrt(jnp.sum(G**2, axis=1))
                    ok = norm > _ROW_FLOOR
                    scale = jnp.where(ok, norm, 1.0)
                    G, b = jnp.where(ok[:, None], G / scale[:, None], 0.0), jnp.where(ok, b / scale, 1.0)
                known = isinstance(G, np.ndarray)  # a constant row (NumPy) stays a list of Python floats
                for i in range(b.shape[0]):
                    unit.append([float(G[i, k]) if known else G[i, k] for k in range(G.shape[1])])
                    bl.append(b[i])
                    live.append(True if name in _UNIT_GROUPS else ok[i])
            a, active, fallback = _project_unit(xddot_r, unit, bl, live, hard, brake)
        else:
            G = jnp.concatenate([rows[g][0] for g in names])
            b = jnp.concatenate([rows[g][1] for g in names])
            a, active, fallback = project(xddot_r, G, b, np.array(hard), brake)
        signals: dict[str, jax.Array] = {}
        start = 0
        factors = []
        for g in names:
            k = rows[g][1].shape[0]
            signals[f"safety_h_{g}"] = jnp.min(rows[g][2])
            signals[f"safety_active_{g}"] = jnp.any(active[start:start + k]).astype(jnp.float64)
            if rows[g][3] is not None:
                signals[f"factor_{g}"] = rows[g][3]
                factors.append(rows[g][3])
            start += k
        signals["safety_factor"] = jnp.min(jnp.stack(factors)) if factors else jnp.ones(())
        signals["safety_rows"] = jnp.sum(active).astype(jnp.float64)
        signals["safety_fallback"] = fallback
        return a, d_state, signals


def _factor(limit, value):
    """OpenPHRI's velocity-scaling factor ``min(1, limit / value)`` (1 at rest)."""
    return jnp.where(value > limit, limit / jnp.where(value > limit, value, 1.0), 1.0)


def _subsets(r: int, m: int) -> list[np.ndarray]:
    """Index arrays of every set of 1 .. min(m, r) rows out of ``r``, one array per set size."""
    return [np.array(list(itertools.combinations(range(r), k)), dtype=np.int32) for k in range(1, min(m, r) + 1)]


def _adjugate(A):
    """``(adj A, det A)`` of a batch (C, k, k) of 1x1, 2x2 or 3x3 matrices: :func:`adjugate_scalars` on the
    batch's entries (a batched LAPACK solve of thousands of tiny systems costs far more on CPU)."""
    k = A.shape[-1]
    adj, det = adjugate_scalars([[A[:, i, j] for j in range(k)] for i in range(k)])

    def full(x):
        return jnp.broadcast_to(jnp.asarray(x, A.dtype), det.shape)

    return jnp.stack([jnp.stack([full(adj[i][j]) for j in range(k)], -1) for i in range(k)], -2), det


def project(a_nom, G, b, hard=None, fallback=None):
    """``argmin |a - a_nom|^2`` subject to ``G a <= b``: the exact solution by active-set enumeration.

    Parameters
    ----------
    a_nom : (m,) array
        The nominal acceleration, m/s^2 (any unit: the problem is scale-free).
    G, b : (r, m) and (r,) arrays
        The rows. A row with ``|G_i| < 1e-12`` cannot act and is ignored.
    hard : (r,) bool array, optional
        Rows kept when the rows conflict (default: every row). Where no
        acceleration satisfies all rows, the problem is solved again with the hard rows only.
    fallback : (m,) array, optional
        The acceleration used where even the hard rows conflict (default ``a_nom``).

    Returns
    -------
    a : (m,) array
    active : (r,) bool array
        The rows of the chosen active set (none: ``a = a_nom``; one: the closed-form projection
        ``a = a_nom - max(0, g . a_nom - b) g / |g|^2``).
    flag : scalar
        0 all rows hold, 1 the soft rows were dropped, 2 the hard rows conflict too (``fallback``).

    Notes
    -----
    For a strictly convex QP with ``m`` unknowns the optimum has an active set of at most ``m``
    linearly independent rows (where more touch, a subset of ``m`` gives the same point); every
    subset ``S`` of at most ``m`` rows gives the candidate ``a_S = a_nom - G_S^T lam_S`` with
    ``G_S G_S^T lam_S = G_S a_nom - b_S``. The candidate with ``lam_S >= 0`` that satisfies every
    row is the KKT point, the unique optimum; the closest feasible candidate is taken, which is
    it. Fixed cost: ``sum_k C(r, k)`` small solves, ``k <= m``, paid only at instants where a row
    acts (below).

    In the compiled loop most instants have no row acting, and most of the others one: the
    enumeration runs in three levels, each taken only where the one before finds nothing, with
    the same answer as the full enumeration. ``a_nom`` itself where it satisfies every row; else
    the best single-row projection that satisfies every row (a KKT point, so the optimum); else
    every set.
    """
    G = jnp.asarray(G)
    r, m = G.shape
    hard = jnp.ones(r, dtype=bool) if hard is None else jnp.asarray(hard, dtype=bool)
    fallback = a_nom if fallback is None else fallback
    if not _unrolled(r, m):
        return _project_vectorised(a_nom, G, b, hard, fallback)
    norm = jnp.sqrt(jnp.sum(G**2, axis=1))
    live = norm > _ROW_FLOOR
    scale = jnp.where(live, norm, 1.0)
    Gn = jnp.where(live[:, None], G / scale[:, None], 0.0)
    bn = jnp.where(live, jnp.asarray(b) / scale, 1.0)
    g = [[Gn[i, k] for k in range(m)] for i in range(r)]
    return _project_unit(a_nom, g, [bn[i] for i in range(r)], [live[i] for i in range(r)],
                        [hard[i] for i in range(r)], fallback)


#: Largest (candidates x rows) written out as scalar arithmetic (7 rows on a 2-D task); beyond it the
#: enumeration runs as batched array operations: slower per row, but XLA's compile time of the written-out
#: form grows with it much faster than the program's run time falls.
_UNROLL_LIMIT = 200


def _unrolled(r: int, m: int) -> bool:
    """Whether ``r`` rows on ``m`` unknowns are solved by :func:`_project_unit` (else batched)."""
    return sum(len(c) for c in _subsets(r, m)) * r <= _UNROLL_LIMIT


def _project_unit(a_nom, g, bl, live, hard, fallback):
    """:func:`project` of rows already of unit length, as scalar arithmetic that XLA fuses.

    ``g`` is a list of r rows of unit length (or zero, which then need ``b >= 0``), each a list
    of m entries, ``bl`` a list of the r bounds. ``live`` and ``hard`` are lists of r entries.
    An entry of ``g``, ``live`` or ``hard`` is either a Python number (known when the loop is
    traced: the arithmetic on it is done then, and costs the compiled loop nothing) or a traced
    scalar; a row that is not live is ignored. The caller keeps ``(candidates x rows)`` within
    ``_UNROLL_LIMIT``.
    """
    r, m = len(g), a_nom.shape[0]
    a0 = [a_nom[k] for k in range(m)]
    tol = [_TOL * (1.0 + jnp.abs(x)) for x in bl]
    rhs = [_dot(g[i], a0) - bl[i] for i in range(r)]
    free = _all([_or(rhs[i] <= tol[i], _not(live[i])) for i in range(r)])
    none = (jnp.stack(a0), jnp.zeros(r, dtype=bool), jnp.zeros(()))
    if free is True:
        return none

    def violated(g, bl, live, hard, a0, fallback):
        tol = [_TOL * (1.0 + jnp.abs(x)) for x in bl]
        rhs = [_dot(g[i], a0) - bl[i] for i in range(r)]
        return _one_or_more(_Rows(g, bl, tol, live, hard), a0, rhs, jnp.stack(fallback))

    return _cond(free, lambda: none, violated, (g, bl, live, hard, a0, [fallback[k] for k in range(m)]))


def _cond(pred, if_true, if_false, operands):
    """``if_true()`` where ``pred``, else ``if_false(*operands)``, which runs only then.

    As a ``lax.while_loop`` of zero or one iteration, not ``lax.cond``: inside the compiled
    simulation loop XLA:CPU's conditional costs about 50 ns per evaluation even when its branch
    is empty (5-6 ms of a 30 s run, more than the QP's test), a while loop about nothing
    (benchmarks/README.md, safe_hri_run). ``if_true()`` is evaluated always and must be cheap.
    The traced scalars of ``operands`` (nested lists) go in as one vector: closed over one by one,
    each is an operand of the loop of its own, and the layer measured 3 ms slower over a 30 s run.
    Known entries (Python numbers) stay known in the branch. Forward-mode differentiable (``jax.jvp``), as the
    simulation loop is; not reverse-mode.
    """
    leaves, tree = jax.tree.flatten(operands)
    slots = [i for i, x in enumerate(leaves) if not _known(x)]
    is_bool = [jnp.asarray(leaves[i]).dtype == jnp.bool_ for i in slots]
    packed = jnp.stack([jnp.asarray(leaves[i], dtype=jnp.float64) for i in slots])

    def body(carry):
        out = list(leaves)
        for n, (i, b) in enumerate(zip(slots, is_bool, strict=True)):
            out[i] = packed[n] > 0.5 if b else packed[n]
        return jnp.ones((), dtype=bool), if_false(*jax.tree.unflatten(tree, out))

    done = jnp.asarray(pred, dtype=bool)
    return jax.lax.while_loop(lambda carry: ~carry[0], body, (done, if_true()))[1]


class _Rows(NamedTuple):
    g: list  # unit rows, lists of scalars
    b: list
    tol: list
    live: list
    hard: list


# Arithmetic over Python numbers (known at trace time) and traced scalars: a product by a known 0 or +-1 is
# left out or done when traced (exact, as IEEE x * 1 and x + 0 * y are for finite numbers).
def _known(x) -> bool:
    return isinstance(x, (bool, int, float))


def _mul(x, y):
    if _known(x) and _known(y):
        return x * y
    if _known(y):
        x, y = y, x
    if _known(x):
        if x == 0.0:
            return 0.0
        if x == 1.0:
            return y
        if x == -1.0:
            return -y
    return x * y


def _add(x, y):
    if _known(x) and x == 0.0:
        return y
    if _known(y) and y == 0.0:
        return x
    return x + y


def _sum(xs):
    out = 0.0
    for x in xs:
        out = _add(out, x)
    return out


def _sub(x, y):
    if _known(y) and y == 0.0:
        return x
    return x - y


def _dot(u, w):
    return _sum(_mul(x, y) for x, y in zip(u, w, strict=True))


# Boolean algebra over Python bools (known at trace time) and traced bool scalars.
def _not(x):
    return (not x) if isinstance(x, bool) else ~x


def _or(x, y):
    if isinstance(x, bool):
        return True if x else y
    if isinstance(y, bool):
        return True if y else x
    return x | y


def _and(x, y):
    if isinstance(x, bool):
        return y if x else False
    if isinstance(y, bool):
        return x if y else False
    return x & y


def _all(xs):
    out = True
    for x in xs:
        out = _and(out, x)
    return out


def _holds(rows: _Rows, a, members=()):
    """``(every row holds at a, every hard row holds and no member is soft)``."""
    r = len(rows.g)
    holds = [_or(_dot(rows.g[i], a) - rows.b[i] <= rows.tol[i], _not(rows.live[i])) for i in range(r)]
    all_ok = _all(holds)
    hard_ok = _all([_or(holds[i], _not(rows.hard[i])) for i in range(r)] + [rows.hard[i] for i in members])
    return all_ok, hard_ok


def _one_or_more(rows: _Rows, a0, rhs, fallback):
    """Some row is violated at ``a0``: the best single-row projection where one is the optimum, else all sets."""
    r, m = len(rows.g), len(a0)
    best, a_best, i_best = jnp.inf, a0, -1
    for i in range(r):
        # One active row: a = a0 - lam g_i with lam = g_i . a0 - b_i > 0 (rows are unit).
        lam = rhs[i]
        a = [_sub(a0[c], _mul(lam, rows.g[i][c])) for c in range(m)]
        ok = _and(_and(lam > 0.0, rows.live[i]), _holds(rows, a)[0])
        ok = jnp.asarray(ok)
        take = ok & (lam * lam < best)
        best = jnp.where(take, lam * lam, best)
        a_best = [jnp.where(take, x, y) for x, y in zip(a, a_best, strict=True)]
        i_best = jnp.where(take, i, i_best)
    single = (jnp.stack(a_best), jnp.arange(r) == i_best, jnp.zeros(()))
    return _cond(i_best >= 0, lambda: single, lambda *ops: _enumerate(_Rows(*ops[:5]), ops[5], ops[6], ops[7]),
                 (*rows, a0, rhs, [fallback[k] for k in range(m)]))


def _enumerate(rows: _Rows, a0, rhs, fallback):
    """Every active set of 1 .. m rows: the closest feasible candidate (with the soft rows dropped if none)."""
    r, m = len(rows.g), len(a0)
    g = rows.g
    best = {"all": (jnp.inf, a0, -1), "hard": (jnp.inf, a0, -1)}
    subsets = [()] + [tuple(int(x) for x in c) for sets in _subsets(r, m) for c in sets]
    for index, members in enumerate(subsets):
        k = len(members)
        if k == 0:
            a, valid = a0, True
        else:
            gram = [[_dot(g[i], g[j]) for j in members] for i in members]
            adj, det = adjugate_scalars(gram, _mul, _add, _sub)
            valid = det > (_GRAM_FLOOR if k > 1 else 0.5)
            if valid is False:
                continue  # known parallel rows (opposite faces of the box): never a candidate
            for i in members:
                valid = _and(valid, rows.live[i])
            inv_det = 1.0 / (det if _known(valid) else jnp.where(valid, det, 1.0))
            lam = [_mul(_sum(_mul(adj[p][q], rhs[members[q]]) for q in range(k)), inv_det) for p in range(k)]
            for x in lam:
                valid = _and(valid, x >= -_TOL)
            a = [_sub(a0[c], _sum(_mul(lam[p], g[members[p]][c]) for p in range(k))) for c in range(m)]
        cost = _sum((x - y) ** 2 for x, y in zip(a, a0, strict=True))
        all_ok, hard_ok = _holds(rows, a, members)
        for key, ok in (("all", _and(valid, all_ok)), ("hard", _and(valid, hard_ok))):
            c0, a_best, i_best = best[key]
            take = jnp.asarray(ok) & (cost < c0)
            best[key] = (jnp.where(take, cost, c0), [jnp.where(take, x, y) for x, y in zip(a, a_best, strict=True)],
                         jnp.where(take, index, i_best))
    fallback = jnp.stack(fallback)
    any_all = best["all"][2] >= 0
    any_hard = best["hard"][2] >= 0
    pick = jnp.where(any_all, best["all"][2], best["hard"][2])
    a_pick = [jnp.where(any_all, x, y) for x, y in zip(best["all"][1], best["hard"][1], strict=True)]
    a = jnp.where(any_all | any_hard, jnp.stack(a_pick), fallback)
    active = []
    for i in range(r):
        hit = jnp.zeros((), dtype=bool)
        for c, members in enumerate(subsets):
            if i in members:
                hit = hit | (pick == c)
        active.append(hit)
    flag = jnp.where(any_all, 0.0, jnp.where(any_hard, 1.0, 2.0))
    return a, jnp.stack(active), flag


def _project_vectorised(a_nom, G, b, hard, fallback):
    """:func:`project` as batched array operations over the candidate sets."""
    r, m = G.shape
    norms = jnp.sqrt(jnp.sum(G**2, axis=1))
    live = norms > _ROW_FLOOR
    scale = jnp.where(live, norms, 1.0)
    Gn = jnp.where(live[:, None], G / scale[:, None], 0.0)
    bn = jnp.where(live, b / scale, 1.0)
    cands, costs, sets_live, members = [a_nom[None]], [jnp.zeros(1)], [jnp.ones(1, dtype=bool)], [
        np.zeros((1, r), dtype=bool)]
    for idx in _subsets(r, m):
        GS, bS = Gn[idx], bn[idx]  # (C, k, m), (C, k)
        gram = jnp.sum(GS[:, :, None, :] * GS[:, None, :, :], axis=-1)
        rhs = jnp.sum(GS * a_nom, axis=-1) - bS
        adj, det = _adjugate(gram)
        ok = (det > _GRAM_FLOOR) & jnp.all(live[idx], axis=1)
        lam = jnp.sum(adj * rhs[:, None, :], axis=-1) / jnp.where(ok, det, 1.0)[:, None]
        cand = a_nom - jnp.sum(GS * lam[..., None], axis=1)
        cands.append(cand)
        costs.append(jnp.sum((cand - a_nom) ** 2, axis=1))
        sets_live.append(ok & jnp.all(lam >= -_TOL, axis=1))
        mem = np.zeros((idx.shape[0], r), dtype=bool)
        mem[np.arange(idx.shape[0])[:, None], idx] = True
        members.append(mem)
    cand = jnp.concatenate(cands)
    cost = jnp.concatenate(costs)
    valid = jnp.concatenate(sets_live)
    member = np.concatenate(members)
    slack = cand @ Gn.T - bn  # (C, r): > 0 violates
    tol = _TOL * (1.0 + jnp.abs(bn))
    holds = (slack <= tol) | ~live
    all_ok = valid & jnp.all(holds, axis=1)
    hard_ok = valid & jnp.all(holds | ~hard, axis=1) & ~jnp.any(member & ~hard, axis=1)
    inf = jnp.inf
    best_all = jnp.argmin(jnp.where(all_ok, cost, inf))
    best_hard = jnp.argmin(jnp.where(hard_ok, cost, inf))
    any_all, any_hard = jnp.any(all_ok), jnp.any(hard_ok)
    pick = jnp.where(any_all, best_all, best_hard)
    a = jnp.where(any_all | any_hard, cand[pick], fallback)
    active = jnp.where(any_all | any_hard, jnp.asarray(member)[pick], False)
    flag = jnp.where(any_all, 0.0, jnp.where(any_hard, 1.0, 2.0))
    return a, active, flag
