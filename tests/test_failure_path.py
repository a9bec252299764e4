"""The failure path: a run that stops early is reported at the exact step, without compiling much.

- The compiled loop checks for failure once per block of steps; the replay
  that finds the exact step is one small compiled program, compiled once per
  closed-loop structure (not once per replayed step), so after the main
  program is compiled a failing run adds at most a couple of compilations.
- The reported step and leaf are those of an independent step-by-step
  integration with the same RK4 step, checking after every step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import phrikit as pk
from conftest import L1, L2, T_SHORT
from phrikit.controllers import ControlInfo, Controller
from phrikit.simulation import CHANNELS, ClosedLoop, harness, integrate

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
_compiles: list[float] = []


def _listener(event: str, duration: float, **kwargs) -> None:
    if event == COMPILE_EVENT:
        _compiles.append(duration)


jax.monitoring.register_event_duration_secs_listener(_listener)

#: Backend compilations a failing run may add once its main program exists: the replay, and at most
#: one or two small helpers (a step-by-step replay compiled about one program per step of its block).
MAX_FAILURE_COMPILES = 3


def _count(fn):
    """``(compilations, outcome)`` of ``fn()``; the outcome is its result or the SimulationError raised."""
    before = len(_compiles)
    try:
        out = fn()
    except pk.SimulationError as exc:
        out = exc
    return len(_compiles) - before, out


def _first_bad_step(system: ClosedLoop, q0, t0: float, dt: float, n_steps: int):
    """``(k, code, leaf)`` of the first failing step, integrating step by step in Python from ``t0``."""
    X = system.init(t0, jnp.asarray(q0, dtype=float), jnp.zeros(2))
    x, unravel = ravel_pytree(X)
    step = jax.jit(lambda s, t, xx: integrate.rk4_step(s, unravel, t, xx, dt))
    for k in range(n_steps):
        x_next, _, margin = step(system, np.float64(t0 + k * dt), x)
        if not float(margin) > 0:
            return k, harness.SINGULAR, ""
        if not np.all(np.isfinite(np.asarray(x_next))):
            paths = jax.tree_util.tree_flatten_with_path(unravel(x_next))[0]
            leaf = next(jax.tree_util.keystr(p).lstrip(".") for p, v in paths if not np.all(np.isfinite(v)))
            return k, harness.NONFINITE, leaf
        x = x_next
    return None


def _outbound(robot, speed: float):
    """SMC on x_d(t) = [0.3 + speed t, 0.3] m from rest on the path: leaves the reach l1 + l2 = 0.546 m."""
    q0 = np.asarray(robot.inverse_kinematics(np.array([0.3, 0.3]), 1.0)[0])
    path = pk.Polynomial([[0.3, speed, 0.0, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]])
    return pk.CartesianAdmittance(path, 10.0, 10.0, 1.0), q0


def test_a_singular_reference_is_located_exactly_with_few_compilations(robot):
    kw = dict(t_final=3.0)
    inside, q0 = _outbound(robot, 0.0)
    assert pk.simulate(robot, pk.SMC(), inside, q0=q0, **kw).completed  # compiles the main program
    # Failures 30 steps into a 60-step block: a replay compiled per step compiles about 30 programs.
    # The first failure compiles the replay, the second reuses it.
    for speed in (0.09818, 0.11564):
        adm, q0 = _outbound(robot, speed)
        n, err = _count(lambda adm=adm, q0=q0: pk.simulate(robot, pk.SMC(), adm, q0=q0, **kw))
        assert isinstance(err, pk.ReferenceSingularityError), err
        assert n <= MAX_FAILURE_COMPILES, f"the failing run compiled {n} programs"
        k, code, _ = _first_bad_step(ClosedLoop(robot, pk.SMC(), adm, pk.Interaction()), q0, 0.0, 1e-3, 3000)
        assert code == harness.SINGULAR and k % harness.block_samples(3000, 1) >= 10
        assert err.time == k * 1e-3
        assert err.result.t[-1] <= err.time
        assert np.all(np.linalg.norm(err.result.x_r, axis=1) < L1 + L2)


class Blowup(Controller):
    """No torque, and a state ``z`` with ``zdot = rate z^2`` from ``z = 1``: infinite at ``t = 1 / rate``."""

    rate: jax.Array

    def __init__(self, rate: float):
        self.rate = jnp.asarray(rate, dtype=float)

    @property
    def n_joints(self) -> int:
        return 2

    def init(self, t0, measurement, reference):
        return jnp.ones(())

    def __call__(self, t, state, measurement, reference):
        zero = jnp.zeros(())
        return jnp.zeros(2), self.rate * state**2, ControlInfo(zero, zero)


#: Blow-up times (s) whose overflow falls well inside a 60-step block of the 2 s run.
BLOWUP_RATES = (1 / 1.53, 1 / 1.77, 1 / 1.29)


def test_a_divergence_is_located_exactly_with_few_compilations(robot, tracking_reference):
    kw = dict(q0=[0.0, 1.0], t_final=T_SHORT)
    assert pk.simulate(robot, Blowup(0.1), tracking_reference, **kw).completed  # compiles the main program
    for rate in BLOWUP_RATES[:2]:
        controller = Blowup(rate)
        n, err = _count(lambda c=controller: pk.simulate(robot, c, tracking_reference, **kw))
        assert isinstance(err, pk.DivergenceError), err
        assert n <= MAX_FAILURE_COMPILES, f"the failing run compiled {n} programs"
        system = ClosedLoop(robot, controller, tracking_reference, pk.Interaction())
        k, code, leaf = _first_bad_step(system, kw["q0"], 0.0, 1e-3, 2000)
        assert code == harness.NONFINITE and k % harness.block_samples(2000, 1) >= 10
        assert err.time == k * 1e-3
        assert leaf == "controller" and f"state '{leaf}' became non-finite" in str(err)


def test_failed_batch_runs_share_one_replay(robot, tracking_reference):
    """Each failed run of a batch is replayed; all replays are one compiled program."""
    kw = dict(q0=np.tile([0.0, 1.0], (4, 1)), t_final=T_SHORT, save_every=1, workers=1)
    first = [Blowup(1 / 1.41)] + [Blowup(0.1)] * 3
    pk.simulate_batch(robot, first, tracking_reference, **kw)  # compiles the batch and the replay
    controllers = [Blowup(rate) for rate in BLOWUP_RATES[:2]] + [Blowup(0.1), Blowup(BLOWUP_RATES[2])]
    n, out = _count(lambda: pk.simulate_batch(robot, controllers, tracking_reference, **kw))
    assert n <= MAX_FAILURE_COMPILES, f"the batch compiled {n} programs"
    assert list(out.status) == ["diverged", "diverged", "completed", "diverged"]
    for i in (0, 1, 3):
        system = ClosedLoop(robot, controllers[i], tracking_reference, pk.Interaction())
        k, _, _ = _first_bad_step(system, [0.0, 1.0], 0.0, 1e-3, 2000)
        assert k % harness.block_samples(2000, 1) >= 10
        assert out.run(i).t[-1] == k * 1e-3


def test_an_unreachable_start_is_checked_by_one_small_program(robot):
    """Evaluated op by op, the check compiled each operation of the reference on its own."""
    q0 = np.asarray(robot.inverse_kinematics(np.array([0.3, 0.3]), 1.0)[0])
    reachable = pk.CartesianAdmittance(pk.Constant([0.3, 0.3]), 10.0, 10.0, 1.0)
    assert pk.simulate(robot, pk.SMC(), reachable, q0=q0, t_final=1.0).completed  # compiles the main program
    adm = pk.CartesianAdmittance(pk.Constant([0.0, 0.7]), 10.0, 10.0, 1.0)
    n, err = _count(lambda: pk.simulate(robot, pk.SMC(), adm, q0=[0.2, 0.4], t_final=1.0))
    assert isinstance(err, pk.ReferenceSingularityError) and err.result is None and err.time == 0.0
    assert n <= 1, f"the check compiled {n} programs"


def test_a_diverged_run_keeps_only_finite_samples(robot, tracking_reference):
    """A huge derivative gain makes RK4 at dt = 1e-3 blow up within a few steps; at the last step whose state
    is still finite, the torque of that (huge) state has already overflowed, so the cut result ends before it."""
    res = pk.simulate(robot, pk.PDGravity(kp=100.0, kd=1e5), tracking_reference, q0=[0.0, 1.0], t_final=T_SHORT,
                      on_failure="ignore")
    assert res.status == "diverged"
    for name in ("t", *CHANNELS):
        assert np.all(np.isfinite(getattr(res, name))), name
    assert f"keeps the {res.t.size} samples" in res.message
