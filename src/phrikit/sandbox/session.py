"""One sandbox session: the paper's two-link arm, pushed by a mouse spring, in real time.

A :class:`Session` owns one isolated simulation. The plant (the arm of the
experiment file, :meth:`Robot.forward_dynamics` under a held torque, RK4 at
the control period ``dt`` = 1 ms) is integrated here, on the server; the
controller is a :class:`~phrikit.simulation.RealtimeLoop` at 1 kHz, so what
the page feels is the sampled loop a real arm would run (with ``digital``
on, the :class:`~phrikit.digital.Firmware` of that loop).

The person's force is a virtual spring from the cursor to the end-effector,
``F_h = k_spring (x_cursor - x)`` (N; ``k_spring`` in N/m, default
:data:`SPRING_STIFFNESS`), its length clipped to ``max_force`` (default
:data:`MAX_FORCE`), evaluated at every tick from the arm's current position
while the end-effector is grabbed, and zero otherwise.

Faults: once the loop faults (:class:`~phrikit.simulation.realtime.Fault`,
latched until :meth:`Session.reset`), the arm's brakes engage, as a real
arm's do on a safe-torque-off: from the faulted tick on the plant holds ``q``
with ``qdot = 0`` (its state frozen), whatever the torque sent and the
person's force. Without brakes the safe torque of zero leaves a frictionless
plant free to be spun by the spring and the disturbance. Each tick records
both the law's output ``U`` and the torque ``tau`` actually sent
(:attr:`Tick.tau <phrikit.simulation.realtime.Tick.tau>`, the safe torque
while faulted).

Time: :meth:`Session.frame` runs the ticks that elapsed in wall time since
the last frame (times the speed) in one compiled call of :func:`advance`.
At most :data:`MAX_CATCH_UP` ticks run in one frame; ticks beyond that are
dropped, counted and reported (``dropped_ms``, ``behind``) instead of letting
simulated time fall silently behind the wall clock.

One program is compiled per loop structure (controller type, digital on or
off), shared by every session of the process: gains, admittance, spring and
disturbance are arrays of the pytree, so changing them recompiles nothing.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit.controllers import CONTROLLERS
from phrikit.controllers.base import Controller
from phrikit.errors import ParameterError
from phrikit.interaction.admittance import CartesianAdmittance
from phrikit.robots.base import Robot
from phrikit.robots.two_link import TwoLinkArm
from phrikit.simulation.integrate import rk4
from phrikit.simulation.realtime import Fault, RealtimeLoop
from phrikit.simulation.result import CHANNELS, SimulationResult
from phrikit.simulation.system import interaction_torque, plant_rate
from phrikit.trajectories.signals import Signal

__all__ = [
    "FAULT_HINTS", "MAX_CATCH_UP", "MAX_FORCE", "MAX_RECORD_S", "SPRING_STIFFNESS", "Sandbox",
    "SandboxConfig", "Session", "advance", "default_gains",
]

#: Default stiffness of the mouse spring, N/m: a 5 cm pull is 1 N, which moves
#: the paper's admittance (Gd = 1 N/m, Cd = 10 N s/m) at 10 cm/s.
SPRING_STIFFNESS = 20.0
#: Default largest spring force, N.
MAX_FORCE = 5.0
#: Most ticks one frame runs (100 ms at 1 kHz); the rest are dropped and reported.
MAX_CATCH_UP = 100
#: Longest recording, s of simulated time (1 kHz samples).
MAX_RECORD_S = 120.0
#: What the page adds to a fault's reason: the likely cause in the sandbox and what to change.
_GROWS = ("An undamped admittance (Cd = 0) under the mouse spring is an undamped oscillator that the loop's lag "
          "makes grow, and a light admittance under a stiff spring grows within milliseconds: raise Cd, or lower the "
          "spring's stiffness")
FAULT_HINTS = {
    Fault.REFERENCE_MARGIN: "x_r went where the arm cannot follow. " + _GROWS,
    # The paper's arm states no speed limit: the loop's plausibility bound (100 rad/s) is what trips.
    Fault.QDOT_ABOVE_LIMIT: "The arm was driven faster than any arm's joints move. " + _GROWS,
}

#: Columns of one recorded tick: t, the channels of SimulationResult in order, then margin and fault.
_WIDTHS = {"q": 2, "qdot": 2, "q_r": 2, "qdot_r": 2, "qddot_r": 2, "q_d": 2, "x": 2, "x_r": 2, "x_d": 2,
           "U": 2, "tau": 2, "F_h": 2, "W_hat_norm": 1, "beta": 1}
assert tuple(_WIDTHS) == tuple(CHANNELS)


def _columns() -> dict[str, slice]:
    out, i = {"t": slice(0, 1)}, 1
    for name, w in (*_WIDTHS.items(), ("margin", 1), ("fault", 1)):
        out[name] = slice(i, i + w)
        i += w
    return out


COLUMNS = _columns()
ROW = COLUMNS["fault"].stop


class HeldAfter(Signal):
    """``inner`` up to ``t_end`` (s), then held at its value there (at rest).

    The paper's path is a minimum-jerk polynomial that ends at rest at 30 s
    and diverges after; a session runs for as long as the page stays open.
    """

    inner: Signal
    t_end: jax.Array

    @property
    def dim(self) -> int:
        return self.inner.dim

    def value(self, t):
        return self.inner.value(jnp.minimum(t, self.t_end))

    def derivatives(self, t):
        pos, vel, acc = self.inner.derivatives(jnp.minimum(t, self.t_end))
        moving = t < self.t_end
        return pos, jnp.where(moving, vel, 0.0), jnp.where(moving, acc, 0.0)


class Sandbox(eqx.Module):
    """What one frame needs: the loop, the plant's disturbance and the spring (SI units).

    ``disturbance`` is the joint disturbance ``f_d(t) = amplitude sin(omega t)``
    (N m, rad/s), as the paper's ``d(t) = 10 sin t [1, 1]``.
    """

    loop: RealtimeLoop
    amplitude: jax.Array  # (n,) N m
    omega: jax.Array  # () rad/s
    stiffness: jax.Array  # () N/m
    max_force: jax.Array  # () N

    @property
    def robot(self) -> Robot:
        return self.loop.robot

    def spring(self, q, cursor, grab):
        """``F_h = k (x_cursor - x)``, its length clipped to ``max_force``, or 0 when not grabbed (N)."""
        pull = self.stiffness * (cursor - self.robot.forward_kinematics(q))
        size = jnp.sqrt(jnp.sum(pull**2))
        scale = jnp.where(size > self.max_force, self.max_force / jnp.maximum(size, 1e-300), 1.0)
        return jnp.where(grab, scale * pull, 0.0)

    def plant(self, t, x, tau, F_h, h):
        """One RK4 step of ``h`` (s) of ``M qddot + C qdot + G + f_d = tau - tau_f`` under held ``tau`` and ``F_h``."""
        robot = self.robot
        n = robot.n_joints

        def f(s, y):
            q = y[:n]
            f_d = self.amplitude * jnp.sin(self.omega * s)
            return plant_rate(robot, q, y[n:], tau, interaction_torque(robot, q, F_h), f_d)

        return rk4(f, t, x, h)


def advance(sb: Sandbox, t, x, state, cursor, grab, n):
    """``n`` ticks (``n <= MAX_CATCH_UP``) from plant time ``t`` (s) and plant state ``x = [q, qdot]``.

    Returns ``(t, x, state, rows)``: ``rows`` is ``(MAX_CATCH_UP, ROW)``, its
    first ``n`` rows the ticks run (columns :data:`COLUMNS`; the sample of
    each tick at its start, as :func:`phrikit.simulate` records; ``U`` the
    law's output, ``tau`` the torque sent). From a faulted tick on, the plant
    is braked: ``x`` keeps its ``q`` and its ``qdot`` is 0.
    """
    robot = sb.robot
    nj = robot.n_joints
    dt = sb.loop.dt

    def tick(i, carry):
        t, x, state, rows = carry
        q, qdot = x[:nj], x[nj:]
        F_h = sb.spring(q, cursor, grab)
        out, (ref, U, info) = sb.loop.recorded_step(state, q, qdot, F_h)
        row = jnp.concatenate([
            t[None], q, qdot, ref.q_r, ref.qdot_r, ref.qddot_r, ref.q_d, robot.forward_kinematics(q), ref.x_r,
            ref.x_d, U, out.tau, F_h, info.W_hat_norm[None], info.beta[None], out.margin[None],
            out.fault[None].astype(jnp.float64),
        ])
        # Faulted: the brakes hold the arm where it is (see the module docstring).
        braked = jnp.concatenate([q, jnp.zeros_like(qdot)])
        x_next = jnp.where(out.fault != Fault.OK, braked, sb.plant(t, x, out.tau, F_h, dt))
        # The latched fault comes back int64 from the guard's select; the loop carry keeps the reset's type.
        nxt = out.state._replace(fault=out.state.fault.astype(state.fault.dtype))
        return t + dt, x_next, nxt, rows.at[i].set(row)

    rows = jnp.zeros((MAX_CATCH_UP, ROW))
    return lax.fori_loop(0, jnp.minimum(n, MAX_CATCH_UP), tick, (t, x, state, rows))


class Program:
    """:func:`advance` compiled for one loop structure, on flat vectors: the least call overhead from Python.

    ``program(p, c, inputs) -> (c_next, rows)`` where ``p`` is the sandbox's
    arrays raveled into one vector (gains, admittance, spring, disturbance),
    ``c`` the carry ``(t, x, loop state)`` raveled, and ``inputs`` the packed
    ``[cursor_x, cursor_y, grab, n]``. A pytree call through ``eqx.filter_jit``
    costs about 0.2 ms of flattening and dispatch per frame; this call a few
    tens of microseconds. Compiled on the first call (1-4 s), then shared by
    every session with the same structure (:func:`program_for`).
    """

    def __init__(self, sb: Sandbox, carry):
        dynamic, self.static = eqx.partition(sb, eqx.is_array)
        _, self.unravel_params = ravel_pytree(dynamic)
        flat, self.unravel_carry = ravel_pytree(carry)
        self.n_carry = flat.shape[0]
        self.compiled = None
        self._lock = threading.Lock()
        self._templates = (self.params(sb), np.asarray(flat), np.zeros(4))

    def params(self, sb: Sandbox) -> np.ndarray:
        return np.asarray(ravel_pytree(eqx.filter(sb, eqx.is_array))[0])

    def ravel(self, carry) -> np.ndarray:
        return np.asarray(ravel_pytree(carry)[0])

    def _run(self, p, c, inputs):
        sb = eqx.combine(self.unravel_params(p), self.static)
        t, x, state = self.unravel_carry(c)
        t, x, state, rows = advance(sb, t, x, state, inputs[:2], inputs[2] > 0.5, inputs[3].astype(jnp.int32))
        return jnp.concatenate([ravel_pytree((t, x, state))[0], rows.ravel()])

    def compile(self) -> None:
        with self._lock:  # two sessions may ask at once (the server compiles in worker threads)
            if self.compiled is None:
                self.compiled = jax.jit(self._run).lower(*self._templates).compile()

    def __call__(self, p, c, inputs):
        if self.compiled is None:
            self.compile()
        out = np.asarray(self.compiled(p, c, inputs))
        return out[: self.n_carry], out[self.n_carry :].reshape(MAX_CATCH_UP, ROW)


_PROGRAMS: dict[Any, Program] = {}
_PROGRAMS_LOCK = threading.Lock()


def program_for(sb: Sandbox, carry) -> Program:
    """The :class:`Program` for the structure of ``(sb, carry)``, made once per process."""
    leaves = jax.tree.leaves((sb, carry))
    key = (jax.tree.structure((sb, carry)),
           # Non-array leaves are constants of the program (eqx.partition puts them in its static part).
           tuple((np.shape(a), str(a.dtype)) if eqx.is_array(a) else ("value", a) for a in leaves))
    with _PROGRAMS_LOCK:
        if key not in _PROGRAMS:
            _PROGRAMS[key] = Program(sb, carry)
        return _PROGRAMS[key]


# --- configuration -----------------------------------------------------------------


@dataclasses.dataclass
class SandboxConfig:
    """A session's settings; every value in SI units. Built from an experiment file by :meth:`from_experiment`."""

    robot: TwoLinkArm
    path: Signal
    q0: np.ndarray
    Md: np.ndarray
    Cd: np.ndarray
    Gd: np.ndarray
    desired_force: np.ndarray
    gains: dict[str, dict[str, Any]]
    controller: str = "ARINNSE"
    amplitude: np.ndarray = dataclasses.field(default_factory=lambda: np.array([10.0, 10.0]))
    omega: float = 1.0
    stiffness: float = SPRING_STIFFNESS
    max_force: float = MAX_FORCE
    digital: dict[str, Any] | None = None
    dt: float = 1e-3
    source: str = ""
    #: The file's reference shapers (cooperation modes, safety layer, emergency stop: ``reference.modes``,
    #: ``reference.safety``, ``reference.emergency_stop``), run as the file states them; the page has no
    #: controls for them yet.
    shapers: tuple = ()
    #: ``x_d`` at 0.5 s steps over the file's run, m (drawn dashed by the page).
    path_points: list = dataclasses.field(default_factory=list)
    #: Per controller, the nested sections of the file's first controller of that type (ARINNSE's ``rbf``),
    #: passed to its ``for_robot`` as they are: the page has no controls for them.
    sections: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_experiment(cls, name_or_file: str | Path = "paper_hri") -> SandboxConfig:
        """The arm, path, admittance, disturbance and gains of an experiment file (default ``paper_hri``).

        The page draws a planar arm: the file's robot must be ``two_link`` and
        its reference ``cartesian_admittance``, else a
        :class:`~phrikit.errors.ParameterError` names the key. A registered
        controller the file does not list gets its class's defaults
        (:meth:`~phrikit.controllers.Controller.defaults`; docs/model.md section 8).
        """
        from phrikit.experiments import load_experiment, resolve_experiment
        from phrikit.experiments import schema as s
        from phrikit.experiments.runner import build_robot, build_shapers, build_signal

        path = resolve_experiment(name_or_file)
        config = load_experiment(path)
        if not isinstance(config.robot, s.TwoLinkConfig):
            raise ParameterError("robot.type", config.robot.type, "two_link (the sandbox draws a planar arm)")
        if not isinstance(config.reference, s.CartesianAdmittanceConfig):
            raise ParameterError("reference.type", config.reference.type,
                                 "cartesian_admittance (the sandbox pushes the end-effector)")
        robot = build_robot(config.robot)
        signal = build_signal(config.reference.path)
        t_end = float(config.simulation.t_final)
        gains = default_gains()
        sections: dict[str, dict[str, Any]] = {}
        for c in config.controllers:  # the first controller of each type gives that type's gains and sections
            if c.type in gains and c.type not in sections:
                values = c.parameters()
                gains[c.type] = {k: _plain(values[k]) for k in gains[c.type]}
                sections[c.type] = {k: v for k, v in values.items() if k not in gains[c.type]}
        amplitude, omega = np.array([10.0, 10.0]), 1.0
        d = config.interaction.disturbance
        if isinstance(d, s.SinusoidConfig) and len(set(d.omega)) == 1:
            amplitude, omega = np.array(d.amplitude, dtype=float), float(d.omega[0])
        digital = None
        impl = config.implementation
        if impl is not None and impl.mode == "digital":
            # The file's values where the page's loop has the same part (off until the page turns it on).
            digital = dict(DEFAULT_DIGITAL, enabled=False)
            if impl.velocity is not None and impl.velocity.filter == "lowpass":
                digital["velocity_cutoff"] = float(impl.velocity.cutoff)
            if impl.force_filter is not None and impl.force_filter.kind == "exponential":
                digital["force_coefficient"] = float(impl.force_filter.coefficient)
            a = impl.actuator
            if a is not None and a.torque_limit is not None and a.rate_limit is not None and a.cutoff is not None:
                digital.update(torque_limit=[float(x) for x in a.torque_limit], rate_limit=float(a.rate_limit),
                               actuator_cutoff=float(a.cutoff))
        ref = config.reference
        return cls(
            robot=robot, path=HeldAfter(signal, jnp.asarray(t_end)), q0=np.array(config.initial_state.q0, dtype=float),
            Md=np.array(ref.Md, float), Cd=np.array(ref.Cd, float), Gd=np.array(ref.Gd, float),
            desired_force=np.array(ref.F_d, float), gains=gains, sections=sections,
            controller=next((c.type for c in config.controllers if c.type in CONTROLLERS), "ARINNSE"),
            amplitude=amplitude, omega=omega, digital=digital, dt=float(config.simulation.dt), source=str(path),
            shapers=tuple(build_shapers(ref)),
            path_points=np.asarray(jax.vmap(signal.value)(jnp.linspace(0.0, t_end, 61))).tolist(),
        )

    def controller_object(self) -> Controller:
        """The selected controller with its gains and sections, built by its class's ``for_robot``."""
        cls = CONTROLLERS[self.controller]
        return cls.for_robot(self.robot, **self.gains[self.controller], **self.sections.get(self.controller, {}))

    def digital_loop(self):
        """The :class:`~phrikit.digital.DigitalLoop` of the ``digital`` settings, or None when off."""
        d = self.digital
        if not d or not d.get("enabled"):
            return None
        from phrikit.digital import Actuator, AntiWindup, DigitalLoop, ForceFilter, VelocityEstimator

        has_integral = getattr(type(self.controller_object()), "windup_integral", None) is not None
        return DigitalLoop(
            period=self.dt,
            velocity=VelocityEstimator("lowpass", d["velocity_cutoff"]),
            force_filter=ForceFilter("exponential", d["force_coefficient"]),
            actuator=Actuator(torque_limit=d["torque_limit"], rate_limit=d["rate_limit"], cutoff=d["actuator_cutoff"]),
            anti_windup=AntiWindup("clamping") if has_integral else None,
        )

    def build(self) -> Sandbox:
        reference = CartesianAdmittance(self.path, self.Md, self.Cd, self.Gd, desired_force=self.desired_force,
                                        shapers=self.shapers)
        digital = self.digital_loop()
        loop = RealtimeLoop(self.robot, self.controller_object(), reference,
                            dt=None if digital is not None else self.dt, digital=digital)
        return Sandbox(loop, jnp.asarray(self.amplitude, jnp.float64), jnp.asarray(float(self.omega)),
                       jnp.asarray(float(self.stiffness)), jnp.asarray(float(self.max_force)))

    def describe(self) -> dict[str, Any]:
        """The settings as JSON data for the page."""
        r = self.robot
        return {
            "controller": self.controller, "controllers": list(CONTROLLERS),
            "gains": {k: dict(g) for k, g in self.gains.items()},
            "gain_units": {k: {p.name: p.unit for p in CONTROLLERS[k].PARAMETERS} for k in self.gains},
            "admittance": {"Md": self.Md.tolist(), "Cd": self.Cd.tolist(), "Gd": self.Gd.tolist()},
            "disturbance": {"amplitude": self.amplitude.tolist(), "omega": self.omega},
            "spring": {"stiffness": self.stiffness, "max_force": self.max_force},
            "digital": dict(DEFAULT_DIGITAL) if self.digital is None else dict(self.digital),
            "dt": self.dt, "arm": {"l1": float(r.l1), "l2": float(r.l2)},
            "max_catch_up": MAX_CATCH_UP, "max_record_s": MAX_RECORD_S, "source": Path(self.source).name,
            "path": self.path_points,
        }


def default_gains() -> dict[str, dict[str, Any]]:
    """Gains of the controllers a file does not list: each registered class's ``__init__`` defaults
    (:meth:`~phrikit.controllers.Controller.defaults`, two joints; docs/model.md section 8)."""
    return {name: cls.defaults(2) for name, cls in CONTROLLERS.items()}

#: The digital-loop options of the page (phrikit.digital classes; the page switches the loop on and off).
DEFAULT_DIGITAL: dict[str, Any] = {
    "enabled": False, "velocity_cutoff": 100.0, "force_coefficient": 0.05, "torque_limit": [60.0, 16.0],
    "rate_limit": 1000.0, "actuator_cutoff": 100.0,
}


def _outer(state):
    """The admittance (outer-loop) state inside a loop state, with or without ``digital``."""
    return state.firmware.loop[1] if hasattr(state, "firmware") else state.outer


def _with_outer(state, outer):
    if hasattr(state, "firmware"):
        fw = state.firmware
        return state._replace(firmware=fw._replace(loop=(fw.loop[0], outer)))
    return state._replace(outer=outer)


def _finite(values: np.ndarray) -> list[float | None]:
    """``values`` as a JSON list, NaN and inf as None (JSON has no NaN: a page's JSON.parse refuses it)."""
    return [float(v) if np.isfinite(v) else None for v in values]


def _plain(value):
    return [float(a) for a in value] if isinstance(value, list | tuple) else float(value)


# --- the session -------------------------------------------------------------------


class Session:
    """One person's simulation: settings, plant and loop state, clock, recording.

    Parameters
    ----------
    config : SandboxConfig
        Copied: a session never changes another's settings.
    clock : callable, optional
        Wall clock in seconds (default ``time.perf_counter``); tests pass a fake one.
    """

    def __init__(self, config: SandboxConfig, clock=time.perf_counter):
        self.config = dataclasses.replace(config, gains={k: dict(g) for k, g in config.gains.items()},
                                          digital=None if config.digital is None else dict(config.digital))
        self.clock = clock
        self.paused = False
        self.speed = 1.0
        self.cursor = np.array(self._fk(self.config.q0))
        self.grab = False
        self.recording: list[np.ndarray] | None = None
        self.record_info: dict[str, Any] = {}
        #: Recordings this session has saved (kept by reset: the server caps them per session).
        self.saved_recordings = 0
        self._history: list[tuple[float, int, int]] = []  # (wall time, ticks run, ticks dropped) of recent frames
        self.reset()

    def _fk(self, q):
        return np.asarray(self.config.robot.forward_kinematics(jnp.asarray(q, jnp.float64)))

    # settings ---------------------------------------------------------------------

    def configure(self, config: SandboxConfig, reset_loop: bool) -> None:
        """Use ``config`` from now on; build it first, so a refused value changes nothing.

        ``reset_loop``: the loop state's structure changed (another controller,
        the digital loop on or off), so the loop restarts from the arm's current
        state; the admittance state is kept, so ``x_r`` stays where the person
        left it. Otherwise the loop state carries on under the new values.
        """
        sandbox = config.build()  # raises ParameterError before anything is changed
        t, x, state = self.carry_tree()
        if reset_loop:
            state = _with_outer(sandbox.loop.reset(t, x[:2], x[2:]), _outer(state))
        self.config = config
        self._use(sandbox, (t, x, state))

    def _use(self, sandbox: Sandbox, carry) -> None:
        self.sandbox = sandbox
        self.program = program_for(sandbox, carry)
        self.params = self.program.params(sandbox)
        self.carry = self.program.ravel(carry)
        self.last = None

    def carry_tree(self):
        """``(t, x, loop state)``: plant time (s), plant state ``[q, qdot]`` and the loop state, as pytrees."""
        return self.program.unravel_carry(jnp.asarray(self.carry))

    @property
    def t(self) -> float:
        """Plant time, s."""
        return float(self.carry[0])

    @property
    def needs_compile(self) -> bool:
        """Whether the next frame compiles this session's program (1-4 s)."""
        return self.program.compiled is None

    def reset(self) -> None:
        """The arm back at ``q0`` at rest, at time 0; loop state and clock restarted; settings kept."""
        q0 = np.asarray(self.config.q0, dtype=float)
        sandbox = self.config.build()
        state = sandbox.loop.reset(0.0, q0, np.zeros(2))
        self._use(sandbox, (jnp.asarray(0.0), jnp.asarray(np.concatenate([q0, np.zeros(2)])), state))
        self.cursor = self._fk(q0)
        self.grab = False
        self._debt = 0.0
        self._wall = self.clock()
        self.ticks = 0
        self.dropped = 0
        self.tick_us = 0.0
        if self.recording is not None:
            self.recording = []

    # running ----------------------------------------------------------------------

    def _inputs(self, n: int) -> np.ndarray:
        return np.array([self.cursor[0], self.cursor[1], 1.0 if self.grab else 0.0, float(n)])

    def frame(self, now: float | None = None) -> dict[str, Any]:
        """Run the ticks due since the last frame; the state to stream (SI units; times in ms or us as named)."""
        now = self.clock() if now is None else now
        elapsed, self._wall = max(now - self._wall, 0.0), now
        n = dropped = 0
        if not self.paused:
            self._debt += elapsed * self.speed
            due = int(self._debt / self.config.dt + 1e-9)
            n = min(due, MAX_CATCH_UP)
            dropped = due - n
            self._debt -= due * self.config.dt
        if self.needs_compile:
            self.program.compile()  # not counted in the tick time
        if n:
            started = time.perf_counter()
            self.carry, rows = self.program(self.params, self.carry, self._inputs(n))
            self.tick_us = 1e6 * (time.perf_counter() - started) / n
            self.last = rows[n - 1]
            self.ticks += n
            if self.recording is not None:
                self._record(rows[:n])
        elif self.last is None:
            self.last = self._snapshot()
        self.dropped += dropped
        self._history.append((now, n, dropped))
        while self._history and self._history[0][0] < now - 1.0:
            self._history.pop(0)
        return self.message()

    def _snapshot(self) -> np.ndarray:
        # The sample at the current state without advancing: one tick run on a copy, its row kept.
        _, rows = self.program(self.params, self.carry, self._inputs(1))
        return rows[0]

    def message(self) -> dict[str, Any]:
        """The streamed state: the last tick's signals, the clock and how well the machine keeps up."""
        row = self.last
        col = COLUMNS

        def get(name):
            return _finite(row[col[name]])

        fault = int(row[col["fault"]][0])
        recent_dropped = sum(d for _, _, d in self._history)
        return {
            "type": "state", "t": float(row[0]), "q": get("q"), "x": get("x"), "x_r": get("x_r"), "x_d": get("x_d"),
            "e": _finite(row[col["q"]] - row[col["q_r"]]), "U": get("U"), "tau": get("tau"), "F_h": get("F_h"),
            "beta": get("beta")[0], "W_hat_norm": get("W_hat_norm")[0],
            "fault": fault, "fault_reason": RealtimeLoop.fault_reason(fault) if fault else "",
            "fault_hint": FAULT_HINTS.get(fault, "") if fault else "",
            "cursor": self.cursor.tolist(), "grab": self.grab, "paused": self.paused, "speed": self.speed,
            "ticks": self.ticks, "tick_us": round(self.tick_us, 2),
            "dropped_ms": round(1e3 * recent_dropped * self.config.dt, 1), "behind": recent_dropped > 0,
            "recording": None if self.recording is None else round(len(self.recording) * self.config.dt, 3),
        }

    # recording --------------------------------------------------------------------

    def start_recording(self) -> None:
        self.recording = []
        self.record_info = {"controller": self.config.controller, "started_at_t": self.t}

    def _record(self, rows: np.ndarray) -> None:
        room = int(MAX_RECORD_S / self.config.dt) - len(self.recording)
        self.recording.extend(rows[: max(room, 0)])

    @property
    def recording_full(self) -> bool:
        return self.recording is not None and len(self.recording) >= int(MAX_RECORD_S / self.config.dt)

    def stop_recording(self) -> SimulationResult | None:
        """The recording as a :class:`SimulationResult` (None if nothing was recorded); recording stops."""
        rows, self.recording = self.recording, None
        if not rows:
            return None
        data = np.asarray(rows)
        arrays = {name: data[:, COLUMNS[name]] for name in CHANNELS}
        for name in ("W_hat_norm", "beta"):
            arrays[name] = arrays[name][:, 0]
        faults = data[:, COLUMNS["fault"]][:, 0]
        status, message = "completed", f"sandbox session, {data.shape[0]} ticks of {self.config.dt:g} s"
        if np.any(faults != 0):
            first = int(np.argmax(faults != 0))
            status = "singular_reference" if int(faults[first]) == Fault.REFERENCE_MARGIN else "diverged"
            message = f"the loop faulted at t = {data[first, 0]:g} s: {Fault(int(faults[first])).reason}"
        info = {
            **self.record_info, "robot": type(self.config.robot).__name__, "dt": self.config.dt,
            "t_final": float(data[-1, 0]), "source": "phrikit sandbox", "experiment": Path(self.config.source).name,
            "spring_stiffness": self.config.stiffness, "max_force": self.config.max_force,
            "digital": bool(self.config.digital and self.config.digital.get("enabled")),
        }
        return SimulationResult(t=data[:, 0], **arrays, status=status, message=message, info=info)
