"""One sandbox session: an arm of an experiment file, pushed by a mouse spring, in real time.

A :class:`Session` owns one isolated simulation. A tick is one period of the
digital loop the simulator runs (:meth:`phrikit.digital.core.DigitalSystem.period`:
the plant by :func:`phrikit.simulation.system.plant_rate` and the one RK4 of
:mod:`phrikit.simulation.integrate`, one sub-step per period ``dt`` = 1 ms),
with the mouse spring as its simulated operator and, as the controller side,
a :class:`~phrikit.simulation.RealtimeLoop` at 1 kHz (the
:class:`~phrikit.digital.Firmware` plus its fault guard): what the page feels
is the sampled loop a real arm would run. With the page's digital loop off,
the loop is the ideal sampled one (``DigitalLoop(period=dt)``).

The person's force is a virtual spring from the cursor to the end-effector,
``F_h = k_spring P (x_cursor - x)`` (N; ``k_spring`` in N/m, default
:data:`SPRING_STIFFNESS`), its length clipped to ``max_force`` (default
:data:`MAX_FORCE`), while the end-effector is grabbed, and zero otherwise.
``P`` keeps the axes the cursor sets (the plane of the view the mouse drags
in: x-y or x-z) and holds the other at the end-effector's, so a drag in one
view pushes in that view's plane only. The spring is the operator of the
digital loop (:class:`MouseSpring`), evaluated on the plant's state at every
RK4 stage; the cursor and the grab are the frame's inputs of the compiled
program.

Faults: once the loop faults (:class:`~phrikit.simulation.realtime.Fault`,
latched until :meth:`Session.reset`), the arm's brakes engage, as a real
arm's do on a safe-torque-off: from the faulted tick on the plant holds ``q``
with ``qdot = 0`` (its state frozen), whatever the torque sent and the
person's force. Without brakes the safe torque of zero leaves a frictionless
plant free to be spun by the spring and the disturbance. Each tick records
both the law's output ``U`` and the torque ``tau`` actually sent (the safe
torque while faulted).

Time: :meth:`Session.frame` runs the ticks that elapsed in wall time since
the last frame (times the speed) in one compiled call of :func:`advance`.
At most :data:`MAX_CATCH_UP` ticks run in one frame; ticks beyond that are
dropped, counted and reported (``dropped_ms``, ``behind``) instead of letting
simulated time fall silently behind the wall clock.

One program is compiled per loop structure (arm, controller type, digital
parts, which shapers and which of their limits are on), shared by every
session of the process: gains, admittance, limits, thresholds, spring and
disturbance are arrays of the pytree, so changing them recompiles nothing.
"""

from __future__ import annotations

import dataclasses
import inspect
import time
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.flatten_util import ravel_pytree

from phrikit.controllers import CONTROLLERS
from phrikit.controllers.base import Controller
from phrikit.digital.core import DigitalState, DigitalSystem
from phrikit.digital.firmware import FirmwareOutput
from phrikit.digital.loop import DigitalLoop
from phrikit.errors import ParameterError
from phrikit.interaction.admittance import CartesianAdmittance
from phrikit.interaction.diffik import DifferentialIK
from phrikit.interaction.forces import Interaction
from phrikit.interaction.modes import CooperationModes
from phrikit.interaction.operators import Operator
from phrikit.interaction.passivity import EnergyTank, PassivityObserver
from phrikit.interaction.variable import VariableAdmittance
from phrikit.robots.base import Robot, torque_limits
from phrikit.robots.two_link import TwoLinkArm
from phrikit.safety.layer import SafetyLayer
from phrikit.simulation import programs
from phrikit.simulation.programs import FlatProgram
from phrikit.simulation.realtime import Fault, FirmwareLoopState, RealtimeLoop
from phrikit.simulation.result import CHANNELS, SimulationResult
from phrikit.simulation.system import ClosedLoop, interaction_torque
from phrikit.trajectories.signals import Signal, Sinusoid

__all__ = [
    "FAULT_HINTS", "LAYER_SIGNALS", "MAX_CATCH_UP", "MAX_FORCE", "MAX_RECORD_S", "SHAPERS", "SPRING_STIFFNESS",
    "MouseSpring", "SandboxConfig", "SandboxSystem", "Session", "advance", "default_gains",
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
    Fault.QDOT_ABOVE_LIMIT: "The arm was driven faster than its joints move. " + _GROWS,
    Fault.Q_OUTSIDE_LIMITS: "The arm was pushed to the end of a joint's range: push less far, or add the safety "
                            "layer's joint limits",
}
#: The modes' names by their recorded code (phrikit.interaction.modes), streamed as ``mode``.
MODE_NAMES = ("manual", "assistive", "autonomous")
#: The passivity layers' recorded signals (phrikit.interaction.passivity, .variable; docs/passivity.md), one
#: number each, streamed under ``layers`` and kept by a recording as its ``outer`` signals; NaN while off.
LAYER_SIGNALS = ("tank_level", "tank_filled", "tank_drained", "tank_gain", "tank_damping", "observer_energy",
                 "observer_port_energy", "observer_damping", "damping_ratio", "intent")


