"""``phrikit operator-study`` (the coupled-stability map with an impedance operator) and ``phrikit kn-ks-study``
(ARINNSE's adaptation gains against safety indices).

``cli/main.py`` adds both to the ``phrikit`` app with :func:`register`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from phrikit.cli.common import CacheDirOption, NoCacheOption, OutOption, check_out, enable_cache, errors_to_exit

__all__ = ["kn_ks_study", "operator_study", "register"]


@errors_to_exit
def operator_study(
    out: OutOption = Path("results-operator"),
    grid: Annotated[
        int, typer.Option("--grid", help="Grid points per axis: Md from 0.1 to 20 kg, K_h from 100 to 30,000 N/m "
                          "(log-spaced; N x N runs in one batch).", min=2, max=32)
    ] = 8,
    t_final: Annotated[
        float, typer.Option("--t-final", help="Run length, s (at least twice the push's end, 1.2 s).")
    ] = 6.0,
    analytic: Annotated[
        bool, typer.Option("--analytic/--no-analytic", help="Also linearize every cell (phrikit.stability), draw "
                           "the analytic boundary over the map and report the agreement.")
    ] = True,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Map where the admittance + ARINNSE loop held by an impedance operator goes unstable.

    Runs the paper's HRI task (paper_hri) with its push replaced by an impedance
    operator whose intent leaves x_d by 2 cm for 1 s, over a grid of virtual
    mass Md and operator arm stiffness K_h, and classifies each run (see
    phrikit.experiments.operator_study). Writes operator_stability.png (the
    map, its boundary, the paper's setting marked) and operator_stability.md
    (the classification table) into OUT. With --analytic (the default) the
    analytic oracle's boundary is drawn over the map and the table reports the
    agreement outside a band around it (docs/passivity.md).
    """
    import numpy as np

    from phrikit.experiments.operator_study import stability_map, write_stability_map

    started = time.perf_counter()
    enable_cache(cache_dir, not no_cache)
    check_out(out)
    smap = stability_map(np.geomspace(0.1, 20.0, grid), np.geomspace(100.0, 3.0e4, grid), t_final=t_final,
                         analytic=analytic)
    written = write_stability_map(smap, out)
    n_bad = int(np.sum(smap.unstable))
    agreement = ""
    if analytic:
        fraction, cells = smap.agreement()
        agreement = f"; the analytic oracle agrees in {fraction:.0%} of the {cells} cells outside its band"
    typer.echo(f"Wrote {', '.join(p.name for p in written)} to {out}/ in {time.perf_counter() - started:.1f} s "
               f"({smap.unstable.size} runs, {n_bad} unstable; paper setting Md = 10 kg, K_h = 300 N/m: "
               f"{'unstable' if smap.is_unstable(10.0, 300.0) else 'stable'}{agreement}).")


@errors_to_exit
def kn_ks_study(
    out: OutOption = Path("results-gains"),
    kn: Annotated[str, typer.Option("--kn", help="ARINNSE network gains kn, comma-separated.")] = "0.1,0.3,1,3,10",
    ks: Annotated[str, typer.Option("--ks", help="ARINNSE robust gains ks, comma-separated.")] = "25,50,100,200,400",
    t_final: Annotated[
        float | None, typer.Option("--t-final", help="Run length, s (default: hri_operator's 30 s).")
    ] = None,
    cache_dir: CacheDirOption = None,
    no_cache: NoCacheOption = False,
) -> None:
    """Peak interaction force and torque saturation margin against ARINNSE's adaptation gains kn and ks.

    One batch over the grid on hri_operator (an impedance operator in the loop, so F_h depends on the
    controller); the indices of phrikit.safety.safety_indices per run, the torque margin against the
    limits [60, 16] N m of digital_loop_hri. Writes gain_safety.png and gain_safety.md into OUT.
    """
    from phrikit.errors import ParameterError
    from phrikit.experiments.operator_study import gain_study, write_gain_study

    def numbers(flag: str, text: str) -> list[float]:
        try:
            return [float(x) for x in text.split(",") if x.strip()]
        except ValueError:
            raise ParameterError(flag, text, "comma-separated numbers > 0") from None

    started = time.perf_counter()
    kn_list, ks_list = numbers("--kn", kn), numbers("--ks", ks)
    enable_cache(cache_dir, not no_cache)
    check_out(out)
    study = gain_study(kn_list, ks_list, t_final=t_final)
    written = write_gain_study(study, out)
    typer.echo(f"Wrote {', '.join(p.name for p in written)} to {out}/ in {time.perf_counter() - started:.1f} s "
               f"({study.status.size} runs).")


def register(app: typer.Typer) -> None:
    """Add ``phrikit operator-study`` and ``phrikit kn-ks-study`` to ``app``."""
    app.command(name="operator-study")(operator_study)
    app.command(name="kn-ks-study")(kn_ks_study)
