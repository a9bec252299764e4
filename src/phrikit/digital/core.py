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

Failures are checked once per block of recorded samples, as in
:func:`phrikit.simulation.integrate.run`: a failed block is undone (the state
stays frozen at its start) and :func:`locate_failure` replays it period by
period to name the exact period.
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
from phrikit.robots.base import describe_limit_violation
from phrikit.simulation.integrate import JOINT_LIMIT, NONFINITE, OK, SINGULAR, Accumulators, _accumulate, outside_limits
from phrikit.simulation.system import ClosedLoop, PackedSignals, Sample, interaction_torque

__all__ = ["PACKET_LOSS", "STREAMS", "DigitalSignals", "DigitalSystem", "LoopState", "period_uniforms", "run"]

PACKET_LOSS = 3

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


class LoopState(NamedTuple):
    """The simulated digital loop between two periods."""

    x: jax.Array  # plant state [q, qdot]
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
        force_input = c.interaction.human_force is not None or self.loop.force_sensor is not None
        return Firmware(c.robot, c.controller, c.reference, self.loop, force_input)

    def _uniforms(self, key, k):
        L = self.loop
        # Decided at trace time, where the noise level is not known: a force sensor always draws.
        if L.force_sensor is None and L.jitter is None and L.packet_loss is None:
            return None
        return period_uniforms(key, k, self.closed.robot.task_dim)

    def sense(self, u, tau_true, x):
        """``(q, qdot, F)`` read at true time ``tau_true`` with the period's uniforms ``u``, and the true ``F_h``."""
        c, L = self.closed, self.loop
        n = c.robot.n_joints
        q, qdot = x[:n], x[n:]
        F_true = c.interaction.force(tau_true, c.robot.task_dim)
        q_s = q if L.encoder is None else L.encoder.measure(q)
        F_s = F_true
        if L.force_sensor is not None:
            m = c.robot.task_dim
            F_s = L.force_sensor.measure(F_true, jnp.full(m, 0.5) if u is None else u[:m])
        return (q_s, qdot, F_s), F_true

    def init(self, key, t0, q0, qdot0) -> LoopState:
        L = self.loop
        x = jnp.concatenate([q0, qdot0])
        t0 = jnp.asarray(t0, dtype=jnp.float64)
        u = self._uniforms(key, 0)
        reading, _ = self.sense(u, t0, x)
        fw = self.firmware
        state = fw.init(t0, *reading)
        d_s, d_a = L.sensing_delay, L.actuation_delay
        sensed = tuple(jnp.broadcast_to(r, (d_s, *r.shape)) for r in reading) if d_s else ()
        first, _, _ = fw.step(state, *reading)
        commands = jnp.broadcast_to(first, (d_a, *first.shape)) if d_a else ()
        return LoopState(x, jnp.zeros(()), state, sensed, commands, first, jnp.asarray(0), () if u is None else u)

    def _plant(self, tau_true, x, tau, h, n_sub):
        """``n_sub`` RK4 steps of ``h`` from true time ``tau_true`` under the held torque ``tau``."""
        c = self.closed
        n = c.robot.n_joints

        def f(t, y):
            q, qdot = y[:n], y[n:]
            F = c.interaction.force(t, c.robot.task_dim)
            tau_f = jnp.zeros(n) if c.interaction.human_force is None else interaction_torque(c.robot, q, F)
            f_d = c.interaction.joint_disturbance(t, n)
            return jnp.concatenate([qdot, c.robot.forward_dynamics(q, qdot, tau - tau_f - f_d)])

        def rk4(i, y):
            t = tau_true + i * h
            k1 = f(t, y)
            k2 = f(t + h / 2, y + (h / 2) * k1)
            k3 = f(t + h / 2, y + (h / 2) * k2)
            k4 = f(t + h, y + h * k3)
            return y + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)

        if isinstance(n_sub, int) and n_sub <= 8:
            # Unrolled: a loop per period costs a batch more than the sub-steps themselves.
            for i in range(n_sub):
                x = rk4(i, x)
            return x
        return lax.fori_loop(0, n_sub, rk4, x)

    def period(self, key, S: LoopState, n_sub):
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
        x_next = self._plant(tau_true, S.x, applied, length / n_sub, n_sub)
        drift = S.drift if L.jitter is None else S.drift + (length - T)
        n = self.closed.robot.n_joints
        ref = out.reference
        sample = Sample(
            S.x[:n], S.x[n:], ref.q_r, ref.qdot_r, ref.qddot_r, ref.q_d, None, ref.x_r, ref.x_d,
            out.U, applied, F_true, out.info.W_hat_norm, out.info.beta, PackedSignals.pack(ref.signals),
        )
        signals = DigitalSignals(
            tau_true, reading[0], out.qdot, out.F, out.request, command, out.excess, lost.astype(jnp.float64)
        )
        nxt = LoopState(x_next, drift, fw_next, sensed, commands, applied, lost_run, () if u_next is None else u_next)
        return nxt, (sample, signals), out.margin


