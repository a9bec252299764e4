"""``phrikit sweep``: robustness campaigns (see ``docs/sweeps.md``).

``phrikit sweep FILE`` runs (or resumes) a sweep into ``--out``;
``phrikit sweep export STORE``, ``phrikit sweep report STORE`` and
``phrikit sweep rerun STORE RUN_ID`` work on its store. ``sweep FILE`` is
the group's default command: a first argument that is not a sub-command
name is the sweep file. :func:`register` adds the group to the ``phrikit`` app.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from typer.core import TyperGroup

from phrikit.cli.common import (
    CacheDirOption,
    CompileNotices,
    NoCacheOption,
    check_out,
    enable_cache,
    errors_to_exit,
    stderr,
)

__all__ = ["register", "sweep_app"]


class _DefaultRun(TyperGroup):
    """A group whose first argument, when not a sub-command, is the sweep file of ``run``."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


sweep_app = typer.Typer(
    name="sweep", cls=_DefaultRun, no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Robustness campaigns: phrikit sweep FILE [--out DIR] [--scheduler ADDRESS] [--workers N]; "
    "then export / report / rerun on its store.",
)


@sweep_app.command(name="run")
@errors_to_exit
def run_cmd(
    file: Annotated[str, typer.Argument(help="A sweep YAML file (see docs/sweeps.md).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output folder (default: sweeps/NAME).")] = None,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="tcp://HOST:PORT of a running Dask scheduler.")
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Dask LocalCluster worker processes (default: one per core); 0: in-process."),
    ] = None,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Run (or resume) a sweep: every sample of every controller, committed per chunk to OUT/sweep.sqlite."""
    from phrikit.errors import ParameterError
    from phrikit.sweeps import load_sweep
    from phrikit.sweeps.runner import run_sweep

    cache = enable_cache(cache_dir, not no_cache)
    sweep = load_sweep(file)
    if workers is not None and workers < 0:
        raise ParameterError("--workers", workers, "0 (in this process) or a number of worker processes >= 1")
    if scheduler is not None and workers is not None:
        raise ParameterError("--workers", workers, "left out with --scheduler (the cluster has its own workers)")
    out = Path("sweeps") / sweep.name if out is None else out
    check_out(out)
    from phrikit.sweeps.runner import open_store

    open_store(sweep, out).close()  # another sweep's, locked or corrupt: refused before the display starts
    console = stderr()
    progress = Progress(
        TextColumn(f"{sweep.name}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]} runs/s"),
        TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[failed]} failed"), console=console,
    )
    task = progress.add_task("runs", total=sweep.n_samples * len(sweep.controllers), rate="-", failed=0)

    def show(p) -> None:
        progress.update(task, completed=p.done, rate=f"{p.rate:.0f}", failed=p.failed)

    started = time.perf_counter()
    with progress, CompileNotices(console, f"{sweep.name} (this process's programs)"):
        prog = run_sweep(sweep, out, scheduler=scheduler, workers=workers,
                         cache_dir=str(cache) if cache is not None else None, on_progress=show)
    wall = time.perf_counter() - started
    console.print(
        f"{out / 'sweep.sqlite'}: {prog.done:,} of {prog.total:,} runs stored ({prog.new:,} new in {wall:.1f} s, "
        f"{prog.failed:,} failed); phrikit sweep report {out / 'sweep.sqlite'}", soft_wrap=True, highlight=False,
    )


@sweep_app.command(name="export")
@errors_to_exit
def export_cmd(
    store: Annotated[Path, typer.Argument(help="A sweep store (OUT/sweep.sqlite).")],
    format: Annotated[str, typer.Option("--format", help="parquet or csv.")] = "parquet",
    out: Annotated[Path | None, typer.Option("--out", "-o", help="File to write (default: beside the store).")] = None,
) -> None:
    """Write every row of a store to one Parquet or CSV file."""
    from phrikit.errors import ParameterError
    from phrikit.sweeps.report import export

    if format not in ("parquet", "csv"):
        raise ParameterError("--format", format, "parquet or csv")
    path = export(store, format, out)
    stderr().print(f"wrote {path}", soft_wrap=True, highlight=False)


@sweep_app.command(name="report")
@errors_to_exit
def report_cmd(
    store: Annotated[Path, typer.Argument(help="A sweep store (OUT/sweep.sqlite).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder (default: the store's folder).")] = None,
    baseline: Annotated[
        str | None, typer.Option("--baseline", help="Controller the others are compared to (default: the second).")
    ] = None,
) -> None:
    """Write report.md, report.json and sweep_*.png: distributions, paired differences, sensitivity, failures."""
    from phrikit.sweeps.report import summarize, write_report

    folder = store.parent if out is None else out
    summary = summarize(store, baseline)  # an empty store, a bad --baseline: refused before --out is made
    check_out(folder)
    files = write_report(store, folder, baseline=baseline, summary=summary)
    stderr().print(f"wrote {', '.join(str(f) for f in files)}", soft_wrap=True, highlight=False)


@sweep_app.command(name="rerun")
@errors_to_exit
def rerun_cmd(
    ctx: typer.Context,
    store: Annotated[Path, typer.Argument(help="A sweep store (OUT/sweep.sqlite).")],
    run_id: Annotated[str, typer.Argument(help="INDEX:CONTROLLER (as the report lists it), or INDEX for all.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Folder (default: beside the store).")] = None,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Rerun one run alone as an experiment file, with its full time series and figures (``phrikit run``)."""
    from phrikit.sweeps.report import rerun_file

    path, folder = rerun_file(store, run_id, out)
    stderr().print(f"wrote {path}; running it", soft_wrap=True, highlight=False)
    # The app's own `run` command, looked up by name: this file imports no other command file.
    run = ctx.find_root().command.get_command(ctx, "run")
    ctx.invoke(run.callback, file=str(path), out=folder, dt=None, t_final=None, check=False, check_dt=None,
               save_every=None, figures=True, cache_dir=cache_dir, no_cache=no_cache)


def register(app: typer.Typer) -> None:
    """Add ``phrikit sweep`` and its sub-commands to ``app`` (whose ``run`` command ``sweep rerun`` uses)."""
    app.add_typer(sweep_app)
