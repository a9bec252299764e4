"""``phrikit friction-study``: how much of the FR3's dry joint friction ARINNSE's network learns, against RISE.

``cli/main.py`` adds it to the ``phrikit`` app with :func:`register`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from phrikit.cli.common import CacheDirOption, NoCacheOption, OutOption, check_out, enable_cache, errors_to_exit, stderr

__all__ = ["friction_study", "register"]


@errors_to_exit
def friction_study(
    out: OutOption = Path("results-friction"),
    t_final: Annotated[float, typer.Option("--t-final", help="Run length, s.", min=0.01)] = 10.0,
    dt: Annotated[float, typer.Option("--dt", help="RK4 step, s (every step is recorded).", min=1e-5, max=1e-2)] = 1e-3,
    no_figure: Annotated[bool, typer.Option("--no-figure", help="Write the table only.")] = False,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """ARINNSE and RISE on the FR3 with and without its joints' dry friction (phrikit.experiments.friction_study).

    Both track the same joint path on the arm with its frictionloss and without; the table gives the
    tracking error and, per joint, the share of the friction torque that each controller's extra torque
    (and ARINNSE's network alone) cancels. Writes friction_study.md, friction_study.json and
    friction_study.png into OUT.
    """
    from phrikit.experiments.friction_study import friction_study as study
    from phrikit.experiments.friction_study import write_friction_study

    started = time.perf_counter()
    enable_cache(cache_dir, not no_cache)
    check_out(out)
    console = stderr()
    numbers = study(t_final=t_final, dt=dt, on_run=lambda line: console.print(line))
    written = write_friction_study(numbers, out, figure=not no_figure)
    typer.echo(f"Wrote {', '.join(p.name for p in written)} to {out}/ in {time.perf_counter() - started:.1f} s "
               "(4 runs).")


def register(app: typer.Typer) -> None:
    """Add ``phrikit friction-study`` to ``app``."""
    app.command(name="friction-study")(friction_study)
