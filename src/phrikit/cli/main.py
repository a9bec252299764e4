"""The ``phrikit`` command: reproduce the paper, run an experiment file, list the shipped ones.

``phrikit reproduce`` runs Section 4.1 and 4.2 of Chen et al. (2025) from
the shipped experiment files and writes ``tables.md``, ``results.json``,
``timings.json`` and the PNG Figures 5-18. ``phrikit run FILE`` runs one
experiment file; ``phrikit audit FILE_OR_RESULT`` audits runs against the
ISO/TS 15066 body-region limits; ``phrikit digital-study`` runs the paper's tests on a
digital loop, one effect at a time ("Table 4"); ``phrikit list`` lists the
shipped ones. This module builds the app and registers, in one place after its
own commands, those of the other command files: ``phrikit sandbox`` (a page
where you push the arm with the mouse, ``cli/sandbox.py``), ``phrikit
operator-study`` and ``phrikit kn-ks-study`` (``cli/operator_study.py``) and
``phrikit sweep`` (``cli/sweep.py``). What several of them use (the shared
options, the error handling, the cache switch) is in ``cli/common.py``.

Every error a user can cause (a bad file, flag or value, a folder that
cannot be written) prints one red line and exits with status 2, without a
traceback, before anything is simulated. A run that diverges or whose
reference becomes unreachable does not stop the others: every run is
written (the failed one cut at its last valid sample, its status in
``results.json`` and ``tables.md``), then each failed run gets its red line
and the status is 2. Ctrl-C prints "interrupted", ends the figure workers
and exits with status 130.

JAX's persistent compilation cache is switched on for every command (in
``$PHRIKIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/phrikit/jax``, else
``~/.cache/phrikit/jax``), so the compiled simulators of one run are
reused by the next. ``timings.json`` splits the wall time:
``compile_s`` is the tracing, lowering and XLA compilation (or cache
lookup) time JAX reports through ``jax.monitoring``; ``simulate_s`` the
rest of the time spent inside ``simulate``; ``plot_s`` the wait for the
figures after the last simulation (two worker processes draw them while the
simulations run, see ``cli/figure_pool.py``); ``draw_s`` their drawing time
summed over the figure groups; ``total_s`` the whole command after Python
start-up, including importing JAX.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from phrikit.cli import friction_study, operator_study, robot, sandbox, sweep, tune, warmup
from phrikit.cli.common import (
    CacheDirOption,
    CompileNotices,
    NoCacheOption,
    OutOption,
    check_out,
    enable_cache,
    errors_to_exit,
    print_interrupted,
    resolve_experiment_file,
    stderr,
)

__all__ = ["app", "main"]

app = typer.Typer(
    name="phrikit",
    help="Physical human-robot interaction control (Chen et al. 2025): reproduce the paper, run experiments.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        import phrikit

        typer.echo(f"phrikit {phrikit.__version__}")
        raise typer.Exit(0)


@app.callback()
def _options(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Physical human-robot interaction control (Chen et al. 2025): reproduce the paper, run experiments."""


class _Steps:
    """A rich progress display of the runs and figures of one command, with notices of long compilations."""

    def __init__(self, console: Console, total: int):
        self.progress = Progress(
            SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
            TimeElapsedColumn(), console=console, transient=False,
        )
        self.task = self.progress.add_task("starting", total=total)
        self.notices = CompileNotices(console, "the first programs")

    def __enter__(self) -> _Steps:
        self.progress.__enter__()
        self.notices.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.notices.__exit__(*exc)
        self.progress.__exit__(*exc)

    def start(self, text: str) -> None:
        self.progress.update(self.task, description=text)
        self.notices.label = text

    def done(self, n: int = 1) -> None:
        self.progress.advance(self.task, n)


