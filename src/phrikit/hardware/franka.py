"""An experiment's controller side on a Franka (FR3 or Panda), through libfranka's 1 kHz torque interface.

:func:`run_on_robot` connects with franky (``franky-control``, a Python
interface to libfranka; the ``[robot]`` extra), runs the preflight
(:func:`preflight`, one line per problem, nothing moves while there is one),
then runs :class:`phrikit.RealtimeLoop` with ``digital=`` the experiment's
digital loop, so each tick is :meth:`phrikit.digital.Firmware.step`, the step
the simulated digital loop runs, inside the loop's fault guard. The torque
goes out through franky's ``SimpleTorqueMotion``; its callback runs once per
robot state (1 kHz), computes the tick and publishes the torque, which the
robot applies from its next cycle (one period of actuation delay).

Gravity: the robot adds its own gravity model ``g_robot(q)`` to every torque
command. A model-based law (one with a ``model``: PD + gravity, SMC) already
holds its model's ``G(q)``, so the command is ``tau - g_robot(q)``; a
model-free law (ARINNSE, RISE) runs as it is, its command is ``tau`` and the
arm it sees is gravity-free. A faulted tick commands 0 N m: the robot's gravity
compensation holds the arm and nothing else pushes it.

Human force (``force=``): ``"robot"`` the robot's external-wrench estimate
``O_F_ext_hat_K`` (its force part, base frame: the force acting on the robot,
phrikit's ``F_h``), ``"observer"`` phrikit's generalized-momentum observer
(:class:`~phrikit.hardware.observer.MomentumObserver`, from the torque applied,
``q``, ``qdot`` and the experiment's arm model), or a callable
``(franky.RobotState, k) -> (3,)`` (an F/T sensor read by the caller). The
observer runs and is logged whatever the source, unless ``observer=False``
(the robot's estimate or a callable as the source): then ``F_observer`` and
``tau_ext`` are logged as NaN and the tick skips the observer's dynamics (the
mass matrix, its derivative and a Newton-Euler pass: about 40 us of CPU here).

Stops: a fault of the loop's guard (docs/faults.md), a reflex or communication
error libfranka reports, the missed-tick watchdog (no robot state for
``watchdog`` s), the emergency stop of the reference chain engaging, and
Ctrl-C each end the run with one line naming the cause: the command is set to
0 N m, the robot's own stop is called, and the run so far is saved. The log is
a :class:`~phrikit.digital.DigitalResult`, with per-tick compute time and the
achieved period in its ``signals`` and the percentiles in ``info["timing"]``.
Units: SI (rad, rad/s, N m, N, s).
"""

from __future__ import annotations

import dataclasses
import gc
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from phrikit import _validation as v
from phrikit.errors import ParameterError, PhrikitError
from phrikit.hardware.observer import MomentumObserver

__all__ = [
    "FRANKA_LIMITS",
    "MODEL_TOLERANCE",
    "SAFE_DISTANCE",
    "PreflightError",
    "RobotRun",
    "check_model",
    "preflight",
    "replay",
    "run_on_robot",
    "timing_summary",
]

