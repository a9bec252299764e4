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
    layers: Annotated[
        str, typer.Option("--layers", help="Passivity layers on the admittance port, comma-separated: none, tank, "
                          "observer, variable (variable admittance + tank). More than 'none' draws one map per "
                          "layer side by side (operator_layers.png/.md; the plain map is always run).")
    ] = "none",
    delays_ms: Annotated[
        str, typer.Option("--delays-ms", help="Also run the 1 kHz digital loop with these actuation delays, ms "
                          "(comma-separated, 0 to 5), one row of maps each, beside the continuous loop.")
    ] = "",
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
    agreement outside a band around it (docs/passivity.md). With --layers or
    --delays-ms it runs one map per layer and loop and writes them side by
    side (operator_layers.png) with each map's unstable cells and each layer's
    transparency cost (operator_layers.md).
    """
    import numpy as np

    from phrikit.errors import ParameterError
    from phrikit.experiments.operator_study import (
        LAYERS,
        MAX_DELAY,
        layer_study,
        stability_map,
        write_layer_study,
        write_stability_map,
    )

    started = time.perf_counter()
    chosen = [x.strip() for x in layers.split(",") if x.strip()]
    for name in chosen:
        if name not in LAYERS:
            raise ParameterError("--layers", layers, f"comma-separated names of {', '.join(LAYERS)}")
    try:
        delays = [float(x) * 1e-3 for x in delays_ms.split(",") if x.strip()]
    except ValueError:
        raise ParameterError("--delays-ms", delays_ms, "comma-separated delays from 0 to 5 ms") from None
    if any(not 0.0 <= d <= MAX_DELAY + 1e-12 for d in delays):
        raise ParameterError("--delays-ms", delays_ms, "comma-separated delays from 0 to 5 ms")
    enable_cache(cache_dir, not no_cache)
    check_out(out)
    axes = (np.geomspace(0.1, 20.0, grid), np.geomspace(100.0, 3.0e4, grid))
    if set(chosen) - {"none"} or delays:
        study = layer_study(*axes, layers=chosen, delays=[None, *delays], t_final=t_final, analytic=analytic)
        written = write_layer_study(study, out)
        counts = ", ".join(f"{name} {study.counts(name, d)[0]}" + ("" if d is None else f" ({1e3 * d:g} ms)")
                           for d in study.delays for name in study.layers)
        typer.echo(f"Wrote {', '.join(p.name for p in written)} to {out}/ in {time.perf_counter() - started:.1f} s "
                   f"({len(study.maps)} maps of {grid * grid} runs; unstable cells: {counts}).")
        return
    smap = stability_map(*axes, t_final=t_final, analytic=analytic)
    written = write_stability_map(smap, out)
    n_bad = int(np.sum(smap.unstable))
    agreement = ""
    if analytic:
        fraction, cells = smap.agreement()
        agreement = f"; the analytic oracle agrees in {fraction:.0%} of the {cells} cells outside its band"
        if smap.drift is not None:
            agreement += f", {smap.agreement(relay=True)[0]:.0%} with the sign term's relay"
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