def columns(n: int, m: int) -> dict[str, slice]:
    """Columns of one recorded tick for ``n`` joints and ``m`` task axes: t, the channels of
    :class:`SimulationResult` in order, then margin, fault, mode (-1 without cooperation modes) and the
    :data:`LAYER_SIGNALS` (NaN where the layer is off)."""
    widths = {"q": n, "qdot": n, "q_r": n, "qdot_r": n, "qddot_r": n, "q_d": n, "x": m, "x_r": m, "x_d": m,
              "U": n, "tau": n, "F_h": m, "W_hat_norm": 1, "beta": 1}
    assert tuple(widths) == tuple(CHANNELS)
    out, i = {"t": slice(0, 1)}, 1
    for name, w in (*widths.items(), ("margin", 1), ("fault", 1), ("mode", 1), *((k, 1) for k in LAYER_SIGNALS)):
        out[name] = slice(i, i + w)
        i += w
    return out


def row_width(cols: dict[str, slice]) -> int:
    """The width of one recorded tick of :func:`columns`."""
    return max(c.stop for c in cols.values())


#: The columns for the two-link arm (two joints, two task axes).
COLUMNS = columns(2, 2)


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


class MouseSpring(Operator):
    """The mouse as an operator without state: ``F_h = k P (x_cursor - x)``, its length clipped to ``max_force``.

    ``cursor`` (m) and ``axes`` (1.0 on the task axes the cursor sets, 0.0 on
    those held at the end-effector's: ``P = diag(axes)``), ``grab`` (1.0 while
    the end-effector is grabbed, else the force is 0), ``stiffness`` (N/m) and
    ``max_force`` (N) are arrays: a frame changes them without recompiling.
    """

    cursor: jax.Array
    axes: jax.Array
    grab: jax.Array
    stiffness: jax.Array
    max_force: jax.Array

    @property
    def dim(self) -> int:
        return self.cursor.shape[0]

    def init(self, t0, x, xdot):
        return ()

    def force(self, t, state, x, xdot):
        pull = self.stiffness * self.axes * (self.cursor - x)
        size = jnp.sqrt(jnp.sum(pull**2))
        scale = jnp.where(size > self.max_force, self.max_force / jnp.maximum(size, 1e-300), 1.0)
        return jnp.where(self.grab > 0.5, scale * pull, 0.0)

    def derivative(self, t, state, x, xdot, F_h):
        return ()


class GuardState(NamedTuple):
    """The controller side's state in the digital loop: the :class:`RealtimeLoop`'s, with the firmware's clock."""

    loop: FirmwareLoopState

    @property
    def t0(self):
        return self.loop.firmware.t0

    @property
    def k(self):
        return self.loop.firmware.k


class GuardedFirmware(eqx.Module):
    """:class:`RealtimeLoop` (the firmware plus its fault guard) with :class:`~phrikit.digital.Firmware`'s
    ``init``/``step``, as the digital loop's controller side."""

    loop: RealtimeLoop

    def init(self, t0, q, qdot, F) -> GuardState:
        return GuardState(self.loop.reset(t0, q, qdot, F))

    def step(self, state: GuardState, q, qdot, F):
        tick, (ref, U, info) = self.loop.recorded_step(state.loop, q, qdot, F)
        # The sandbox records no DigitalSignals: request and excess are left as the torque sent and 0.
        out = FirmwareOutput(U, tick.tau, jnp.zeros_like(tick.tau), ref, info, tick.margin, qdot, F)
        return tick.tau, GuardState(tick.state), out


class SandboxSystem(DigitalSystem):
    """The digital loop whose controller side is the guarded :class:`RealtimeLoop` ``guard`` (same arm,
    controller and reference as ``closed``), whose operator is a :class:`MouseSpring`."""

    guard: RealtimeLoop

    @property
    def firmware(self) -> GuardedFirmware:
        return GuardedFirmware(self.guard)

    @property
    def spring(self) -> MouseSpring:
        return self.closed.interaction.operator

    @property
    def robot(self) -> Robot:
        return self.closed.robot


class HostPlantSandbox(SandboxSystem):
    """The sandbox's loop on a host plant (the file's ``plant: {type: mujoco}``): a tick runs the controller
    side only, and the session steps MuJoCo's C library over the period (:meth:`Session.frame`)."""

    def plant_step(self, tau_true, x, tau, h, n_sub):
        return x