def _override(config, *, dt: float | None, t_final: float | None, names: dict[str, str],
              save_every: int | None = None):
    """``config`` with a new step/run length/recording interval; errors name the setting the user gave.

    ``names`` maps ``"dt"``, ``"t_final"`` and ``"save_every"`` to how the user set each: a flag
    (``"--dt"``) or the file's key (``"simulation.t_final in FILE"``).
    """
    from phrikit.errors import ParameterError

    try:
        new = config.with_overrides(dt=dt, t_final=t_final, save_every=save_every)
    except ParameterError as exc:
        if exc.field == "dt" and dt is None and t_final is not None:
            # Only the run length was given: it is the one that does not fit the file's step.
            step = config.simulation.dt
            raise ParameterError(names["t_final"], t_final, f"a whole number of steps dt = {step:g} s") from None
        raise ParameterError(names.get(exc.field, exc.field), exc.value, exc.allowed) from None
    from phrikit.simulation.checks import check_record

    # The simulator's own limits, checked for the whole study before its first run (every step is recorded).
    n_joints, task_dim = new.robot.dims()
    try:
        check_record(new.simulation.t_final, new.simulation.dt, n_joints=n_joints, task_dim=task_dim,
                     save_every=new.simulation.save_every)
    except ParameterError as exc:
        raise _too_long(new, names, exc.allowed) from None
    return new


def _too_long(config, names: dict[str, str], allowed: str):
    """The error of a run too long to record, naming what made it long: ``names["length"]``."""
    from phrikit.errors import ParameterError

    sim = config.simulation
    n = round(sim.t_final / sim.dt)
    field = names["length"]
    value = sim.dt if field == names["dt"] else sim.t_final
    return ParameterError(field, value, f"{allowed}; experiment {config.name} has t_final / dt = "
                          f"{sim.t_final:g} s / {sim.dt:g} s = {n:,} steps")


def _names(source: str, *, dt_flag: str | None, t_final_flag: str | None,
           save_every_flag: str | None = None) -> dict[str, str]:
    """How the user set the step, run length and recording interval: the flag given, else the file's key.

    ``"length"`` is the one to blame for a run too long to record: the run
    length if the user set it by flag, else a step the user set by flag,
    else the file's run length.
    """
    names = {
        "dt": dt_flag or f"simulation.dt in {source}",
        "t_final": t_final_flag or f"simulation.t_final in {source}",
        "save_every": save_every_flag or f"simulation.save_every in {source}",
    }
    names["length"] = names["t_final"] if t_final_flag or not dt_flag else names["dt"]
    return names


def _check_step(dt: float, check_dt: float | None) -> float:
    from phrikit.errors import ParameterError

    if check_dt is None:
        return dt / 2
    # Equal is allowed: a check that only repeats the run (the tests use it to share compiled programs).
    if check_dt > dt * (1 + 1e-9):
        raise ParameterError("--check-dt", check_dt, f"a step no coarser than the run's dt = {dt:g} s")
    return check_dt


def _check_names(names: dict[str, str], check_dt: float | None) -> dict[str, str]:
    """The names of the step-check run's settings: ``--check-dt`` when given, else the main run's."""
    return {**names, "dt": "--check-dt", "length": "--check-dt"} if check_dt is not None else names


def _run(config, names: dict[str, str], **kwargs):
    """``run_experiment``, with a run too long to record blamed on the setting the user gave."""
    from phrikit.errors import ParameterError
    from phrikit.experiments import run_experiment

    try:
        return run_experiment(config, **kwargs)
    except ParameterError as exc:
        if exc.field != "t_final":
            raise
        raise _too_long(config, names, exc.allowed) from None


def _fail_if_cut(runs: dict, out: Path) -> None:
    """After everything is written: one red line per run that stopped early, and exit status 2."""
    lines = [
        f"error: {where}, {name} {r.status.replace('_', ' ')}: {r.message} (written to {out}/ with the other runs)"
        for where, run in runs.items() for name, r in run.failed.items()
    ]
    if lines:
        for line in lines:
            stderr().print(Text(line, style="bold red"), soft_wrap=True)
        raise typer.Exit(2)


def _samples_per_step(dt: float, fine: float) -> int:
    """``k`` when ``fine = dt / k``: the check run then records on the main run's time grid,
    so both are compared at the same instants and share one compiled simulator; else 1."""
    k = round(dt / fine)
    return k if k >= 1 and abs(k * fine - dt) <= 1e-9 * dt else 1


# --- options of this file's commands (those of several files are in cli/common.py) ----

FiguresOption = Annotated[
    bool, typer.Option("--figures/--no-figures", help="Write the PNG figures (on by default).")
]
CheckDtOption = Annotated[
    float | None,
    typer.Option("--check-dt", help="Step of the step-size check, s (default: half of the run's step)."),
]
SaveEveryOption = Annotated[
    int | None,
    typer.Option("--save-every", help="Record every N-th step (every N-th period on a digital loop): a positive "
                 "integer dividing the steps (default: the file's simulation.save_every, 1 unless set). "
                 "The metrics are then over the recorded samples."),
]


