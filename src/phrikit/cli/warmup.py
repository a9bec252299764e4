"""``phrikit warmup [FILE ...]``: fill the persistent compilation cache with a file's programs, write nothing else.

For a user who prepares a demo, or a cluster's workers that share one cache
folder: a later ``phrikit run FILE`` (same ``--dt`` and ``--t-final``) then
reads its simulators from the cache instead of compiling them. JAX compiles a
program at its first call, with that call's arguments, so warmup runs each
controller of the file once (no figures, no result files); the simulation is
well under a second of a JAX-plant run, the compilation the rest.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from phrikit.cli.common import (
    CacheDirOption,
    CompileNotices,
    enable_cache,
    errors_to_exit,
    resolve_experiment_file,
    stderr,
)

__all__ = ["cache_entries", "register", "warmup"]


def cache_entries(folder: Path) -> set[str]:
    """The names of the compiled programs JAX keeps in the cache ``folder`` (one ``*-cache`` file each)."""
    return {p.name for p in folder.glob("*-cache")} if folder.is_dir() else set()


def warmup(
    files: Annotated[
        list[str], typer.Argument(help="Experiment YAML files, or names of shipped ones (see `phrikit list`).")
    ],
    dt: Annotated[float | None, typer.Option("--dt", help="Integration step, s (default: each file's).")] = None,
    t_final: Annotated[
        float | None, typer.Option("--t-final", help="Run length, s (default: each file's); as `phrikit run` will use.")
    ] = None,
    cache_dir: CacheDirOption = None,
) -> None:
    """Compile every controller's simulator of each FILE into the persistent compilation cache.

    A program depends on the step, the run length and the structure of the
    loop (not on gains): give the --dt and --t-final that `phrikit run` will
    be given. Prints one line per file: its runs, the time they took and the
    programs they added to the cache (0 when it held them all already).
    """
    from phrikit.errors import ParameterError
    from phrikit.experiments import load_experiment, run_experiment

    console = stderr()
    configs = [load_experiment(resolve_experiment_file(source)) for source in files]  # every file checked first
    folder = enable_cache(cache_dir, True)
    if folder is None:
        raise ParameterError("--cache-dir", str(cache_dir), "a folder that can be created")
    with CompileNotices(console) as notices:
        for config in configs:
            started, before = time.perf_counter(), cache_entries(folder)
            run = run_experiment(
                config, dt=dt, t_final=t_final,
                on_start=lambda name, c=config: setattr(notices, "label", f"{c.name}: {name}"),
            )
            added = len(cache_entries(folder) - before)
            typer.echo(
                f"{config.name}: {len(run.results)} runs compiled in {time.perf_counter() - started:.1f} s, "
                f"{added} new programs in {folder}"
            )


def register(app: typer.Typer) -> None:
    """Add ``phrikit warmup`` to ``app``."""
    app.command(name="warmup")(errors_to_exit(warmup))