def points(robot: Robot, q):
    """The arm to draw, ``(k, 3)`` m: the base, each link's origin, the end-effector (z = 0 for a planar arm)."""
    if isinstance(robot, TwoLinkArm):
        elbow = robot.l1 * jnp.stack([jnp.cos(q[0]), jnp.sin(q[0])])
        return jnp.pad(jnp.stack([jnp.zeros(2), elbow, robot.forward_kinematics(q)]), ((0, 0), (0, 1)))
    return robot.frame_positions(q)


def advance(sb: SandboxSystem, S: DigitalState, n):
    """``n`` ticks (``n <= MAX_CATCH_UP``) of the loop from its state ``S``: ``(S, rows, points)``.

    ``rows`` is ``(MAX_CATCH_UP, row width)``, its first ``n`` rows the ticks
    run (:func:`columns`; the sample of each tick at its start, as
    :func:`phrikit.simulate` records; ``U`` the law's output, ``tau`` the
    torque sent); ``points`` the arm's :func:`points` at the last tick's
    sample. From a faulted tick on, the plant is braked: it keeps its ``q``
    and its ``qdot`` is 0.
    """
    robot = sb.robot
    nj = robot.n_joints
    flat, unravel = ravel_pytree(S)
    key = jax.random.key(0)  # the sandbox's loop has no random effect: the key is never drawn from

    def tick(i, carry):
        x, rows = carry
        S = unravel(x)
        nxt, (sample, _), margin = sb.period(key, S, 1)
        fault = nxt.firmware.loop.fault
        # Faulted: the brakes hold the arm where it is (see the module docstring).
        braked = S.x.at[nj : 2 * nj].set(0.0)
        nxt = nxt._replace(x=jnp.where(fault != Fault.OK, braked, nxt.x))
        signals = {} if sample.outer is None else sample.outer.split(sample.outer.flat)
        mode = signals.get("mode", jnp.asarray(-1.0))
        layers = [jnp.reshape(signals.get(k, jnp.asarray(jnp.nan)), (1,)).astype(jnp.float64) for k in LAYER_SIGNALS]
        row = jnp.concatenate([
            (S.firmware.t0 + S.firmware.k * sb.loop.period)[None], sample.q, sample.qdot, sample.q_r,
            sample.qdot_r, sample.qddot_r, sample.q_d, robot.forward_kinematics(sample.q), sample.x_r, sample.x_d,
            sample.U, sample.tau, sample.F_h, sample.W_hat_norm[None], sample.beta[None], margin[None],
            fault[None].astype(jnp.float64), jnp.reshape(mode, (1,)), *layers,
        ])
        return ravel_pytree(nxt)[0], rows.at[i].set(row)

    width = row_width(columns(nj, robot.task_dim))
    n = jnp.minimum(n, MAX_CATCH_UP)
    x, rows = lax.fori_loop(0, n, tick, (flat, jnp.zeros((MAX_CATCH_UP, width))))
    last = lax.dynamic_index_in_dim(rows, jnp.maximum(n - 1, 0), keepdims=False)
    return unravel(x), rows, points(robot, last[1 : 1 + nj])


def _with_inputs(sb: SandboxSystem, inputs) -> SandboxSystem:
    """``sb`` with the frame's packed ``inputs = [cursor (m), axes (m), grab, n]`` written into the spring."""
    m = sb.robot.task_dim
    return eqx.tree_at(lambda s: (s.spring.cursor, s.spring.axes, s.spring.grab), sb,
                       (inputs[:m], inputs[m : 2 * m], inputs[2 * m]))


def _frame(sb: SandboxSystem, carry: DigitalState, inputs):
    """One frame of :func:`advance` (the compiled program's body)."""
    return advance(_with_inputs(sb, inputs), carry, inputs[2 * sb.robot.task_dim + 1].astype(jnp.int32))


def _host_tick(sb: HostPlantSandbox, carry: DigitalState, inputs):
    """One tick of the controller side beside a host plant: ``(S, row, points, force)``.

    ``force`` (N m) is what the host plant applies to the arm's joints over
    the coming period, held: the torque the plant receives less the joint
    disturbance ``f_d``, less ``tau_f = -J^T F_h`` of the mouse spring, both
    at the tick's time and state (plant (3), docs/model.md section 2). The
    spring is held over the period (the JAX plant evaluates it at each RK4
    stage instead): a 1 kHz haptic loop's zero-order hold.
    """
    sb = _with_inputs(sb, inputs)
    S, rows, pts = advance(sb, carry, 1)
    n = sb.robot.n_joints
    t = carry.firmware.t0 + carry.firmware.k * sb.loop.period
    F_h = sb.true_force(t, carry.x)[0]
    f_d = sb.closed.interaction.joint_disturbance(t, n)
    return S, rows[0], pts, S.held - interaction_torque(sb.robot, carry.x[:n], F_h) - f_d


