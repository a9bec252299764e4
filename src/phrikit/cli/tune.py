"""``phrikit tune``: gains tuned through the differentiable closed loop, or by Optuna / CMA-ES (docs/tuning.md).

``cli/main.py`` adds it to the ``phrikit`` app with :func:`register`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from phrikit.cli.common import CacheDirOption, NoCacheOption, check_out, enable_cache, errors_to_exit, stderr

__all__ = ["register", "tune"]


@errors_to_exit
def tune(
    file: Annotated[str, typer.Argument(help="A tuning YAML file (see docs/tuning.md).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output folder (default: tuning/NAME).")] = None,
    method: Annotated[
        str | None, typer.Option("--method", help="adam, lbfgs, optuna or cmaes (default: the file's).")
    ] = None,
    budget: Annotated[
        int | None, typer.Option("--budget", help="Gradient evaluations or trials (default: the file's).")
    ] = None,
    starts: Annotated[
        int | None, typer.Option("--starts", help="Starts of adam and lbfgs: the base values, then a Latin "
                                 "hypercube (default: the file's, 1).")
    ] = None,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Tune (or resume tuning) the file's controllers into OUT: tuned_CONTROLLER.yaml, report.json, convergence.png.

    Progress is committed to OUT/tune.sqlite after every step; a rerun after a crash or kill continues from
    the last committed step.
    """
    from phrikit.errors import ParameterError
    from phrikit.tuning import load_tuning
    from phrikit.tuning.runner import run_tuning
    from phrikit.tuning.spec import METHODS

    if method is not None and method not in METHODS:
        raise ParameterError("--method", method, ", ".join(METHODS))
    if budget is not None and budget < 1:
        raise ParameterError("--budget", budget, "a number of steps or trials >= 1")
    if starts is not None and starts < 1:
        raise ParameterError("--starts", starts, "a number of starts >= 1")
    enable_cache(cache_dir, not no_cache)
    tuning = load_tuning(file)
    out = Path("tuning") / tuning.name if out is None else out
    check_out(out)
    console = stderr()
    started = time.perf_counter()
    report = run_tuning(tuning, out, method=method, budget=budget, starts=starts,
                        on_step=lambda c, k: console.print(f"{c}: step {k}", highlight=False))
    for c, rep in report["controllers"].items():
        tr, ho = rep["train"], rep["held_out"]
        console.print(
            f"{c}: {', '.join(f'{p} = {v:.6g}' for p, v in zip(rep['parameters'], rep['tuned'], strict=True))}; "
            f"objective train {tr['objective_before']:.6g} -> {tr['objective_after']:.6g}, held-out "
            f"{ho['objective_before']:.6g} -> {ho['objective_after']:.6g}; {rep['tuned_file']}",
            soft_wrap=True, highlight=False)
    comparison = report.get("comparison")
    for c, row in (comparison or {}).get("controllers", {}).items():
        o = row["objective_after"]
        console.print(f"held-out, tuned: {c} / {comparison['reference']} objective {o['ratio']:.4g}x, difference "
                      f"{o['difference']:.4g} (95 % paired bootstrap {o['low']:.4g} to {o['high']:.4g})",
                      soft_wrap=True, highlight=False)
    console.print(f"wrote {out / 'report.json'}, {out / 'convergence.png'} in {time.perf_counter() - started:.1f} s",
                  soft_wrap=True, highlight=False)


def register(app: typer.Typer) -> None:
    """Add ``phrikit tune`` to ``app``."""
    app.command(name="tune")(tune)
