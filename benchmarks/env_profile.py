"""Where an environment step's time goes: CPU per step by batch size, and the closed loop's operations by part.

    python benchmarks/env_profile.py                          # AdmittanceHRI-v0, 1, 64, 512, 4096 envs
    python benchmarks/env_profile.py admittance_hri --sizes 512 --steps 20

Per batch size ``N``: the benchmark's rollout (``bench_env_steps`` in run.py:
reset, then ``steps`` steps under the default action in one ``lax.scan``)
under ``vmap`` over ``N`` reset keys, compiled, then the median of 3 calls:
wall and CPU seconds (``getrusage``, every thread of the process: the
figure the machine's load does not change) per environment step. A batch
of one is still the vmapped program (the benchmark's single figure is not).

Per part: one evaluation of the closed loop (``Env.closed_loop.evaluate``)
is traced and each element-wise or reduction operation, sub-programs
included, is counted by its output's size (a ``dot`` by its multiply-adds)
under the outermost phrikit function below the loop's glue that emitted it
(the admittance, the safety layer's QP, the controller, ...). XLA's own
count of the compiled evaluation (``cost_analysis``) is printed beside it.
docs/envs.md ("Speed") reads these figures. Units: s, us.
"""

from __future__ import annotations

import argparse
import collections
import os
import time

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from phrikit.envs import make
from run import cpu_seconds, env_evaluation_cost, env_rollout  # benchmarks/run.py: this folder is first on sys.path

#: Primitives counted as arithmetic (by output size; reductions by input size, dots by multiply-adds x 2).
ARITHMETIC = {"mul", "add", "sub", "div", "neg", "exp", "sin", "cos", "atan2", "sqrt", "rsqrt", "integer_pow",
              "pow", "max", "min", "abs", "tanh", "log", "select_n", "gt", "lt", "ge", "le", "eq", "ne", "and",
              "or", "not", "sign", "floor", "round", "dot_general", "reduce_sum", "reduce_max", "reduce_min"}
GLUE = ("simulation/", "envs/", "_xla.py")


def per_step(env, n_envs: int, steps: int) -> dict:
    """Wall and CPU microseconds per environment step of ``n_envs`` vmapped rollouts of ``steps`` steps."""
    params, rollout = env_rollout(env)
    keys = jax.random.split(jax.random.key(0), n_envs)
    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(lambda p, k: rollout(p, k, steps), in_axes=(None, 0))).lower(params, keys).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(params, keys))
    runs = []
    for _ in range(3):
        w0, c0 = time.perf_counter(), cpu_seconds()
        jax.block_until_ready(compiled(params, keys))
        runs.append((time.perf_counter() - w0, cpu_seconds() - c0))
    wall, cpu = sorted(runs)[1]
    total = n_envs * steps
    return {"n_envs": n_envs, "steps": steps, "compile_s": compile_s, "wall_us_per_step": wall / total * 1e6,
            "cpu_us_per_step": cpu / total * 1e6, "load_average_1min": os.getloadavg()[0]}


def _part(eqn) -> str:
    frames = [f for f in (eqn.source_info.traceback.frames if eqn.source_info.traceback else [])
              if "phrikit" in f.file_name]
    outer = [f for f in reversed(frames) if not any(g in f.file_name for g in GLUE)]
    if not outer:
        return "loop glue"
    f = outer[0]
    return f"{f.file_name.split('phrikit/')[-1]}:{f.function_name}"


def _count(jaxpr, out: collections.Counter):
    for eqn in jaxpr.eqns:
        subs = []
        for v in eqn.params.values():
            for x in v if isinstance(v, tuple | list) else (v,):
                if hasattr(x, "eqns"):
                    subs.append(x)
                elif hasattr(x, "jaxpr") and hasattr(x.jaxpr, "eqns"):
                    subs.append(x.jaxpr)
        for sub in subs:
            _count(sub, out)
        name = eqn.primitive.name
        if subs or name not in ARITHMETIC:
            continue
        if name == "dot_general":
            (contract, _), _ = eqn.params["dimension_numbers"]
            k = int(np.prod([eqn.invars[0].aval.shape[i] for i in contract])) if contract else 1
            size = 2 * k * int(np.prod(eqn.outvars[0].aval.shape))
        elif name.startswith("reduce"):
            size = int(np.prod(eqn.invars[0].aval.shape))
        else:
            size = int(np.prod(eqn.outvars[0].aval.shape))
        out[_part(eqn)] += size


def breakdown(env, t: float = 0.6) -> tuple[collections.Counter, dict]:
    """Operations of one evaluation of ``env``'s closed loop by part, and XLA's cost_analysis of its rates."""
    closed = env.closed_loop
    x, unravel = ravel_pytree(closed.init(env.stepper.t0, env.q0, env.qdot0))
    parts: collections.Counter = collections.Counter()
    _count(jax.make_jaxpr(lambda t, x: closed.evaluate(t, unravel(x)))(t, x).jaxpr, parts)
    return parts, env_evaluation_cost(env, t)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", nargs="?", default="admittance_hri", help="an environment file or shipped name")
    parser.add_argument("--sizes", default="1,64,512,4096", help="batch sizes, comma-separated")
    parser.add_argument("--steps", type=int, default=20, help="environment steps per rollout")
    args = parser.parse_args(argv)
    env, _ = make(args.env)
    parts, cost = breakdown(env)
    total = sum(parts.values())
    print(f"one evaluation: {total} operations by jaxpr, XLA cost_analysis of its rates {cost}; "
          f"{4 * (env.inner + 1)} evaluations per environment step")
    for name, n in parts.most_common(12):
        print(f"  {n:6d} {100 * n / total:5.1f} %  {name}")
    for n in (int(s) for s in args.sizes.split(",")):
        r = per_step(env, n, args.steps)
        print(f"N={n:5d}: {r['wall_us_per_step']:8.1f} us wall, {r['cpu_us_per_step']:6.1f} us CPU per env step "
              f"(compile {r['compile_s']:.0f} s, load {r['load_average_1min']:.1f})", flush=True)


if __name__ == "__main__":
    main()