def program_for(sb: SandboxSystem, carry: DigitalState) -> FlatProgram:
    """The frame program for the structure of ``(sb, carry)``, from phrikit's one program cache.

    ``program(p, c, inputs)`` takes the system's arrays raveled into one
    vector ``p`` (gains, admittance, limits, spring, disturbance), the loop
    state raveled ``c`` and the frame's inputs, and returns one vector: the
    next ``c``, then the :data:`MAX_CATCH_UP` rows, then the arm's points. A
    pytree call through ``eqx.filter_jit`` costs about 0.2 ms of flattening
    and dispatch per frame; this call a few tens of microseconds. Compiled on
    the first call (a few seconds; about half a minute for a 7-joint arm),
    then shared by every session with the same structure. On a host plant
    (:class:`HostPlantSandbox`) the program is :func:`_host_tick`, one tick
    a call, returning the next ``c``, the tick's row, the points and the
    joint force for MuJoCo.
    """
    inputs = np.zeros(2 * sb.robot.task_dim + 2)
    if isinstance(sb, HostPlantSandbox):  # one tick a call: the host plant moves the arm between two
        return programs.program("sandbox.host_tick", _host_tick, (sb, carry, inputs))
    return programs.program("sandbox.frame", _frame, (sb, carry, inputs))


# --- configuration -----------------------------------------------------------------

#: The shapers the page has controls for, by message type (also the file's key under ``reference`` and the
#: :class:`SandboxConfig` field), in the chain's order as the experiment files build it
#: (:func:`phrikit.experiments.runner.build_shapers`): modes, the variable admittance, the energy tank (which
#: meters the injection of both), the passivity observer, the safety layer (never faded by the tank).
SHAPERS: dict[str, type] = {"modes": CooperationModes, "variable_admittance": VariableAdmittance,
                            "tank": EnergyTank, "observer": PassivityObserver, "safety": SafetyLayer}


def shaper_defaults(cls: type) -> dict[str, Any]:
    """The ``__init__`` defaults of a shaper's ``PARAMETERS`` (what the page starts from when a file has none)."""
    taken = inspect.signature(cls.__init__).parameters
    return {p.name: _plain(taken[p.name].default) for p in cls.PARAMETERS}


def shaper_title(cls: type) -> str:
    """The first line of a shaper's docstring, the page's heading of its controls."""
    return (inspect.getdoc(cls) or cls.__name__).splitlines()[0].rstrip(".").replace("``", "")