class RunOutput(NamedTuple):
    samples: Sample  # leaves (n_saved + 1, ...)
    signals: DigitalSignals  # leaves (n_saved + 1, ...)
    final_state: LoopState
    code: jax.Array
    fail_step: jax.Array  # first period of the failed block (-1 if none)
    acc: Accumulators | None


def _finite(S: LoopState):
    leaves = jax.tree.leaves((S.x, S.firmware.loop, S.firmware.rate, S.held))
    return jnp.isfinite(sum(jnp.sum(leaf) for leaf in leaves))


def _loss_limit(system: DigitalSystem):
    pl = system.loop.packet_loss
    return None if pl is None else pl.max_consecutive


def run(
    system: DigitalSystem, S0: LoopState, key, n_sub, n_saved: int, save_every, window_start, block: int,
    unroll: int = 1, accumulate: bool = False,
) -> RunOutput:
    """``n_saved * save_every`` periods from ``S0``, recording every ``save_every``-th; pure JAX.

    Only ``n_sub`` (sub-steps per period, a Python int: unrolled up to 8),
    ``n_saved``, ``block`` and ``unroll`` shape the program; ``save_every``
    and ``window_start`` may be traced, so runs at ``T_s`` and ``T_s / 2``
    recorded every 2 periods share one program.
    """
    robot = system.closed.robot
    n = robot.n_joints
    derived = ("x", "x_r", "x_d") if system.closed.reference.cartesian_from_joints else ("x",)
    limit = _loss_limit(system)
    T = system.loop.period

    def recorded(row):
        sample, signals = row
        return sample._replace(**dict.fromkeys(derived)), signals

    # The state travels as one flat vector (one fused update and one reduction for the failure
    # check instead of one per leaf; its integer leaves, k and the loss count, are exact in float64),
    # the next period's uniforms beside it: inside the flat vector's fusion XLA hashes them once per
    # element of the whole vector (a batch with packet loss alone ran at 0.57x the continuous batch).
    _, unravel_flat = ravel_pytree(S0._replace(uniforms=()))

    def ravel(S: LoopState):
        return ravel_pytree(S._replace(uniforms=()))[0], S.uniforms

    def unravel(x) -> LoopState:
        return unravel_flat(x[0])._replace(uniforms=x[1])

    x0 = ravel(S0)

    def step(carry, _):
        x, margin_min, lost_max, acc = carry
        S = unravel(x)
        S_next, row, margin = system.period(key, S, n_sub)
        if acc is not None:
            t = S.firmware.t0 + S.firmware.k * T
            acc = _accumulate(acc, row[0], t >= window_start - T / 2)
        carry = (ravel(S_next), jnp.minimum(margin_min, margin), jnp.maximum(lost_max, S_next.lost_run), acc)
        return carry, recorded(row)

    limits = outside_limits(robot, S0.x[:n]) is not None

    def saved(carry, _):
        carry, row = step(carry, None)
        if limits:
            # A recorded q outside the joint range flags the block as a bad margin would; the replay
            # (locate_failure) tells the two apart.
            x, margin_min, lost_max, acc = carry
            carry = (x, jnp.where(outside_limits(robot, row[0].q), -jnp.inf, margin_min), lost_max, acc)
        carry = lax.fori_loop(1, save_every, lambda i, c: step(c, None)[0], carry)
        return carry, row

    def check_block(carry, b):
        x, code, fail_step, acc = carry
        (x_end, margin_min, lost_max, acc_end), rows = lax.scan(
            saved, (x, jnp.asarray(jnp.inf), jnp.asarray(0), acc), None, length=block, unroll=unroll
        )
        # A NaN or inf anywhere makes the sum non-finite: one reduction checks the block.
        now = jnp.where(jnp.isfinite(jnp.sum(x_end[0])), OK, NONFINITE)
        if limit is not None:
            now = jnp.where(lost_max >= limit, PACKET_LOSS, now)
        if limits:
            now = jnp.where((now == OK) & outside_limits(robot, unravel(x_end).x[:n]), JOINT_LIMIT, now)
        now = jnp.where(margin_min > 0, now, SINGULAR)
        fail_step = jnp.where((code == OK) & (now != OK), unravel(x).firmware.k, fail_step)
        code = jnp.where(code == OK, now, code)
        x = jax.tree.map(lambda a, b: jnp.where(code == OK, a, b), x_end, x)
        return (x, code, fail_step, acc_end), rows

    acc0 = Accumulators(*(jnp.zeros(n) for _ in range(5))) if accumulate else None
    carry, rows = lax.scan(check_block, (x0, jnp.asarray(OK), jnp.asarray(-1), acc0), jnp.arange(n_saved // block))
    x, code, fail_step, acc = carry
    S = unravel(x)
    _, final_row, _ = system.period(key, S, n_sub)
    final_sample, final_signals = recorded(final_row)
    if acc is not None:
        acc = _accumulate(acc, final_sample, True)
    rows_s, rows_d = rows
    samples, signals = jax.tree.map(
        lambda r, f: jnp.concatenate([r.reshape(-1, *f.shape), f[None]]),
        (rows_s, rows_d), (final_sample, final_signals),
    )
    fk = jax.vmap(robot.forward_kinematics)
    joint_of = {"x": samples.q, "x_r": samples.q_r, "x_d": samples.q_d}
    samples = samples._replace(**{name: fk(joint_of[name]) for name in derived})
    return RunOutput(samples, signals, S, code, fail_step, acc)


class Failure(NamedTuple):
    code: int  # SINGULAR, NONFINITE, PACKET_LOSS or JOINT_LIMIT
    step: int  # the period in which the run stopped
    leaf: str  # the plant or controller leaf that became non-finite; for a joint limit the line naming it
    state: LoopState  # the last good state, at the start of that period


@eqx.filter_jit
def _replay_period(system: DigitalSystem, key, S: LoopState, n_sub):
    S_next, _, margin = system.period(key, S, n_sub)
    return S_next, margin


def locate_failure(system: DigitalSystem, key, S: LoopState, n_sub: int, n: int) -> Failure:
    """Replay up to ``n`` periods from the good state ``S`` to find the one where the run stopped."""
    limit = _loss_limit(system)
    for _ in range(n):
        k = int(np.asarray(S.firmware.k))
        S_next, margin = _replay_period(system, key, S, n_sub)
        if not float(margin) > 0:
            return Failure(SINGULAR, k, "", S)
        if limit is not None and int(S_next.lost_run) >= int(limit):
            return Failure(PACKET_LOSS, k, "", S)
        named = {"q": S_next.x[: system.closed.robot.n_joints], "qdot": S_next.x[system.closed.robot.n_joints:]}
        paths = jax.tree_util.tree_flatten_with_path(
            {**named, "controller": S_next.firmware.loop[0], "outer": S_next.firmware.loop[1]}
        )[0]
        bad = [jax.tree_util.keystr(p).strip("[]'") for p, val in paths if not np.all(np.isfinite(np.asarray(val)))]
        if bad or not bool(_finite(S_next)):
            return Failure(NONFINITE, k, bad[0] if bad else "<controller state>", S)
        violation = describe_limit_violation(system.closed.robot, np.asarray(named["q"]))
        if violation is not None:
            return Failure(JOINT_LIMIT, k, violation, S)
        S = S_next
    return Failure(NONFINITE, k, "<not reproduced when replayed>", S)
