"""Where compile time goes: per program (one controller's closed loop) and per closed-loop part.

    python benchmarks/compile_profile.py                   # paper_tracking, paper_hri, panda_hri
    python benchmarks/compile_profile.py panda_hri --t-final 2

Per program, in this process with the persistent cache off: JAX's own split of
the compile time (``jax.monitoring``: tracing, lowering to StableHLO, XLA's
backend compile) of the program ``phrikit run`` compiles.

Per part: the closed loop's right-hand side (one evaluation of
``ClosedLoop.evaluate``; RK4 makes four copies of it, with the same split) is
traced, and each of its operations, sub-programs included, is counted under
the phrikit package of the innermost source frame that emitted it: robot
dynamics (``robots/``), controller (``controllers/``), admittance and
differential IK (``interaction/``), signals and shapers (``trajectories/``),
digital components (``digital/``), the loop's glue (``simulation/``). XLA's
compile time grows with the number of operations, so the shares are a proxy
for the compile time of each part; ``standalone_s`` calibrates it with the
compile time of the robot's forward dynamics alone, in an RK4 step.
"""

from __future__ import annotations

import argparse
import collections
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_compilation_cache", False)  # cold, every time

import phrikit  # noqa: E402
from phrikit.experiments import load_experiment, run_experiment, shipped_experiments  # noqa: E402
from phrikit.experiments.runner import build  # noqa: E402
from phrikit.simulation import ClosedLoop  # noqa: E402

PARTS = {"robots": "robot dynamics", "controllers": "controller", "interaction": "admittance / IK",
         "trajectories": "signals and shapers", "digital": "digital components", "simulation": "loop glue"}
EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
          "/jax/core/compile/backend_compile_duration": "xla_s"}
ROOT = Path(phrikit.__file__).parent


def _part(eqn) -> str:
    """The package of phrikit that emitted ``eqn``: its innermost frame in one of PARTS, else "other".

    Frames in phrikit's top-level helpers (``_math.py``, ``_linalg.py``, ``_xla.py``) count for their caller.
    """
    for frame in jax._src.source_info_util.user_frames(eqn.source_info.traceback):  # innermost first
        path = Path(frame.file_name)
        if ROOT in path.parents and path.relative_to(ROOT).parts[0] in PARTS:
            return PARTS[path.relative_to(ROOT).parts[0]]
    return "other"


def _count(jaxpr, counts: collections.Counter) -> None:
    for eqn in jaxpr.eqns:
        subs = [v for v in eqn.params.values() for v in (v if isinstance(v, tuple | list) else (v,))
                if isinstance(v, jax.extend.core.ClosedJaxpr | jax.extend.core.Jaxpr)]
        if not subs:
            counts[_part(eqn)] += 1
        for sub in subs:
            _count(getattr(sub, "jaxpr", sub), counts)


def parts(config, name: str) -> dict[str, int]:
    """Operations per part in one evaluation of the closed loop of controller ``name``."""
    built = build(config)
    loop = ClosedLoop(built.robot, built.controllers[name], built.reference, built.interaction)
    init = config.initial_state
    X = loop.init(0.0, jnp.asarray(init.q0), jnp.asarray(init.qdot0))
    counts: collections.Counter = collections.Counter()
    with jax._src.config.include_full_tracebacks_in_locations(True):
        _count(jax.make_jaxpr(lambda t, X: loop.evaluate(t, X)[:3])(0.0, X).jaxpr, counts)
    return dict(counts.most_common())


def dynamics_alone_s(config) -> float:
    """XLA compile time of the robot's forward dynamics in one RK4 step (four evaluations), s."""
    robot = build(config).robot
    n = robot.n_joints

    def step(x, tau, h=1e-3):
        f = lambda x: jnp.concatenate([x[n:], robot.forward_dynamics(x[:n], x[n:], tau)])  # noqa: E731
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + h * k3))

    lowered = jax.jit(step).lower(jnp.zeros(2 * n), jnp.zeros(n))
    start = time.perf_counter()
    lowered.compile()
    return time.perf_counter() - start


def programs(config, t_final: float | None) -> dict[str, dict[str, float]]:
    """JAX's compile split of each controller's program, s (cold, this process)."""
    out = {}
    for name in [c.label for c in config.controllers]:
        split = collections.Counter()

        def listen(event, duration, split=split, **_):
            if event in EVENTS:
                split[EVENTS[event]] += duration

        jax.monitoring.register_event_duration_secs_listener(listen)
        try:
            run = run_experiment(config, controllers=[name], t_final=t_final)
        finally:
            jax.monitoring.unregister_event_duration_listener(listen)
        out[name] = {k: round(v, 2) for k, v in split.items()} | {"simulate_s": round(run.simulate_s, 3)}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", default=["paper_tracking", "paper_hri", "panda_hri"])
    parser.add_argument("--t-final", type=float, default=None, help="run length, s (default: each file's)")
    args = parser.parse_args()
    report = {}
    for stem in args.files:
        config = load_experiment(shipped_experiments().get(stem, stem))
        entry = {"programs": programs(config, args.t_final), "dynamics_alone_s": round(dynamics_alone_s(config), 2),
                 "parts": {c.label: parts(config, c.label) for c in config.controllers}}
        report[config.name] = entry
        print(json.dumps({config.name: entry}, indent=1), flush=True)


if __name__ == "__main__":
    main()
