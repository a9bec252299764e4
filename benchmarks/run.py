"""phrikit benchmark suite: ``python benchmarks/run.py [--quick]``.

Prints a table of figures against their targets and writes
``benchmarks/results.json`` with exactly these keys (seconds unless named)::

    single_run   {naive_s, phrikit_s, speedup}     Section 4.1 RISE run, 20 s at dt = 1e-3
    arinnse_run  {naive_s, phrikit_s, speedup}     the same with ARINNSE (default network)
    batch        {N, runs_per_s}                   N perturbed RISE runs, one simulate_batch call
    tick         {p50_us, p99_us}                  one RealtimeLoop period called from Python
    rbf_scaling  {"9", "50", "200"}                us per RK4 step of ARINNSE with p RBF nodes
    reproduce    {cold_s, warm_s, compile_s, simulate_s, plot_s}   ``phrikit reproduce``
    first_result {first_result_cold_s, naive_hri_s, ratio}   README example in a fresh process vs the
                                                   naive Section 4.2 loop (same run, this process)
    failure_cold {normal_s, singular_s, diverged_s, singular_ratio, diverged_ratio}
                                                   fresh processes: a normal Section 4.2 run, one whose
                                                   path leaves the workspace, one that diverges
    digital_run  {continuous_s, digital_s, ratio}  the ARINNSE 20 s run on the 1 kHz digital loop, every
                                                   effect on (:func:`every_effect_loop`), vs continuous
    digital_batch {N, continuous_runs_per_s, digital_runs_per_s, ratio}
                                                   the batch's RISE runs, digital (per-run keys) vs continuous
    digital_tick {continuous_p99_us, digital_p99_us, ratio}
                                                   RealtimeLoop tick with digital= (the firmware) vs without
    franka_tick  {p50_us, p99_us, p999_us, max_us, cpu_p*_us, tick_p*_us, alone_p*_us, overhead_p50_us, period_*}
                                                   phrikit's compute per tick inside the FR3 torque loop
                                                   (franky-sim on loopback, 3 s hold, ARINNSE) vs the robot's
                                                   300 us budget; the achieved period beside it
    panda_run    {jax_s, mujoco_s, ratio, compile_s}   the 20 s Panda ARINNSE run on the 1 kHz loop: JAX
                                                   plant vs MuJoCo's C library stepping under RealtimeLoop
    panda_batch  {N, jax_runs_per_s, mujoco_runs_per_s, ratio}
                                                   256 perturbed Panda runs: simulate_batch vs the MuJoCo
                                                   loop one run after another
    sandbox      {ms_per_frame_1, ms_per_frame_10, ms_per_frame_50, ratio_10_vs_1}
                                                   phrikit sandbox sessions per 60 Hz frame (ticks + JSON);
                                                   extra: 50 WebSocket clients for 10 s (bench_sandbox)
    safe_hri_run {plain_s, safe_s, ratio}          the 30 s Section 4.2 HRI run (ARINNSE) with the safety
                                                   layer (barriers on) and the ISO/TS 15066 audit vs plain
    passivity_run {plain_s, passive_s, ratio}      the same plain run with the energy tank and the passivity
                                                   observer on its admittance port vs without
    sweep        {N, raw_runs_per_s, sweep_runs_per_s, ratio, rss_ratio}
                                                   a 10,000-run sweep of the Section 4.1 RISE run end to end
                                                   (store, progress) vs raw simulate_batch of the same runs;
                                                   rss_ratio: peak RSS of a 100,000-run vs a 1,000-run sweep
    env_steps    {single_steps_per_s, single_x_realtime, vector_steps_per_s, vector_x_realtime, gym_x_realtime}
                                                   phrikit/AdmittanceHRI-v0 (100 Hz control, 10 RK4 steps each):
                                                   one jitted episode, 4,096 vmapped, the Gymnasium loop
    tune         {trials, optuna_s, gradient_s, ratio, optuna_held_out, gradient_held_out}
                                                   Section 4.2 ARINNSE tuning (2 s, 4 scenarios): L-BFGS-B's
                                                   time to TPE's best after 500 trials vs TPE's (--quick 100)

``--only KEY`` measures one key and merges it into the stored files
(the other keys keep their figures; ``results_extra.json`` records the
machine of that partial run under ``only_runs``).

Everything else (individual repeats, first-call times, the cold split, the
machine) goes to ``benchmarks/results_extra.json``. The naive NumPy reference
(:mod:`naive`) must agree with phrikit on the final state to 1e-9, or the
script exits with status 1. Timings never fail the run: a figure below its
target is reported as ``BELOW TARGET`` and the exit status stays 0.
See ``benchmarks/README.md`` for the method.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

import naive  # benchmarks/naive.py: the script's own folder is first on sys.path
import phrikit as pk
from phrikit.simulation.realtime import RealtimeLoop

HERE = Path(__file__).resolve().parent
Q0 = (0.0, 1.0)
T_FINAL = 20.0
DT = 1e-3
AGREEMENT_TOL = 1e-9
RBF_NODES = (9, 50, 200)
NAIVE_SLOW_S = 5.0  # a naive run longer than this is repeated 3 times instead of 5


# --- helpers -------------------------------------------------------------------------


def timed(fn):
    """Run ``fn()`` once; return ``(wall seconds, result)`` by ``time.perf_counter``."""
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def median_time(fn, repeats):
    """Median wall time of ``repeats`` calls of ``fn``; returns ``(median, all times)``."""
    times = [timed(fn)[0] for _ in range(repeats)]
    return statistics.median(times), times


def paper_problem():
    """The Section 4.1 arm and reference (``q_r = q_d = [sin t, cos t]``)."""
    return pk.TwoLinkArm(), pk.JointReference(pk.paper_tracking_trajectory())


def naive_network(network):
    """phrikit's :class:`~phrikit.RBFNetwork` as plain NumPy arrays for :mod:`naive`."""
    return naive.Network(
        np.asarray(network.centers, dtype=float), float(network.sigma), np.asarray(network.input_scale, dtype=float)
    )


def log(msg):
    """Progress line on stderr (the table goes to stdout)."""
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


# --- figures -------------------------------------------------------------------------


def bench_run(name, controller, naive_fn, quick):
    """phrikit vs the naive loop on the Section 4.1 run, with the agreement check.

    Parameters
    ----------
    name : str
        Label for messages.
    controller : phrikit.controllers.base.Controller
        The phrikit controller.
    naive_fn : callable
        ``naive_fn() -> (q, qdot)`` running the same 20 s problem in NumPy.
    quick : bool
        Time the naive loop once instead of 3-5 times and skip the
        ``save_every=20`` information.

    Returns
    -------
    figure : dict
        ``{naive_s, phrikit_s, speedup}``.
    extra : dict
        Individual times, first-call time, the ``save_every=20`` time, the
        agreement error.
    """
    arm, ref = paper_problem()

    def run_phrikit(save_every=1):
        return pk.simulate(arm, controller, ref, q0=list(Q0), t_final=T_FINAL, dt=DT, save_every=save_every)

    first_s, res = timed(run_phrikit)
    pk_s, pk_times = median_time(run_phrikit, 5)
    first20_s, pk20_s = None, None
    if not quick:
        first20_s, _ = timed(lambda: run_phrikit(20))
        pk20_s, _ = median_time(lambda: run_phrikit(20), 5)
    log(f"{name}: phrikit {pk_s:.4f} s (first call {first_s:.2f} s); running the naive loop")

    t1, (q, qdot) = timed(naive_fn)
    naive_times = [t1]
    if not quick:
        more = 2 if t1 > NAIVE_SLOW_S else 4
        naive_times += [timed(naive_fn)[0] for _ in range(more)]
    naive_s = statistics.median(naive_times)

    got = np.concatenate([res.q[-1], res.qdot[-1]])
    want = np.concatenate([q, qdot])
    err = float(np.max(np.abs(got - want)))
    if not res.completed or not err <= AGREEMENT_TOL:
        print(f"{name}: naive and phrikit disagree (max |diff| = {err:.3e} > {AGREEMENT_TOL:g}, "
              f"phrikit status {res.status!r})")
        print(f"  naive   [q, qdot](T) = {want.tolist()}")
        print(f"  phrikit [q, qdot](T) = {got.tolist()}")
        raise SystemExit(1)
    log(f"{name}: naive {naive_s:.3f} s over {len(naive_times)} run(s); agreement {err:.2e}")
    figure = {"naive_s": naive_s, "phrikit_s": pk_s, "speedup": naive_s / pk_s}
    extra = {
        "phrikit_times_s": pk_times,
        "phrikit_first_call_s": first_s,
        "phrikit_save_every_20_s": pk20_s,
        "phrikit_save_every_20_first_call_s": first20_s,
        "naive_times_s": naive_times,
        "naive_repeats": len(naive_times),
        "max_abs_final_state_diff": err,
        "final_state_phrikit": got.tolist(),
    }
    return figure, extra


def bench_batch(n_runs, seed=0, save_every=1000):
    """``n_runs`` perturbed RISE runs as one :func:`phrikit.simulate_batch` call.

    ``q0 = [0, 1] + 0.1 N(0, 1)``, ``qdot0 = 0.1 N(0, 1)`` from
    ``numpy.random.default_rng(seed)``. One untimed warm-up call of the same
    shapes compiles; the second call is timed once (a call takes tens of
    seconds, so no median).
    """
    arm, ref = paper_problem()
    rng = np.random.default_rng(seed)
    q0 = np.asarray(Q0) + 0.1 * rng.standard_normal((n_runs, 2))
    qdot0 = 0.1 * rng.standard_normal((n_runs, 2))

    def call():
        return pk.simulate_batch(
            arm, pk.RISE(), ref, q0=q0, qdot0=qdot0, t_final=T_FINAL, dt=DT, save_every=save_every
        )

    first_s, _ = timed(call)
    log(f"batch: warm-up call (compiles) {first_s:.1f} s; timing one call")
    wall, res = timed(call)
    completed = int(np.sum(res.status == "completed"))
    figure = {"N": n_runs, "runs_per_s": n_runs / wall}
    extra = {"wall_s": wall, "first_call_s": first_s, "completed": completed, "save_every": save_every, "seed": seed}
    return figure, extra