@dataclasses.dataclass
class SandboxConfig:
    """A session's settings; every value in SI units. Built from an experiment file by :meth:`from_experiment`."""

    robot: Robot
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
    #: The file's differential IK (``reference.ik``; None for the two-link arm's closed form).
    ik: DifferentialIK | None = None
    #: The parameters of each shaper of :data:`SHAPERS` (the file's ``reference.modes``, ``.variable_admittance``,
    #: ``.tank``, ``.observer``, ``.safety``; None: off), set live by the page's message of that name.
    modes: dict[str, Any] | None = None
    variable_admittance: dict[str, Any] | None = None
    tank: dict[str, Any] | None = None
    observer: dict[str, Any] | None = None
    safety: dict[str, Any] | None = None
    #: The file's emergency stop (``reference.emergency_stop``), run as the file states it: no controls.
    emergency_stop: Any = None
    #: ``x_d`` at 0.5 s steps over the file's run, m (drawn dashed by the page).
    path_points: list = dataclasses.field(default_factory=list)
    #: Per controller, the nested sections of the file's first controller of that type (ARINNSE's ``rbf``),
    #: passed to its ``for_robot`` as they are: the page has no controls for them.
    sections: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    #: The file's ``plant: {type: mujoco}`` (a :class:`~phrikit.simulation.MujocoPlant`: MuJoCo moves the arm,
    #: with the file's contact planes), None for the JAX plant.
    plant: Any = None

    @classmethod
    def from_experiment(cls, name_or_file: str | Path = "paper_hri") -> SandboxConfig:
        """The arm, path, admittance, shapers, disturbance and gains of an experiment file (default ``paper_hri``).

        Any arm a file names (``two_link``, a shipped MJCF arm, a model
        file); its reference must be ``cartesian_admittance`` (the mouse
        pushes the end-effector), else a :class:`~phrikit.errors.ParameterError`
        names the key. A registered controller the file does not list gets
        its class's defaults (:meth:`~phrikit.controllers.Controller.defaults`;
        docs/model.md section 8).
        """
        from phrikit.experiments import load_experiment, resolve_experiment
        from phrikit.experiments import schema as s
        from phrikit.experiments.runner import build_robot, build_signal

        path = resolve_experiment(name_or_file)
        config = load_experiment(path)
        if not isinstance(config.reference, s.CartesianAdmittanceConfig):
            raise ParameterError("reference.type", config.reference.type,
                                 "cartesian_admittance (the sandbox pushes the end-effector)")
        robot = build_robot(config.robot)
        n = robot.n_joints
        signal = build_signal(config.reference.path)
        t_end = float(config.simulation.t_final)
        gains = default_gains(n)
        sections: dict[str, dict[str, Any]] = {}
        for c in config.controllers:  # the first controller of each type gives that type's gains and sections
            if c.type in gains and c.type not in sections:
                values = c.parameters()
                gains[c.type] = {k: _plain(values[k]) for k in gains[c.type]}
                sections[c.type] = {k: v for k, v in values.items() if k not in gains[c.type]}
        amplitude, omega = np.zeros(n), 1.0
        d = config.interaction.disturbance
        if isinstance(d, s.SinusoidConfig) and len(set(d.omega)) == 1:
            amplitude, omega = np.array(d.amplitude, dtype=float), float(d.omega[0])
        digital = None
        impl = config.implementation
        if impl is not None and impl.mode == "digital":
            # The file's values where the page's loop has the same part (off until the page turns it on).
            digital = dict(default_digital(robot), enabled=False)
            if impl.velocity is not None and impl.velocity.filter == "lowpass":
                digital["velocity_cutoff"] = float(impl.velocity.cutoff)
            if impl.force_filter is not None and impl.force_filter.kind == "exponential":
                digital["force_coefficient"] = float(impl.force_filter.coefficient)
            a = impl.actuator
            if a is not None and a.torque_limit is not None and a.rate_limit is not None and a.cutoff is not None:
                digital.update(torque_limit=[float(x) for x in a.torque_limit], rate_limit=float(a.rate_limit),
                               actuator_cutoff=float(a.cutoff))
        ref = config.reference
        estop = None
        if ref.emergency_stop is not None:
            from phrikit.safety.estop import EmergencyStop

            estop = EmergencyStop(**ref.emergency_stop.model_dump())
        return cls(
            robot=robot, path=HeldAfter(signal, jnp.asarray(t_end)), q0=np.array(config.initial_state.q0, dtype=float),
            Md=np.array(ref.Md, float), Cd=np.array(ref.Cd, float), Gd=np.array(ref.Gd, float),
            desired_force=np.array(ref.F_d, float), gains=gains, sections=sections,
            controller=next((c.type for c in config.controllers if c.type in CONTROLLERS), "ARINNSE"),
            amplitude=amplitude, omega=omega, digital=digital, dt=float(config.simulation.dt), source=str(path),
            ik=None if ref.ik is None else DifferentialIK(**ref.ik.model_dump()),
            **{name: None if (part := getattr(ref, name)) is None else
               {k: _plain(x) for k, x in part.model_dump().items()} for name in SHAPERS},
            emergency_stop=estop, plant=None if config.plant is None else config.plant.build(),
            path_points=np.asarray(jax.vmap(signal.value)(jnp.linspace(0.0, t_end, 61))).tolist(),
        )

    @property
    def shapers(self) -> tuple:
        """The reference's shaper chain, as the experiment files order it (:data:`SHAPERS`), then the emergency stop."""
        chain = [cls(**getattr(self, name)) for name, cls in SHAPERS.items() if getattr(self, name) is not None]
        return tuple(chain) + (() if self.emergency_stop is None else (self.emergency_stop,))

    def controller_object(self) -> Controller:
        """The selected controller with its gains and sections, built by its class's ``for_robot``."""
        cls = CONTROLLERS[self.controller]
        return cls.for_robot(self.robot, **self.gains[self.controller], **self.sections.get(self.controller, {}))

    def digital_loop(self) -> DigitalLoop:
        """The :class:`~phrikit.digital.DigitalLoop` of the ``digital`` settings (the ideal loop when off)."""
        d = self.digital
        if not d or not d.get("enabled"):
            return DigitalLoop(period=self.dt)
        from phrikit.digital import Actuator, AntiWindup, ForceFilter, VelocityEstimator

        has_integral = getattr(type(self.controller_object()), "windup_integral", None) is not None
        return DigitalLoop(
            period=self.dt,
            velocity=VelocityEstimator("lowpass", d["velocity_cutoff"]),
            force_filter=ForceFilter("exponential", d["force_coefficient"]),
            actuator=Actuator(torque_limit=d["torque_limit"], rate_limit=d["rate_limit"], cutoff=d["actuator_cutoff"]),
            anti_windup=AntiWindup("clamping") if has_integral else None,
        )

    def build(self) -> SandboxSystem:
        """The loop of these settings (raises :class:`~phrikit.errors.ParameterError` for a refused value)."""
        reference = CartesianAdmittance(self.path, self.Md, self.Cd, self.Gd, desired_force=self.desired_force,
                                        ik=self.ik, shapers=self.shapers)
        controller, digital = self.controller_object(), self.digital_loop()
        guard = RealtimeLoop(self.robot, controller, reference, digital=digital)
        m = self.robot.task_dim
        spring = MouseSpring(jnp.zeros(m), jnp.ones(m), jnp.asarray(0.0), jnp.asarray(float(self.stiffness)),
                             jnp.asarray(float(self.max_force)))
        disturbance = Sinusoid(self.amplitude, self.omega, dim=self.robot.n_joints)
        closed = ClosedLoop(self.robot, controller, reference, Interaction(disturbance=disturbance, operator=spring))
        return (SandboxSystem if self.plant is None else HostPlantSandbox)(closed, digital, guard)

    def view(self) -> dict[str, Any]:
        """Where the page's views look: the centre (m, 3-D) and the side of the square drawn (m)."""
        pts = np.asarray(points(self.robot, jnp.asarray(self.q0)))
        reach = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        centre = (pts[0] + pts[-1]) / 2
        return {"center": centre.tolist(), "span": 2.2 * reach}

    def describe(self) -> dict[str, Any]:
        """The settings as JSON data for the page."""
        r = self.robot
        n, m = r.n_joints, r.task_dim
        return {
            "controller": self.controller, "controllers": list(CONTROLLERS),
            "gains": {k: dict(g) for k, g in self.gains.items()},
            "gain_units": {k: {p.name: p.unit for p in CONTROLLERS[k].PARAMETERS} for k in self.gains},
            "admittance": {"Md": self.Md.tolist(), "Cd": self.Cd.tolist(), "Gd": self.Gd.tolist()},
            "disturbance": {"amplitude": self.amplitude.tolist(), "omega": self.omega},
            "spring": {"stiffness": self.stiffness, "max_force": self.max_force},
            "digital": default_digital(r) if self.digital is None else dict(self.digital),
            "shapers": {
                name: {"enabled": getattr(self, name) is not None, "title": shaper_title(cls),
                       "component": f"{cls.__module__}.{cls.__name__}",
                       "values": dict(getattr(self, name) or shaper_defaults(cls)),
                       "units": {p.name: p.unit for p in cls.PARAMETERS},
                       "allowed": {p.name: p.what_is_allowed for p in cls.PARAMETERS}}
                for name, cls in SHAPERS.items()
            },
            "box": _box(self.safety), "modes": list(MODE_NAMES),
            "dt": self.dt, "arm": {"type": type(r).__name__, "n_joints": n, "task_dim": m,
                                   "views": ["xy"] if m == 2 else ["xy", "xz"], **self.view()},
            "max_catch_up": MAX_CATCH_UP, "max_record_s": MAX_RECORD_S, "source": Path(self.source).name,
            "path": self.path_points,
        }


