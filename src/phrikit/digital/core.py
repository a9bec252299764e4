"""The simulation side of the digital loop and its compiled core, one ``lax.scan`` over periods.

One period ``k`` (controller clock ``t_k = t0 + k T_s``, true time
``tau_k = t_k + sum of the jitter so far``):

1. the sensors read the plant at ``tau_k``: encoder counts, the force
   sensor's ``F_h + bias + noise``, the true velocity;
2. the readings wait ``sensing_delay`` periods (a ring buffer, first filled
   with the reading at ``t0``);
3. the :class:`~phrikit.digital.firmware.Firmware` step computes the command;
4. the command waits ``actuation_delay`` periods (a ring buffer, first filled
   with the command the controller would send at ``t0``);
5. a lost packet leaves the plant holding the torque it last received;
6. the plant is integrated by RK4 over the period's true length
   ``T_s (1 + eps_k)`` in ``n_sub`` sub-steps under the held torque; the
   human force and the joint disturbance act at the true time.

Random draws use only the run's key: one vector of uniforms per period,
:func:`period_uniforms` (``bits(fold_in(key, k), (m + 2,))`` scaled into
(0, 1)), with fixed slots (:data:`STREAMS`: the force noise's ``m`` axes,
then the jitter, then the packet loss), drawn whole whenever any random
effect is on,
one period ahead (the state carries the next period's uniforms), with the Threefry
hash written out (:func:`_threefry2x32`; ``jax.random`` rolls it into a loop on the CPU).
So a run is reproducible, a batch equals its runs one by one, a run is a
prefix of a longer one with the same key, and turning one effect on or off
leaves the others' draws as they were.

:class:`DigitalStepper` is the loop as a stepper: the block scan, the
failure replay and the report are the harness's
(:mod:`phrikit.simulation.harness`), as for the continuous loop.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit.digital.firmware import Firmware, FirmwareState
from phrikit.digital.loop import DigitalLoop
from phrikit.simulation.harness import OK, PACKET_LOSS, Stepper, accumulate
from phrikit.simulation.integrate import rk4
from phrikit.simulation.system import ClosedLoop, PackedSignals, Sample, interaction_torque, plant_rate

__all__ = [
    "PACKET_LOSS",
    "STREAMS",
    "DigitalSignals",
    "DigitalState",
    "DigitalStepper",
    "DigitalSystem",
    "period_uniforms",
]

#: Slots of :func:`period_uniforms` per effect, for a task dimension ``m``.
STREAMS = {"force_noise": "0 .. m-1", "jitter": "m", "packet_loss": "m + 1"}


def period_uniforms(key, k, m: int):
    """Period ``k``'s uniforms in (0, 1), shape ``(m + 2,)``: force noise (``m``), jitter, packet loss.

    ``(bits + 0.5) / 2^32`` of ``jax.random.bits(fold_in(key, k), (m + 2,), uint32)``: 32 random
    bits each (half the hashing of float64 uniforms), never exactly 0 or 1. The bits are computed
    by :func:`_threefry2x32`, bit for bit those of ``jax.random`` for a threefry key (the default); a
    key of another implementation draws through ``jax.random`` itself.
    """
    if str(jax.random.key_impl(key)) != "threefry2x32":
        bits = jax.random.bits(jax.random.fold_in(key, k), (m + 2,), dtype=jnp.uint32)
        return (bits.astype(jnp.float64) + 0.5) * 2.0**-32
    k1, k2 = _threefry2x32(*_key_words(key), jnp.zeros((1,), jnp.uint32), jnp.asarray(k, jnp.uint32)[None])
    b1, b2 = _threefry2x32(k1[0], k2[0], jnp.zeros((m + 2,), jnp.uint32), jnp.arange(m + 2, dtype=jnp.uint32))
    return ((b1 ^ b2).astype(jnp.float64) + 0.5) * 2.0**-32


def _key_words(key):
    data = jax.random.key_data(key)
    return data[0], data[1]


def _rotl(x, d: int):
    return (x << np.uint32(d)) | (x >> np.uint32(32 - d))


def _threefry2x32(k1, k2, x1, x2):
    """The Threefry-2x32 hash (20 rounds) of the counters ``(x1, x2)`` under the key ``(k1, k2)``.

    The algorithm of ``jax.random`` (Salmon et al. 2011), written out: on the CPU,
    ``jax.random`` compiles it to a rolled loop, and two such loops per period
    (``fold_in``, then ``bits``) cost a batch a third of its throughput, as
    each is a chain of small kernels the period's fused arithmetic cannot absorb.
    """
    rotations = ((13, 15, 26, 6), (17, 29, 16, 24))
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(0x1BD11BDA))
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in rotations[i % 2]:
            x1 = x1 + x2
            x2 = _rotl(x2, r) ^ x1
        x1, x2 = x1 + ks[(i + 1) % 3], x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


class DigitalSignals(NamedTuple):
    """What the digital loop records besides the :class:`Sample` (SI units)."""

    t_true: jax.Array  # true time of the sample, s (the result's t is the controller's clock)
    q_meas: jax.Array  # the positions the controller used, rad
    qdot_meas: jax.Array  # the velocity the controller used, rad/s
    F_meas: jax.Array  # the force the controller used (after its filter), N
    tau_request: jax.Array  # U + tau_f before shaping, N m
    tau_command: jax.Array  # the command the controller sent, N m
    excess: jax.Array  # what the actuator's limits removed from the request, N m (0 where none acts)
    lost: jax.Array  # 1.0 if this period's command packet was lost


#: Units of :class:`DigitalSignals`.
SIGNALS: dict[str, str] = {
    "t_true": "s", "q_meas": "rad", "qdot_meas": "rad/s", "F_meas": "N", "tau_request": "N m",
    "tau_command": "N m", "excess": "N m", "lost": "1",
}


class DigitalState(NamedTuple):
    """The simulated digital loop between two periods."""

    x: jax.Array  # plant state [q, qdot, operator]: a simulated operator's hand state raveled after q, qdot
    drift: jax.Array  # true time minus the controller's clock, s
    firmware: FirmwareState
    sensed: tuple  # (q, qdot, F) readings waiting, oldest first, each (sensing_delay, dim); () without delay
    commands: jax.Array | tuple  # (actuation_delay, n) commands in flight, oldest first; () without delay
    held: jax.Array  # the torque the plant last received, N m
    lost_run: jax.Array  # consecutive lost packets up to now
    # This period's uniforms (period_uniforms), drawn the period before; () without random effects.
    uniforms: jax.Array | tuple = ()


class DigitalSystem(eqx.Module):
    """The closed loop plus its digital loop, as one pytree (batched like :class:`ClosedLoop`)."""

    closed: ClosedLoop
    loop: DigitalLoop

    @property
    def firmware(self) -> Firmware:
        c = self.closed
        force_input = c.interaction.has_force or self.loop.force_sensor is not None
        return Firmware(c.robot, c.controller, c.reference, self.loop, force_input)

    def _uniforms(self, key, k):
        L = self.loop
        # Decided at trace time, where the noise level is not known: a force sensor always draws.
        if L.force_sensor is None and L.jitter is None and L.packet_loss is None:
            return None
        return period_uniforms(key, k, self.closed.robot.task_dim)

    def _operator_unravel(self):
        """The function that turns the plant vector's tail back into the operator's state (None without one)."""
        c = self.closed
        op = c.interaction.operator
        if op is None:
            return None
        m = c.robot.task_dim
        shapes = jax.eval_shape(op.init, jnp.zeros(()), jnp.zeros(m), jnp.zeros(m))
        return ravel_pytree(jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes))[1]

    def true_force(self, t, x, unravel_op=None):
        """``(F_h, d operator / dt)`` at true time ``t`` (s) on the plant vector ``x``: N, and the hand's rate.

        Scripted, or the simulated operator's force out of the coupled state
        (its hand state is the tail of ``x``; docs/model.md section 11), which
        the force sensor then samples as it samples a scripted one.
        """
        c = self.closed
        n, m = c.robot.n_joints, c.robot.task_dim
        op = c.interaction.operator
        if op is None:
            return c.interaction.force(t, m), None
        unravel_op = self._operator_unravel() if unravel_op is None else unravel_op
        q, qdot, hand = x[:n], x[n : 2 * n], unravel_op(x[2 * n :])
        x_ee, xdot_ee = c.end_effector(q, qdot)
        F = op.force(t, hand, x_ee, xdot_ee)
        return F, ravel_pytree(op.derivative(t, hand, x_ee, xdot_ee, F))[0]

    def sense(self, u, tau_true, x):
        """``(q, qdot, F)`` read at true time ``tau_true`` with the period's uniforms ``u``, and the true ``F_h``."""
        c, L = self.closed, self.loop
        n = c.robot.n_joints
        q, qdot = x[:n], x[n : 2 * n]
        F_true = self.true_force(tau_true, x)[0]
        q_s = q if L.encoder is None else L.encoder.measure(q)
        F_s = F_true
        if L.force_sensor is not None:
            m = c.robot.task_dim
            F_s = L.force_sensor.measure(F_true, jnp.full(m, 0.5) if u is None else u[:m])
        return (q_s, qdot, F_s), F_true

    def init(self, key, t0, q0, qdot0) -> DigitalState:
        L, c = self.loop, self.closed
        t0 = jnp.asarray(t0, dtype=jnp.float64)
        x = jnp.concatenate([q0, qdot0])
        if c.interaction.operator is not None:
            hand = c.interaction.operator.init(t0, *c.end_effector(q0, qdot0))
            x = jnp.concatenate([x, ravel_pytree(hand)[0]])
        u = self._uniforms(key, 0)
        reading, _ = self.sense(u, t0, x)
        fw = self.firmware
        state = fw.init(t0, *reading)
        d_s, d_a = L.sensing_delay, L.actuation_delay
        sensed = tuple(jnp.broadcast_to(r, (d_s, *r.shape)) for r in reading) if d_s else ()
        first, _, _ = fw.step(state, *reading)
        commands = jnp.broadcast_to(first, (d_a, *first.shape)) if d_a else ()
        return DigitalState(x, jnp.zeros(()), state, sensed, commands, first, jnp.asarray(0), () if u is None else u)

    def plant_step(self, tau_true, x, tau, h, n_sub):
        """``n_sub`` RK4 steps of ``h`` from true time ``tau_true`` under the held torque ``tau``.

        A host plant (MuJoCo's C library: :mod:`phrikit.simulation.mujoco_plant`, the sandbox's
        :class:`~phrikit.sandbox.session.HostPlantSandbox`) overrides it with the identity and moves the
        arm itself between two periods.
        """
        c = self.closed
        n = c.robot.n_joints

        unravel_op = self._operator_unravel()

        def f(t, y):
            q, qdot = y[:n], y[n : 2 * n]
            F, d_hand = self.true_force(t, y, unravel_op)
            tau_f = jnp.zeros(n) if not c.interaction.has_force else interaction_torque(c.robot, q, F)
            rate = plant_rate(c.robot, q, qdot, tau, tau_f, c.interaction.joint_disturbance(t, n))
            return rate if d_hand is None else jnp.concatenate([rate, d_hand])

        def step(i, y):
            return rk4(f, tau_true + i * h, y, h)

        if isinstance(n_sub, int) and n_sub <= 8:
            # Unrolled: a loop per period costs a batch more than the sub-steps themselves.
            for i in range(n_sub):
                x = step(i, x)
            return x
        return lax.fori_loop(0, n_sub, step, x)

    def period(self, key, S: DigitalState, n_sub):
        """One period: ``(next state, (Sample, DigitalSignals), margin)``."""
        L = self.loop
        fw_state = S.firmware
        k = fw_state.k
        T = L.period
        t = fw_state.t0 + k * T
        tau_true = t + S.drift
        # Drawn one period ahead into the state: a hash computed in the period would be copied by XLA into
        # every fusion that reads one of its slots (5 on the CPU), in the carry it is computed once.
        u = None if isinstance(S.uniforms, tuple) else S.uniforms
        u_next = self._uniforms(key, k + 1)
        m = self.closed.robot.task_dim
        reading, F_true = self.sense(u, tau_true, S.x)
        sensed = S.sensed
        if L.sensing_delay:
            used = tuple(b[0] for b in sensed)
            sensed = tuple(jnp.concatenate([b[1:], r[None]]) for b, r in zip(sensed, reading, strict=True))
            reading = used
        command, fw_next, out = self.firmware.step(fw_state, *reading)
        arriving, commands = command, S.commands
        if L.actuation_delay:
            arriving = commands[0]
            commands = jnp.concatenate([commands[1:], command[None]])
        lost = jnp.asarray(False)
        if L.packet_loss is not None:
            lost = L.packet_loss.lost(u[m + 1])
        applied = jnp.where(lost, S.held, arriving)
        lost_run = jnp.where(lost, S.lost_run + 1, 0)
        length = T if L.jitter is None else T * (1 + L.jitter.relative_error(u[m]))
        x_next = self.plant_step(tau_true, S.x, applied, length / n_sub, n_sub)
        drift = S.drift if L.jitter is None else S.drift + (length - T)
        n = self.closed.robot.n_joints
        ref = out.reference
        sample = Sample(
            S.x[:n], S.x[n : 2 * n], ref.q_r, ref.qdot_r, ref.qddot_r, ref.q_d, None, ref.x_r, ref.x_d,
            out.U, applied, F_true, out.info.W_hat_norm, out.info.beta, PackedSignals.pack(ref.signals),
        )
        signals = DigitalSignals(
            tau_true, reading[0], out.qdot, out.F, out.request, command, out.excess, lost.astype(jnp.float64)
        )
        u_next = () if u_next is None else u_next
        nxt = DigitalState(x_next, drift, fw_next, sensed, commands, applied, lost_run, u_next)
        return nxt, (sample, signals), out.margin