def bench_tick(n_calls=10_000, n_warmup=100):
    """Latency of one :class:`RealtimeLoop` period (reference + ARINNSE) called from Python.

    The plant is integrated in NumPy between ticks (semi-implicit Euler, one
    step of the period, untimed) so every call sees a new measurement as
    NumPy arrays; each returned torque is converted with ``np.asarray``. Only
    ``step`` plus that conversion is inside ``perf_counter_ns``.
    """
    arm, ref = paper_problem()
    q = np.asarray(Q0, dtype=float)
    qdot = np.zeros(2)
    force = np.zeros(2)
    reset, step = RealtimeLoop(arm, pk.ARINNSE(), ref, DT).compile(q, qdot, force)
    state = reset(0.0, q, qdot, force)
    lat = np.empty(n_calls, dtype=np.int64)
    for i in range(n_warmup + n_calls):
        start = time.perf_counter_ns()
        tau, state, _, _ = step(state, q, qdot, force)
        tau = np.asarray(tau)
        stop = time.perf_counter_ns()
        if i >= n_warmup:
            lat[i - n_warmup] = stop - start
        qdot = qdot + DT * naive.forward_dynamics(q, qdot, tau)
        q = q + DT * qdot
    us = lat / 1e3
    t_end = (n_warmup + n_calls) * DT
    q_d, _, _ = naive.desired(t_end)
    figure = {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}
    extra = {
        "calls": n_calls,
        "warmup_calls": n_warmup,
        "p90_us": float(np.percentile(us, 90)),
        "p999_us": float(np.percentile(us, 99.9)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
        "final_tracking_error_rad": float(np.max(np.abs(q - q_d))),
    }
    return figure, extra


def bench_rbf(horizon, repeats):
    """Microseconds per RK4 step of ARINNSE with ``RBFNetwork.grid(p, 2)``, p in 9, 50, 200.

    Each size is simulated once untimed (compilation), then ``repeats``
    times; the median wall time over ``horizon / dt`` steps is reported.
    """
    arm, ref = paper_problem()
    n_steps = round(horizon / DT)
    figure, extra = {}, {"horizon_s": horizon, "repeats": repeats}
    for p in RBF_NODES:
        ctrl = pk.ARINNSE(network=pk.RBFNetwork.grid(p, 2))

        def call(ctrl=ctrl):
            return pk.simulate(arm, ctrl, ref, q0=list(Q0), t_final=horizon, dt=DT)

        first_s, _ = timed(call)
        wall, _ = median_time(call, repeats)
        figure[str(p)] = wall / n_steps * 1e6
        extra[f"first_call_s_{p}"] = first_s
    base = figure[str(RBF_NODES[0])]
    extra["ratio_vs_9"] = {k: v / base for k, v in figure.items()}
    (p0, p1, p2), (t0, t1, t2) = RBF_NODES, (figure[str(p)] for p in RBF_NODES)
    extra["per_node_us"] = (t2 - t0) / (p2 - p0)
    line_at_p1 = t0 + (t2 - t0) * (p1 - p0) / (p2 - p0)
    extra["mid_point_deviation"] = abs(t1 - line_at_p1) / t1
    log(f"rbf: {', '.join(f'{k} nodes {v:.2f} us/step' for k, v in figure.items())}")
    return figure, extra


def phrikit_command():
    """The ``phrikit`` console script of this interpreter, or None if it does not run."""
    script = Path(sys.executable).with_name("phrikit")
    cmd = [str(script)] if script.exists() else ["phrikit"]
    try:
        help_text = subprocess.run(
            [*cmd, "reproduce", "--help"], capture_output=True, text=True, timeout=120, check=False
        )
    except (OSError, subprocess.TimeoutExpired):
        return None, ""
    if help_text.returncode != 0:
        return None, help_text.stdout + help_text.stderr
    return cmd, help_text.stdout


def user_env(cache_dir):
    """Environment of a ``phrikit`` command as a user runs it, its persistent cache in ``cache_dir``.

    Without ``PYTHONDONTWRITEBYTECODE``: a user's Python writes the bytecode of the modules it imports (pip
    writes it at install), and a process without it compiles phrikit's sources on every start (about 0.15 s
    of a warm ``phrikit run``, measured on this machine, whose shell sets the variable: benchmarks/README.md).
    """
    env = {**os.environ, "PHRIKIT_CACHE_DIR": str(cache_dir)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def quick_flags(help_text):
    """The CLI's own quick mode: ``--quick`` if it has one, else a 0.1 horizon without the dt check."""
    if "--quick" in help_text:
        return ["--quick"]
    flags = ["--t-final-scale", "0.1"] if "--t-final-scale" in help_text else []
    return flags + (["--no-check"] if "--no-check" in help_text else [])


def bench_reproduce(quick):
    """Wall time of ``phrikit reproduce`` in fresh processes, cold then warm.

    A new temporary directory is handed to phrikit's persistent compilation
    cache (``PHRIKIT_CACHE_DIR``), so the first run compiles everything and
    the second finds it cached. The split comes from each run's
    ``timings.json``. With ``quick`` the CLI's quick flags are passed (see
    :func:`quick_flags`). Returns ``(figure, extra)``; values are None when
    the CLI is missing or fails.
    """
    empty = dict.fromkeys(("cold_s", "warm_s", "compile_s", "simulate_s", "plot_s", "naive_six_s", "cold_ratio"))
    cmd, help_text = phrikit_command()
    if cmd is None:
        log("reproduce: `phrikit reproduce` unavailable")
        return empty, {"available": False, "reason": help_text.strip()[-2000:] or "phrikit CLI not found"}
    flags = quick_flags(help_text) if quick else []
    extra = {"available": True, "flags": flags}
    with tempfile.TemporaryDirectory(prefix="phrikit-bench-") as tmp:
        env = user_env(Path(tmp) / "jax-cache")
        runs = {}
        for label in ("cold", "warm"):
            out = Path(tmp) / f"out-{label}"
            log(f"reproduce: {label} run {' '.join([*cmd, 'reproduce', '--out', str(out), *flags])}")
            wall, proc = timed(
                lambda out=out: subprocess.run(
                    [*cmd, "reproduce", "--out", str(out), *flags],
                    capture_output=True, text=True, env=env, timeout=1800, check=False,
                )
            )
            timings_path = out / "timings.json"
            if proc.returncode != 0 or not timings_path.exists():
                log(f"reproduce: {label} run failed (rc {proc.returncode})")
                extra.update(available=False, reason=(proc.stdout + proc.stderr)[-2000:], returncode=proc.returncode)
                return empty, extra
            runs[label] = (wall, json.loads(timings_path.read_text()))
    (cold_s, cold_t), (warm_s, warm_t) = runs["cold"], runs["warm"]
    naive_six_s = None if flags else naive_paper_runs(("tracking", "hri"))  # the same six runs, full length
    figure = {
        "cold_s": cold_s,
        "warm_s": warm_s,
        "compile_s": warm_t.get("compile_s"),
        "simulate_s": warm_t.get("simulate_s"),
        "plot_s": warm_t.get("plot_s"),
        "naive_six_s": naive_six_s,
        "cold_ratio": None if naive_six_s is None else cold_s / naive_six_s,
    }
    extra.update(cold_timings=cold_t, warm_timings=warm_t)
    return figure, extra


# The README example (README.md, "Quick start"), as a user runs it: a fresh interpreter.
README_EXAMPLE = """
import phrikit as pk
result = pk.simulate(
    pk.TwoLinkArm(),
    pk.ARINNSE(ks=100, xi=100),
    pk.CartesianAdmittance(pk.paper_hri_path(), Md=10, Cd=10, Gd=1),
    q0=[0.5, 0.9],
    t_final=30.0,
    interaction=pk.Interaction(
        disturbance=pk.Sinusoid(amplitude=10.0, omega=1.0, dim=2),
        human_force=pk.HalfSinePulse([0.05, 0.0], t_start=10, t_end=15),
    ),
)
print(result.metrics()["joint1"], flush=True)
"""

# The same Section 4.2 run, a variant chosen by argv[1]: "normal", "singular" (x_d1 + 1e-3 t^3 leaves the
# workspace at about 4.4 s: ReferenceSingularityError) or "diverged" (ks = 600: RK4 at dt = 1e-3 is unstable
# for the stiff gain, DivergenceError within the first 20 ms). Prints one line "<outcome> <failure time>".
FAILURE_CASE = """
import sys
import numpy as np
import phrikit as pk
from phrikit.trajectories.signals import _PAPER_HRI_COEFFS
case = sys.argv[1]
coeffs = np.array(_PAPER_HRI_COEFFS)
if case == "singular":
    coeffs[0, 3] += 1e-3
try:
    result = pk.simulate(
        pk.TwoLinkArm(),
        pk.ARINNSE(ks=600 if case == "diverged" else 100, xi=100),
        pk.CartesianAdmittance(pk.Polynomial(coeffs), Md=10, Cd=10, Gd=1),
        q0=[0.5, 0.9],
        t_final=30.0,
        interaction=pk.Interaction(
            disturbance=pk.Sinusoid(amplitude=10.0, omega=1.0, dim=2),
            human_force=pk.HalfSinePulse([0.05, 0.0], t_start=10, t_end=15),
        ),
    )
    print("completed", 30.0, flush=True)
except pk.errors.SimulationError as err:
    print(type(err).__name__, err.time, flush=True)
"""

FAILURE_EXPECTED = {"normal": "completed", "singular": "ReferenceSingularityError", "diverged": "DivergenceError"}


def naive_paper_runs(sections=("tracking",)):
    """Wall time of the naive NumPy loops of the paper's runs (s): three 20 s tracking runs, three 30 s HRI runs.

    ``benchmarks/naive.py`` has RISE and ARINNSE for Section 4.1 and ARINNSE for Section 4.2: SMC's
    tracking run is timed as a second RISE run and the HRI runs of SMC and RISE as ARINNSE's (the
    loop, its RK4 and its linear solves cost the same; the law is a few array operations more or less).
    """
    net = naive_network(pk.ARINNSE().network)
    hri_net = naive_network(pk.ARINNSE(ks=100, xi=100).network)
    runs = {"tracking": [lambda: naive.simulate_rise(), lambda: naive.simulate_arinnse(net),
                         lambda: naive.simulate_rise()],
            "hri": [lambda: naive.simulate_hri(hri_net)] * 3}
    return sum(timed(run)[0] for section in sections for run in runs[section])


def bench_run_end_to_end(repeats=3):
    """``phrikit run paper_tracking`` with the persistent cache warm, figures included, against the naive loops.

    A first ``phrikit run`` (untimed) fills a new cache folder; then ``repeats`` fresh processes are
    timed end to end (interpreter start to exit) and the median compared with :func:`naive_paper_runs`
    of the same three 20 s runs (no figures). ``speedup`` = naive / phrikit (must >= 3, goal 10).
    Three warm runs, not one: one warm run swings 3.0-3.7 s between minutes on the idle 2-core machine
    (benchmarks/README.md, "Fifth stage").
    """
    cmd, help_text = phrikit_command()
    if cmd is None:
        return dict.fromkeys(("phrikit_s", "naive_s", "speedup")), {"available": False, "reason": help_text[-2000:]}
    naive_s = naive_paper_runs(("tracking",))
    walls = []
    with tempfile.TemporaryDirectory(prefix="phrikit-bench-") as tmp:
        env = user_env(Path(tmp) / "jax-cache")
        for i in range(repeats + 1):
            out = Path(tmp) / f"out-{i}"
            wall, proc = timed(lambda out=out: subprocess.run(
                [*cmd, "run", "paper_tracking", "--out", str(out)], capture_output=True, text=True, env=env,
                timeout=1800, check=False))
            if proc.returncode != 0:
                return dict.fromkeys(("phrikit_s", "naive_s", "speedup")), {
                    "available": False, "reason": (proc.stdout + proc.stderr)[-2000:]}
            walls.append(wall)
            timings = json.loads((out / "timings.json").read_text())
    phrikit_s = statistics.median(walls[1:])
    log(f"run_end_to_end: warm phrikit run {phrikit_s:.2f} s, naive {naive_s:.2f} s ({naive_s / phrikit_s:.2f}x)")
    return ({"phrikit_s": phrikit_s, "naive_s": naive_s, "speedup": naive_s / phrikit_s},
            {"filling_run_s": walls[0], "warm_runs_s": walls[1:], "last_timings": timings, "available": True})


def bench_panda_first_result():
    """Cold ``phrikit run panda_hri`` to its ``results.json``, against the MuJoCo C loop of the same runs.

    The command runs in a fresh process with an empty cache folder (its figure workers too); the
    time is from its start to the moment ``results.json`` exists (written before the figures).
    The MuJoCo loop (:func:`mujoco_loop`: MuJoCo's C library stepping the arm's own MJCF file, one
    compiled tick per period) runs each of the file's controllers for the file's 20 s with its
    reference (admittance and differential IK), without its push and disturbance (forces cost
    MuJoCo nothing measurable). ``ratio`` = phrikit / MuJoCo (must <= 3, goal <= 1).
    """
    from phrikit.experiments import load_experiment, shipped_experiments
    from phrikit.experiments.runner import build

    empty = dict.fromkeys(("first_result_s", "mujoco_s", "ratio"))
    cmd, help_text = phrikit_command()
    if cmd is None:
        return empty, {"available": False, "reason": help_text[-2000:]}
    config = load_experiment(shipped_experiments()["panda_hri"])
    built = build(config)
    q0 = np.asarray(config.initial_state.q0)
    mujoco_s = 0.0
    for name, controller in built.controllers.items():
        run = mujoco_loop(built.robot, controller, built.reference, pk.digital.DigitalLoop(period=DT), q0)
        wall, _ = timed(lambda run=run: run(q0, np.zeros(len(q0)), config.simulation.t_final))
        log(f"panda_first_result: MuJoCo loop, {name}: {wall:.2f} s")
        mujoco_s += wall
    with tempfile.TemporaryDirectory(prefix="phrikit-bench-") as tmp:
        env = user_env(Path(tmp) / "jax-cache")
        out = Path(tmp) / "out"
        start = time.perf_counter()
        proc = subprocess.Popen([*cmd, "run", "panda_hri", "--out", str(out)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)
        while not (out / "results.json").exists() and proc.poll() is None:
            time.sleep(0.05)
        first = time.perf_counter() - start
        stdout, stderr = proc.communicate(timeout=1800)
        total = time.perf_counter() - start
    if proc.returncode != 0:
        return empty, {"available": False, "reason": (stdout + stderr)[-2000:]}
    log(f"panda_first_result: cold results.json after {first:.1f} s (process {total:.1f} s), "
        f"MuJoCo loop {mujoco_s:.1f} s ({first / mujoco_s:.2f}x)")
    return ({"first_result_s": first, "mujoco_s": mujoco_s, "ratio": first / mujoco_s},
            {"process_wall_s": total, "stderr_notices": stderr[-4000:], "available": True})


def cold_env(tmp):
    """Environment of a cold process: no persistent JAX cache anywhere (phrikit's API uses none; to be sure)."""
    return {
        **os.environ,
        "JAX_ENABLE_COMPILATION_CACHE": "false",
        "JAX_COMPILATION_CACHE_DIR": str(Path(tmp) / "jax-cache"),
        "PHRIKIT_CACHE_DIR": str(Path(tmp) / "phrikit-cache"),
    }


def first_line_time(args, env, timeout=1800):
    """Start ``args``; return ``(seconds from start to its first stdout line, that line, total wall, rc, stderr)``."""
    start = time.perf_counter()
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    first = time.perf_counter() - start
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return first, line.strip(), time.perf_counter() - start, proc.returncode, err


def hri_naive_and_check():
    """The naive Section 4.2 loop, timed once, and its agreement with phrikit (final state, 1e-9).

    Exits with status 1 on disagreement, as :func:`bench_run` does.
    """
    ctrl = pk.ARINNSE(ks=100, xi=100)
    reference = pk.CartesianAdmittance(pk.paper_hri_path(), Md=10, Cd=10, Gd=1)
    interaction = pk.Interaction(
        disturbance=pk.Sinusoid(amplitude=10.0, omega=1.0, dim=2),
        human_force=pk.HalfSinePulse([0.05, 0.0], t_start=10, t_end=15),
    )

    def run_phrikit():
        return pk.simulate(pk.TwoLinkArm(), ctrl, reference, q0=[0.5, 0.9], t_final=30.0, interaction=interaction)

    first_s, res = timed(run_phrikit)
    warm_s, _ = timed(run_phrikit)
    log(f"hri: phrikit first call {first_s:.2f} s, warm {warm_s:.3f} s; running the naive Section 4.2 loop")
    naive_s, (q, qdot) = timed(lambda: naive.simulate_hri(naive_network(ctrl.network)))
    got = np.concatenate([res.q[-1], res.qdot[-1]])
    want = np.concatenate([q, qdot])
    err = float(np.max(np.abs(got - want)))
    if not res.completed or not err <= AGREEMENT_TOL:
        print(f"hri: naive and phrikit disagree (max |diff| = {err:.3e} > {AGREEMENT_TOL:g}, "
              f"phrikit status {res.status!r})")
        raise SystemExit(1)
    log(f"hri: naive {naive_s:.2f} s; agreement {err:.2e}")
    return naive_s, {
        "naive_hri_s": naive_s,
        "phrikit_hri_first_call_s": first_s,
        "phrikit_hri_warm_s": warm_s,
        "max_abs_final_state_diff": err,
        "final_state_phrikit": got.tolist(),
    }


def bench_first_result(repeats=1):
    """The README example's first printed metric in a fresh process, against the naive Section 4.2 loop.

    The naive loop runs first, in this process; then ``repeats`` fresh
    interpreters (``sys.executable -c``, cold environment, see
    :func:`cold_env`) run the README example, each timed from ``Popen`` to
    the first line on its stdout (the printed metric): interpreter start,
    imports, building, compiling and the 30 s run. The ratio is cold
    first result over naive loop (must <= 1, goal <= 1/3).
    """
    naive_s, extra = hri_naive_and_check()
    colds, totals = [], []
    with tempfile.TemporaryDirectory(prefix="phrikit-bench-") as tmp:
        env = cold_env(tmp)
        for _ in range(repeats):
            first, line, total, rc, err = first_line_time([sys.executable, "-c", README_EXAMPLE], env)
            if rc != 0 or not line.startswith("{"):
                log(f"first_result: README example failed (rc {rc})")
                return dict.fromkeys(("first_result_cold_s", "naive_hri_s", "ratio")), {
                    **extra, "available": False, "reason": err[-2000:]}
            colds.append(first)
            totals.append(total)
    cold = statistics.median(colds)
    log(f"first_result: cold {cold:.2f} s (naive {naive_s:.2f} s, ratio {cold / naive_s:.2f})")
    extra.update(cold_times_s=colds, process_wall_s=totals, printed=line, repeats=repeats)
    return {"first_result_cold_s": cold, "naive_hri_s": naive_s, "ratio": cold / naive_s}, extra


def bench_failure_cold():
    """Cold cost of a failing run: fresh processes, a normal Section 4.2 run vs two failing ones.

    Each case is one fresh interpreter (:data:`FAILURE_CASE`, cold
    environment) timed from start to exit; the ratio is to the normal
    run. A failing run should cost about what a normal one does.
    """
    walls, extra = {}, {}
    with tempfile.TemporaryDirectory(prefix="phrikit-bench-") as tmp:
        env = cold_env(tmp)
        for case, want in FAILURE_EXPECTED.items():
            log(f"failure_cold: {case} run in a fresh process")
            _, line, total, rc, err = first_line_time([sys.executable, "-c", FAILURE_CASE, case], env)
            outcome = line.split()[0] if line else ""
            if rc != 0 or outcome != want:
                log(f"failure_cold: {case} ended {line!r} (rc {rc}), expected {want}")
                extra[case] = {"ok": False, "line": line, "reason": err[-2000:]}
                walls[case] = None
                continue
            walls[case] = total
            extra[case] = {"outcome": outcome, "failure_time_s": float(line.split()[1]), "wall_s": total}
            log(f"failure_cold: {case} {total:.1f} s ({line})")

    def ratio(case):
        return None if walls[case] is None or walls["normal"] is None else walls[case] / walls["normal"]

    figure = {
        "normal_s": walls["normal"],
        "singular_s": walls["singular"],
        "diverged_s": walls["diverged"],
        "singular_ratio": ratio("singular"),
        "diverged_ratio": ratio("diverged"),
    }
    return figure, extra


# --- the digital loop ------------------------------------------------------------


def every_effect_loop(torque_limit):
    """The 1 kHz :class:`~phrikit.digital.DigitalLoop` with every effect on (values in benchmarks/README.md)."""
    D = pk.digital
    return D.DigitalLoop(
        period=DT,
        encoder=D.Encoder(614_400),
        velocity=D.VelocityEstimator("butterworth", 100.0),
        force_sensor=D.ForceSensor(noise_std=0.1, bias=0.05),
        force_filter=D.ForceFilter("exponential", 0.05),
        sensing_delay=1,
        actuation_delay=1,
        jitter=D.Jitter(0.05),
        packet_loss=D.PacketLoss(1e-3, 20),
        actuator=D.Actuator(torque_limit=torque_limit, rate_limit=1000.0, cutoff=100.0),
        anti_windup=D.AntiWindup("clamping"),
    )


#: Torque limits of the benchmark loops, N m: they act during the start-up transient of the Section 4.1 runs.
DIGITAL_TORQUE_LIMIT = {"ARINNSE": 30.0, "RISE": 30.0}


def bench_digital_run(repeats=5):
    """The 20 s ARINNSE Section 4.1 run, continuous and on the every-effect 1 kHz digital loop, same process.

    Each form is called once untimed (compilation); then ``repeats`` rounds
    time one continuous and one digital call each, alternating, so both see
    the same machine; the medians are compared. Both record every period
    (``save_every=1``), ``dt = 1e-3`` (one RK4 sub-step per period).
    """
    arm, ref = paper_problem()
    ctrl = pk.ARINNSE()
    loop = every_effect_loop(DIGITAL_TORQUE_LIMIT["ARINNSE"])
    key = jax.random.key(0)

    def continuous():
        return pk.simulate(arm, ctrl, ref, q0=list(Q0), t_final=T_FINAL, dt=DT)

    def digital():
        return pk.simulate(arm, ctrl, ref, q0=list(Q0), t_final=T_FINAL, dt=DT, digital=loop, key=key)

    first_c, _ = timed(continuous)
    first_d, res = timed(digital)
    times = {"continuous": [], "digital": []}
    for _ in range(repeats):
        times["continuous"].append(timed(continuous)[0])
        times["digital"].append(timed(digital)[0])
    c, d = statistics.median(times["continuous"]), statistics.median(times["digital"])
    saturated = float(np.mean(np.any(res.signals["excess"] != 0, axis=1)))
    log(f"digital_run: continuous {c * 1e3:.1f} ms, digital {d * 1e3:.1f} ms ({d / c:.2f}x), {res.status}")
    figure = {"continuous_s": c, "digital_s": d, "ratio": d / c}
    extra = {
        "continuous_times_s": times["continuous"], "digital_times_s": times["digital"],
        "continuous_first_call_s": first_c, "digital_first_call_s": first_d, "status": res.status,
        "limited_fraction": saturated, "lost_packets": int(np.sum(res.signals["lost"])),
        "loop": loop.describe(),
    }
    return figure, extra


def safe_hri_problem():
    """``(plain, safe)``: each ``(robot, controller, reference, interaction, q0)`` of ``safe_hri_run``.

    ``plain`` is experiments/paper_hri.yaml's ARINNSE run (the scripted push, no safety layer);
    ``safe`` is experiments/hri_operator.yaml's: the same task held by the impedance operator
    (docs/model.md section 11, its state integrated with the loop) with the safety layer on (speed,
    power and kinetic-energy barriers and the workspace box, which engages for about 4 s while the
    operator's intent leaves it; docs/model.md section 12).
    """
    from phrikit.experiments import build, load_experiment, resolve_experiment

    out = []
    for name in ("paper_hri", "hri_operator"):
        config = load_experiment(resolve_experiment(name))
        built = build(config)
        out.append((built.robot, built.controllers["ARINNSE"], built.reference, built.interaction,
                    np.asarray(config.initial_state.q0)))
    return tuple(out)


def bench_safe_hri_run(repeats=5):
    """The 30 s HRI run with the operator model, the safety layer and the audit against the plain run, same process.

    Each form is called once untimed (compilation); then ``repeats`` rounds time one plain and one
    safe call each, alternating; the medians are compared. Both record every step (``dt = 1e-3``);
    the safe call includes :func:`phrikit.safety.audit` of its result (all 12 regions, transient).
    """
    (robot, ctrl, plain, inter, q0), (robot_s, ctrl_s, safe, inter_s, q0_s) = safe_hri_problem()

    def run_plain():
        return pk.simulate(robot, ctrl, plain, q0=q0, t_final=30.0, dt=DT, interaction=inter)

    def run_safe():
        res = pk.simulate(robot_s, ctrl_s, safe, q0=q0_s, t_final=30.0, dt=DT, interaction=inter_s)
        return res, pk.audit(res, robot_s)

    first_p, _ = timed(run_plain)
    first_s, (res, found) = timed(run_safe)
    times = {"plain": [], "safe": []}
    for _ in range(repeats):
        times["plain"].append(timed(run_plain)[0])
        times["safe"].append(timed(run_safe)[0])
    p, q = statistics.median(times["plain"]), statistics.median(times["safe"])
    on = {k[len("safety_active_"):]: float(np.mean(v)) for k, v in res.outer.items() if k.startswith("safety_active_")}
    log(f"safe_hri_run: plain {p * 1e3:.1f} ms, operator + safety layer + audit {q * 1e3:.1f} ms ({q / p:.2f}x), "
        f"{res.status}")
    figure = {"plain_s": p, "safe_s": q, "ratio": q / p}
    extra = {"plain_times_s": times["plain"], "safe_times_s": times["safe"], "plain_first_call_s": first_p,
             "safe_first_call_s": first_s, "status": res.status, "fraction_active": on,
             "worst_iso_margin": found.worst_margin, "load_average_1min": os.getloadavg()[0]}
    return figure, extra


def bench_passivity_run(repeats=5):
    """The 30 s HRI run of experiments/paper_hri.yaml with the energy tank and the passivity observer against
    the same run without them, same process.

    Both layers sit on the admittance's port (phrikit.interaction.passivity, default parameters, the
    measured port): each evaluates ``J(q) qdot`` and its law every RK4 stage and records its signals.
    Each form is called once untimed (compilation); then ``repeats`` alternating rounds; medians.
    """
    from phrikit.interaction.passivity import EnergyTank, PassivityObserver

    (robot, ctrl, plain, inter, q0), _ = safe_hri_problem()
    passive = pk.CartesianAdmittance(plain.path, plain.Md, plain.Cd, plain.Gd, plain.desired_force, plain.ik,
                                     shapers=[*plain.shapers, EnergyTank(), PassivityObserver()])

    def run(reference):
        return pk.simulate(robot, ctrl, reference, q0=q0, t_final=30.0, dt=DT, interaction=inter)

    first_p, _ = timed(lambda: run(plain))
    first_s, res = timed(lambda: run(passive))
    times = {"plain": [], "passive": []}
    for _ in range(repeats):
        times["plain"].append(timed(lambda: run(plain))[0])
        times["passive"].append(timed(lambda: run(passive))[0])
    p, q = statistics.median(times["plain"]), statistics.median(times["passive"])
    log(f"passivity_run: plain {p * 1e3:.1f} ms, tank + observer {q * 1e3:.1f} ms ({q / p:.2f}x), {res.status}")
    figure = {"plain_s": p, "passive_s": q, "ratio": q / p}
    extra = {"plain_times_s": times["plain"], "passive_times_s": times["passive"], "plain_first_call_s": first_p,
             "passive_first_call_s": first_s, "status": res.status,
             "tank_level_min_J": float(np.min(res.outer["tank_level"])),
             "observer_energy_min_J": float(np.min(res.outer["observer_energy"])),
             "load_average_1min": os.getloadavg()[0]}
    return figure, extra


def bench_env_steps(n_vector=4096, vector_steps=100):
    """Environment steps per second of ``phrikit/AdmittanceHRI-v0`` (functional form, jitted), one and vmapped.

    Single: one 4 s episode (400 steps) in one ``lax.scan``; vector: ``n_vector``
    environments, ``vector_steps`` steps each, one ``lax.scan`` over ``vmap``; both
    after compile, median of 3. ``gym``: ``PhriEnv.step`` called from Python (one
    dispatch per step). Real time: steps/s times the 0.01 s control period.

    The extra also holds what does not depend on the machine's load: the CPU
    seconds (all threads, ``getrusage``) per environment step of each form,
    the real-time multiple one idle core would give at that cost
    (``*_x_realtime_per_core``), and XLA's operation count of one evaluation of
    the closed loop (``cost_analysis``: flops, transcendentals), of which one
    environment step runs ``4 (inner + 1)`` (docs/envs.md, "Speed").
    """
    from phrikit.envs import PhriEnv, make

    env, _ = make("admittance_hri")
    params, rollout = env_rollout(env)
    period = env.control_period

    single = jax.jit(lambda p, key: rollout(p, key, int(env.max_steps)))
    vector = jax.jit(lambda p, keys: jax.vmap(lambda k: rollout(p, k, vector_steps))(keys))
    keys = jax.random.split(jax.random.key(0), n_vector)
    first_single, _ = timed(lambda: jax.block_until_ready(single(params, jax.random.key(0))))
    first_vector, _ = timed(lambda: jax.block_until_ready(vector(params, keys)))
    t_single, single_times = median_time(lambda: jax.block_until_ready(single(params, jax.random.key(1))), 3)
    t_vector, vector_times = median_time(lambda: jax.block_until_ready(vector(params, keys)), 3)
    cpu_single = _env_cpu_time(lambda: jax.block_until_ready(single(params, jax.random.key(1)))) / int(env.max_steps)
    cpu_vector = _env_cpu_time(lambda: jax.block_until_ready(vector(params, keys))) / (n_vector * vector_steps)
    cost = env_evaluation_cost(env)
    gym_env = PhriEnv("admittance_hri")
    gym_env.reset(seed=0)
    action = np.asarray(env.default_action)
    gym_env.step(action)
    start = time.perf_counter()
    for _ in range(200):
        gym_env.step(action)
    t_gym = (time.perf_counter() - start) / 200
    single_rate = int(env.max_steps) / t_single
    vector_rate = n_vector * vector_steps / t_vector
    figure = {
        "single_steps_per_s": single_rate, "single_x_realtime": single_rate * period,
        "vector_steps_per_s": vector_rate, "vector_x_realtime": vector_rate * period,
        "gym_x_realtime": period / t_gym,
    }
    extra = {"n_vector": n_vector, "vector_steps": vector_steps, "single_steps": int(env.max_steps),
             "control_period_s": period, "inner_steps": env.inner, "single_first_call_s": first_single,
             "vector_first_call_s": first_vector, "single_times_s": single_times,
             "vector_times_s": vector_times, "gym_step_us": t_gym * 1e6,
             "single_cpu_us_per_step": cpu_single * 1e6, "vector_cpu_us_per_step": cpu_vector * 1e6,
             "single_x_realtime_per_core": period / cpu_single, "vector_x_realtime_per_core": period / cpu_vector,
             "evaluations_per_step": 4 * (env.inner + 1), **cost,
             "load_average_1min": os.getloadavg()[0]}
    log(f"env_steps: single {single_rate:.0f} steps/s ({single_rate * period:.0f}x real time), "
        f"{n_vector} vmapped {vector_rate:.0f} steps/s ({vector_rate * period:.0f}x), gym {period / t_gym:.0f}x")
    return figure, extra


def env_rollout(env):
    """``(params, rollout)`` of an environment: ``rollout(params, key, n)`` resets it from ``key`` and takes
    ``n`` steps (a Python int) under its default action in one ``lax.scan``, returning the rewards.

    ``params`` are the environment's arrays (traced, so one compile serves any values), the rest is static.
    The rollout of ``env_steps`` and of benchmarks/env_profile.py.
    """
    params, static = eqx.partition(env, eqx.is_array)

    def rollout(p, key, n):
        e = eqx.combine(p, static)
        _, state = e.reset(key)

        def body(state, _):
            _, state, reward, *_ = e.step(state, e.default_action)
            return state, reward

        return jax.lax.scan(body, state, None, length=n)[1]

    return params, rollout


def cpu_seconds() -> float:
    """CPU seconds (user + system, every thread) this process has used."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _env_cpu_time(fn):
    """CPU seconds (user + system, every thread of this process) of one call of ``fn``."""
    start = cpu_seconds()
    fn()
    return cpu_seconds() - start


def env_evaluation_cost(env, t: float = 0.6) -> dict[str, float]:
    """XLA's ``cost_analysis`` of one evaluation of ``env``'s closed loop (its rates at the initial state, at
    time ``t``, s).

    The count is the compiled program's: a branch of the safety layer's QP counts
    once, as if taken (under ``vmap`` it is, whenever one environment of the batch needs it).
    """
    from jax.flatten_util import ravel_pytree

    closed = env.closed_loop
    x, unravel = ravel_pytree(closed.init(env.stepper.t0, env.q0, env.qdot0))
    analysis = jax.jit(lambda t, x: closed.evaluate(t, unravel(x))[0]).lower(t, x).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list) else analysis
    return {"evaluation_flops": float(analysis.get("flops", float("nan"))),
            "evaluation_transcendentals": float(analysis.get("transcendentals", float("nan")))}


def _env_rows(res, extra):
    """Rows of ``env_steps`` (if present)."""
    r = res.get("env_steps")
    if not r:
        return []
    e = extra["env_steps"]
    return [
        ("env_steps: single env (jitted episode)", f"{r['single_x_realtime']:.0f}x real time",
         "must >= 25x, goal 200x", verdict(r["single_x_realtime"], 25, 200)),
        (f"env_steps: {e['n_vector']:,} envs (vmap)", f"{r['vector_x_realtime']:.3g}x real time",
         "must >= 1e4x, goal 1e5x", verdict(r["vector_x_realtime"], 1e4, 1e5)),
        ("env_steps: Gymnasium step from Python", f"{r['gym_x_realtime']:.0f}x real time",
         f"{e['gym_step_us']:.0f} us/step (load {e['load_average_1min']:.1f})", "info"),
    ] + ([
        ("env_steps: CPU per env step, single / vmapped",
         f"{e['single_cpu_us_per_step']:.0f} / {e['vector_cpu_us_per_step']:.0f} us",
         f"{e['evaluations_per_step']} evaluations of {e['evaluation_flops']:.0f} flops each", "info"),
    ] if "vector_cpu_us_per_step" in e else [])


def bench_digital_batch(n_runs, seed=0, save_every=1000):
    """:func:`bench_batch`'s runs, continuous and on the every-effect digital loop (one key per run).

    Each form gets one untimed warm-up call of the same shapes, then one
    timed call each, continuous first, in this process.
    """
    arm, ref = paper_problem()
    rng = np.random.default_rng(seed)
    q0 = np.asarray(Q0) + 0.1 * rng.standard_normal((n_runs, 2))
    qdot0 = 0.1 * rng.standard_normal((n_runs, 2))
    loop = every_effect_loop(DIGITAL_TORQUE_LIMIT["RISE"])
    keys = jax.random.split(jax.random.key(seed), n_runs)

    def continuous():
        return pk.simulate_batch(
            arm, pk.RISE(), ref, q0=q0, qdot0=qdot0, t_final=T_FINAL, dt=DT, save_every=save_every
        )

    def digital():
        return pk.simulate_batch(
            arm, pk.RISE(), ref, q0=q0, qdot0=qdot0, t_final=T_FINAL, dt=DT, save_every=save_every,
            digital=loop, keys=keys,
        )

    first_c, _ = timed(continuous)
    first_d, _ = timed(digital)
    log(f"digital_batch: warm-up calls {first_c:.1f} s (continuous), {first_d:.1f} s (digital); timing one of each")
    wall_c, res_c = timed(continuous)
    wall_d, res_d = timed(digital)
    figure = {
        "N": n_runs, "continuous_runs_per_s": n_runs / wall_c, "digital_runs_per_s": n_runs / wall_d,
        "ratio": wall_c / wall_d,
    }
    log(f"digital_batch: {figure['continuous_runs_per_s']:.0f} vs {figure['digital_runs_per_s']:.0f} runs/s "
        f"({figure['ratio']:.2f}x)")
    extra = {
        "continuous_wall_s": wall_c, "digital_wall_s": wall_d, "continuous_first_call_s": first_c,
        "digital_first_call_s": first_d, "save_every": save_every, "seed": seed,
        "continuous_completed": int(np.sum(res_c.status == "completed")),
        "digital_completed": int(np.sum(res_d.status == "completed")),
        "loop": loop.describe(),
    }
    return figure, extra


def tick_runner(loop):
    """``run(n) -> latencies (ns)``: :func:`bench_tick`'s timed loop on ``loop``, resumable (own plant and state)."""
    q, qdot, force = np.asarray(Q0, dtype=float), np.zeros(2), np.zeros(2)
    reset, step = loop.compile(q, qdot, force)
    held = {"q": q, "qdot": qdot, "state": reset(0.0, q, qdot, force)}

    def run(n):
        q, qdot, state = held["q"], held["qdot"], held["state"]
        lat = np.empty(n, dtype=np.int64)
        for i in range(n):
            start = time.perf_counter_ns()
            tau, state, _, _ = step(state, q, qdot, force)
            tau = np.asarray(tau)
            lat[i] = time.perf_counter_ns() - start
            qdot = qdot + DT * naive.forward_dynamics(q, qdot, tau)
            q = q + DT * qdot
        held.update(q=q, qdot=qdot, state=state)
        return lat

    return run


# bench_digital_tick in a fresh process whose CPU programs all run in the calling thread.
INLINE_TICK = """
import json, sys
import jax
jax.config.update("jax_cpu_enable_async_dispatch", False)
sys.path.insert(0, sys.argv[1])
import run
figure, extra = run.bench_digital_tick(inline_check=False)
print(json.dumps({"figure": figure, "extra": extra}))
"""


def bench_digital_tick(n_calls=20_000, n_warmup=100, rounds=4_000, inline_check=True):
    """p99 of the compiled :class:`RealtimeLoop` tick with ``digital=`` (the firmware) against the plain tick.

    As :func:`bench_tick` (ARINNSE, Section 4.1 reference, plant in NumPy
    between ticks), for both loops in this process: ``n_warmup`` calls each,
    then ``rounds`` alternating blocks of ``n_calls / rounds`` calls of each
    (5 by default): this machine's latency spikes last milliseconds or more,
    so blocks this short share them between the loops instead of handing
    them to whichever block they fall in (with 10 blocks of 1,000 calls,
    three runs of the same code gave p99 ratios of 0.97x, 1.16x and 1.34x). The digital loop is the every-effect
    loop; only its controller side runs in a tick (see RealtimeLoop).
    With ``inline_check`` the same measurement is repeated, for information,
    in a fresh process with ``jax_cpu_enable_async_dispatch`` off (every
    program inline, the remedy ``RealtimeLoop.compile`` documents for a tick
    over 1000 estimated flops).
    """
    arm, ref = paper_problem()
    q, qdot = np.asarray(Q0, dtype=float), np.zeros(2)
    loops = {
        "continuous": RealtimeLoop(arm, pk.ARINNSE(), ref, DT),
        "digital": RealtimeLoop(arm, pk.ARINNSE(), ref, digital=every_effect_loop(DIGITAL_TORQUE_LIMIT["ARINNSE"])),
    }
    flops = {name: loop.estimated_flops(q, qdot, np.zeros(2)) for name, loop in loops.items()}
    runners = {name: tick_runner(loop) for name, loop in loops.items()}
    for run in runners.values():
        run(n_warmup)
    lat = {name: [] for name in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            lat[name].append(run(n_calls // rounds))
    us = {name: np.concatenate(v) / 1e3 for name, v in lat.items()}
    p99 = {name: float(np.percentile(v, 99)) for name, v in us.items()}
    figure = {"continuous_p99_us": p99["continuous"], "digital_p99_us": p99["digital"],
              "ratio": p99["digital"] / p99["continuous"]}
    log(f"digital_tick: p99 {p99['continuous']:.1f} us vs {p99['digital']:.1f} us ({figure['ratio']:.2f}x)")
    extra = {"calls": n_calls, "warmup_calls": n_warmup, "rounds": rounds, "estimated_flops": flops}
    for name, v in us.items():
        extra[name] = {f"p{p}_us": float(np.percentile(v, p)) for p in (50, 90, 99, 99.9)}
        extra[name]["max_us"] = float(v.max())
    if inline_check:
        proc = subprocess.run(
            [sys.executable, "-c", INLINE_TICK, str(HERE)], capture_output=True, text=True, timeout=600, check=False
        )
        lines = proc.stdout.strip().splitlines()
        extra["inline_dispatch"] = json.loads(lines[-1]) if proc.returncode == 0 and lines else None
        if extra["inline_dispatch"]:
            log(f"digital_tick, async dispatch off: {extra['inline_dispatch']['figure']}")
    return figure, extra


# --- the Panda: JAX plant against the MuJoCo C plant --------------------------------

#: The Panda's "home" keyframe (robots/models/franka_panda.xml), rad.
PANDA_HOME = (0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853)
PANDA_BATCH_T = 2.0  # s, each run of panda_batch (0.5 s with --quick)


def panda_problem():
    """The Panda ARINNSE tracking run: ``q_d = home + 0.1 sin(t + 0.3 i)`` rad per joint i, on the ideal 1 kHz loop.

    ``ARINNSE(n_joints=7)`` with its defaults (``ks = 20``, ``eta = 1.5``, the
    9-node-per-axis RBF layout); :class:`~phrikit.digital.DigitalLoop`
    ``()``: a zero-order hold at 1 kHz with forward-Euler controller states,
    the form :class:`RealtimeLoop` runs beside an arm, so both plants see the
    same discrete controller.
    """
    arm = pk.robots.franka_panda()
    home = np.asarray(PANDA_HOME)
    ref = pk.JointReference(pk.Sinusoid(amplitude=0.1, omega=1.0, phase=0.3 * np.arange(7), offset=home))
    q0 = home + 0.1 * np.sin(0.3 * np.arange(7))  # on the reference at t = 0
    return arm, pk.ARINNSE(n_joints=7), ref, pk.digital.DigitalLoop(period=DT), q0


def mujoco_loop(arm, controller, reference, loop, q0):
    """``run(q0, qdot0, t_final) -> (q, qdot, tau history)``: MuJoCo's C library stepping, RealtimeLoop deciding.

    The loop a MuJoCo user writes: the arm's own MJCF file (``arm.source``)
    with RK4 at ``dt = 1e-3`` and its actuators off, one compiled
    :meth:`RealtimeLoop.compile` tick per period (the digital loop's
    firmware) and one ``mj_step`` under the torque it returns
    (``qfrc_applied``), ``q``, ``qdot`` and ``tau`` recorded every period.
    """
    import mujoco

    m = mujoco.MjModel.from_xml_path(arm.source)
    m.opt.timestep, m.opt.integrator = DT, mujoco.mjtIntegrator.mjINT_RK4
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
    d = mujoco.MjData(m)
    reset, step = RealtimeLoop(arm, controller, reference, digital=loop).compile(q0, np.zeros(arm.n_joints))

    def run(q0, qdot0, t_final):
        n_steps = round(t_final / DT)
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = q0, qdot0
        x = reset(0.0, q0, qdot0)
        Q, Qd, tau = (np.empty((n_steps + 1, arm.n_joints)) for _ in range(3))
        for k in range(n_steps):
            Q[k], Qd[k] = d.qpos, d.qvel
            tick = step(x, d.qpos, d.qvel)
            d.qfrc_applied[:] = tau[k] = tick.tau
            mujoco.mj_step(m, d)
            x = tick.state
        Q[n_steps], Qd[n_steps] = d.qpos, d.qvel
        if tick.fault:
            raise RuntimeError(f"the MuJoCo loop faulted: {RealtimeLoop.fault_reason(tick.fault)}")
        return Q, Qd, tau

    return run


def jax_against_mujoco_loop(arm, ctrl, ref, loop, q0, repeats):
    """``(JAX result, MuJoCo loop's (q, qdot, tau), times, first calls)`` of the same T_FINAL run on both plants.

    Each is called once untimed (the JAX one compiles), then ``repeats`` rounds time one JAX run
    (``simulate(digital=loop)``) and one :func:`mujoco_loop` run each, alternating, so both see the
    same machine; ``times`` holds both lists (s).
    """
    qdot0 = np.zeros(arm.n_joints)
    mj = mujoco_loop(arm, ctrl, ref, loop, q0)

    def jax_run():
        return pk.simulate(arm, ctrl, ref, q0=q0, t_final=T_FINAL, dt=DT, digital=loop)

    first_j, res = timed(jax_run)
    first_m, history = timed(lambda: mj(q0, qdot0, T_FINAL))
    times = {"jax": [], "mujoco": []}
    for _ in range(repeats):
        times["jax"].append(timed(jax_run)[0])
        times["mujoco"].append(timed(lambda: mj(q0, qdot0, T_FINAL))[0])
    return res, history, times, (first_j, first_m)


# bench_panda_run in a fresh process whose CPU programs all run in the calling thread.
INLINE_PANDA = """
import json, sys
import jax
jax.config.update("jax_cpu_enable_async_dispatch", False)
sys.path.insert(0, sys.argv[1])
import run
figure, extra = (run.bench_panda_run(repeats=1, inline_check=False, extras=False) if sys.argv[2] == "run"
                 else run.bench_panda_batch(int(sys.argv[3]), float(sys.argv[4]), inline_check=False))
print(json.dumps({"figure": figure, "extra": extra}))
"""


def inline_dispatch(*args):
    """:data:`INLINE_PANDA` with ``args`` in a fresh process: ``{figure, extra}``, or None if it failed."""
    proc = subprocess.run(
        [sys.executable, "-c", INLINE_PANDA, str(HERE), *map(str, args)], capture_output=True, text=True,
        timeout=1200, check=False,
    )
    lines = proc.stdout.strip().splitlines()
    return json.loads(lines[-1]) if proc.returncode == 0 and lines else None


def bench_panda_run(repeats=3, inline_check=True, extras=True):
    """The 20 s Panda ARINNSE run: JAX plant (``simulate(digital=...)``) against the MuJoCo C loop, same process.

    Each is called once untimed (the JAX one compiles; ``compile_s`` is that
    first call minus the median), then ``repeats`` rounds time one JAX run
    and one MuJoCo run each, alternating; medians compared. The final states
    must agree (1e-9): the same discrete controller on the same dynamics.
    With ``extras``, also timed once each after a first call, for
    information: the continuous-time JAX run and ``simulate(...,
    plant=MujocoPlant())`` (the MuJoCo plant through phrikit's API, which
    records every signal). With ``inline_check`` the comparison is repeated,
    for information, in a fresh process with ``jax_cpu_enable_async_dispatch``
    off: the 7-joint ARINNSE tick is over the 1000 estimated flops under
    which JAX runs a program in the calling thread, so by default every
    tick of the MuJoCo loop pays a thread hand-off; inline is that loop at
    its fastest (the remedy ``RealtimeLoop.compile`` documents).
    """
    arm, ctrl, ref, loop, q0 = panda_problem()
    res, (Q, Qd, _), times, (first_j, first_m) = jax_against_mujoco_loop(arm, ctrl, ref, loop, q0, repeats)
    j, m = statistics.median(times["jax"]), statistics.median(times["mujoco"])
    gap = float(max(np.max(np.abs(res.q[-1] - Q[-1])), np.max(np.abs(res.qdot[-1] - Qd[-1]))))
    load = os.getloadavg()[0]
    log(f"panda_run: JAX {j:.2f} s, MuJoCo loop {m:.2f} s ({m / j:.2f}x), agreement {gap:.1e}, load {load:.2f}")
    figure = {"jax_s": j, "mujoco_s": m, "ratio": m / j, "compile_s": first_j - j}
    extra = {
        "jax_times_s": times["jax"], "mujoco_times_s": times["mujoco"], "jax_first_call_s": first_j,
        "mujoco_first_call_s": first_m, "max_abs_final_state_diff": gap, "status": res.status,
        "load_average_1min": load, "max_abs_error_rad": float(np.max(np.abs(res.error))),
    }
    if extras:
        api = {"digital": loop, "plant": pk.digital.MujocoPlant()}
        for name, kw in (("continuous_jax", {}), ("mujoco_plant_api", api)):
            def call(kw=kw):
                return pk.simulate(arm, ctrl, ref, q0=q0, t_final=T_FINAL, dt=DT, **kw)

            extra[f"{name}_first_call_s"] = timed(call)[0]
            extra[f"{name}_s"] = timed(call)[0]
    if inline_check:
        extra["inline_dispatch"] = inline_dispatch("run")
        if extra["inline_dispatch"]:
            log(f"panda_run, async dispatch off: {extra['inline_dispatch']['figure']}")
    return figure, extra


def bench_fr3_run(repeats=3):
    """The 20 s FR3 ARINNSE run with its dry friction on the ideal 1 kHz loop: JAX plant against MuJoCo, same process.

    The FR3 as shipped (``pk.franka_fr3()``: friction modelled in the JAX plant as
    ``f tanh(qdot / 0.01)``; the MuJoCo loop of :func:`mujoco_loop` runs the same file, whose
    ``frictionloss`` MuJoCo applies as its friction constraint), ARINNSE tracking a 0.1 rad
    sinusoid about home on every joint (each joint reverses, so the friction switches). Timing as
    :func:`bench_panda_run`: one untimed first call each (``compile_s``: the JAX run's first call,
    cold in this process, minus its median), then ``repeats`` alternating rounds, medians
    compared. The two plants' friction laws differ (tests/test_friction.py), so their paths
    differ by a stated amount, reported here, not by rounding.
    """
    arm = pk.franka_fr3()
    home = np.asarray(arm.home)
    ref = pk.JointReference(pk.Sinusoid(amplitude=0.1, omega=1.0, phase=0.3 * np.arange(7), offset=home))
    q0 = home + 0.1 * np.sin(0.3 * np.arange(7))  # on the reference at t = 0
    ctrl, loop = pk.ARINNSE(n_joints=7), pk.digital.DigitalLoop(period=DT)
    res, (Q, _, _), times, (first_j, first_m) = jax_against_mujoco_loop(arm, ctrl, ref, loop, q0, repeats)
    j, m = statistics.median(times["jax"]), statistics.median(times["mujoco"])
    gap = float(np.max(np.abs(res.q - Q)))
    # Friction 0 as a value, not None: the same compiled program.
    no_friction = eqx.tree_at(lambda a: a.frictionloss, arm, jax.numpy.zeros(7))
    frictionless = pk.simulate(no_friction, ctrl, ref, q0=q0, t_final=T_FINAL, dt=DT, digital=loop)
    effect = float(np.max(np.abs(res.q - frictionless.q)))
    load = os.getloadavg()[0]
    log(f"fr3_run: JAX {j:.2f} s, MuJoCo loop {m:.2f} s ({m / j:.2f}x), compile {first_j - j:.1f} s, "
        f"plants differ by {gap:.1e} rad (friction's effect {effect:.1e} rad), load {load:.2f}")
    figure = {"jax_s": j, "mujoco_s": m, "ratio": m / j, "compile_s": first_j - j}
    extra = {
        "jax_times_s": times["jax"], "mujoco_times_s": times["mujoco"], "jax_first_call_s": first_j,
        "mujoco_first_call_s": first_m, "max_abs_q_diff_rad": gap, "friction_effect_rad": effect,
        "status": res.status, "load_average_1min": load, "max_abs_error_rad": float(np.max(np.abs(res.error))),
    }
    return figure, extra


def bench_panda_batch(n_runs=256, t_final=PANDA_BATCH_T, seed=0, save_every=100, inline_check=True):
    """``n_runs`` perturbed Panda runs: one ``simulate_batch`` call against the same runs one by one in the MuJoCo loop.

    ``q0 = home-run start + 0.05 N(0, 1)`` rad, ``qdot0 = 0.05 N(0, 1)`` rad/s
    per joint (``numpy.random.default_rng(seed)``), each ``t_final`` long on
    the ideal 1 kHz loop. The batch gets one untimed warm-up call of the same
    shapes, then one timed call; the MuJoCo loop runs all ``n_runs`` once,
    timed as a whole. Three runs' final states are checked against the batch's
    (1e-9). With ``inline_check`` the comparison is repeated, for
    information, in a fresh process with async dispatch off (as in
    :func:`bench_panda_run`).
    """
    arm, ctrl, ref, loop, q_start = panda_problem()
    rng = np.random.default_rng(seed)
    q0 = q_start + 0.05 * rng.standard_normal((n_runs, 7))
    qdot0 = 0.05 * rng.standard_normal((n_runs, 7))
    mj = mujoco_loop(arm, ctrl, ref, loop, q_start)

    def batch():
        return pk.simulate_batch(arm, ctrl, ref, q0=q0, qdot0=qdot0, t_final=t_final, dt=DT, save_every=save_every,
                                 digital=loop)

    first_b, _ = timed(batch)
    wall_b, res = timed(batch)
    load_b = os.getloadavg()[0]
    start = time.perf_counter()
    finals = [mj(q0[i], qdot0[i], t_final)[0][-1] for i in range(n_runs)]
    wall_m = time.perf_counter() - start
    load_m = os.getloadavg()[0]
    gap = float(max(np.max(np.abs(res.final_q[i] - finals[i])) for i in (0, n_runs // 2, n_runs - 1)))
    figure = {"N": n_runs, "jax_runs_per_s": n_runs / wall_b, "mujoco_runs_per_s": n_runs / wall_m,
              "ratio": wall_m / wall_b}
    log(f"panda_batch: {figure['jax_runs_per_s']:.1f} vs {figure['mujoco_runs_per_s']:.1f} runs/s "
        f"({figure['ratio']:.2f}x), agreement {gap:.1e}, load {load_b:.2f} / {load_m:.2f}")
    extra = {
        "t_final_s": t_final, "jax_wall_s": wall_b, "jax_first_call_s": first_b, "mujoco_wall_s": wall_m,
        "completed": int(np.sum(res.status == "completed")), "max_abs_final_state_diff": gap, "seed": seed,
        "save_every": save_every, "load_average_1min": {"batch": load_b, "mujoco": load_m},
    }
    if inline_check:
        extra["inline_dispatch"] = inline_dispatch("batch", n_runs, t_final)
        if extra["inline_dispatch"]:
            log(f"panda_batch, async dispatch off: {extra['inline_dispatch']['figure']}")
    return figure, extra


# --- report --------------------------------------------------------------------------


# --- the sandbox: sessions per 60 Hz frame, and 50 WebSocket clients -----------------

SANDBOX_FRAME_S = 1 / 60
SANDBOX_SESSIONS = (1, 10, 50)


def bench_sandbox(frames=300, warmup=30, clients=50, seconds=10.0):
    """Server-side ms per 60 Hz frame for 1, 10 and 50 sessions, then ``clients`` WebSocket clients.

    Part 1, in this process: N :class:`~phrikit.sandbox.Session` objects on
    one fake clock that advances 1/60 s a frame, so each frame runs the 16 or
    17 ticks of its 16.7 ms; one frame is, for every session in turn,
    ``Session.frame()`` (the compiled ticks) plus ``json.dumps`` of the
    streamed state, timed together by ``time.perf_counter``. ``warmup``
    untimed frames (the compile is in the first), then ``frames`` timed ones.
    The ratio is the 10-session frame over 10 times the 1-session frame.
    Part 2: ``phrikit sandbox`` in its own process on 127.0.0.1 and
    ``clients`` WebSocket clients in this one; once every client has had its
    first state, ``seconds`` of frames per client are recorded: the interval
    between state messages (p50, p99), the server's tick time and frame
    lateness as the messages report them, and how many frames said "behind".
    """
    import phrikit.sandbox.session as sb

    config = sb.SandboxConfig.from_experiment("paper_hri")
    per_frame, extra = {}, {"frames": frames, "warmup_frames": warmup}
    for n in SANDBOX_SESSIONS:
        clock = [0.0]
        sessions = [sb.Session(config, clock=lambda c=clock: c[0]) for _ in range(n)]
        times, ticks = [], 0
        for i in range(warmup + frames):
            clock[0] += SANDBOX_FRAME_S
            t0 = time.perf_counter()
            for s in sessions:
                json.dumps(s.frame())
            if i >= warmup:
                times.append(time.perf_counter() - t0)
        ticks = sum(s.ticks for s in sessions)
        ms = np.asarray(times) * 1e3
        per_frame[n] = float(np.median(ms))
        extra[f"sessions_{n}"] = {"median_ms": per_frame[n], "p99_ms": float(np.percentile(ms, 99)),
                                  "max_ms": float(ms.max()), "ticks_per_session": ticks / n,
                                  "load_average_1min": os.getloadavg()[0]}
        log(f"sandbox: {n} sessions, {per_frame[n]:.2f} ms per frame (p99 {extra[f'sessions_{n}']['p99_ms']:.2f})")
    figure = {"ms_per_frame_1": per_frame[1], "ms_per_frame_10": per_frame[10], "ms_per_frame_50": per_frame[50],
              "ratio_10_vs_1": per_frame[10] / (10 * per_frame[1])}
    extra["concurrency"] = sandbox_clients(clients, seconds)
    return figure, extra


def sandbox_clients(clients, seconds):
    """``clients`` WebSocket clients against a ``phrikit sandbox`` process for ``seconds`` (see bench_sandbox)."""
    import asyncio
    import socket
    import urllib.request

    import websockets

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        server = subprocess.Popen(
            [sys.executable, "-c", "from phrikit.cli.main import main; main()", "sandbox", "--port", str(port),
             "--max-sessions", str(clients + 5), "--record-dir", tmp],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        try:
            deadline = time.monotonic() + 120
            while True:
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=1).read()
                    break
                except OSError:
                    if time.monotonic() > deadline or server.poll() is not None:
                        raise RuntimeError("phrikit sandbox did not start") from None
                    time.sleep(0.2)
            started = time.monotonic()
            records = asyncio.run(_clients(f"ws://127.0.0.1:{port}/ws", clients, seconds, websockets))
            wall = time.monotonic() - started
        finally:
            server.terminate()
            server.wait(30)
    intervals = np.concatenate([np.diff(r["arrivals"]) for r in records]) * 1e3
    tick = np.concatenate([r["tick_us"] for r in records])
    late = np.concatenate([r["late_ms"] for r in records])
    frames = [len(r["arrivals"]) for r in records]
    out = {
        "clients": clients, "seconds": seconds, "wall_s": wall, "frames_min": int(min(frames)),
        "frames_median": float(np.median(frames)), "every_client_got_frames": bool(min(frames) > 0),
        "interval_p50_ms": float(np.percentile(intervals, 50)), "interval_p99_ms": float(np.percentile(intervals, 99)),
        "tick_p50_us": float(np.percentile(tick, 50)), "tick_p99_us": float(np.percentile(tick, 99)),
        "late_p99_ms": float(np.percentile(late, 99)),
        "behind_fraction": float(np.mean(np.concatenate([r["behind"] for r in records]))),
        "load_average_1min": os.getloadavg()[0],
    }
    log(f"sandbox: {clients} clients, frames per client min {out['frames_min']}, interval p99 "
        f"{out['interval_p99_ms']:.1f} ms, tick p99 {out['tick_p99_us']:.1f} us, behind {out['behind_fraction']:.0%}")
    return out


async def _clients(url, n, seconds, websockets):
    import asyncio

    ready = asyncio.Event()
    first = [0]

    async def client():
        rec = {"arrivals": [], "tick_us": [], "late_ms": [], "behind": []}
        async with websockets.connect(url, max_size=2**20, open_timeout=120) as ws:
            got_first = False
            while True:
                m = json.loads(await ws.recv())
                if m["type"] != "state":
                    continue
                if not got_first:
                    got_first = True
                    first[0] += 1
                    if first[0] == n:
                        ready.set()
                    await ready.wait()
                    stop = time.monotonic() + seconds
                    continue
                now = time.monotonic()
                if now > stop:
                    return rec
                rec["arrivals"].append(now)
                rec["tick_us"].append(m["tick_us"])
                rec["late_ms"].append(m["late_ms"])
                rec["behind"].append(m["behind"])

    results = await asyncio.gather(*(client() for _ in range(n)))
    return [{k: np.asarray(v, dtype=float) for k, v in r.items()} for r in results]


def _sandbox_rows(res, extra, only):
    r = res.get("sandbox")
    if only not in (None, "sandbox") or not r:
        return []
    e = extra["sandbox"]
    out = [(f"sandbox: {n} session{'s' if n > 1 else ''}, ms per 60 Hz frame", f"{r[f'ms_per_frame_{n}']:.2f} ms",
            f"median of {e['frames']}, p99 {e[f'sessions_{n}']['p99_ms']:.2f} ms", "") for n in SANDBOX_SESSIONS]
    out += [
        ("sandbox: 10 sessions within one frame", f"{r['ms_per_frame_10']:.2f} ms", "must < 16.7 ms",
         "meets must" if r["ms_per_frame_10"] < 16.7 else "BELOW TARGET"),
        ("sandbox: 50 sessions within one frame", f"{r['ms_per_frame_50']:.2f} ms", "goal < 16.7 ms",
         "meets goal" if r["ms_per_frame_50"] < 16.7 else "BELOW TARGET"),
        ("sandbox: 10 sessions / (10 x 1 session)", f"{r['ratio_10_vs_1']:.2f}x", "(info)", ""),
    ]
    c = e.get("concurrency")
    if c:
        out.append((f"sandbox: {c['clients']} WebSocket clients, {c['seconds']:g} s",
                    f"interval p99 {c['interval_p99_ms']:.1f} ms, tick p99 {c['tick_p99_us']:.1f} us",
                    f"min {c['frames_min']} frames/client, behind {c['behind_fraction']:.0%}, "
                    f"load {c['load_average_1min']:.1f}", "(report)"))
    return out


# --- sweep (phrikit sweep, issue 13) ---------------------------------------------------

SWEEP_FILE = """\
name: bench_sweep
base: paper_tracking
controllers: [RISE]
set: {{simulation.t_final: {t_final}, simulation.metrics_window: {window}}}
factors:
  robot.b1: {{relative: 20}}
  controllers[RISE].ks: {{relative: 50}}
  initial_state.q0[0]: {{normal: [0.0, 0.1]}}
  initial_state.q0[1]: {{normal: [1.0, 0.1]}}
design: random
samples: {n}
chunk: {chunk}
seed: 0
"""


def _sweep_spec(folder, n, t_final=T_FINAL, chunk=250):
    path = Path(folder) / f"sweep_{n}_{t_final:g}.yaml"
    path.write_text(SWEEP_FILE.format(n=n, t_final=t_final, window=min(2.0, t_final), chunk=chunk))
    return path


def _sweep_rss(n, t_final):
    """Peak RSS (bytes) of a fresh process that runs an ``n``-run sweep in-process (ru_maxrss)."""
    code = (
        "import resource, sys, tempfile; from pathlib import Path; sys.path.insert(0, sys.argv[1]);"
        "import run as b; from phrikit.sweeps import load_sweep, run_sweep;"
        "d = tempfile.mkdtemp(); s = load_sweep(b._sweep_spec(d, int(sys.argv[2]), float(sys.argv[3])));"
        "run_sweep(s, Path(d) / 'out', workers=0);"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)"
    )
    out = subprocess.run([sys.executable, "-c", code, str(HERE), str(n), str(t_final)], capture_output=True,
                         text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


def bench_sweep(n_runs=10_000, rss_runs=(1_000, 100_000), rss_t_final=1.0, chunks=(2_500, 250)):
    """A sweep of ``n_runs`` perturbed Section 4.1 RISE runs, end to end, against raw ``simulate_batch``.

    Factors: ``b1`` +/-20 %, RISE ``ks`` +/-50 %, ``q0`` + 0.1 N(0, 1). Raw: the same runs' objects built
    beforehand (untimed), one ``simulate_batch`` call (default workers: four chunks of 2,500 runs here;
    one warm-up call compiles). Sweep: ``run_sweep(workers=0)`` into a fresh store with a rich progress
    display (to a string), after a one-chunk sweep that compiles, at each chunk size of ``chunks`` (the
    figure is the first: the chunk that gives each of the four threads one chunk, as the raw call does;
    the second is recorded beside it). Memory: peak RSS of a fresh process running a ``rss_runs[1]``-run
    sweep against one running ``rss_runs[0]`` runs, at ``t_final = rss_t_final`` (1 s: a 100,000-run
    sweep of 20 s runs takes minutes here; memory does not depend on the horizon).
    """
    import io

    from rich.console import Console
    from rich.progress import Progress

    from phrikit.experiments.runner import build
    from phrikit.experiments.schema import Experiment
    from phrikit.sweeps import Store, load_sweep, run_sweep

    with tempfile.TemporaryDirectory() as tmp:
        sweep = load_sweep(_sweep_spec(tmp, n_runs, chunk=chunks[0]))
        exps = [Experiment.model_validate(sweep.experiment("RISE", row)) for row in sweep.values()]
        built = [build(e) for e in exps]
        q0 = np.array([e.initial_state.q0 for e in exps])
        n_steps = round(T_FINAL / DT)

        def raw():
            return pk.simulate_batch(
                [b.robot for b in built], [b.controllers["RISE"] for b in built], built[0].reference, q0=q0,
                t_final=T_FINAL, dt=DT, save_every=n_steps,
            )

        first_raw, _ = timed(raw)
        raw_s, res = timed(raw)
        sweep_s, stored = {}, {}
        for chunk in chunks:
            folder = Path(tmp) / f"chunk{chunk}"
            folder.mkdir()
            run_sweep(load_sweep(_sweep_spec(folder, chunk, chunk=chunk)), folder / "warm", workers=0)  # compiles
            progress = Progress(console=Console(file=io.StringIO(), force_terminal=True))
            task = progress.add_task("sweep", total=n_runs)
            with progress:
                sweep_s[chunk], prog = timed(lambda chunk=chunk, folder=folder, task=task, progress=progress: run_sweep(
                    load_sweep(_sweep_spec(folder, n_runs, chunk=chunk)), folder / "out", workers=0,
                    on_progress=lambda p: progress.update(task, completed=p.done)))
            with Store(folder / "out" / "sweep.sqlite", readonly=True) as st:
                stored[chunk] = (int(prog.done), st.table()["E2a_e_1"])
    agree = float(max(np.nanmax(np.abs(v - res.metrics["E2a_e"][:, 0])) for _, v in stored.values()))
    rss = [_sweep_rss(n, rss_t_final) for n in rss_runs]
    main = chunks[0]
    figure = {"N": n_runs, "raw_runs_per_s": n_runs / raw_s, "sweep_runs_per_s": n_runs / sweep_s[main],
              "ratio": raw_s / sweep_s[main], "rss_ratio": rss[1] / rss[0]}
    extra = {"raw_s": raw_s, "raw_first_call_s": first_raw, "chunk": main, "sweep_s": sweep_s[main],
             "stored": stored[main][0], "by_chunk": {str(c): {"sweep_s": t, "ratio": raw_s / t, "stored": stored[c][0]}
                                                     for c, t in sweep_s.items()},
             "completed": int(np.sum(res.status == "completed")), "max_abs_E2a_e_1_diff_vs_raw": agree,
             "rss_runs": list(rss_runs), "rss_bytes": rss, "rss_t_final_s": rss_t_final}
    log(f"sweep: raw {n_runs / raw_s:.0f} runs/s, sweep " + ", ".join(
        f"chunk {c}: {n_runs / t:.0f} runs/s ({raw_s / t:.2f}x)" for c, t in sweep_s.items())
        + f"; peak RSS {rss[0] / 2**20:.0f} MiB ({rss_runs[0]:,} runs) -> {rss[1] / 2**20:.0f} MiB ({rss_runs[1]:,})")
    return figure, extra


def _sweep_rows(res, extra, only):
    if only not in (None, "sweep") or "sweep" not in res:
        return []
    r, e = res["sweep"], extra["sweep"]
    return [
        (f"sweep: raw simulate_batch, N={r['N']:,}", f"{r['raw_runs_per_s']:.0f} runs/s", "(baseline)", ""),
        (f"sweep: phrikit sweep end to end, chunk {e['chunk']:,}",
         f"{r['sweep_runs_per_s']:.0f} runs/s ({e['stored']:,} stored)", "(store + progress)", ""),
        *((f"sweep: ratio at chunk {c}", f"{v['ratio']:.2f}x", "(info)", "") for c, v in e["by_chunk"].items()
          if int(c) != e["chunk"]),
        ("sweep: ratio", f"{r['ratio']:.2f}x", "must >= 0.8x, goal 0.95x", verdict(r["ratio"], 0.8, 0.95)),
        (f"sweep: peak RSS {e['rss_runs'][1]:,} / {e['rss_runs'][0]:,} runs",
         f"{r['rss_ratio']:.2f}x ({e['rss_bytes'][1] / 2**20:.0f} / {e['rss_bytes'][0] / 2**20:.0f} MiB)",
         "must <= 1.5x", verdict(r["rss_ratio"], 1.5, 1.5, higher_is_better=False)),
    ]


def bench_franka_tick(seconds=3.0):
    """phrikit's compute per tick inside the FR3 torque loop (franky-sim on loopback), us; the achieved period.

    Needs the [robot] extra. ``phrikit robot run`` in a fresh process, as a user runs it (every compiled tick
    in the control thread: ``jax_cpu_enable_async_dispatch`` off before JAX's first use), the 3 s ARINNSE hold
    of tests/data/fr3_hold.yaml against franky-sim in another process. The figures split the tick: ``p*_us``
    the callback's wall time (the newest robot state read, the compiled tick, the torque published: what the
    robot's 300 us budget is for), ``cpu_p*_us`` its thread CPU time (the wall time less what the scheduler
    took: a quiet real-time core's figure), ``tick_p*_us`` the compiled tick's call alone inside the loop,
    ``alone_p*_us`` the same program in a tight loop before the motion, ``overhead_p50_us`` the callback's
    p50 less the tick's (Python and franky). franky-sim steps in Python, so the achieved period is the
    simulator's, not a robot's; ``missed`` the robot periods no tick answered.
    """
    from phrikit.hardware.franka_sim import SimulatedFranka
    from phrikit.simulation import DigitalResult

    hold = HERE.parent / "tests" / "data" / "fr3_hold.yaml"
    with tempfile.TemporaryDirectory() as out, SimulatedFranka("127.0.0.9") as sim:
        done = subprocess.run(
            [sys.executable, "-c", "from phrikit.cli.main import main; main()", "robot", "run", str(hold),
             "--robot-ip", sim.host, "--no-realtime", "--duration", str(seconds), "--out", out],
            capture_output=True, text=True, timeout=600,
        )
        if done.returncode != 0:
            raise RuntimeError(f"phrikit robot run failed ({done.returncode}): {done.stderr.strip()[-400:]}")
        result = DigitalResult.load(Path(out) / "robot_ARINNSE.npz")
    t = result.info["timing"]
    figure = {
        "p50_us": t["compute_p50_us"], "p99_us": t["compute_p99_us"], "p999_us": t["compute_p999_us"],
        "max_us": t["compute_max_us"], "cpu_p50_us": t["compute_cpu_p50_us"], "cpu_p99_us": t["compute_cpu_p99_us"],
        "tick_p50_us": t["tick_p50_us"], "tick_p99_us": t["tick_p99_us"], "alone_p50_us": t["tick_alone_p50_us"],
        "alone_p99_us": t["tick_alone_p99_us"], "overhead_p50_us": t["compute_p50_us"] - t["tick_p50_us"],
        "period_mean_us": t["period_mean_us"], "period_std_us": t["period_std_us"],
        "period_p99_us": t["period_p99_us"], "missed": t["missed"], "ticks": len(result.t),
    }
    log(f"franka_tick: p99 {figure['p99_us']:.0f} us (thread CPU p99 {figure['cpu_p99_us']:.0f} us, the tick alone "
        f"p50 {figure['alone_p50_us']:.0f} us), period {figure['period_mean_us']:.0f} "
        f"+- {figure['period_std_us']:.0f} us, {figure['missed']:.0f} periods missed")
    return figure, {"stop": result.message, "lines": done.stderr.strip().splitlines()[-3:]}


def _franka_rows(res):
    t = res.get("franka_tick")
    if not t:
        return []
    return [
        ("franka_tick: compute p99", f"{t['p99_us']:.0f} us", "must <= 300 us, goal <= 50 us",
         verdict(t["p99_us"], 300.0, 50.0, higher_is_better=False)),
        ("franka_tick: thread CPU p50 / p99 (info)", f"{t['cpu_p50_us']:.0f} / {t['cpu_p99_us']:.0f} us", "", "info"),
        ("franka_tick: compiled tick alone p50 / p99 (info)", f"{t['alone_p50_us']:.0f} / {t['alone_p99_us']:.0f} us",
         "", "info"),
        ("franka_tick: Python + franky per tick, p50 (info)", f"{t['overhead_p50_us']:.0f} us", "", "info"),
        ("franka_tick: period (info)", f"{t['period_mean_us']:.0f} +- {t['period_std_us']:.0f} us "
         f"(p99 {t['period_p99_us']:.0f} us), {t['missed']:.0f} of {t['ticks'] + t['missed']:.0f} missed", "1000 us",
         "info"),
    ]


# --- tune (issue #25): the gradient method against Optuna's TPE, same objective, same process -------------

#: The Section 4.2 task shortened so that 500 TPE trials take minutes on this 2-core machine: its first
#: 2 s (the push at 10-15 s is outside), 4 training scenarios of experiments/tuning/section42.yaml's
#: factors (b1, b2, b3, the disturbance's amplitude), 8 held-out ones.
TUNE_T_FINAL = 2.0
TUNE_SCENARIOS = 4
TUNE_HELD_OUT = 8
TUNE_METHOD = "lbfgs"
TUNE_STARTS = 8  # the gradient method's starts: the paper's gains, then 7 Latin-hypercube points


def tune_problem(t_final=TUNE_T_FINAL, scenarios=TUNE_SCENARIOS, held_out=TUNE_HELD_OUT):
    """experiments/tuning/section42.yaml for ARINNSE alone (its parameters ``ks``, ``xi``, ``kn``, their bounds,
    the objective, the torque-limit constraint and the factors as shipped), shortened: a ``Tuning``."""
    import yaml

    from phrikit.tuning import parse_tuning

    folder = HERE.parent / "experiments" / "tuning"
    data = yaml.safe_load((folder / "section42.yaml").read_text())
    data["set"]["simulation.t_final"] = t_final
    data["scenarios"]["samples"] = scenarios
    data["held_out"]["samples"] = held_out
    data["controllers"] = ["ARINNSE"]
    data["parameters"] = {k: p for k, p in data["parameters"].items() if not k.startswith("controllers[RISE]")}
    return parse_tuning(yaml.safe_dump(data, sort_keys=False), "section42.yaml (benchmark)", base_dir=folder)


def bench_tune(trials=500, steps=160, method=TUNE_METHOD, starts=TUNE_STARTS):
    """Wall time of the gradient method to reach Optuna TPE's best cost after ``trials`` trials, against TPE's
    own wall time for those trials, both through ``run_tuning`` in this process on :func:`tune_problem`.
    The gradient method runs from ``starts`` starts (docs/tuning.md, "Multi-start"), ``steps`` evaluations
    in all.

    Each method's programs are compiled first (a one-step run each, untimed; their times are recorded):
    the figure compares optimisation, not compilation. TPE evaluates the file's ``batch`` (16) trials per
    vectorised call; the gradient method one forward-mode gradient (3 tangents) per step. The gradient
    method's time to reach is from the start of its first evaluation to the end of the step whose cost is
    at most TPE's best (the store's writes included); ``None`` if ``steps`` steps do not reach it.
    """
    from phrikit.tuning.runner import run_tuning

    tuning = tune_problem()
    c = "ARINNSE"
    with tempfile.TemporaryDirectory() as tmp:
        compile_s = {}
        for m in ("optuna", method):
            compile_s[m], _ = timed(lambda m=m: run_tuning(tuning, Path(tmp) / f"warm_{m}", method=m, budget=1))
        log(f"tune: compiled ({', '.join(f'{m} {t:.0f} s' for m, t in compile_s.items())}); {trials} TPE trials")
        batches = []  # (trials done, time) after each batch of TPE trials
        t_tpe = time.perf_counter()
        tpe = run_tuning(tuning, Path(tmp) / "optuna", method="optuna", budget=trials,
                         on_step=lambda _c, done: batches.append(time.perf_counter()))["controllers"][c]
        stamps = []
        grad = run_tuning(tuning, Path(tmp) / method, method=method, budget=steps, starts=starts,
                          on_step=lambda _c, _k: stamps.append(time.perf_counter()))["controllers"][c]
    tpe_costs = np.array([r["cost"] for r in tpe["history"]])
    target = float(tpe_costs.min())
    costs = np.array([r["cost"] for r in grad["history"]])
    hit = next((k for k, cost in enumerate(costs) if cost <= target), None)
    start = stamps[0] - grad["history"][0]["wall_s"]
    reach_s = None if hit is None else stamps[hit] - start
    best_so_far = np.minimum.accumulate(tpe_costs)
    # The other way round: TPE's time to reach the gradient method's best (its batch's end; from the call).
    batch = tuning.file.batch
    first = next((n for n, cost in enumerate(tpe_costs) if cost <= costs.min()), None)
    tpe_reach_s = None if first is None else batches[min(first // batch, len(batches) - 1)] - t_tpe
    figure = {
        "trials": trials, "optuna_s": tpe["wall_s"], "gradient_s": reach_s,
        "ratio": None if reach_s is None else reach_s / tpe["wall_s"],
        "optuna_held_out": tpe["held_out"]["objective_after"], "gradient_held_out": grad["held_out"]["objective_after"],
    }
    extra = {
        "method": method, "starts": starts, "gradient_starts": [r["start"] for r in grad["history"]],
        "t_final_s": TUNE_T_FINAL, "scenarios": TUNE_SCENARIOS, "held_out_scenarios": TUNE_HELD_OUT,
        "parameters": grad["parameters"], "compile_s": compile_s, "optuna_best": target, "optuna_best_p": tpe["tuned"],
        "optuna_best_after": {str(n): float(best_so_far[n - 1]) for n in (16, 64, 128, 256, trials) if n <= trials},
        "gradient_steps_to_reach": None if hit is None else hit + 1, "gradient_steps": len(costs),
        "gradient_best": float(costs.min()), "gradient_best_p": grad["tuned"], "gradient_costs": costs.tolist(),
        "gradient_wall_s": grad["wall_s"], "start_objective": float(costs[0]),
        "optuna_trials_to_gradient_best": None if first is None else first + 1,
        "optuna_s_to_gradient_best": tpe_reach_s,
        "gradient_s_to_within_1_percent": next((stamps[k] - start for k, cost in enumerate(costs)
                                                 if cost <= 1.01 * target), None),
        "load_average_1min": os.getloadavg()[0],
    }
    log(f"tune: TPE {trials} trials {tpe['wall_s']:.1f} s, best {target:.6g}; {method} "
        + (f"reached it in {reach_s:.1f} s ({hit + 1} steps)" if hit is not None else
           f"did not reach it in {len(costs)} steps (best {costs.min():.6g})"))
    return figure, extra


def _tune_rows(res, extra):
    t = res.get("tune")
    if not t:
        return []
    e = extra["tune"]
    n = f"{e['scenarios']} scenarios x {e['t_final_s']:g} s"
    reach = ("not reached" if t["gradient_s"] is None else
             f"{t['gradient_s']:.1f} s ({e['gradient_steps_to_reach']} gradient evaluations)")
    return [
        (f"tune: Optuna TPE, {t['trials']} trials ({n})", f"{t['optuna_s']:.1f} s",
         f"best {e['optuna_best']:.6g}, held-out {t['optuna_held_out']:.6g}", ""),
        (f"tune: {e['method']} to TPE's best", reach,
         f"best {e['gradient_best']:.6g}, held-out {t['gradient_held_out']:.6g}", ""),
        ("tune: ratio gradient / TPE", "not reached" if t["ratio"] is None else
         f"{t['ratio']:.3f} (load {e['load_average_1min']:.1f})", "must <= 1/5, goal 1/20",
         "BELOW TARGET" if t["ratio"] is None else verdict(t["ratio"], 0.2, 0.05, higher_is_better=False)),
        (f"tune: TPE to {e['method']}'s best (info)", "not reached" if e["optuna_s_to_gradient_best"] is None else
         f"{e['optuna_s_to_gradient_best']:.1f} s ({e['optuna_trials_to_gradient_best']} trials)", "", ""),
    ]


def verdict(value, must, goal, higher_is_better=True):
    """``meets goal``, ``meets must`` or ``BELOW TARGET`` (``n/a`` for a missing value)."""
    if value is None:
        return "n/a"

    def ok(limit):
        return value >= limit if higher_is_better else value <= limit

    return "meets goal" if ok(goal) else "meets must" if ok(must) else "BELOW TARGET"


def rows(res, extra, quick, only=None):
    """Table rows ``(figure, value, target, verdict)``; with ``only``, the rows of that key alone."""
    if only in ("first_result", "failure_cold"):
        return _cold_rows(res, extra, only)
    if only in DIGITAL_KEYS:
        return _digital_rows(res, extra, only)
    if only in PANDA_KEYS:
        return _panda_rows(res, extra, only)
    if only == "sandbox":
        return _sandbox_rows(res, extra, only)
    if only == "safe_hri_run":
        return _safe_rows(res, extra)
    if only == "passivity_run":
        return _passivity_rows(res, extra)
    if only == "sweep":
        return _sweep_rows(res, extra, only)
    if only == "franka_tick":
        return _franka_rows(res)
    if only == "env_steps":
        return _env_rows(res, extra)
    if only in COMPILE_KEYS:
        return _compile_rows(res, only)
    if only == "tune":
        return _tune_rows(res, extra)
    out = []
    for key, label in (("single_run", "RISE 20 s run"), ("arinnse_run", "ARINNSE 20 s run")):
        if only not in (None, key):
            continue
        r, e = res[key], extra[key]
        reps = e["naive_repeats"]
        out += [
            (f"{label}: naive NumPy", f"{r['naive_s']:.3f} s", f"median of {reps}", ""),
            (f"{label}: phrikit", f"{r['phrikit_s'] * 1e3:.1f} ms", "median of 5, after compile", ""),
            (f"{label}: phrikit save_every=20", _ms(e["phrikit_save_every_20_s"]), "(info)", ""),
            (f"{label}: speedup", f"{r['speedup']:.1f}x", "must >= 100x, goal 300x", verdict(r["speedup"], 100, 300)),
            (f"{label}: final-state agreement", f"{e['max_abs_final_state_diff']:.1e}", "<= 1e-9", "ok"),
        ]
    if only in ("single_run", "arinnse_run"):
        return out
    # batch, tick, rbf_scaling and reproduce print together (``--only`` one of them shows the other three
    # as stored): the reproduce rows read the naive RISE time.
    b, tk, rb, rp = (res[k] for k in ("batch", "tick", "rbf_scaling", "reproduce"))
    n_note = " (--quick)" if quick else ""
    out += [
        (f"batch: runs/s at N={b['N']:,}{n_note}", f"{b['runs_per_s']:.0f}/s",
         "must >= 500, goal 740 (N=10,000)", verdict(b["runs_per_s"], 500, 740)),
        ("batch: completed", f"{extra['batch']['completed']:,}/{b['N']:,}", "all", ""),
        ("tick: p50 (ARINNSE, 10,000 calls)", f"{tk['p50_us']:.1f} us", "(info)", ""),
        ("tick: p99", f"{tk['p99_us']:.1f} us", "must <= 100 us, goal 20 us",
         verdict(tk["p99_us"], 100, 20, higher_is_better=False)),
    ]
    ratios = extra["rbf_scaling"]["ratio_vs_9"]
    horizon = extra["rbf_scaling"]["horizon_s"]
    for k, val in rb.items():
        out.append((f"rbf: {k} nodes ({horizon:g} s run)", f"{val:.2f} us/step", f"{ratios[k]:.2f}x of 9 nodes", ""))
    dev = extra["rbf_scaling"]["mid_point_deviation"]
    worst = ratios["200"] / (200 / 9)
    rbf_verdict = "meets goal" if worst <= 1.25 and dev <= 0.10 else "meets must" if worst <= 1.25 else "BELOW TARGET"
    out.append(("rbf: linearity", f"200/9 = {ratios['200']:.2f}x, mid-point off line {dev:.0%}",
                "must: <= 1.25 x linear (27.8x); goal: + on a line (10%)", rbf_verdict))
    if rp["warm_s"] is None:
        out.append(("reproduce", "unavailable", "warm <= 5x / 2x naive RISE run", "n/a"))
    else:
        naive_s = res["single_run"]["naive_s"]
        cold = extra["reproduce"]["cold_timings"]
        flags = "".join(f" {f}" for f in extra["reproduce"]["flags"])
        target = "must <= 5x naive, goal 2x" + (" (full run; these flags shorten it)" if flags else "")
        warm_verdict = verdict(rp["warm_s"], 5 * naive_s, 2 * naive_s, higher_is_better=False)
        out += [
            (f"reproduce{flags}: cold", f"{rp['cold_s']:.1f} s", _split(cold), ""),
            ("reproduce: warm", f"{rp['warm_s']:.1f} s ({rp['warm_s'] / naive_s:.2f}x naive RISE)",
             target, warm_verdict),
            ("reproduce: warm split", _split(rp), "(info)", ""),
        ]
        if rp.get("cold_ratio") is not None:
            ratio = rp["cold_ratio"]
            out.append(("reproduce: cold / naive six runs", f"{ratio:.2f}x ({rp['naive_six_s']:.1f} s naive)",
                        "must <= 0.5x, goal 0.2x", verdict(ratio, 0.5, 0.2, higher_is_better=False)))
    tail = (_cold_rows(res, extra, None) + _digital_rows(res, extra, None) + _panda_rows(res, extra, None)
            + _sandbox_rows(res, extra, None)
            + _sweep_rows(res, extra, None))
    tail += _safe_rows(res, extra) + _passivity_rows(res, extra) + _compile_rows(res, None)
    tail += _env_rows(res, extra)
    tail += _tune_rows(res, extra)
    return out + (tail if only is None else [])


def _compile_rows(res, only):
    """Rows of ``run_end_to_end`` and ``panda_first_result`` (those present)."""
    out = []
    r = res.get("run_end_to_end")
    if only in (None, "run_end_to_end") and r and r.get("speedup") is not None:
        out += [
            ("run_end_to_end: phrikit run paper_tracking, warm", f"{r['phrikit_s']:.1f} s", "figures included", ""),
            ("run_end_to_end: naive NumPy, 3 runs", f"{r['naive_s']:.1f} s", "no figures", ""),
            ("run_end_to_end: speedup", f"{r['speedup']:.2f}x", "must >= 3x, goal 10x", verdict(r["speedup"], 3, 10)),
        ]
    r = res.get("panda_first_result")
    if only in (None, "panda_first_result") and r and r.get("ratio") is not None:
        out += [
            ("panda_first_result: cold run to results.json", f"{r['first_result_s']:.1f} s", "panda_hri", ""),
            ("panda_first_result: MuJoCo C loop, 3 runs", f"{r['mujoco_s']:.1f} s", "same controllers", ""),
            ("panda_first_result: ratio", f"{r['ratio']:.2f}x", "must <= 3x, goal <= 1x",
             verdict(r["ratio"], 3, 1, higher_is_better=False)),
        ]
    return out


def _safe_rows(res, extra):
    """Rows of ``safe_hri_run`` (if present)."""
    r = res.get("safe_hri_run")
    if not r:
        return []
    e = extra["safe_hri_run"]
    active = ", ".join(f"{k} {v:.0%}" for k, v in e["fraction_active"].items())
    return [
        ("safe_hri_run: plain HRI 30 s", f"{r['plain_s'] * 1e3:.1f} ms", "median of 5", ""),
        ("safe_hri_run: safety layer + audit", f"{r['safe_s'] * 1e3:.1f} ms", f"{e['status']}, active: {active}", ""),
        ("safe_hri_run: ratio", f"{r['ratio']:.2f}x (load {e['load_average_1min']:.1f})", "must <= 1.5x, goal 1.2x",
         verdict(r["ratio"], 1.5, 1.2, higher_is_better=False)),
    ]


def _passivity_rows(res, extra):
    """Rows of ``passivity_run`` (if present)."""
    r = res.get("passivity_run")
    if not r:
        return []
    e = extra["passivity_run"]
    return [
        ("passivity_run: plain HRI 30 s", f"{r['plain_s'] * 1e3:.1f} ms", "median of 5", ""),
        ("passivity_run: tank + observer", f"{r['passive_s'] * 1e3:.1f} ms",
         f"{e['status']}, tank min {e['tank_level_min_J']:.3g} J", ""),
        ("passivity_run: ratio", f"{r['ratio']:.2f}x (load {e['load_average_1min']:.1f})", "must <= 1.2x",
         verdict(r["ratio"], 1.2, 1.2, higher_is_better=False)),
    ]


def _digital_rows(res, extra, only):
    """Rows of ``digital_run``, ``digital_batch`` and ``digital_tick`` (those present)."""
    out = []
    r = res.get("digital_run")
    if only in (None, "digital_run") and r:
        e = extra["digital_run"]
        out += [
            ("digital_run: continuous ARINNSE 20 s", f"{r['continuous_s'] * 1e3:.1f} ms", "median of 5", ""),
            ("digital_run: every effect, 1 kHz", f"{r['digital_s'] * 1e3:.1f} ms",
             f"median of 5, {e['status']}, limited {e['limited_fraction']:.1%} of periods", ""),
            ("digital_run: ratio", f"{r['ratio']:.2f}x", "must <= 1.5x, goal 1.1x",
             verdict(r["ratio"], 1.5, 1.1, higher_is_better=False)),
        ]
    b = res.get("digital_batch")
    if only in (None, "digital_batch") and b:
        e = extra["digital_batch"]
        out += [
            (f"digital_batch: continuous, N={b['N']:,}", f"{b['continuous_runs_per_s']:.0f}/s",
             f"{e['continuous_completed']:,} completed", ""),
            (f"digital_batch: every effect, N={b['N']:,}", f"{b['digital_runs_per_s']:.0f}/s",
             f"{e['digital_completed']:,} completed", ""),
            ("digital_batch: throughput ratio", f"{b['ratio']:.2f}x", "must >= 0.7x, goal 0.9x",
             verdict(b["ratio"], 0.7, 0.9)),
        ]
    t = res.get("digital_tick")
    if only in (None, "digital_tick") and t:
        e = extra["digital_tick"]
        fl = e["estimated_flops"]
        out += [
            ("digital_tick: continuous p99", f"{t['continuous_p99_us']:.1f} us",
             f"p50 {e['continuous']['p50_us']:.1f} us, {fl['continuous']:.0f} flops", ""),
            ("digital_tick: firmware p99", f"{t['digital_p99_us']:.1f} us",
             f"p50 {e['digital']['p50_us']:.1f} us, {fl['digital']:.0f} flops; must < 300 us, goal 50 us",
             verdict(t["digital_p99_us"], 300, 50, higher_is_better=False)),
            ("digital_tick: p99 ratio", f"{t['ratio']:.2f}x", "must <= 1.2x",
             "meets must" if t["ratio"] <= 1.2 else "BELOW TARGET"),
        ]
        inline = e.get("inline_dispatch")
        if inline:
            f = inline["figure"]
            out.append(("digital_tick: async dispatch off (info)",
                        f"{f['continuous_p99_us']:.1f} / {f['digital_p99_us']:.1f} us = {f['ratio']:.2f}x",
                        "fresh process, every program inline", ""))
    return out


def _panda_rows(res, extra, only):
    """Rows of ``panda_run`` and ``panda_batch`` (those present), each ratio with the load it was measured at."""
    out = []
    r = res.get("panda_run")
    if only in (None, "panda_run") and r:
        e = extra["panda_run"]
        out += [
            ("panda_run: JAX plant, ARINNSE 20 s, 1 kHz", f"{r['jax_s']:.2f} s",
             f"median of {len(e['jax_times_s'])}, compile {r['compile_s']:.1f} s, {e['status']}", ""),
            ("panda_run: MuJoCo C loop (RealtimeLoop)", f"{r['mujoco_s']:.2f} s",
             f"median of {len(e['mujoco_times_s'])}; final states agree to {e['max_abs_final_state_diff']:.0e}", ""),
            ("panda_run: JAX continuous / plant=MujocoPlant", f"{e['continuous_jax_s']:.2f} / "
             f"{e['mujoco_plant_api_s']:.2f} s", "(info)", ""),
            ("panda_run: ratio MuJoCo / JAX", f"{r['ratio']:.2f}x (load {e['load_average_1min']:.1f})",
             "must >= 1x, goal 3x", verdict(r["ratio"], 1.0, 3.0)),
        ]
        inline = e.get("inline_dispatch")
        if inline:
            f = inline["figure"]
            out.append(("panda_run: async dispatch off (info)",
                        f"{f['mujoco_s']:.2f} / {f['jax_s']:.2f} s = {f['ratio']:.2f}x "
                        f"(load {inline['extra']['load_average_1min']:.1f})",
                        "fresh process, every program inline", ""))
    f = res.get("fr3_run")
    if only in (None, "fr3_run") and f:
        e = extra["fr3_run"]
        out += [
            ("fr3_run: JAX plant, FR3 ARINNSE 20 s, friction, 1 kHz", f"{f['jax_s']:.2f} s",
             f"median of {len(e['jax_times_s'])}, {e['status']}", ""),
            ("fr3_run: compile, cold", f"{f['compile_s']:.1f} s", "first call minus median", ""),
            ("fr3_run: MuJoCo C loop (RealtimeLoop)", f"{f['mujoco_s']:.2f} s",
             f"median of {len(e['mujoco_times_s'])}; paths differ by {e['max_abs_q_diff_rad']:.1e} rad "
             f"(friction's effect {e['friction_effect_rad']:.1e} rad)", ""),
            ("fr3_run: ratio MuJoCo / JAX", f"{f['ratio']:.2f}x (load {e['load_average_1min']:.1f})",
             "must >= 1x, goal 5x", verdict(f["ratio"], 1.0, 5.0)),
        ]
    b = res.get("panda_batch")
    if only in (None, "panda_batch") and b:
        e = extra["panda_batch"]
        load = e["load_average_1min"]
        out += [
            (f"panda_batch: simulate_batch, N={b['N']}, {e['t_final_s']:g} s", f"{b['jax_runs_per_s']:.1f}/s",
             f"{e['completed']}/{b['N']} completed, first call {e['jax_first_call_s']:.1f} s", ""),
            ("panda_batch: MuJoCo loop, one by one", f"{b['mujoco_runs_per_s']:.1f}/s",
             f"final states agree to {e['max_abs_final_state_diff']:.0e}", ""),
            ("panda_batch: throughput ratio", f"{b['ratio']:.2f}x (load {load['batch']:.1f} / {load['mujoco']:.1f})",
             "must >= 1x, goal 5x", verdict(b["ratio"], 1.0, 5.0)),
        ]
        inline = e.get("inline_dispatch")
        if inline:
            f, il = inline["figure"], inline["extra"]["load_average_1min"]
            out.append(("panda_batch: async dispatch off (info)",
                        f"{f['jax_runs_per_s']:.1f} / {f['mujoco_runs_per_s']:.1f} runs/s = {f['ratio']:.2f}x "
                        f"(load {il['batch']:.1f} / {il['mujoco']:.1f})", "fresh process, every program inline", ""))
    return out


def _cold_rows(res, extra, only):
    """Rows of ``first_result`` and ``failure_cold`` (those present)."""
    out = []
    fr = res.get("first_result")
    if only in (None, "first_result") and fr:
        if fr["ratio"] is None:
            out.append(("first result, cold (README example)", "failed", "", "n/a"))
        else:
            out += [
                ("naive NumPy Section 4.2 run (30 s)", f"{fr['naive_hri_s']:.1f} s",
                 f"agreement {extra['first_result']['max_abs_final_state_diff']:.1e} <= 1e-9", "ok"),
                ("first result, cold (README example)", f"{fr['first_result_cold_s']:.1f} s",
                 "fresh process to first printed metric", ""),
                ("first result cold / naive", f"{fr['ratio']:.2f}", "must <= 1, goal <= 1/3",
                 verdict(fr["ratio"], 1.0, 1 / 3, higher_is_better=False)),
            ]
    fc = res.get("failure_cold")
    if only in (None, "failure_cold") and fc:
        out.append(("cold normal Section 4.2 run", _s(fc["normal_s"]), "fresh process, start to exit", ""))
        for case, label in (("singular", "ReferenceSingularityError"), ("diverged", "DivergenceError")):
            r = fc[f"{case}_ratio"]
            out.append((f"cold failing run: {label}", _s(fc[f"{case}_s"]),
                        f"{r:.2f}x the normal run" if r is not None else "", ""))
    return out


def _s(seconds):
    return "failed" if seconds is None else f"{seconds:.1f} s"


def _ms(seconds):
    return "skipped (--quick)" if seconds is None else f"{seconds * 1e3:.1f} ms"


def _split(t):
    # plot_s is the wait for the figures after the runs; draw_s their drawing time, overlapping the runs.
    names = {"compile_s": "compile", "simulate_s": "simulate", "plot_s": "plot wait", "draw_s": "drawing"}
    return ", ".join(f"{label} {t[k]:.1f} s" for k, label in names.items() if t.get(k) is not None)


def print_table(table_rows, title):
    """Print the rows with rich (a phrikit dependency)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in ("figure", "value", "target", "verdict"):
        table.add_column(col)
    for row in table_rows:
        style = "bold red" if row[3] == "BELOW TARGET" else None
        table.add_row(*row, style=style)
    Console(width=160).print(table)


def machine_info():
    """What the figures were measured on."""
    import jax

    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "phrikit": pk.__version__,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_at_start": os.getloadavg(),
        "jax_backend": jax.default_backend(),
    }


DIGITAL_KEYS = ("digital_run", "digital_batch", "digital_tick")
PANDA_KEYS = ("panda_run", "panda_batch", "fr3_run")
COMPILE_KEYS = ("run_end_to_end", "panda_first_result")
KEYS = (
    "single_run", "arinnse_run", "batch", "tick", "rbf_scaling", "reproduce", "first_result", "failure_cold",
    *DIGITAL_KEYS, *PANDA_KEYS, "sandbox", "safe_hri_run", "passivity_run", "sweep", "franka_tick",
    "env_steps",
    *COMPILE_KEYS,
    "tune",
)


def measure(key, quick):
    """``(figure, extra)`` of one key of ``results.json``."""
    if key == "single_run":
        return bench_run("single_run", pk.RISE(), lambda: naive.simulate_rise(Q0, (0.0, 0.0), T_FINAL, DT), quick)
    if key == "arinnse_run":
        arinnse = pk.ARINNSE()
        net = naive_network(arinnse.network)
        return bench_run(
            "arinnse_run", arinnse, lambda: naive.simulate_arinnse(net, Q0, (0.0, 0.0), T_FINAL, DT), quick
        )
    if key == "batch":
        figure, extra = bench_batch(1_000 if quick else 10_000)
        log(f"batch: {figure['runs_per_s']:.0f} runs/s")
        return figure, extra
    if key == "tick":
        figure, extra = bench_tick()
        log(f"tick: p50 {figure['p50_us']:.1f} us, p99 {figure['p99_us']:.1f} us")
        return figure, extra
    if key == "rbf_scaling":
        return bench_rbf(5.0 if quick else T_FINAL, 3)
    if key == "reproduce":
        return bench_reproduce(quick)
    if key == "first_result":
        return bench_first_result()
    if key == "digital_run":
        return bench_digital_run()
    if key == "digital_batch":
        return bench_digital_batch(1_000 if quick else 10_000)
    if key == "digital_tick":
        return bench_digital_tick()
    if key == "panda_run":
        return bench_panda_run(1 if quick else 3)
    if key == "panda_batch":
        return bench_panda_batch(256, 0.5 if quick else PANDA_BATCH_T)
    if key == "fr3_run":
        return bench_fr3_run(1 if quick else 3)
    if key == "sandbox":
        return bench_sandbox(frames=120 if quick else 300, seconds=5.0 if quick else 10.0)
    if key == "safe_hri_run":
        return bench_safe_hri_run(3 if quick else 5)
    if key == "passivity_run":
        return bench_passivity_run(3 if quick else 5)
    if key == "sweep":
        return bench_sweep(1_000 if quick else 10_000)
    if key == "franka_tick":
        return bench_franka_tick()
    if key == "env_steps":
        return bench_env_steps(1024 if quick else 4096)
    if key == "run_end_to_end":
        return bench_run_end_to_end()
    if key == "panda_first_result":
        return bench_panda_first_result()
    if key == "tune":
        return bench_tune(100 if quick else 500)
    return bench_failure_cold()


def main(argv=None):
    """Run every figure (or ``--only`` one), print the table, write the JSON files.

    Exit status 0 unless a naive loop disagrees with phrikit.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="N=1,000 batch, 5 s RBF runs, one naive repeat, shortened reproduce"
    )
    parser.add_argument(
        "--only", choices=KEYS, metavar="KEY",
        help=f"measure one key ({', '.join(KEYS)}) and merge it into the stored files",
    )
    args = parser.parse_args(argv)
    quick = args.quick
    t_start = time.perf_counter()
    machine = machine_info()
    extra = {"machine": machine, "quick": quick}
    res = {}
    for key in (args.only,) if args.only else KEYS:
        res[key], extra[key] = measure(key, quick)
    wall = time.perf_counter() - t_start
    machine["load_average_at_end"] = os.getloadavg()

    if args.only:
        # A partial run keeps every other key's stored figures; its own machine goes beside them.
        stored = _read_json(HERE / "results.json")
        stored_extra = _read_json(HERE / "results_extra.json")
        stored[args.only] = res[args.only]
        stored_extra[args.only] = extra[args.only]
        stored_extra.setdefault("only_runs", {})[args.only] = {**machine, "quick": quick, "benchmark_wall_s": wall}
        res, extra = stored, stored_extra
    else:
        extra["benchmark_wall_s"] = wall
    (HERE / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    (HERE / "results_extra.json").write_text(json.dumps(extra, indent=2) + "\n")
    load = machine["load_average_at_start"][0], machine["load_average_at_end"][0]
    title = (f"phrikit benchmarks{' (--quick)' if quick else ''}{f' --only {args.only}' if args.only else ''}, "
             f"{machine['date']}, {machine['cpu_count']} cores, load {load[0]:.1f} -> {load[1]:.1f}, {wall:.0f} s")
    print_table(rows(res, extra, quick, only=args.only), title)
    print(f"wrote {HERE / 'results.json'} and {HERE / 'results_extra.json'}")
    return 0


def _read_json(path):
    return json.loads(path.read_text()) if path.exists() else {}


if __name__ == "__main__":
    sys.exit(main())