def _box(safety: dict[str, Any] | None):
    """The safety layer's workspace box ``{"lower", "upper"}`` (m; None where a side is open), or None when off."""
    if safety is None or (safety.get("box_lower") is None and safety.get("box_upper") is None):
        return None
    return {"lower": safety.get("box_lower"), "upper": safety.get("box_upper")}


def default_gains(n_joints: int = 2) -> dict[str, dict[str, Any]]:
    """Gains of the controllers a file does not list: each registered class's ``__init__`` defaults
    (:meth:`~phrikit.controllers.Controller.defaults`, for ``n_joints``; docs/model.md section 8)."""
    return {name: cls.defaults(n_joints) for name, cls in CONTROLLERS.items()}


def default_digital(robot: Robot) -> dict[str, Any]:
    """The digital-loop options of the page (phrikit.digital classes; the page switches the loop on and off):
    the actuator's torque limits are the arm's (N m); for an arm that states none, 60 and 16 N m on two joints
    (the paper's arm), else 100 N m a joint."""
    limit = torque_limits(robot)
    if limit is None or not np.all(np.isfinite(limit)):
        limit = [60.0, 16.0] if robot.n_joints == 2 else [100.0] * robot.n_joints
    limit = [float(x) for x in limit]
    return {"enabled": False, "velocity_cutoff": 100.0, "force_coefficient": 0.05, "torque_limit": limit,
            "rate_limit": 1000.0, "actuator_cutoff": 100.0}


