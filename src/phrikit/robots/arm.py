"""A fixed-base arm of hinge and slide joints: rigid-body dynamics in JAX float64.

Built by :func:`phrikit.robots.from_mjcf` from an MJCF file (the parser lives in
``robots/mjcf.py``); every quantity here is a JAX function of ``q`` and
``qdot`` that runs inside the compiled simulation loop.

Formulation. Spatial vectors (Featherstone, *Rigid Body Dynamics Algorithms*,
2008, chapter 2) are expressed in WORLD coordinates at the world origin (MuJoCo
also works in world axes, about the subtree centre of mass): a joint's motion
subspace ``S_i = (omega; v_O)`` is then a world vector, no 6x6 transform is
needed between bodies, and each algorithm becomes batched operations over all
links plus sums over ancestors (velocities, accelerations) or over subtrees
(composite inertias, forces), written as unrolled adds along the static tree.
Only the forward kinematics (one 3x3 rotation product per link) is a true
recursion. Small products are broadcast multiply-adds rather than ``dot``:
XLA:CPU fuses those into neighbouring kernels, a tiny ``dot`` it does not
(measured: the mass matrix inside an RK4 loop ran 5x faster this way).

Conventions. Link ``i`` carries joint ``i``; a body with several joints
becomes a chain of massless links, a body without joints is welded (its
inertia is merged into the link it is welded to). Link frames and joint
rotations follow MuJoCo's ``mj_kinematics``: the frame of link ``i`` is its
parent's frame times the fixed tree transform, then the joint displacement
``q_i - qpos0_i`` (rotation about ``axis`` through ``anchor``, or a slide
along ``axis``). Units: rad or m for joints, kg, m, s, N m.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit._math import sincos
from phrikit.errors import ParameterError
from phrikit.robots.base import Robot

__all__ = ["FRICTION_VELOCITY", "Arm"]

#: Damping of :meth:`Arm.solve_jacobian`, m (``lambda`` in ``J^T (J J^T + lambda^2 I)^-1``).
DLS_DAMPING = 1e-6

#: Velocity scale ``v_s`` of the regularised dry friction :meth:`Arm.joint_friction`, rad/s (m/s on a slide).
#: Below it the friction torque is a steep viscous one (slope ``f_loss / v_s``), above it within 2 % of
#: ``f_loss`` from ``2.3 v_s`` on (0.023 rad/s). Small, since the agreement with MuJoCo's friction constraint
#: scales with it (tests/test_friction.py); large enough that the steep part stays inside RK4's stable
#: step: the slope over the joint's inertia, about ``1.137 / 0.01 / 0.195 = 580 1/s`` on the FR3's joints
#: 1-4 (their armature alone), times ``dt = 1e-3`` s is 0.6, under RK4's 2.8.
FRICTION_VELOCITY = 0.01


def _cross(a, b):
    """Row-wise cross product of ``(..., 3)`` arrays (no ``jnp.cross``: its moveaxis/concat costs more)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _matvec(R, v):
    """``R @ v`` batched over leading axes, as a broadcast multiply-add (fuses; a batched dot does not)."""
    return jnp.sum(R * v[..., None, :], axis=-1)