def loss_limit(system: DigitalSystem):
    """The packet-loss stop's count of consecutive lost packets (None without packet loss)."""
    pl = system.loop.packet_loss
    return None if pl is None else pl.max_consecutive


class DigitalStepper(Stepper):
    """The digital loop as a :class:`~phrikit.simulation.harness.Stepper`: one step is one period ``T_s``.

    ``system`` is the closed loop with its digital loop, ``t0`` the start of
    the controller's clock (s), ``n_sub`` the plant's RK4 sub-steps per period
    (a Python int: unrolled up to 8). The carry is the state raveled into one
    flat vector (its integer leaves, ``k`` and the loss count, are exact in
    float64) with the next period's uniforms beside it: inside the flat
    vector's fusion XLA would hash them once per element of the whole vector
    (a batch with packet loss alone ran at 0.57x the continuous batch).
    """

    system: DigitalSystem
    t0: jax.Array
    n_sub: int = eqx.field(static=True)

    @property
    def robot(self):
        return self.system.closed.robot

    @property
    def cartesian_from_joints(self) -> bool:
        return self.system.closed.reference.cartesian_from_joints

    def init(self, key, q0, qdot0) -> DigitalState:
        return self.system.init(key, self.t0, q0, qdot0)

    def pack(self, state: DigitalState):
        flat, unravel_flat = ravel_pytree(state._replace(uniforms=()))

        def unpack(carry) -> DigitalState:
            return unravel_flat(carry[0])._replace(uniforms=carry[1])

        return (flat, state.uniforms), unpack

    def advance(self, key, carry, unpack, k, n, moving, acc, window_start, compact=False):
        system, limit, T = self.system, loss_limit(self.system), self.system.loop.period

        def period(c):
            x, margin_min, lost_max, acc = c
            S = unpack(x)
            S_next, row, margin = system.period(key, S, self.n_sub)
            if acc is not None:
                t = S.firmware.t0 + S.firmware.k * T
                acc = accumulate(acc, row[0], t >= window_start - T / 2)
            c = (self.pack(S_next)[0], jnp.minimum(margin_min, margin), jnp.maximum(lost_max, S_next.lost_run), acc)
            return c, row

        (x, margin, lost_max, acc1), row = period((carry, jnp.asarray(jnp.inf), jnp.asarray(0), acc))
        if acc is not None:  # the groups that only fill the last block (n = 0) leave the accumulators alone
            acc1 = jax.tree.map(lambda a, b: jnp.where(n > 0, a, b), acc1, acc)
        x, margin, lost_max, acc = lax.fori_loop(1, n, lambda i, c: period(c)[0], (x, margin, lost_max, acc1))
        x = jax.tree.map(lambda a, b: jnp.where(moving, a, b), x, carry)
        code = jnp.asarray(OK) if limit is None else jnp.where(lost_max >= limit, PACKET_LOSS, OK)
        return x, row, margin, code, acc

    def finite(self, carry):
        # A NaN or inf anywhere makes the sum non-finite: one reduction checks the block.
        return jnp.isfinite(jnp.sum(carry[0]))

    def joints(self, state: DigitalState):
        n = self.robot.n_joints
        return state.x[..., :n], state.x[..., n : 2 * n]

    def leaves(self, state: DigitalState):
        q, qdot = self.joints(state)
        return {"q": q, "qdot": qdot, "controller": state.firmware.loop[0], "outer": state.firmware.loop[1],
                "<controller state>": (state.firmware.rate, state.held)}