def _finite(values: np.ndarray) -> list[float | None]:
    """``values`` as a JSON list, NaN and inf as None (JSON has no NaN: a page's JSON.parse refuses it)."""
    return [float(v) if np.isfinite(v) else None for v in values]


def _plain(value):
    if value is None or isinstance(value, bool | str):
        return value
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
        self.config = _copy(config)
        self.clock = clock
        self.paused = False
        self.speed = 1.0
        self.cursor = np.array(self._fk(self.config.q0))
        self.axes = np.ones(self.config.robot.task_dim)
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

    def configure(self, config: SandboxConfig) -> None:
        """Use ``config`` from now on; build it first, so a refused value changes nothing.

        Where the controller's or the outer loop's state keeps its structure
        (the same controller type, the same shapers and digital parts) it
        carries on under the new values; a part whose structure changed
        restarts from the arm's current state. The admittance's ``x_r`` is
        kept wherever the outer loop's state keeps its structure, so it stays
        where the person left it.
        """
        sandbox = config.build()  # raises ParameterError before anything is changed
        S = self.carry_tree()
        if _same(sandbox, self.sandbox):
            self.config = config  # same structure: every state carries on under the new values
            self._use(sandbox, S)
            return
        n = config.robot.n_joints
        fresh = sandbox.init(None, S.firmware.t0 + S.firmware.k * sandbox.loop.period, S.x[:n], S.x[n : 2 * n])
        old_fw, new_fw = S.firmware.loop.firmware, fresh.firmware.loop.firmware
        if _same(S.firmware, fresh.firmware):
            state = S
        else:
            kept = tuple(o if _same(o, f) else f for o, f in zip(old_fw.loop, new_fw.loop, strict=True))
            loop = fresh.firmware.loop
            state = fresh._replace(firmware=GuardState(loop._replace(firmware=new_fw._replace(loop=kept))))
        self.config = config
        self._use(sandbox, state)

    def _use(self, sandbox: SandboxSystem, carry: DigitalState) -> None:
        self.sandbox = sandbox
        self.program = program_for(sandbox, carry)
        self.params = FlatProgram.vector(sandbox)
        self.carry = FlatProgram.vector(carry)
        self.columns = columns(sandbox.robot.n_joints, sandbox.robot.task_dim)
        self.last = None
        self.points = None

    def carry_tree(self) -> DigitalState:
        """The loop's :class:`~phrikit.digital.core.DigitalState` (plant state ``x = [q, qdot]``, controller side)."""
        return self.program.unravel(1, self.carry)

    @property
    def t(self) -> float:
        """Plant time, s (the time of the next tick)."""
        fw = self.carry_tree().firmware
        return float(fw.t0 + fw.k * self.config.dt)

    @property
    def needs_compile(self) -> bool:
        """Whether the next frame compiles this session's program (seconds)."""
        return self.program.compiled is None

    def reset(self) -> None:
        """The arm back at ``q0`` at rest, at time 0; loop state and clock restarted; settings kept."""
        q0 = np.asarray(self.config.q0, dtype=float)
        sandbox = self.config.build()
        self._use(sandbox, sandbox.init(None, 0.0, jnp.asarray(q0), jnp.zeros_like(jnp.asarray(q0))))
        #: MuJoCo's model and data of a host plant (a fresh one: free bodies back where the file has them).
        self.world = None if self.config.plant is None else self.config.plant.build(self.config.robot, self.config.dt)
        if self.world is not None:
            self.world.set_arm(q0, np.zeros_like(q0))
        self.cursor = self._fk(q0)
        self.grab = False
        self._debt = 0.0
        self._wall = self.clock()
        self.ticks = 0
        self.dropped = 0
        self.tick_us = 0.0
        if self.recording is not None:
            self.recording = []

    def point(self, position: dict[str, float]) -> None:
        """Put the cursor at ``position`` (m, by task axis name: ``x``, ``y``, ``z``); the axes not given are
        held at the end-effector's. A ``z`` on a planar arm raises :class:`~phrikit.errors.ParameterError`."""
        m = self.config.robot.task_dim
        names = "xyz"[:m]
        for axis, value in position.items():
            if axis not in names:
                raise ParameterError(f"pointer.{axis}", value, f"absent: the {type(self.config.robot).__name__} "
                                     f"moves in the {'-'.join(names)} plane")
        self.cursor = np.array([position.get(a, c) for a, c in zip(names, self.cursor, strict=True)])
        self.axes = np.array([1.0 if a in position else 0.0 for a in names])

    # running ----------------------------------------------------------------------

    def _inputs(self, n: int) -> np.ndarray:
        return np.concatenate([self.cursor, self.axes, [1.0 if self.grab else 0.0, float(n)]])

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
            self.carry, rows, self.points = self._run(n)
            self.tick_us = 1e6 * (time.perf_counter() - started) / n
            self.last = rows[n - 1]
            self.ticks += n
            if self.recording is not None:
                self._record(rows[:n])
        elif self.last is None:
            self.last, self.points = self._snapshot()
        self.dropped += dropped
        self._history.append((now, n, dropped))
        while self._history and self._history[0][0] < now - 1.0:
            self._history.pop(0)
        return self.message()

    def _snapshot(self):
        # The sample at the current state without advancing: one tick run on a copy, its row kept.
        _, rows, pts = self._run(1, move=False)
        return rows[0], pts

    def _run(self, n: int, *, move: bool = True):
        """``n`` ticks: the next carry, the tick rows, the arm's points (``move=False``: the host plant stays)."""
        nc, width = self.carry.size, row_width(self.columns)
        if self.world is None:  # one call of the compiled frame (views of one vector)
            out = self.program(self.params, self.carry, self._inputs(n))
            end = nc + MAX_CATCH_UP * width
            return out[:nc], out[nc:end].reshape(MAX_CATCH_UP, width), out[end:].reshape(-1, 3)
        import mujoco

        nj, fault = self.config.robot.n_joints, self.columns["fault"].start
        rows, carry, inputs = np.zeros((MAX_CATCH_UP, width)), self.carry, self._inputs(1)
        for i in range(n):
            out = self.program(self.params, carry, inputs)
            carry, rows[i], pts, force = out[:nc].copy(), out[nc : nc + width], out[nc + width : -nj], out[-nj:]
            if not move:
                break
            if rows[i, fault]:  # the brakes (see the module docstring): the arm held where it is, at rest
                self.world.set_arm(carry[:nj], np.zeros(nj))
            else:
                self.world.apply(force)
                mujoco.mj_step(self.world.m, self.world.d)
            carry[:nj], carry[nj : 2 * nj] = self.world.q(), self.world.qdot()
        return carry, rows, pts.reshape(-1, 3)

    def message(self) -> dict[str, Any]:
        """The streamed state: the last tick's signals, the arm's points, the clock and how well the machine
        keeps up."""
        row = self.last
        col = self.columns

        def get(name):
            return _finite(row[col[name]])

        fault = int(row[col["fault"]][0])
        mode = int(row[col["mode"]][0])
        recent_dropped = sum(d for _, _, d in self._history)
        return {
            "type": "state", "t": float(row[0]), "q": get("q"), "x": get("x"), "x_r": get("x_r"), "x_d": get("x_d"),
            "e": _finite(row[col["q"]] - row[col["q_r"]]), "U": get("U"), "tau": get("tau"), "F_h": get("F_h"),
            "beta": get("beta")[0], "W_hat_norm": get("W_hat_norm")[0],
            "points": [_finite(p) for p in self.points],
            "mode": MODE_NAMES[mode] if mode >= 0 else None,
            # The passivity layers' signals (J, N s/m, m/s^2; docs/passivity.md), None while a layer is off.
            "layers": {k: get(k)[0] for k in LAYER_SIGNALS},
            "fault": fault, "fault_reason": RealtimeLoop.fault_reason(fault) if fault else "",
            "fault_hint": FAULT_HINTS.get(fault, "") if fault else "",
            "cursor": self.cursor.tolist(), "axes": self.axes.tolist(), "grab": self.grab, "paused": self.paused,
            "speed": self.speed, "ticks": self.ticks, "tick_us": round(self.tick_us, 2),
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
        col = self.columns
        arrays = {name: data[:, col[name]] for name in CHANNELS}
        for name in ("W_hat_norm", "beta"):
            arrays[name] = arrays[name][:, 0]
        faults = data[:, col["fault"]][:, 0]
        # The passivity layers' signals, as phrikit.simulate records them (SimulationResult.outer): those on.
        outer = {k: data[:, col[k]][:, 0] for k in LAYER_SIGNALS if not np.all(np.isnan(data[:, col[k]]))}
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
        return SimulationResult(t=data[:, 0], **arrays, status=status, message=message, info=info, outer=outer)


def _copy(config: SandboxConfig) -> SandboxConfig:
    """``config`` with its mutable settings copied."""
    return dataclasses.replace(
        config, gains={k: dict(g) for k, g in config.gains.items()},
        digital=None if config.digital is None else dict(config.digital),
        **{name: None if getattr(config, name) is None else dict(getattr(config, name)) for name in SHAPERS},
    )


def _same(a, b) -> bool:
    """Whether two states have one structure: one carries on where the other was."""
    return programs.structure(a) == programs.structure(b)