def _mm(A, B):
    """``A @ B`` for small matrices batched over leading axes, as a broadcast multiply-add (see :func:`_matvec`)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _motion_cross(V, S):
    """Spatial motion cross product ``V x S`` (Featherstone 2008, chapter 2), rows ``(omega; v)``."""
    w, v = V[..., :3], V[..., 3:]
    sw, sv = S[..., :3], S[..., 3:]
    return jnp.concatenate([_cross(w, sw), _cross(w, sv) + _cross(v, sw)], axis=-1)


class Arm(Robot):
    """A fixed-base serial or tree arm with hinge and slide joints (build it with :func:`from_mjcf`).

    The end-effector position ``x`` (m) is the task: ``task_dim = 3``, the
    human's force ``F_h`` is a 3-D force in N and ``tau_f = -J^T F_h``.
    Every method is a pure JAX function, usable under ``jit``, ``vmap`` and
    ``scan``; the tree (parents, joint types) is static and its loops unroll
    when traced.

    Attributes
    ----------
    joint_names : tuple of str
        Joint names in ``q`` order (static).
    position_limit : (n, 2) array
        Joint range, rad or m (``-inf, inf`` where the file gives none).
    velocity_limit, torque_limit : (n,) arrays
        rad/s (or m/s) and N m (or N); ``inf`` where unknown.
    damping, armature : (n,) arrays
        Viscous joint damping, N m s/rad, and rotor inertia added to the
        diagonal of ``M``, kg m^2 (as MuJoCo's ``dof_damping``, ``dof_armature``,
        plus those of the actuators on the joint times ``gear^2``).
    home : (n,) array
        A sensible initial configuration (the file's ``home`` keyframe, else ``qpos0``).
    gravity_vector : (3,) array
        Gravity acceleration in the world frame, m/s^2.
    name, end_effector, source : str
        Model name, the site or body used as end-effector, and the MJCF file
        read (static; ``source`` lets a MuJoCo plant load the same file).
    angle_unit : str
        ``"degree"`` or ``"radian"``: the unit the file's angles were written
        in (MuJoCo's default is degrees); kept so that a start outside the
        ranges can say how they were read (static).
    gravity_mass, gravity_com : (n,) and (n, 3) arrays, or None
        Mass (kg) and centre of mass (m, link frame) that gravity acts on,
        where they differ from ``mass`` and ``com``: each body's weight scaled
        by ``1 - gravcomp`` (MuJoCo's gravity compensation). ``None``: gravity
        acts on the whole mass.
    torque_limit_source : tuple of str
        Where each entry of ``torque_limit`` came from: ``"argument"``,
        ``"actuatorfrcrange"`` (the joint's), ``"forcerange"`` or
        ``"ctrlrange"`` (the file's actuators, times their gear), ``"none"`` (static).
    locked : tuple of (str, float)
        Joints of the file welded into their link at a value, rad or m (static).
    left_out : tuple of str
        Top bodies of the file's subtrees that are not part of the arm (free
        objects, other bodies of a scene); a MuJoCo plant keeps them (static).
    frictionloss : (n,) array or None
        Dry joint friction, N m (N on a slide): the file's ``frictionloss``,
        applied by the plant through :meth:`joint_friction`; None for none.
    friction_velocity : float
        ``v_s`` of :meth:`joint_friction`, rad/s (m/s on a slide), static;
        default :data:`FRICTION_VELOCITY`.

    Notes
    -----
    Only the forward dynamics runs in every RK4 stage; measured on one core
    (Panda, 20,000 RK4 steps of the dynamics alone in one ``lax.scan``) it
    costs about 1.0-1.7 us per evaluation, the two-link arm 0.03 us.
    Compiling that loop takes about 4-5 s of CPU against 0.1 s for the
    two-link arm; the written-out 7x7 Cholesky solve is about a third of it.
    """

    closed_form_ik: ClassVar[bool] = False

    # --- tree (static) --------------------------------------------------------
    name: str = eqx.field(static=True)
    joint_names: tuple[str, ...] = eqx.field(static=True)
    parent: tuple[int, ...] = eqx.field(static=True)  # parent link, -1 for the fixed base
    hinge: tuple[bool, ...] = eqx.field(static=True)  # True: hinge, False: slide
    has_anchor: tuple[bool, ...] = eqx.field(static=True)  # hinge axis not through the frame origin
    ee_link: int = eqx.field(static=True)
    end_effector: str = eqx.field(static=True)
    source: str = eqx.field(static=True)  # the MJCF file the arm was read from ("" if none)
    # --- geometry and inertia (float64 leaves) ------------------------------
    tree_rot: jax.Array  # (n, 3, 3) parent frame -> link frame before the joint
    tree_pos: jax.Array  # (n, 3) in the parent frame
    axis: jax.Array  # (n, 3) in the link frame
    anchor: jax.Array  # (n, 3) in the link frame
    qpos0: jax.Array  # (n,)
    mass: jax.Array  # (n,) kg, welded bodies merged
    com: jax.Array  # (n, 3) centre of mass in the link frame, m
    inertia: jax.Array  # (n, 3, 3) about the centre of mass, link frame, kg m^2
    ee_pos: jax.Array  # (3,) end-effector in the end-effector link's frame
    ee_rot: jax.Array  # (3, 3)
    base_pos: jax.Array  # (3,) origin of the fixed body the end-effector chain starts from
    gravity_vector: jax.Array
    armature: jax.Array
    damping: jax.Array
    position_limit: jax.Array
    velocity_limit: jax.Array
    torque_limit: jax.Array
    home: jax.Array
    angle_unit: str = eqx.field(static=True, default="radian")
    gravity_mass: jax.Array | None = None
    gravity_com: jax.Array | None = None
    torque_limit_source: tuple[str, ...] = eqx.field(static=True, default=())
    locked: tuple[tuple[str, float], ...] = eqx.field(static=True, default=())
    left_out: tuple[str, ...] = eqx.field(static=True, default=())
    frictionloss: jax.Array | None = None
    friction_velocity: float = eqx.field(static=True, default=FRICTION_VELOCITY)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def task_dim(self) -> int:
        return 3

    # --- static structure -----------------------------------------------------

    def _ancestry(self) -> np.ndarray:
        """``A[i, j] = 1`` when link ``j`` is link ``i`` or one of its ancestors (a constant when traced)."""
        n = self.n_joints
        A = np.zeros((n, n))
        for i in range(n):
            j = i
            while j >= 0:
                A[i, j] = 1.0
                j = self.parent[j]
        return A

    def _sum_ancestors(self, X):
        """``out_i = sum of X_j`` over ``j`` = ``i`` and its ancestors (a forward pass along the tree).

        Written as an unrolled recursion of adds, not a product with the 0/1
        ancestry matrix: XLA fuses the adds, a small dot it does not.
        """
        out = [None] * self.n_joints
        for i in range(self.n_joints):
            P = self.parent[i]
            out[i] = X[i] if P < 0 else out[P] + X[i]
        return jnp.stack(out)

    def _sum_subtree(self, X):
        """``out_i = sum of X_k`` over ``k`` in the subtree of ``i`` (a backward pass, leaves first)."""
        out = list(X)
        for i in reversed(range(self.n_joints)):
            P = self.parent[i]
            if P >= 0:
                out[P] = out[P] + out[i]
        return jnp.stack(out)

    # --- kinematics -----------------------------------------------------------

    def _frames(self, q):
        """World rotation ``R`` (n, 3, 3) and origin ``p`` (n, 3) of every link, and the joint subspaces.

        Returns ``(R, p, S)`` with ``S`` (n, 6) the world-frame motion subspace
        of each joint at the world origin: ``(a; r x a)`` for a hinge of
        world axis ``a`` through the world point ``r``, ``(0; a)`` for a slide
        (Featherstone 2008, chapter 4, joint models; here in world coordinates).
        """
        n = self.n_joints
        angle = q - self.qpos0
        s, c = sincos(angle)
        # Rotation about a unit axis k: I + sin K + (1 - cos) K^2 (Rodrigues), premultiplied by the tree rotation.
        k = self.axis
        zero = jnp.zeros(n)
        K = jnp.stack(
            [
                jnp.stack([zero, -k[:, 2], k[:, 1]], -1),
                jnp.stack([k[:, 2], zero, -k[:, 0]], -1),
                jnp.stack([-k[:, 1], k[:, 0], zero], -1),
            ],
            -2,
        )
        K2 = _mm(K, K)
        hinge = np.array(self.hinge)
        s_h = jnp.where(hinge, s, 0.0)[:, None, None]
        v_h = jnp.where(hinge, 1.0 - c, 0.0)[:, None, None]
        local = _mm(self.tree_rot, jnp.eye(3) + s_h * K + v_h * K2)
        tree_axis = _matvec(self.tree_rot, k)  # the joint axis in the parent frame
        tree_anchor = self.tree_pos + _matvec(self.tree_rot, self.anchor)
        # Columns moved by the parent's rotation in one product: [local rotation | axis | offset | anchor].
        cols = jnp.concatenate([local, tree_axis[..., None], self.tree_pos[..., None], tree_anchor[..., None]], -1)
        R, p, a, r = [None] * n, [None] * n, [None] * n, [None] * n
        for i in range(n):
            P = self.parent[i]
            if P < 0:
                R[i], a[i], r[i] = local[i], tree_axis[i], tree_anchor[i]
                p_pre = self.tree_pos[i]
            else:
                moved = _mm(R[P], cols[i])
                R[i], a[i] = moved[:, :3], moved[:, 3]
                p_pre = p[P] + moved[:, 4]
                r[i] = p[P] + moved[:, 5] if self.has_anchor[i] else p_pre
            if not self.hinge[i]:
                p[i] = p_pre + a[i] * angle[i]
            elif self.has_anchor[i]:
                p[i] = r[i] - _matvec(R[i], self.anchor[i])
            else:
                p[i] = p_pre
        R, p, a, r = jnp.stack(R), jnp.stack(p), jnp.stack(a), jnp.stack(r)
        hinge_col = hinge[:, None]
        S = jnp.concatenate([jnp.where(hinge_col, a, 0.0), jnp.where(hinge_col, _cross(r, a), a)], axis=-1)
        return R, p, S

    def _ee(self, R, p):
        e = self.ee_link
        return p[e] + _matvec(R[e], self.ee_pos), _mm(R[e], self.ee_rot)

    def _ee_mask(self) -> np.ndarray:
        return self._ancestry()[self.ee_link]

    def forward_kinematics(self, q):
        """End-effector position ``x = Psi(q)``, m (MuJoCo's ``site_xpos`` or ``xpos``)."""
        R, p, _ = self._frames(q)
        return self._ee(R, p)[0]

    def pose(self, q):
        """End-effector position (3,), m, and orientation (3, 3) in the world frame (``site_xmat``)."""
        R, p, _ = self._frames(q)
        return self._ee(R, p)

    def frame_positions(self, q):
        """Points to draw the arm, ``(k, 3)``, m: the fixed base, each link origin on the way to the end-effector, then the end-effector."""  # noqa: E501
        R, p, _ = self._frames(q)
        chain = [i for i in range(self.n_joints) if self._ee_mask()[i]]
        return jnp.concatenate([self.base_pos[None], p[np.array(chain, dtype=int)], self._ee(R, p)[0][None]])

    def _spatial_jacobian(self, S, x):
        """(6, n) ``[linear; angular]`` Jacobian of the world point ``x`` moving with the end-effector link."""
        mask = self._ee_mask()[:, None]
        lin = S[:, 3:] + _cross(S[:, :3], x)  # velocity of the point x under a unit rate of each joint
        return jnp.concatenate([jnp.where(mask, lin, 0.0), jnp.where(mask, S[:, :3], 0.0)], axis=-1).T

    def spatial_jacobian(self, q):
        """``(6, n)`` ``[J_p; J_r]``: end-effector linear velocity (m/s) and angular velocity (rad/s) per joint rate, world frame (``mj_jacSite``)."""  # noqa: E501
        R, p, S = self._frames(q)
        return self._spatial_jacobian(S, self._ee(R, p)[0])

    def jacobian(self, q):
        """``J(q) = dPsi/dq``, (3, n), m/rad: the position rows of :meth:`spatial_jacobian`."""
        return self.spatial_jacobian(q)[:3]

    def _spatial_jacobian_dot(self, q, qdot):
        R, p, S = self._frames(q)
        x = self._ee(R, p)[0]
        V = self._sum_ancestors(S * qdot[:, None])  # link spatial velocities (omega; v_O)
        # A joint subspace fixed in its link moves with it: d/dt S_i = V_i x S_i (Featherstone 2008, chapter 2).
        Sdot = _motion_cross(V, S)
        w_e, v_e = V[self.ee_link, :3], V[self.ee_link, 3:]
        xdot = v_e + _cross(w_e, x)
        mask = self._ee_mask()[:, None]
        lin = Sdot[:, 3:] + _cross(Sdot[:, :3], x) + _cross(S[:, :3], xdot)
        return jnp.concatenate([jnp.where(mask, lin, 0.0), jnp.where(mask, Sdot[:, :3], 0.0)], axis=-1).T

    def jacobian_dot(self, q, qdot):
        """``dJ/dt`` along ``qdot``, (3, n), m/(rad s).

        Analytic (each column of ``J`` is a joint subspace seen from the
        end-effector, whose rate is a spatial cross product), not ``jax.jvp``
        of :meth:`jacobian`: the tangent pass would repeat the whole
        forward-kinematics recursion, this costs a few batched products on
        top of it. Agreement with MuJoCo's ``mj_jacDot`` is tested.
        """
        return self._spatial_jacobian_dot(q, qdot)[:3]

    def spatial_jacobian_dot_qdot(self, q, qdot):
        """``[Jdot_p qdot; Jdot_r qdot]``, (6,): the end-effector acceleration at ``qddot = 0``, m/s^2 and rad/s^2."""
        return jnp.sum(self._spatial_jacobian_dot(q, qdot) * qdot, axis=-1)

    def solve_jacobian(self, q, rhs):
        """Damped least squares ``J^T (J J^T + lambda^2 I)^-1 rhs`` with ``lambda = 1e-6`` m.

        ``lambda`` only keeps the 3x3 solve finite at an exact singularity (it
        changes a well-conditioned solution by about ``(lambda / sigma_min)^2``
        relative); the outer loop's :class:`phrikit.interaction.DifferentialIK`
        has its own, larger damping and the manipulability threshold.
        """
        J = self.jacobian(q)
        A = J @ J.T + DLS_DAMPING**2 * jnp.eye(3)
        return J.T @ _solve_spd3(A, rhs)

    def inverse_kinematics(self, x, branch):
        raise ParameterError(
            "inverse_kinematics",
            self.name,
            "a robot with a closed-form inverse (this arm has none: use phrikit.interaction.DifferentialIK)",
        )

    def branch_of(self, q):
        return jnp.zeros(0)

    # --- dynamics -------------------------------------------------------------

    def _inertias(self, R, p):
        """Per link: mass (n,), first moment ``h = m c`` (n, 3) and rotational inertia about the world origin (n, 3, 3), world frame."""  # noqa: E501
        c = p + _matvec(R, self.com)
        h = self.mass[:, None] * c
        I_c = _mm(_mm(R, self.inertia), jnp.swapaxes(R, -1, -2))
        # Parallel-axis theorem: I_O = I_c + m (|c|^2 E - c c^T) (Featherstone 2008, chapter 2).
        I_o = I_c + self.mass[:, None, None] * (
            jnp.sum(c * c, -1)[:, None, None] * jnp.eye(3) - c[:, :, None] * c[:, None, :]
        )
        return self.mass, h, I_o

    def _gravity_moments(self, R, p, m, h):
        """Mass (n,) and first moment (n, 3) that gravity acts on: ``(m, h)`` unless bodies have gravcomp."""
        if self.gravity_mass is None:
            return m, h
        return self.gravity_mass, self.gravity_mass[:, None] * (p + _matvec(R, self.gravity_com))

    @staticmethod
    def _apply_inertia(m, h, I_o, V):
        """Spatial inertia times a motion ``V = (omega; v_O)``: momentum ``(L_O; p)`` (Featherstone 2008, chapter 2)."""
        w, v = V[..., :3], V[..., 3:]
        L = _matvec(I_o, w) + _cross(h, v)
        lin = m[..., None] * v + _cross(w, h)
        return jnp.concatenate([L, lin], axis=-1)

    def _mass_from(self, S, m, h, I_o):
        """Composite-rigid-body algorithm (Featherstone 2008, section 6.2, Table 6.2), world-frame form.

        The composite inertia of each subtree is the plain sum of its links'
        world inertias (no transforms); ``M_ji = S_j^T I^c_i S_i`` for ``j``
        an ancestor of ``i`` or ``i`` itself, zero between branches. Armature
        is added to the diagonal, as MuJoCo does.
        """
        n = self.n_joints
        composite = self._sum_subtree(jnp.concatenate([m[:, None], h, I_o.reshape(n, 9)], axis=-1))
        m_c, h_c, I_c = composite[:, 0], composite[:, 1:4], composite[:, 4:].reshape(n, 3, 3)
        F = self._apply_inertia(m_c, h_c, I_c, S)  # (n, 6) force on subtree i for a unit rate of joint i
        X = jnp.sum(S[:, None, :] * F[None, :, :], axis=-1)  # X[j, i] = S_j . F_i
        upper = self._ancestry().T > 0  # upper[j, i]: j is i or an ancestor of i
        M = jnp.where(upper, X, jnp.where(upper.T, X.T, 0.0))
        return M + jnp.diag(self.armature)

    def _bias_from(self, S, m, h, I_o, qdot, grav, gravity_only=False):
        """Recursive Newton-Euler, ``qddot = 0`` (Featherstone 2008, section 5.3, Table 5.1), world-frame form.

        Gravity enters as a base acceleration ``-g`` (the same table's
        device). With all vectors in world coordinates the forward pass is a
        sum over ancestors and the backward pass a sum over descendants.
        With gravity compensation, gravity acts on ``grav = (m_g, h_g)``
        instead of the whole mass: its wrench ``(h_g x (-g); -m_g g)`` is
        added on its own, the base then does not accelerate.
        """
        n = self.n_joints
        compensated = self.gravity_mass is not None
        a0 = jnp.concatenate([jnp.zeros(3), -self.gravity_vector])
        if compensated:
            m_g, h_g = grav
            g = jnp.broadcast_to(-self.gravity_vector, (n, 3))
            f_gravity = jnp.concatenate([_cross(h_g, g), m_g[:, None] * g], axis=-1)
        if gravity_only:
            f = f_gravity if compensated else self._apply_inertia(m, h, I_o, jnp.broadcast_to(a0, (n, 6)))
        else:
            Sq = S * qdot[:, None]
            V = self._sum_ancestors(Sq)
            acc = self._sum_ancestors(_motion_cross(V, Sq))
            mom = self._apply_inertia(m, h, I_o, V)
            w, v = V[:, :3], V[:, 3:]
            # Force cross product V x* (L; p) = (w x L + v x p; w x p) (Featherstone 2008, chapter 2).
            gyro = jnp.concatenate([_cross(w, mom[:, :3]) + _cross(v, mom[:, 3:]), _cross(w, mom[:, 3:])], -1)
            if compensated:
                f = self._apply_inertia(m, h, I_o, acc) + gyro + f_gravity
            else:
                f = self._apply_inertia(m, h, I_o, a0 + acc) + gyro
        f_sub = self._sum_subtree(f)  # force transmitted across joint i
        return jnp.sum(S * f_sub, axis=-1)

    def mass_matrix(self, q):
        """Joint-space inertia ``M(q)`` including armature, (n, n), kg m^2 (MuJoCo's ``mj_fullM``)."""
        R, p, S = self._frames(q)
        return self._mass_from(S, *self._inertias(R, p))

    def bias(self, q, qdot):
        """``C(q, qdot) qdot + G(q)``, (n,), N m (MuJoCo's ``qfrc_bias``)."""
        R, p, S = self._frames(q)
        m, h, I_o = self._inertias(R, p)
        return self._bias_from(S, m, h, I_o, qdot, self._gravity_moments(R, p, m, h))

    def gravity(self, q):
        """Gravity torque ``G(q) = dP/dq``, (n,), N m (``qfrc_bias`` at ``qdot = 0``)."""
        R, p, S = self._frames(q)
        m, h, I_o = self._inertias(R, p)
        return self._bias_from(S, m, h, I_o, None, self._gravity_moments(R, p, m, h), gravity_only=True)

    def coriolis(self, q, qdot):
        """Coriolis and centripetal vector ``C(q, qdot) qdot``, N m."""
        return self.bias(q, qdot) - self.gravity(q)

    def coriolis_matrix(self, q, qdot):
        """Christoffel-form ``C(q, qdot)``, (n, n): ``C_ij = sum_k Gamma_ijk qdot_k``.

        ``Gamma_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2`` from
        ``jax.jacfwd`` of :meth:`mass_matrix` (n tangent passes through the
        CRBA): exact, and ``Mdot - 2C`` is skew by construction; for the
        vector ``C qdot`` alone, :meth:`coriolis` (one RNEA) is cheaper.
        """
        dM = jax.jacfwd(self.mass_matrix)(q)  # dM[i, j, k] = dM_ij / dq_k
        t1 = dM @ qdot
        t2 = jnp.einsum("ikj,k->ij", dM, qdot)
        return 0.5 * (t1 + t2 - t2.T)

    def potential_energy(self, q):
        """Gravitational potential ``P(q) = -sum_i m_i g . c_i``, J (zero at the world origin; gravcomp removed)."""
        R, p, _ = self._frames(q)
        m, h, _ = self._inertias(R, p)
        return -jnp.sum(self._gravity_moments(R, p, m, h)[1] * self.gravity_vector)

    def kinetic_energy(self, q, qdot):
        """``1/2 qdot^T M(q) qdot``, J (armature included)."""
        return 0.5 * qdot @ self.mass_matrix(q) @ qdot

    def passive_torque(self, qdot):
        """Joint damping ``-damping * qdot``, N m (MuJoCo's ``qfrc_passive`` without springs)."""
        return -self.damping * qdot

    def joint_friction(self, qdot):
        """Dry joint friction on the plant, ``-f_loss tanh(qdot / v_s)``, (n,), N m (N on a slide).

        A regularised Coulomb law: ``f_loss`` is :attr:`frictionloss` (the
        file's ``frictionloss``), ``v_s`` :attr:`friction_velocity` (0.01
        rad/s by default). MuJoCo bounds the same loss by a friction
        constraint instead (a soft one, itself smooth near zero velocity);
        the two agree where ``|qdot| >> v_s`` and differ while a joint
        sticks or reverses (tests/test_friction.py states by how much). Not
        part of :meth:`forward_dynamics`: that is the model the controllers
        use, and friction is a disturbance they do not know, as on the real
        arm; the plant adds it (:func:`phrikit.simulation.system.plant_rate`).
        Exactly 0 (a constant) for an arm without friction.
        """
        if self.frictionloss is None:
            return jnp.zeros_like(qdot)
        return -self.frictionloss * jnp.tanh(qdot / self.friction_velocity)

    def forward_dynamics(self, q, qdot, tau):
        """``qddot = M^-1 (tau + passive_torque(qdot) - bias(q, qdot))`` for the net joint torque ``tau``.

        One forward-kinematics pass feeds both the CRBA and the RNEA; the
        solve is a Cholesky factorisation ``M = L L^T`` written out for the
        static size. Measured on the Panda inside a compiled 20,000-step RK4
        loop: about 1-2 us per evaluation, against about 3x that with
        ``jax.scipy.linalg.cho_solve`` (a LAPACK call per stage). The price is
        compile time: the written-out factorisation is about a third of the
        compiled dynamics.
        """
        R, p, S = self._frames(q)
        m, h, I_o = self._inertias(R, p)
        M = self._mass_from(S, m, h, I_o)
        rhs = tau + self.passive_torque(qdot) - self._bias_from(S, m, h, I_o, qdot, self._gravity_moments(R, p, m, h))
        return _solve_spd(M, rhs)


def _solve_spd(M, b):
    """``M^-1 b`` for a small symmetric positive definite ``M`` by an unrolled Cholesky factorisation."""
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = M[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), start=jnp.zeros(()))
        L[j][j] = jnp.sqrt(d)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), start=jnp.zeros(()))) * inv
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum((L[i][k] * y[k] for k in range(i)), start=jnp.zeros(()))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), start=jnp.zeros(()))) / L[i][i]
    return jnp.stack(x)


def _solve_spd3(A, b):
    """``A^-1 b`` for a symmetric positive definite 3x3 ``A`` by the adjugate (no LAPACK call)."""
    a, b_, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 1], A[1, 2], A[2, 2]
    adj = jnp.array(
        [
            [d * f - e * e, c * e - b_ * f, b_ * e - c * d],
            [c * e - b_ * f, a * f - c * c, b_ * c - a * e],
            [b_ * e - c * d, b_ * c - a * e, a * d - b_ * b_],
        ]
    )
    det = a * adj[0, 0] + b_ * adj[1, 0] + c * adj[2, 0]
    return adj @ b / det