@app.command()
@errors_to_exit
def reproduce(
    out: OutOption = Path("results"),
    dt: Annotated[
        float | None,
        typer.Option("--dt", help="Integration step for both experiments, s (default: the files' 1e-3 s)."),
    ] = None,
    t_final_scale: Annotated[
        float,
        typer.Option(
            "--t-final-scale",
            help="Shorten both runs to this fraction of their length (0 < S <= 1; e.g. 0.1 gives 2 s and 3 s, "
            "for quick tests). Tables then no longer compare like with like.",
        ),
    ] = 1.0,
    check: Annotated[
        bool,
        typer.Option(
            "--check/--no-check",
            help="Repeat every run at a finer step and mark the values that still move with dt (on by default).",
        ),
    ] = True,
    check_dt: CheckDtOption = None,
    save_every: SaveEveryOption = None,
    figures: FiguresOption = True,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Run Sections 4.1 and 4.2 of the paper and write every table and figure.

    Writes into OUT: tables.md (Tables 1-3, the paper's values beside ours,
    the step-size check and what differs and why), results.json (our
    metrics), timings.json (compile, simulate, plot and total seconds) and
    figure05_*.png ... figure18_*.png (the paper's Figures 5-18).
    """
    started = time.perf_counter()
    console = stderr()
    from phrikit.cli.figure_pool import Deferred, FigurePool, start_early

    if figures:
        start_early()  # the workers' imports overlap this process's
    enable_cache(cache_dir, not no_cache)

    import phrikit
    from phrikit.experiments import load_experiment, shipped_experiments
    from phrikit.experiments.figure_data import figure_run
    from phrikit.experiments.paper import EXPERIMENTS, FIGURE_GROUPS
    from phrikit.experiments.report import results_document, tables_markdown
    from phrikit.experiments.runner import scaled_t_final

    shipped = shipped_experiments()
    configs, names, checks_cfg = {}, {}, {}
    for section, stem in EXPERIMENTS:
        config = load_experiment(shipped[stem])
        # --t-final-scale only shortens a run: a run too long to record is the file's or --dt's doing.
        names[section] = _names(str(shipped[stem]), dt_flag="--dt" if dt is not None else None, t_final_flag=None,
                                save_every_flag="--save-every" if save_every is not None else None)
        step = config.simulation.dt if dt is None else dt
        t_final = scaled_t_final(config, t_final_scale, step) if t_final_scale != 1.0 else None
        configs[section] = _override(config, dt=dt, t_final=t_final, save_every=save_every, names=names[section])
    if check:
        for section, config in configs.items():
            fine = _check_step(config.simulation.dt, check_dt)
            # Recorded on the main run's sample grid (and sharing its compiled simulator where the steps allow).
            every = config.simulation.save_every * _samples_per_step(config.simulation.dt, fine)
            checks_cfg[section] = _override(config, dt=fine, t_final=None, save_every=every,
                                            names=_check_names(names[section], check_dt))
    check_out(out)

    n_runs = sum(len(c.controllers) for c in configs.values()) * (2 if check else 1)
    n_figures = sum(count for _, _, count in FIGURE_GROUPS.values()) if figures else 0
    runs, checks = {}, {}
    # Section 4.2 first: its one run is short and its 8 figures are the longest drawing job.
    order = sorted(configs, key=lambda section: section != "hri")
    with _Steps(console, n_runs + n_figures + 1) as steps, FigurePool(2 if figures else 0) as pool:
        for label, todo, store in (("", configs, runs), ("step check, ", checks_cfg, checks)):
            for section in (sec for sec in order if sec in todo):
                config = todo[section]
                store[section] = _run(
                    config,
                    names[section] if store is runs else _check_names(names[section], check_dt),
                    on_start=lambda name, c=config, lab=label: steps.start(
                        f"{lab}{c.name}: {name} (dt = {c.simulation.dt:g} s, Tf = {c.simulation.t_final:g} s)"
                    ),
                    on_done=lambda *_: steps.done(),
                )
                if figures and store is runs:
                    # Drawn by the workers while the next runs simulate, as two interleaved halves
                    # (odd and even figures are of similar cost), so both workers share each group.
                    name, first, count = FIGURE_GROUPS[section]
                    drawn = Deferred(figure_run, runs[section])  # plain arrays: the workers import no JAX
                    for half in (0, 1):
                        pool.submit(
                            f"phrikit.experiments.figures:{name}", drawn, out, first_number=first,
                            only=tuple(range(half, count, 2)),
                        )
        runs = {sec: runs[sec] for sec in configs}  # the paper's order again, for the tables
        checks = {sec: checks[sec] for sec in checks_cfg}
        _write_outputs(
            steps, out, results_document(runs),
            lambda: tables_markdown(runs, checks or None, version=phrikit.__version__, shortened=t_final_scale != 1.0),
            ("drawing Figures 5-18", pool) if figures else None,
            [*runs.values(), *checks.values()], started,
        )
    _fail_if_cut({**{f"{r.config.name}": r for r in runs.values()},
                  **{f"step check, {r.config.name}": r for r in checks.values()}}, out)


@app.command()
@errors_to_exit
def run(
    file: Annotated[
        str, typer.Argument(help="An experiment YAML file, or the name of a shipped one (see `phrikit list`).")
    ],
    out: OutOption = Path("results"),
    dt: Annotated[float | None, typer.Option("--dt", help="Integration step, s (default: the file's).")] = None,
    t_final: Annotated[
        float | None, typer.Option("--t-final", help="Run length, s (default: the file's); whole steps of dt.")
    ] = None,
    check: Annotated[
        bool,
        typer.Option(
            "--check/--no-check", help="Also run at a finer step and mark step-limited values (off by default)."
        ),
    ] = False,
    check_dt: CheckDtOption = None,
    save_every: SaveEveryOption = None,
    figures: FiguresOption = True,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Run every controller of one experiment file.

    Writes into OUT: results.json ({"settings": {...}, NAME: {controller:
    {joint: {E2a_e, Ema, E2a_U, E2a_tau}}}, "status": {controller: {status,
    message, t_end}}}, and on a digital loop "limited_s": {controller: s}),
    tables.md (the metrics; E2a[tau] is the torque the arm received, after
    any actuator limits and delays), timings.json and NAME_*.png figures
    (those that fit the experiment: see phrikit.experiments.figure_plan).
    A folder named like a shipped experiment does not hide it: FILE falls
    back to the shipped one, with a note.
    """
    started = time.perf_counter()
    console = stderr()
    from phrikit.cli.figure_pool import Deferred, FigurePool, start_early

    if figures:
        start_early()  # the workers' imports overlap this process's
    enable_cache(cache_dir, not no_cache)

    from phrikit.experiments import load_experiment
    from phrikit.experiments.figure_data import figure_run
    from phrikit.experiments.figure_plan import figure_plan
    from phrikit.experiments.report import run_document, run_markdown

    path = resolve_experiment_file(file)
    config = load_experiment(path)
    names = _names(str(path), dt_flag="--dt" if dt is not None else None,
                   t_final_flag="--t-final" if t_final is not None else None,
                   save_every_flag="--save-every" if save_every is not None else None)
    config = _override(config, dt=dt, t_final=t_final, save_every=save_every, names=names)
    check_cfg = None
    if check:
        fine = _check_step(config.simulation.dt, check_dt)
        # Recorded on the main run's sample grid, so the two runs are compared at the same instants.
        every = config.simulation.save_every * _samples_per_step(config.simulation.dt, fine)
        check_cfg = _override(config, dt=fine, t_final=None, save_every=every, names=_check_names(names, check_dt))
    check_out(out)
    n = len(config.controllers) * (2 if check else 1)
    plan = figure_plan(config) if figures else []
    with _Steps(console, n + sum(g.count for g in plan) + 1) as steps, FigurePool(2 if plan else 0) as pool:
        results = []
        for c in (config, check_cfg):
            if c is None:
                continue
            results.append(_run(
                c,
                names if c is config else _check_names(names, check_dt),
                on_start=lambda name, c=c: steps.start(f"{c.name}: {name} (dt = {c.simulation.dt:g} s)"),
                on_done=lambda *_: steps.done(),
            ))
            if c is config:
                drawn = Deferred(figure_run, results[0])  # plain arrays: the workers import no JAX
                for target, kwargs in _figure_jobs(plan):
                    pool.submit(f"phrikit.experiments.figures:{target}", drawn, out, **kwargs)
        main_run, fine = results[0], (results[1] if len(results) > 1 else None)
        _write_outputs(
            steps, out, run_document(main_run), lambda: run_markdown(main_run, fine),
            ("drawing figures", pool) if plan else None,
            results, started,
        )
    _fail_if_cut({config.name: main_run, **({f"step check, {config.name}": fine} if fine is not None else {})}, out)


def _figure_jobs(plan) -> list[tuple[str, dict]]:
    """The figure groups of ``plan`` as jobs of about equal size, so that both figure workers draw.

    The figures are drawn once every run is done, so the two workers have both cores. A group of
    several parts is split by parts, the comparison group (all controllers) by figure, as
    ``reproduce`` splits its groups; the arm's figures stay one job.
    """
    import dataclasses

    jobs = []
    for group in plan:
        if group.controller is None and not group.parts:  # experiment_figures' comparison group
            jobs += [("tracking_figures", {"first_number": None, "only": tuple(range(half, group.count, 2))})
                     for half in (0, 1) if half < group.count]
        elif group.controller is not None and len(group.parts) > 1:
            jobs += [("experiment_figures", {"group": dataclasses.replace(group, parts=group.parts[half::2])})
                     for half in (0, 1)]
        else:
            jobs.append(("experiment_figures", {"group": group}))
    return jobs


@app.command(name="digital-study")
@errors_to_exit
def digital_study(
    files: Annotated[
        list[str] | None,
        typer.Argument(help="Experiment files with a digital implementation: section (default: the shipped "
                       "digital_loop and digital_loop_hri)."),
    ] = None,
    out: OutOption = Path("results-digital"),
    t_final: Annotated[
        float | None,
        typer.Option("--t-final", help="Run length of every test, s (default: each file's); whole 0.01 s steps."),
    ] = None,
    rates: Annotated[
        str, typer.Option("--rates", help="Sampling rates of the sweep, Hz, comma-separated (multiples of the "
                          "smallest).")
    ] = "100,200,500,1000,2000,5000,10000",
    delays: Annotated[
        str, typer.Option("--delays", help="Actuation delays of the delay sweep, periods, comma-separated.")
    ] = "0,1,2,3,4,5,6,7,8,9,10",
    controllers: Annotated[
        str | None, typer.Option("--controllers", help="Comma-separated labels to run (default: all).")
    ] = None,
    figures: FiguresOption = True,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Run the paper's tests on a digital loop, one effect at a time, and say what degrades them.

    Writes into OUT: table4.md and table4.json (per test and controller:
    continuous, ideal zero-order hold, each effect of the file alone, all
    together; E2a[e], Ema, E2a[U], max |U|, saturation time), summary.md
    (a paragraph computed from the numbers) and digital_rate.png,
    digital_delay.png, digital_torque.png (E2a[e] and Ema against the
    sampling rate and the delay; the torque with and without the limits and
    anti-windup). A separate command from `phrikit run`, which runs a file
    once as written: the study runs each file dozens of times, varied.
    """
    started = time.perf_counter()
    console = stderr()
    enable_cache(cache_dir, not no_cache)

    from phrikit.errors import ParameterError
    from phrikit.experiments import load_experiment
    from phrikit.experiments.digital_study import planned_runs, run_study, write_study

    def numbers(flag: str, text: str, kind):
        try:
            return [kind(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise ParameterError(flag, text, "comma-separated numbers") from None

    rate_list = numbers("--rates", rates, float)
    delay_list = numbers("--delays", delays, int)
    names = None if controllers is None else [c.strip() for c in controllers.split(",") if c.strip()]
    paths = [resolve_experiment_file(f) for f in (files or ["digital_loop", "digital_loop_hri"])]
    configs = [load_experiment(p) for p in paths]
    if t_final is not None:
        configs = [_override(c, dt=None, t_final=t_final, names=_names(str(p), dt_flag=None, t_final_flag="--t-final"))
                   for c, p in zip(configs, paths, strict=True)]
    check_out(out)
    total = planned_runs(configs, rates=rate_list, delays=delay_list, controllers=names)
    with _Steps(console, total + 1) as steps:
        count = [0]

        def on_run(text: str) -> None:
            if count[0]:
                steps.done()
            count[0] += 1
            steps.start(text)

        result = run_study(configs, rates=rate_list, delays=delay_list, controllers=names, on_run=on_run)
        steps.done()
        steps.start("writing table4.md, table4.json, summary.md" + (" and figures" if figures else ""))
        written = write_study(result, out, figures=figures)
        steps.done()
    typer.echo(f"Wrote {', '.join(p.name for p in written)} to {out}/ in {time.perf_counter() - started:.1f} s "
               f"({count[0]} runs).")


@app.command()
@errors_to_exit
def audit(
    source: Annotated[
        str,
        typer.Argument(metavar="FILE_OR_RESULT",
                       help="An experiment file or the name of a shipped one (run, then every controller's run "
                       "is audited), or a result saved by SimulationResult.save (.npz)."),
    ],
    out: OutOption = Path("results-audit"),
    payload: Annotated[
        float, typer.Option("--payload", help="Payload mass added to the arm's effective mass, kg (default 0).")
    ] = 0.0,
    regions: Annotated[
        str | None,
        typer.Option("--regions", help="Comma-separated ISO/TS 15066 body regions (default: all 12): "
                     "skull_forehead, face, neck, back_shoulders, chest, abdomen, pelvis, upper_arms_elbows, "
                     "lower_arms_wrists, hands_fingers, thighs_knees, lower_legs."),
    ] = None,
    contact: Annotated[
        str, typer.Option("--contact", help="Force limits of 'transient' (default) or 'quasi_static' contact.")
    ] = "transient",
    robot: Annotated[
        str | None,
        typer.Option("--robot", help="For a saved result: the experiment file whose arm made it (default: the "
                     "paper's two-link arm, for a result made by a TwoLinkArm)."),
    ] = None,
    t_final: Annotated[
        float | None, typer.Option("--t-final", help="Run length of an experiment file, s (default: the file's).")
    ] = None,
    figures: FiguresOption = True,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Audit runs against the ISO/TS 15066 power-and-force limits of each body region.

    Per region and sample: the permitted speed v_max = F_max / sqrt(mu k)
    with mu = (1/m_H + 1/m_R)^-1 and m_R the arm's effective mass along the
    end-effector velocity |J qdot| (plus --payload), and the margin
    1 - v / v_max. Prints the table per run and writes into OUT: audit.json
    (the tables and the safety indices) and audit_<run>.png (speed against
    the permitted speed per region). The body-region table is a
    transcription of ISO/TS 15066:2016 Annex A: check it against your copy.
    """
    started = time.perf_counter()
    console = stderr()
    from phrikit import _validation as v
    from phrikit.errors import ParameterError
    from phrikit.experiments.report import write_json
    from phrikit.safety import CONTACTS, safety_indices, select_regions
    from phrikit.safety import audit as iso_audit

    payload = v.number("--payload", payload, nonnegative=True)
    chosen = select_regions(regions, field="--regions")
    if contact not in CONTACTS:
        raise ParameterError("--contact", contact, "one of " + ", ".join(CONTACTS))
    results, arm, where = _audit_sources(source, robot, t_final, out, cache_dir, no_cache, console)
    document: dict[str, Any] = {"source": where, "runs": {}}
    written = []
    stdout = Console(highlight=False)
    for name, result in results.items():
        found = iso_audit(result, arm, payload=payload, regions=chosen, contact=contact, label=name)
        indices = safety_indices(result, arm, audit=found)
        document["runs"][name] = {"status": result.status, "audit": found.as_dict(), "indices": indices.as_dict()}
        stdout.print(_audit_table(found, result))
        stdout.print(Text(_indices_line(indices)), soft_wrap=True)
        if figures:
            written.append(found.plot(out).name)
    write_json(document, out / "audit.json")
    written.append("audit.json")
    typer.echo(f"Wrote {', '.join(written)} to {out}/ in {time.perf_counter() - started:.1f} s.")


def _audit_sources(source: str, robot: str | None, t_final: float | None, out: Path, cache_dir, no_cache, console):
    """``(results by name, the arm, what was audited)`` for ``phrikit audit``; every check before any run."""
    from phrikit.errors import ParameterError
    from phrikit.experiments import load_experiment, resolve_experiment
    from phrikit.experiments.runner import build_robot
    from phrikit.robots import TwoLinkArm
    from phrikit.simulation import SimulationResult

    if Path(source).suffix == ".npz":
        if t_final is not None:
            raise ParameterError("--t-final", t_final, "not given for a saved result (it is audited as saved)")
        result = SimulationResult.load(source)
        if robot is not None:
            arm = build_robot(load_experiment(resolve_experiment(robot)).robot)
        elif result.info.get("robot") == "TwoLinkArm":
            arm = TwoLinkArm()
        else:
            raise ParameterError("--robot", None, f"the experiment file of the arm that made {source} "
                                 f"(a {result.info.get('robot', 'robot not recorded')})")
        check_out(out)
        label = str(result.info.get("controller", "")) or Path(source).stem
        return {label: result}, arm, str(source)
    if robot is not None:
        raise ParameterError("--robot", robot, "not given for an experiment file (its own arm is used)")
    enable_cache(cache_dir, not no_cache)
    path = resolve_experiment_file(source)
    config = load_experiment(path)
    names = _names(str(path), dt_flag=None, t_final_flag="--t-final" if t_final is not None else None)
    config = _override(config, dt=None, t_final=t_final, names=names)
    check_out(out)
    with _Steps(console, len(config.controllers)) as steps:
        run = _run(config, names, on_start=lambda name: steps.start(f"{config.name}: {name}"),
                   on_done=lambda *_: steps.done())
    return dict(run.results), build_robot(config.robot), str(path)


def _audit_table(found, result) -> Table:
    """The rich table of one audit: one row per region."""
    title = (f"ISO/TS 15066 {found.contact.replace('_', '-')} audit: {found.label} "
             f"(payload {found.payload:g} kg, peak speed {float(found.speed.max()):.3g} m/s"
             + ("" if result.completed else f", {result.status} at t = {float(result.t[-1]):g} s") + ")")
    table = Table(title=title, title_justify="left")
    # k and m_H are in audit.json and the data file: the table keeps to what the run did, in 80 columns.
    for column in ("region", "F_max N", "E_max J", "min v_max m/s", "margin", "t s", "status"):
        table.add_column(column, overflow="fold", no_wrap=column in ("region", "status"),
                         justify="left" if column in ("region", "status") else "right")
    for row in found.table():
        flagged = row["status"].startswith("flagged")
        cells = (row["region"], f"{row['F_max_N']:g}", f"{row['E_max_J']:.3g}", f"{row['min_v_max_m_s']:.3g}",
                 "-" if flagged else f"{row['worst_margin']:.3f}", "-" if flagged else f"{row['t_worst_s']:g}",
                 "flagged" if flagged else row["status"])
        style = "red" if row["status"] != "ok" else None
        table.add_row(*(Text(c) for c in cells), style=style)
    notes = [f"worst margin {found.worst_margin:.3f} at t = {found.worst_time:g} s ({found.worst_region}); "
             "margin = 1 - v / v_max, v = |J(q) qdot|."]
    if found.flagged:
        notes.append("flagged: no transient contact allowed, and the arm moves (from t = "
                     f"{min(found.flagged.values()):g} s).")
    table.caption = " ".join(notes)
    table.caption_justify = "left"
    return table


def _indices_line(ix) -> str:
    torque = "n/a (the arm has no torque limits)" if ix.torque_margin is None else (
        f"{ix.torque_margin:.3f} (joint {ix.torque_joint}, t = {ix.t_torque_margin:g} s)")
    return (f"peak |F_h| {ix.peak_force:.3g} N (t = {ix.t_peak_force:g} s), peak |F_h . xdot| {ix.peak_power:.3g} W, "
            f"peak kinetic energy {ix.peak_kinetic_energy:.3g} J (t = {ix.t_peak_kinetic_energy:g} s), "
            f"torque saturation margin {torque}")


@app.command(name="list")
@errors_to_exit
def list_experiments() -> None:
    """List the experiment files shipped with phrikit (names usable with `phrikit run`)."""
    from phrikit.experiments import load_experiment, shipped_experiments

    table = Table(title="Shipped experiments", title_justify="left")
    for column in ("name", "controllers", "Tf (s)", "dt (s)", "title"):
        table.add_column(column, overflow="fold")
    shipped = shipped_experiments()
    for name, path in shipped.items():
        cfg = load_experiment(path, check_build=False)
        # Text cells: a title like "q_d = [sin t, cos t]" is not rich markup.
        cells = (name, ", ".join(c.label for c in cfg.controllers), f"{cfg.simulation.t_final:g}",
                 f"{cfg.simulation.dt:g}", cfg.title)
        table.add_row(*(Text(c) for c in cells))
    console = Console(highlight=False)
    console.print(table)
    folder = next(iter(shipped.values())).parent if shipped else None
    console.print(Text(f"{len(shipped)} experiments in {folder}"), soft_wrap=True)


def _write_outputs(steps, out: Path, document: dict, tables: Callable[[], str], draw, runs: list,
                   started: float) -> None:
    """Write results.json, then tables.md (``tables()``: its ISO/TS 15066 audit compiles the arm's dynamics,
    so it comes after the first result), draw the figures, then timings.json and the summary line.

    ``draw`` is ``(label, FigurePool)``, whose groups are already drawing, or ``None`` for no
    figures. ``plot_s`` is the wall time spent waiting for them once the simulations are done;
    ``draw_s`` the drawing time of all groups, most of it overlapping the simulations.
    """
    from phrikit.experiments.report import write_json

    steps.start("writing tables.md and results.json")
    write_json(document, out / "results.json")
    (out / "tables.md").write_text(tables(), encoding="utf-8")
    steps.done()
    plot_start = time.perf_counter()
    pngs, draw_s = [], 0.0
    if draw is not None:
        steps.start(draw[0])
        pngs = draw[1].collect(on_group=lambda done: steps.done(len(done)))
        draw_s = draw[1].draw_s
    plot_s = time.perf_counter() - plot_start
    timings = _timings(runs, plot_s, draw_s, time.perf_counter() - started)
    write_json(timings, out / "timings.json")
    n_runs = sum(len(r.results) for r in runs)
    typer.echo(_summary(out, pngs, ["tables.md", "results.json", "timings.json"], timings, n_runs))


def _timings(runs, plot_s: float, draw_s: float, total_s: float) -> dict[str, float]:
    compile_s = sum(r.compile_s for r in runs)
    simulate_s = sum(r.simulate_s for r in runs)
    return {
        "compile_s": round(compile_s, 3),
        "simulate_s": round(simulate_s, 3),
        "plot_s": round(plot_s, 3),
        "draw_s": round(draw_s, 3),
        "total_s": round(total_s, 3),
    }


def _summary(out: Path, pngs: list[Path], files: list[str], timings: dict[str, float], n_runs: int) -> str:
    """The last line; its runs and figures, plus one step for the tables, are the progress bar's steps."""
    figs = f"{len(pngs)} figures, " if pngs else ""
    return (
        f"Wrote {figs}{', '.join(files)} to {out}/ in {timings['total_s']:.1f} s "
        f"({n_runs} runs; compile {timings['compile_s']:.1f} s, simulate {timings['simulate_s']:.1f} s, "
        f"plot {timings['plot_s']:.1f} s after the runs)."
    )


# The commands of the other files, after this file's, in `phrikit --help`'s order.
sandbox.register(app)
operator_study.register(app)
sweep.register(app)
friction_study.register(app)
robot.register(app)
tune.register(app)
warmup.register(app)

#: The name tests/test_cli.py imports the error handling by (it is cli/common.py's errors_to_exit).
_errors_to_exit = errors_to_exit


def main() -> None:
    """Entry point of the ``phrikit`` script.

    Once the command has returned (its files written and closed) the process
    ends with ``os._exit`` after flushing its streams: the interpreter's
    ordinary teardown of XLA's compiled programs and thread pools takes
    0.5-2 s and writes nothing. JAX's persistent cache is written when each
    program is compiled, so nothing is lost. An unexpected exception still
    takes the ordinary path, with its traceback.
    """
    try:
        app()
        code = 0
    except SystemExit as exc:
        code = exc.code
    except KeyboardInterrupt:  # before or after a command (while importing, parsing flags)
        print_interrupted()
        code = 130
    if not isinstance(code, int):
        if code is not None:
            print(code, file=sys.stderr)
        code = 0 if code is None else 1
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass  # a closed or broken pipe: nothing more can be written anyway
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    main()