#: What each Franka allows (libfranka's documented limits): joint torque (N m), torque rate (N m/s) and
#: joint speed (rad/s). FR3: FCI's "Robot and interface specifications"; Panda: the same page for the Panda.
FRANKA_LIMITS = {
    "franka_fr3": {
        "torque": (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
        "torque_rate": 1000.0,
        "velocity": (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
    },
    "franka_panda": {
        "torque": (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
        "torque_rate": 1000.0,
        "velocity": (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
    },
}
#: The start pose must keep this distance from every joint limit, rad: franky's own joint-limit guard starts
#: pushing back 0.1 rad before a limit, and the robot's reflex stops it at the limit.
SAFE_DISTANCE = 0.1
#: Largest distance of the robot's start pose from the experiment's ``initial_state.q0``, rad: the reference
#: starts there, so a farther start would be a step the controller jumps to.
START_TOLERANCE = 0.05
#: Model check at the start pose: the mass matrix (armature removed: libfranka reports the links' inertia
#: only) within 5 % (Frobenius norm, relative), gravity within 5 % of its largest entry plus 0.2 N m per
#: joint. franky-sim's FR3 (pinocchio, its hand of 0.73 kg) and phrikit's (MuJoCo Menagerie, hand locked)
#: agree to 0.5 % and 0.03 N m; a Panda file on an FR3, or a 1 kg payload left out, fails.
MODEL_TOLERANCE = {"mass_rel": 0.05, "gravity_rel": 0.05, "gravity_abs": 0.2}
#: Default collision thresholds sent to the robot: torque per joint (N m) and Cartesian force/torque (N, N m),
#: franky's defaults.
COLLISION_TORQUE = 20.0
COLLISION_FORCE = 30.0
#: Default missed-tick watchdog, s: 20 periods without a robot state end the run (libfranka itself stops the
#: motion after 50 ms without a command).
WATCHDOG = 0.02
#: Calls of the compiled tick before the motion (its first calls allocate); the later half is timed.
WARM_UP = 400
#: Longest sleep of the main thread between its looks at the watchdog and the robot, s (a quarter of the
#: watchdog when that is shorter).
POLL = 0.01
#: Longest wait for the first robot state after the motion is started, s.
START_TIMEOUT = 2.0
FORCE_SOURCES = ("robot", "observer")
#: The stop line of a run ended by Ctrl-C (SIGINT).
CTRL_C = "stopped by Ctrl-C"
_TICKS: dict = {}
GRAVITY = (0.0, 0.0, -9.81)


class PreflightError(PhrikitError):
    """The preflight found problems; ``problems`` holds one line each."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("preflight refused to move the robot:\n" + "\n".join(self.problems))


@dataclasses.dataclass(frozen=True)
class RobotRun:
    """What :func:`run_on_robot` returns: the log (None after a dry run), where it was saved, the preflight's
    lines (empty when all is well) and the stop line (``""`` when the run completed)."""

    result: Any
    path: Path | None
    problems: list[str]
    stop: str


def timing_summary(compute_s, period_s, *, cpu_s=None, tick_s=None, t_robot=None, alone_s=None) -> dict[str, float]:
    """The loop's timing, us: the compute per tick and the achieved period.

    ``compute_s`` is each tick's wall time inside the callback (reading the state, the compiled tick,
    publishing the torque): p50, p99, p99.9, max. ``cpu_s`` the same ticks' thread CPU time (the wall time
    less what the scheduler took away: what a quiet real-time core would give), ``tick_s`` the compiled
    tick's call alone (JAX's dispatch included), each with its p50, p99 and max. ``period_s`` the wall time
    between ticks: mean, std, p99, max. ``t_robot`` the robot's time of each tick, s: ``missed`` counts the
    robot periods no tick answered (the loop was late and went on from the newest state). ``alone_s``
    the compiled tick called in a tight loop before the motion (``tick_alone``: no robot, no Python around).
    """
    out: dict[str, float] = {}

    def spread(name, values, full=False):
        x = np.asarray(values, dtype=float) * 1e6
        if x.size:
            out.update({f"{name}_p50_us": float(np.percentile(x, 50)), f"{name}_p99_us": float(np.percentile(x, 99)),
                        f"{name}_max_us": float(x.max())})
            if full:
                out[f"{name}_p999_us"] = float(np.percentile(x, 99.9))

    spread("compute", compute_s, full=True)
    if cpu_s is not None:
        spread("compute_cpu", cpu_s)
    if tick_s is not None:
        spread("tick", tick_s)
    if alone_s is not None:
        spread("tick_alone", alone_s)
    p = np.asarray(period_s, dtype=float)[1:] * 1e6
    if p.size:
        out.update(period_mean_us=float(p.mean()), period_std_us=float(p.std()),
                   period_p99_us=float(np.percentile(p, 99)), period_max_us=float(p.max()))
    if t_robot is not None and len(t_robot) > 1:
        out["missed"] = float(np.sum(np.round(np.diff(np.asarray(t_robot, dtype=float)) / 1e-3) - 1))
    return out


def _franky():
    try:
        import franky
    except ImportError:
        raise ParameterError("robot", "franky", "the [robot] extra installed: pip install 'phrikit[robot]'") from None
    return franky


def _model_based(controller) -> bool:
    from phrikit.robots.base import Robot

    return isinstance(getattr(controller, "model", None), Robot)


def check_model(arm, mass: np.ndarray, gravity: np.ndarray, q: np.ndarray, tolerance=None) -> list[str]:
    """Lines for each way ``arm``'s mass matrix and gravity at ``q`` differ from the robot's (``mass``, kg m^2;
    ``gravity``, N m) by more than ``tolerance`` (default :data:`MODEL_TOLERANCE`); empty when they agree."""
    tol = MODEL_TOLERANCE if tolerance is None else tolerance
    q = jnp.asarray(q, dtype=jnp.float64)
    M = np.asarray(arm.mass_matrix(q)) - np.diag(np.asarray(getattr(arm, "armature", np.zeros(len(q)))))
    g = np.asarray(arm.gravity(q))
    mass, gravity = np.asarray(mass, dtype=float), np.asarray(gravity, dtype=float)
    problems = []
    rel = float(np.linalg.norm(M - mass) / np.linalg.norm(mass))
    if not rel <= tol["mass_rel"]:
        problems.append(f"model: the mass matrix at the start pose differs from the robot's by {rel:.1%} "
                        f"(allowed {tol['mass_rel']:.0%}): the experiment's arm file is not this robot")
    bound = tol["gravity_rel"] * float(np.max(np.abs(gravity))) + tol["gravity_abs"]
    worst = int(np.argmax(np.abs(g - gravity)))
    if not abs(g[worst] - gravity[worst]) <= bound:
        problems.append(f"model: gravity at the start pose differs from the robot's by "
                        f"{abs(g[worst] - gravity[worst]):.2f} N m at joint {worst + 1} (allowed {bound:.2f} N m): "
                        "check the arm file and the payload")
    return problems


def preflight(config, label: str, built, state, model, *, collision, payload_mass: float) -> list[str]:
    """One line per reason not to move: the arm, the start pose, collision thresholds, limits, payload, model.

    ``state`` and ``model`` are franky's ``RobotState`` and ``Model`` of the connected robot, read after the
    collision thresholds and the payload were sent.
    """
    problems = []
    arm_type = getattr(config.robot, "type", None)
    if arm_type not in FRANKA_LIMITS:
        return [f"arm: robot.type is {arm_type!r}; a Franka runs franka_fr3 or franka_panda"]
    limits = FRANKA_LIMITS[arm_type]
    robot = built.robot
    q = np.asarray(state.q, dtype=float)
    if not np.all(np.isfinite(q)):
        return [f"start pose: the robot reports q = {q.tolist()}"]
    from phrikit.robots.base import position_limits, torque_limits, velocity_limits

    low, high = np.asarray(position_limits(robot)).T
    for j in range(len(q)):
        margin = min(q[j] - low[j], high[j] - q[j])
        if margin < SAFE_DISTANCE:
            problems.append(f"start pose: joint {j + 1} at {q[j]:.3f} rad is {margin:.3f} rad from its limit "
                            f"[{low[j]:.3f}, {high[j]:.3f}] rad (needs {SAFE_DISTANCE} rad)")
    q0 = np.asarray(config.initial_state.q0, dtype=float)
    far = np.abs(q - q0)
    if far.max() > START_TOLERANCE:
        j = int(np.argmax(far))
        problems.append(f"start pose: joint {j + 1} is at {q[j]:.3f} rad, the experiment starts at "
                        f"initial_state.q0 = {q0[j]:.3f} rad (allowed {START_TOLERANCE} rad): move the robot there")
    torque_thr, force_thr = collision
    if not (np.all(np.isfinite(torque_thr)) and np.all(np.asarray(torque_thr) > 0)
            and np.all(np.isfinite(force_thr)) and np.all(np.asarray(force_thr) > 0)):
        problems.append(f"collision thresholds: {torque_thr} N m, {force_thr} N must be finite and > 0")
    arm_tau = torque_limits(robot)
    if arm_tau is None or np.any(np.asarray(arm_tau) > np.asarray(limits["torque"]) + 1e-9):
        problems.append(f"limits: the arm's torque limits {None if arm_tau is None else np.asarray(arm_tau).tolist()}"
                        f" N m exceed the robot's {list(limits['torque'])} N m")
    arm_vel = velocity_limits(robot)
    if arm_vel is None or np.any(np.asarray(arm_vel) > np.asarray(limits["velocity"]) + 1e-9):
        problems.append(f"limits: the arm's velocity limits {None if arm_vel is None else np.asarray(arm_vel).tolist()}"
                        f" rad/s exceed the robot's {list(limits['velocity'])} rad/s")
    loop = built.loop_for(label) if built.digital is not None else None
    if loop is not None:
        if not math.isclose(float(loop.period), 1e-3, rel_tol=1e-9):
            problems.append(f"limits: implementation.period is {float(loop.period):g} s; the robot's is 0.001 s")
        actuator = loop.actuator
        rate = None if actuator is None or actuator.rate_limit is None else np.asarray(actuator.rate_limit)
        if rate is not None and np.any(rate > limits["torque_rate"]):
            problems.append(f"limits: implementation.actuator.rate_limit {rate.tolist()} N m/s exceeds the robot's "
                            f"{limits['torque_rate']:g} N m/s")
    if not (math.isfinite(payload_mass) and payload_mass >= 0):
        problems.append(f"payload: mass {payload_mass} kg must be finite and >= 0")
    elif abs(float(state.m_load) - payload_mass) > 1e-6:
        problems.append(f"payload: the robot reports {float(state.m_load):g} kg, {payload_mass:g} kg was set")
    problems += check_model(robot, model.mass(state), model.gravity(state, np.asarray(GRAVITY)), q)
    return problems


class _Tick:
    """The compiled tick: observer, then the guarded firmware step, then the gravity mapping, one program.

    ``x`` packs the loop state and the observer state (:meth:`start`); ``meas`` is
    ``[q, qdot, F_source, tau_applied, g_robot, dt, use_observer]``. The output packs
    ``[command, x_next, record]``, ``record`` the logged channels in :attr:`fields` order.
    """

    def __init__(self, loop, observer: MomentumObserver, model_based: bool, torque_limit, q, qdot,
                 with_observer: bool = True):
        robot = loop.robot
        n, d = robot.n_joints, robot.task_dim
        self.n, self.d = n, d
        q, qdot = jnp.asarray(q), jnp.asarray(qdot)
        F0 = jnp.zeros(d)
        state0 = (loop.reset(0.0, q, qdot, F0), observer.init(q, qdot))
        x0, unravel = ravel_pytree(state0)
        limit = jnp.asarray(torque_limit)

        def record(state, meas):
            loop_state, obs = unravel(state)
            q, qdot, F_src = meas[:n], meas[n:2 * n], meas[2 * n:2 * n + d]
            tau_applied, g_robot, dt = meas[2 * n + d:3 * n + d], meas[3 * n + d:4 * n + d], meas[-2]
            if with_observer:
                obs = observer.update(obs, q, qdot, tau_applied, dt)
                F_obs, r_obs = observer.force(q, obs.r), obs.r
            else:  # not computed: the log says so with NaN
                F_obs, r_obs = jnp.full(d, jnp.nan), jnp.full(n, jnp.nan)
            F = jnp.where(meas[-1] > 0.5, F_obs, F_src)
            tick, (ref, U, info) = loop.recorded_step(loop_state, q, qdot, F)
            faulted = tick.fault != 0
            mapped = tick.tau - g_robot if model_based else tick.tau
            command = jnp.where(faulted, 0.0, jnp.clip(mapped, -limit, limit))
            request = U - robot.jacobian(q).T @ F
            signals = ref.signals or {}
            estop = signals.get("estop", jnp.zeros(()))
            rows = {
                "q_r": ref.q_r, "qdot_r": ref.qdot_r, "qddot_r": ref.qddot_r, "q_d": ref.q_d,
                "x": robot.forward_kinematics(q), "x_r": ref.x_r, "x_d": ref.x_d, "U": U, "tau": tick.tau, "F_h": F,
                "W_hat_norm": info.W_hat_norm, "beta": info.beta, "F_observer": F_obs, "tau_ext": r_obs,
                "tau_request": request, "excess": jnp.where(faulted, 0.0, request - tick.tau),
                "margin": tick.margin, "fault": tick.fault.astype(jnp.float64), "estop": jnp.asarray(estop, float),
                **{f"outer.{k}": jnp.asarray(val, float) for k, val in sorted(signals.items())},
            }
            x_next = ravel_pytree((tick.state, obs))[0]
            # Sorted, as JAX orders a dict's leaves (so :attr:`fields` from ``eval_shape`` matches).
            return jnp.concatenate([command, x_next] + [jnp.ravel(rows[k]) for k in sorted(rows)]), rows

        meas0 = jnp.concatenate([q, qdot, F0, jnp.zeros(n), jnp.zeros(n), jnp.array([1e-3, 0.0])])
        self._loop, self._observer = loop, observer
        _, rows = jax.eval_shape(record, x0, meas0)
        self.fields = {k: rows[k].shape for k in sorted(rows)}
        self.size = x0.size
        self._call = jax.jit(lambda x, m: record(x, m)[0]).lower(x0, meas0).compile()
        offsets = np.cumsum([0] + [int(np.prod(s)) for s in self.fields.values()])
        where = dict(zip(self.fields, offsets[:-1], strict=True))
        self.fault_index, self.estop_index = n + self.size + where["fault"], n + self.size + where["estop"]

    def start(self, q, qdot) -> np.ndarray:
        """The packed state at the start, from the robot's first ``q`` (rad) and ``qdot`` (rad/s)."""
        q, qdot = jnp.asarray(q), jnp.asarray(qdot)
        F0 = jnp.zeros(self.d)
        return np.asarray(ravel_pytree((self._loop.reset(0.0, q, qdot, F0), self._observer.init(q, qdot)))[0])

    def __call__(self, x, meas) -> np.ndarray:
        return np.asarray(self._call(x, meas))

    def split(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """The logged channels of ``rows`` (the record parts of the outputs, one tick a row)."""
        out, i = {}, 0
        for k, shape in self.fields.items():
            size = int(np.prod(shape))
            out[k] = rows[:, i:i + size].reshape((rows.shape[0], *shape))
            i += size
        return out


def _force_source(force) -> str | Callable:
    if callable(force):
        return force
    return v.choice("force", force, FORCE_SOURCES)


def run_on_robot(
    experiment,
    robot_ip: str,
    *,
    controller: str | None = None,
    duration: float | None = None,
    out: str | Path | None = None,
    dry_run: bool = False,
    force="robot",
    realtime: bool = True,
    observer_gain: float = 50.0,
    observer: bool = True,
    collision_torque=COLLISION_TORQUE,
    collision_force=COLLISION_FORCE,
    payload_mass: float = 0.0,
    watchdog: float = WATCHDOG,
    echo: Callable[[str], None] | None = None,
) -> RobotRun:
    """Run ``experiment``'s controller ``controller`` (default its first) on the Franka at ``robot_ip``.

    Parameters
    ----------
    experiment : str, Path or Experiment
        An experiment file (or a validated one); its arm must be ``franka_fr3`` or ``franka_panda``.
    robot_ip : str
        The robot's FCI address (the controller's network interface, or franky-sim's loopback one).
    duration : float, optional
        Run length, s (default the file's ``simulation.t_final``).
    out : path, optional
        Folder for the log ``robot_<label>.npz`` (default: not saved).
    dry_run : bool
        Connect, run the preflight, and stop there.
    force : "robot", "observer" or callable
        The human force's source (module docstring).
    realtime : bool
        Ask libfranka for real-time scheduling (True, as on the robot's PC with its RT kernel); False for a
        simulator on an ordinary kernel.
    observer_gain : float
        The momentum observer's bandwidth, 1/s.
    observer : bool
        Run the momentum observer and log its estimate (default); False skips it when it is not the force
        source (``F_observer`` and ``tau_ext`` logged as NaN; a shorter tick).
    collision_torque, collision_force : float or array_like
        Collision thresholds sent to the robot (N m per joint, N and N m Cartesian).
    payload_mass : float
        Payload at the flange, kg, sent to the robot (its centre of mass at the flange).
    watchdog : float
        The run stops after this long without a robot state, s.
    echo : callable, optional
        Called with each line worth showing (the preflight's, the stop's, the timing).

    Raises
    ------
    PreflightError
        With one line per problem; the robot has not moved.
    """
    franky = _franky()
    from phrikit.experiments import load_experiment
    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment
    from phrikit.simulation import RealtimeLoop

    say = echo or (lambda line: None)
    source = None
    if not isinstance(experiment, Experiment):
        source = str(Path(experiment).resolve())
        experiment = load_experiment(experiment)
    force = _force_source(force)
    if not observer and force == "observer":
        raise ParameterError("observer", observer, "True when the human force comes from the observer")
    watchdog = v.number("watchdog", watchdog, positive=True)
    built = build(experiment)
    label = controller if controller is not None else next(iter(built.controllers))
    if label not in built.controllers:
        raise ParameterError("controller", label, "a label of this experiment: " + ", ".join(built.controllers))
    duration = experiment.simulation.t_final if duration is None else v.number("duration", duration, positive=True)
    if out is not None:
        out = Path(out)
        if not out.is_dir():
            raise ParameterError("out", str(out), "an existing folder for the log")
    law = built.controllers[label]
    arm_type = experiment.robot.type
    config = franky.RealtimeConfig.Enforce if realtime else franky.RealtimeConfig.Ignore
    robot = franky.Robot(robot_ip, realtime_config=config)
    torque_thr = np.broadcast_to(np.asarray(collision_torque, dtype=float), (7,))
    force_thr = np.broadcast_to(np.asarray(collision_force, dtype=float), (6,))
    problems: list[str] = []
    try:
        robot.recover_from_errors()
        if np.all(np.isfinite(torque_thr)) and np.all(torque_thr > 0) and np.all(np.isfinite(force_thr)) \
                and np.all(force_thr > 0):
            robot.set_collision_behavior(torque_thr.tolist(), force_thr.tolist())
        if math.isfinite(payload_mass) and payload_mass >= 0:
            robot.set_load(float(payload_mass), [0.0, 0.0, 0.0], [0.0] * 9)
        state, model = robot.state, robot.model
        problems = preflight(experiment, label, built, state, model, collision=(torque_thr.tolist(),
                             force_thr.tolist()), payload_mass=payload_mass)
    except franky.Exception as exc:
        problems.append(f"robot: libfranka refused the set-up: {exc}")
    for line in problems:
        say(line)
    if problems:
        # Drop the connection now (libfranka serves one client), not when the traceback goes.
        robot = None
        raise PreflightError(problems)
    if dry_run:
        say("preflight passed; dry run: the robot did not move")
        return RobotRun(None, None, [], "")
    return _run(franky, robot, experiment, source, built, label, law, arm_type, duration, out, force, observer_gain,
                watchdog, say, RealtimeLoop, with_observer=observer or force == "observer")


def _run(franky, robot, experiment, source, built, label, law, arm_type, duration, out, force, observer_gain,
         watchdog, say, RealtimeLoop, with_observer=True) -> RobotRun:
    from phrikit.digital import DigitalLoop
    from phrikit.simulation import DigitalResult

    arm = built.robot
    digital = built.loop_for(label) if built.digital is not None else DigitalLoop(period=1e-3)
    limit = np.asarray(FRANKA_LIMITS[arm_type]["torque"])
    loop = RealtimeLoop(arm, law, built.reference, digital=digital, on_fault="zero", torque_limit=limit)
    observer = MomentumObserver(arm, observer_gain)
    model, gravity = robot.model, np.asarray(GRAVITY)
    state = robot.state
    q0, qdot0 = np.asarray(state.q, dtype=float), np.asarray(state.dq, dtype=float)
    model_based = _model_based(law)
    # One compiled tick per experiment, controller and observer gain in this process (a run compiles it once).
    key = (experiment.model_dump_json(), label, float(observer_gain), bool(with_observer))
    if key not in _TICKS:
        _TICKS[key] = _Tick(loop, observer, model_based, limit, q0, qdot0, with_observer)
    tick = _TICKS[key]
    n, d = tick.n, tick.d
    use_observer = 1.0 if force == "observer" else 0.0
    n_max = round(duration / 1e-3)
    width = tick.size
    outputs = np.zeros((n_max, n + width + sum(int(np.prod(s)) for s in tick.fields.values())))
    meas = np.zeros((n_max, 4 * n + d + 2))
    robot_time = np.zeros(n_max)
    entered = np.zeros(n_max)
    compute = np.zeros(n_max)
    compute_cpu = np.zeros(n_max)
    tick_s = np.zeros(n_max)
    F_robot = np.zeros((n_max, d))
    g_log = np.zeros((n_max, n))
    # Warm-up, before the robot moves: the first calls of a compiled program allocate. Timed, they are the
    # compiled tick alone on this machine (no robot, no Python around it), for the log's timing.
    x0 = tick.start(q0, qdot0)
    warm = np.concatenate([q0, qdot0, np.zeros(d), np.zeros(n), np.zeros(n), [1e-3, use_observer]])
    alone = np.zeros(WARM_UP)
    for i in range(WARM_UP):
        before = time.perf_counter()
        tick(x0, warm)
        alone[i] = time.perf_counter() - before
    # franky ends the motion when no new torque arrives for signal_timeout: never before our own watchdog.
    motion = franky.SimpleTorqueMotion(np.zeros(7), signal_timeout=max(0.05, 2 * watchdog))
    # The run ends on the robot's clock, after ``duration`` s: one tick per period while the loop keeps up.
    shared = {"k": 0, "x": x0, "stop": "", "last": time.perf_counter(), "t_prev": -math.inf, "t_end": math.inf,
              "done": False}
    last_tick = (n_max - 1) * 1e-3 - 1e-9
    zero = np.zeros(7)
    wake = threading.Event()
    clock, cpu_clock = time.perf_counter, time.thread_time
    i_tau, i_g, i_F = slice(2 * n + d, 3 * n + d), slice(3 * n + d, 4 * n + d), slice(2 * n, 2 * n + d)

    def callback(rs, dt, rel_time, abs_time, signal):
        start, cpu = clock(), cpu_clock()
        k = shared["k"]
        if shared["stop"] or shared["done"]:
            motion.set_torque(zero)
            return
        try:
            # The newest state, not the one franky queued for this call. franky runs the callback from a queue
            # of states, one after another, while its control loop answers every state with the last torque
            # set: a callback that falls behind (a late tick, a loaded machine) would answer states ever older,
            # a delay that grows by each late tick until the arm goes unstable (the push test's velocity
            # fault). libfranka's own loop takes the newest state; so does this one, and skips what it passed.
            rs = robot.state
            t_robot = rs.time.to_sec()
            if t_robot <= shared["t_prev"]:
                return
            if k == 0:
                shared["t_end"] = t_robot + last_tick
            step = 1e-3 if k == 0 else t_robot - shared["t_prev"]
            t = t_robot - shared["t_end"] + last_tick
            g_robot = model.gravity(rs, gravity)
            F_ext = rs.O_F_ext_hat_K
            row = meas[k]
            row[:n], row[n:2 * n] = rs.q, rs.dq
            row[i_F] = force(rs, k) if callable(force) else F_ext[:d]
            # The torque the motors applied over the last period: the command the robot received plus its gravity.
            row[i_tau] = rs.tau_J_d
            row[i_tau] += g_robot
            row[i_g], row[-2], row[-1] = g_robot, step, use_observer
            before = clock()
            o = tick(shared["x"], row)
            tick_s[k] = clock() - before
            motion.set_torque(o[:n])
            outputs[k] = o
            shared["x"] = o[n:n + width]
            robot_time[k], entered[k], F_robot[k], g_log[k] = t_robot, start, F_ext[:d], g_robot
            shared["t_prev"], shared["k"] = t_robot, k + 1
            if k + 1 >= n_max or t_robot >= shared["t_end"]:
                shared["done"] = True
                wake.set()
            code = int(o[tick.fault_index])
            if code:
                shared["stop"] = f"fault: {loop.fault_reason(code)} (tick {k}, t = {t:.3f} s)"
            elif o[tick.estop_index] >= 1:
                shared["stop"] = (f"emergency stop: |F_h| reached the emergency stop's F_stop (tick {k}, "
                                  f"t = {t:.3f} s)")
            if shared["stop"]:
                motion.set_torque(zero)
                wake.set()
        except Exception as exc:  # whatever it is, the robot must get a zero torque
            motion.set_torque(zero)
            shared["stop"] = f"fault: the tick raised {type(exc).__name__}: {exc}"
            wake.set()
        shared["last"] = clock()
        compute[k], compute_cpu[k] = shared["last"] - start, cpu_clock() - cpu

    motion.register_callback(callback)
    stop, ended = "", False
    # No cyclic garbage collection while the robot moves: a full collection of a process that holds JAX's
    # programs takes tens of ms, a late tick; the tick's own garbage has no cycles and goes by reference count.
    collecting = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    say(f"preflight passed; {label} runs for {duration:g} s on the robot (Ctrl-C stops it)")
    robot.move(motion, asynchronous=True)
    shared["last"] = time.perf_counter()
    # The main thread sleeps on an event the callback sets when it stops or finishes, and wakes every
    # ``poll`` s for the watchdog and the robot's own end: each wake takes the GIL (and franky's lock, for
    # is_in_control) from the control thread, so no more often than the watchdog needs.
    poll = min(watchdog / 4, POLL)
    try:
        while True:
            wake.wait(poll)
            if shared["stop"]:
                stop = shared["stop"]
                break
            if shared["done"]:
                break
            if not robot.is_in_control and shared["k"] > 0:
                # The robot ended the motion: join_motion below raises its reason, if it gave one.
                stop = "libfranka: the motion ended without a reported error"
                ended = True
                break
            quiet = time.perf_counter() - shared["last"]
            # Before the first state the robot is starting the motion (libfranka's handshake): a second, not a tick.
            if shared["k"] == 0 and quiet > START_TIMEOUT:
                stop = f"watchdog: the robot sent no state within {START_TIMEOUT:g} s of the motion's start"
                break
            if shared["k"] > 0 and quiet > watchdog:
                stop = (f"watchdog: no robot state for {quiet * 1e3:.0f} ms (limit {watchdog * 1e3:.0f} ms) after "
                        f"tick {shared['k']}")
                break
    except KeyboardInterrupt:
        stop = CTRL_C
    finally:
        shared["stop"] = shared["stop"] or stop or "done"
        motion.set_torque(zero)
        # The robot's own stop, then the motion's end. Either may raise when the connection is gone (the
        # watchdog's case): the first cause found stays the stop line; libfranka's reason is the line when
        # it ended the motion itself.
        # When the robot ended the motion, its reason comes from the join; our stop after it is bookkeeping.
        def join():
            robot.join_motion(1.0)

        for finish in ((join, robot.stop) if ended else (robot.stop, join)):
            try:
                finish()
            except (franky.Exception, franky.TorqueSignalTimeoutException) as exc:
                reported = str(exc)
                # Our own stop preempts the motion; anything else is the robot's reason.
                if "preempted" not in reported and (not stop or ended):
                    stop, ended = f"libfranka: {reported.removeprefix('libfranka: ')}", False
        gc.unfreeze()
        if collecting:
            gc.enable()
    tau_at_stop = np.asarray(motion.get_torque(), dtype=float)
    k = shared["k"]
    result = _result(DigitalResult, tick, experiment, source, label, arm_type, force, model_based, k, outputs, meas,
                     robot_time, entered, (compute, compute_cpu, tick_s), F_robot, g_log, stop, q0, qdot0, alone)
    result.info["tau_at_stop"] = tau_at_stop.tolist()
    result.info["observer"] = bool(with_observer)
    path = None
    if out is not None:
        path = result.save(Path(out) / f"robot_{label}.npz")
    timing = result.info["timing"]
    span = float(result.t[-1]) + 1e-3 if k else 0.0
    say(stop or f"completed {k} ticks in {span:.3f} s of robot time")
    say("compute per tick: p50 {compute_p50_us:.0f} us, p99 {compute_p99_us:.0f} us, p99.9 {compute_p999_us:.0f} us, "
        "max {compute_max_us:.0f} us; period {period_mean_us:.0f} +- {period_std_us:.0f} us "
        "(p99 {period_p99_us:.0f} us, max {period_max_us:.0f} us), {missed:.0f} robot periods missed; thread CPU p99 "
        "{compute_cpu_p99_us:.0f} us; the compiled tick p99 {tick_p99_us:.0f} us in the loop, "
        "{tick_alone_p99_us:.0f} us alone".format(**timing)
        if k > 2 else "too few ticks")
    return RobotRun(result, path, [], stop)


def _result(DigitalResult, tick, experiment, source, label, arm_type, force, model_based, k, outputs, meas,
            robot_time, entered, timing, F_robot, g_log, stop, q0, qdot0, alone):
    n = tick.n
    compute, compute_cpu, tick_s = (a[:k] for a in timing)
    rec = tick.split(outputs[:k, n + tick.size:])
    m = meas[:k]
    period = np.diff(entered[:k], prepend=entered[0] if k else 0.0)
    outer = {key[len("outer."):]: val for key, val in rec.items() if key.startswith("outer.")}
    signals = {
        "t_true": robot_time[:k] - (robot_time[0] if k else 0.0), "q_meas": m[:, :n], "qdot_meas": m[:, n:2 * n],
        "F_meas": rec["F_h"], "tau_request": rec["tau_request"], "tau_command": rec["tau"],
        "excess": rec["excess"], "lost": np.zeros(k, dtype=bool), "F_robot": F_robot[:k],
        "F_observer": rec["F_observer"], "tau_ext": rec["tau_ext"], "tau_sent": outputs[:k, :n],
        "g_robot": g_log[:k], "fault": rec["fault"].astype(np.int32), "compute_s": compute,
        "compute_cpu_s": compute_cpu, "tick_s": tick_s, "period_s": period,
    }
    status = "completed" if not stop else ("fault" if stop.startswith(("fault", "watchdog", "libfranka"))
                                           else "stopped")
    info = {
        "mode": "robot", "robot": arm_type, "controller": label, "experiment": experiment.name,
        "experiment_file": source, "dt": 1e-3, "t_final": float(signals["t_true"][-1]) + 1e-3 if k else 0.0,
        "force_source": force if isinstance(force, str) else "callable",
        "gravity": "model-based: command = tau - g_robot(q)" if model_based
        else "model-free: command = tau (the robot adds g_robot(q))", "q0": q0.tolist(), "qdot0": qdot0.tolist(),
        "timing": timing_summary(compute, period, cpu_s=compute_cpu, tick_s=tick_s,
                                 t_robot=robot_time[:k], alone_s=alone[WARM_UP // 2:]),
    }
    return DigitalResult(
        t=signals["t_true"], q=m[:, :n], qdot=m[:, n:2 * n], q_r=rec["q_r"], qdot_r=rec["qdot_r"],
        qddot_r=rec["qddot_r"], q_d=rec["q_d"], x=rec["x"], x_r=rec["x_r"], x_d=rec["x_d"], U=rec["U"],
        tau=rec["tau"], F_h=rec["F_h"], W_hat_norm=rec["W_hat_norm"], beta=rec["beta"], status=status,
        message=stop or "completed", info=info, outer=outer, signals=signals,
    )


def replay(log, experiment=None):
    """The logged run replayed on phrikit's digital loop: ``(replayed DigitalResult, comparison dict)``.

    ``log`` is a :class:`~phrikit.digital.DigitalResult` of :func:`run_on_robot` (or its file);
    ``experiment`` its experiment file (default the one the log names). The replay starts from the
    logged start state, runs as long as the log, with the logged controller, on the MuJoCo plant of the
    experiment's arm file; the robot applies a command one period after it was computed, so the replay's
    loop has one period of actuation delay. A model-free law ran on a gravity-compensated arm: its replay's
    plant has gravity switched off. The comparison holds the tracking error ``|q - q_r|`` (RMS and max over
    joints and time, rad) of each, the RMS of the difference of the two ``U`` (N m) and of the two ``q``
    (rad), and the robot's achieved period against the replay's nominal 1 ms, with the robot run's
    timing (``info["timing"]``, each key suffixed ``_robot``).
    """
    import mujoco

    from phrikit.digital import DigitalLoop
    from phrikit.experiments import load_experiment
    from phrikit.experiments.runner import build
    from phrikit.simulation import DigitalResult, MujocoPlant, simulate

    if not isinstance(log, DigitalResult):
        log = DigitalResult.load(log)
    if log.info.get("mode") != "robot":
        raise ParameterError("log", log.info.get("mode"), "a log written by phrikit robot run (info mode 'robot')")
    source = experiment if experiment is not None else log.info.get("experiment_file")
    if source is None:
        raise ParameterError("experiment", None, "the experiment file of this log (the log names none)")
    config = load_experiment(source)
    built = build(config)
    label = log.info["controller"]
    law = built.controllers[label]
    loop = built.loop_for(label) if built.digital is not None else DigitalLoop(period=1e-3)
    # The controller side as it ran on the robot (the rig's own noise and delays are in the log, not modelled).
    kept = ("period", "discretization", "velocity", "force_filter", "actuator", "anti_windup")
    loop = DigitalLoop(**{k: getattr(loop, k) for k in kept}, actuation_delay=1)
    model = mujoco.MjModel.from_xml_path(built.robot.source)
    if not _model_based(law):
        model.opt.gravity[:] = 0.0
    t_final = math.ceil((float(log.t[-1]) + 1e-3) / 1e-2) * 1e-2
    sim = simulate(built.robot, law, built.reference, q0=np.asarray(log.info["q0"]),
                   qdot0=np.asarray(log.info["qdot0"]), t_final=t_final, dt=1e-3, digital=loop,
                   key=jax.random.key(0), plant=MujocoPlant(model), on_failure="ignore")
    # The log's ticks on the replay's 1 ms grid: a tick the robot's loop missed has no sample in the log.
    at = np.round(np.asarray(log.t) / 1e-3).astype(int)
    keep = at < len(sim.t)
    at, k = at[keep], int(keep.sum())

    def tracking(q, q_r):
        e = np.abs(q - q_r)
        return float(np.sqrt(np.mean(e**2))), float(e.max())

    robot_rms, robot_max = tracking(log.q[:k], log.q_r[:k])
    replay_rms, replay_max = tracking(sim.q[at], sim.q_r[at])
    timing = log.info.get("timing", {})
    report = {
        "samples": k, "tracking_rms_robot": robot_rms, "tracking_max_robot": robot_max,
        "tracking_rms_replay": replay_rms, "tracking_max_replay": replay_max,
        "U_rms_difference": float(np.sqrt(np.mean((log.U[:k] - sim.U[at]) ** 2))),
        "q_rms_difference": float(np.sqrt(np.mean((log.q[:k] - sim.q[at]) ** 2))),
        "period_mean_us_robot": timing.get("period_mean_us", float("nan")), "period_us_replay": 1e3,
        "compute_p99_us_robot": timing.get("compute_p99_us", float("nan")),
        # The robot run's whole timing (compute p50 to max, its thread CPU, the tick's, the period, the missed
        # periods), each key of info["timing"] with "_robot" after it.
        **{f"{key}_robot": float(value) for key, value in timing.items()},
    }
    return sim, report
