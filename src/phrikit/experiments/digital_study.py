"""The digital-loop study: the paper's tests on a real loop, one effect at a time.

:func:`run_study` takes experiment files with a digital ``implementation:``
section (the shipped ``digital_loop.yaml`` and ``digital_loop_hri.yaml``)
and runs every controller of each file

- in continuous time (the paper: the file without its ``implementation:``),
- on the ideal sampled loop (zero-order hold at the file's period, exact
  measurements, no limits),
- with each effect of the file alone (its encoder, velocity estimate,
  delays, jitter, packet loss, force sensor, force filter, actuator with
  anti-windup), each at the file's level,
- with all of them together (the file as written),

plus, on the first file, the ideal loop swept over the sampling rate
(100 Hz to 10 kHz), the ideal loop with 0 to 10 periods of actuation delay,
and the actuator limits without anti-windup (for the torque figure).

:func:`write_study` writes ``table4.md``, ``table4.json``, the figures and
``summary.md`` (a paragraph computed from the numbers by :func:`summarise`).
Saturation time is ``T_s`` times the number of periods in which any joint's
command was limited (``signals["excess"] != 0``).

Cost: each variant is its own compiled program (its structure differs), so
the study is dominated by compilation; JAX's persistent cache makes a rerun
cheap. The sampling-rate sweep keeps the number of recorded samples fixed
(plant step = period, ``save_every`` = rate / 100 Hz), so its runs share
their programs where the block layout allows.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from phrikit.errors import ParameterError
from phrikit.experiments import schema as s
from phrikit.experiments.runner import build, digital_without

__all__ = [
    "DEFAULT_DELAYS",
    "DEFAULT_RATES",
    "StudyNumbers",
    "planned_runs",
    "run_study",
    "saturation_time",
    "summarise",
    "table_markdown",
    "write_study",
]

#: Sampling rates of the sweep, Hz (multiples of the slowest, so the recorded samples line up).
DEFAULT_RATES = (100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)
#: Actuation delays of the delay sweep, periods.
DEFAULT_DELAYS = tuple(range(11))
#: The effects a file's loop may hold, in table order; "actuator" carries the anti-windup with it.
EFFECTS = (
    "encoder", "velocity", "sensing_delay", "actuation_delay", "jitter", "packet_loss", "force_sensor",
    "force_filter", "actuator",
)
#: An error this many times the reference value counts as degraded (summary paragraph).
DEGRADED = 2.0
#: Errors below this count as equal in the paragraph's comparisons, rad: 0.1 mrad, about ten counts
#: of a 614,400-count encoder, below which a real arm could not tell them apart.
FLOOR = 1e-4


@dataclasses.dataclass
class StudyNumbers:
    """Every number of the study, as plain data (what ``table4.json`` holds).

    Attributes
    ----------
    tests : dict
        Experiment name -> controller -> variant -> metrics. Variants are
        ``"continuous"``, ``"ideal ZOH"``, ``"<effect> alone"``, ``"all together"``;
        metrics ``{"E2a_e", "Ema", "E2a_U", "max_U"}`` (lists, one per joint,
        rad, rad, N m, N m), ``"saturation_s"`` (s) and ``"status"``.
    rates : dict
        Controller -> sampling rate (Hz, as a string key) -> ``{"E2a_e", "Ema", "status"}``, ideal loop.
    delays : dict
        Controller -> actuation delay (periods, string key) -> ``{"E2a_e", "Ema", "status"}``, ideal loop.
    torque : dict
        Controller -> case -> ``{"t", "tau"}`` (s, N m; joint by joint): the command on the ideal
        loop, with the actuator limits alone and with limits and anti-windup (first file).
    settings : dict
        Files, run lengths, period and the sweeps' values.
    """

    tests: dict[str, Any]
    rates: dict[str, Any]
    delays: dict[str, Any]
    torque: dict[str, Any]
    settings: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return {"settings": self.settings, "tests": self.tests, "rates": self.rates, "delays": self.delays}


def _metrics(result, window: float, period: float | None) -> dict[str, Any]:
    m = result.metrics(window)
    joints = list(m)
    out: dict[str, Any] = {k: [float(m[j][k]) for j in joints] for k in ("E2a_e", "Ema", "E2a_U", "max_U")}
    out["saturation_s"] = 0.0 if period is None else saturation_time(result, period)
    out["status"] = result.status
    return out


def saturation_time(result, period: float) -> float:
    """Time the actuator limited the command, s: ``period`` (s) times the recorded samples in which any
    joint's ``signals["excess"]`` is not 0 (times the run's ``save_every`` where it records every
    ``save_every``-th period, an estimate then); 0 for a run without ``signals`` (continuous).

    The last sample is left out: it is the run's end (or where it stopped), and its command is applied
    over no period of the run, so the time is at most the run's length.
    """
    excess = getattr(result, "signals", {}).get("excess")
    if excess is None:
        return 0.0
    every = int(result.info.get("save_every", 1))
    return float(period * every * np.count_nonzero(np.any(np.asarray(excess)[:-1] != 0, axis=-1)))


def _torque(result) -> dict[str, list]:
    """The command sent to the actuators (N m) against time (s)."""
    return {"t": result.t.tolist(), "tau": np.asarray(result.signals["tau_command"]).tolist()}


def _present(loop) -> list[str]:
    """The effects of ``loop`` that are on (a delay counts when > 0)."""
    on = []
    for name in EFFECTS:
        value = getattr(loop, name)
        if (name.endswith("_delay") and value > 0) or (not name.endswith("_delay") and value is not None):
            on.append(name)
    return on


def _only(loop, keep: Sequence[str]):
    """``loop`` with every effect but ``keep`` left out (the actuator keeps its anti-windup)."""
    drop = [n for n in EFFECTS if n not in keep]
    if "actuator" not in keep:
        drop.append("anti_windup")
    return digital_without(loop, *drop)


def _with(loop, **changes):
    from phrikit.digital import DigitalLoop
    from phrikit.digital.loop import COMPONENTS

    args = {k: getattr(loop, k) for k in ("period", "sensing_delay", "actuation_delay", "discretization")}
    args.update({k: getattr(loop, k) for k in COMPONENTS})
    args.update(changes)
    return DigitalLoop(**args)


def planned_runs(configs: Sequence[s.Experiment], *, rates: Sequence[float], delays: Sequence[int],
                 controllers: Sequence[str] | None = None) -> int:
    """How many simulations :func:`run_study` makes (for a progress display)."""
    total = 0
    for index, cfg in enumerate(configs):
        loop = cfg.implementation.loop() if cfg.implementation is not None else None
        if loop is None:
            continue
        labels = [c.label for c in cfg.controllers]
        names = labels if controllers is None else [n for n in controllers if n in labels]
        for c in cfg.controllers:
            if c.label not in names:
                continue
            integral = type(c).component.windup_integral is not None
            total += 3 + len(_present(loop))
            if index == 0:
                total += len(rates) + len(delays) + (1 if loop.actuator is not None and integral
                                                     and loop.anti_windup is not None else 0)
    return total


def _simulate_one(built, test, common, on_run, dt_file, t_file, name, digital, *, dt=None, t_end=None,
                  save_every=1, what=""):
    from phrikit.simulation import simulate

    if on_run is not None:
        on_run(f"{test}: {name}, {what}")
    extra = {} if digital is None else {"digital": digital, "key": built.key}
    return simulate(built.robot, built.controllers[name], built.reference, t_final=t_file if t_end is None else t_end,
                    dt=dt_file if dt is None else dt, save_every=save_every, **common, **extra)


def run_study(
    configs: Sequence[s.Experiment],
    *,
    t_final: float | None = None,
    rates: Sequence[float] = DEFAULT_RATES,
    delays: Sequence[int] = DEFAULT_DELAYS,
    controllers: Sequence[str] | None = None,
    on_run: Callable[[str], None] | None = None,
) -> StudyNumbers:
    """Run the study on ``configs`` (each with a digital ``implementation:``).

    Parameters
    ----------
    configs : sequence of Experiment
        The tests; the sweeps and the torque figure use the first.
    t_final : float, optional
        Run length of every test, s (default: each file's); a whole number of
        100 Hz periods (0.01 s) so that every rate of the sweep fits.
    rates : sequence of float
        Sampling rates of the sweep, Hz, each a whole multiple of the smallest.
    delays : sequence of int
        Actuation delays of the delay sweep, periods.
    controllers : sequence of str, optional
        Labels to run (default: every controller of each file).
    on_run : callable, optional
        Called with a label before each simulation (progress display).

    Returns
    -------
    StudyNumbers
    """
    import jax

    if not configs:
        raise ParameterError("files", [], "at least one experiment file")
    rates = sorted(float(r) for r in rates)
    if not rates or rates[0] <= 0 or any(not math.isclose(r / rates[0], round(r / rates[0])) for r in rates):
        raise ParameterError("--rates", rates, "rates > 0 Hz, each a whole multiple of the smallest")
    if any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in delays):
        raise ParameterError("--delays", list(delays), "integers >= 0 (periods)")
    for cfg in configs:
        if cfg.implementation is None or cfg.implementation.mode != "digital":
            raise ParameterError(f"{cfg.name}: implementation.mode", None if cfg.implementation is None else
                                 cfg.implementation.mode, "'digital' (the study needs a digital loop to study)")
    tests: dict[str, Any] = {}
    rate_out: dict[str, Any] = {}
    delay_out: dict[str, Any] = {}
    torque: dict[str, Any] = {}
    lengths = {}
    for index, cfg in enumerate(configs):
        if t_final is not None:
            cfg = cfg.with_overrides(t_final=t_final)
        built = build(cfg)
        sim, init = cfg.simulation, cfg.initial_state
        lengths[cfg.name] = sim.t_final
        names = list(built.controllers) if controllers is None else list(controllers)
        unknown = [n for n in names if n not in built.controllers]
        if unknown:
            raise ParameterError("--controllers", unknown, f"labels of {cfg.name}: {', '.join(built.controllers)}")
        loop = built.digital
        T = float(loop.period)
        common = dict(q0=np.asarray(init.q0), qdot0=np.asarray(init.qdot0), interaction=built.interaction,
                      metrics_window=sim.metrics_window, unroll=1, on_failure="ignore")

        run = functools.partial(_simulate_one, built, cfg.name, common, on_run, sim.dt, sim.t_final)

        tests[cfg.name] = {}
        effects = _present(loop)
        for name in names:
            has_integral = getattr(built.controllers[name], "windup_integral", None) is not None
            own = loop if has_integral else digital_without(loop, "anti_windup")
            variants = {"continuous": None, "ideal ZOH": _only(own, [])}
            variants.update({f"{e} alone": _only(own, [e]) for e in effects})
            variants["all together"] = own
            row = {}
            for label, digital in variants.items():
                res = run(name, digital, what=label)
                row[label] = _metrics(res, sim.metrics_window, None if digital is None else T)
                if index == 0 and label in ("ideal ZOH", "actuator alone") and loop.actuator is not None:
                    key = "limits + anti-windup" if (label == "actuator alone" and own.anti_windup is not None) \
                        else ("limits" if label == "actuator alone" else "no limits")
                    torque.setdefault(name, {})[key] = _torque(res)
            if index == 0 and loop.actuator is not None and own.anti_windup is not None:
                res = run(name, _only(digital_without(own, "anti_windup"), ["actuator"]), what="limits, no anti-windup")
                torque[name]["limits"] = _torque(res)
                row["actuator alone, no anti-windup"] = _metrics(res, sim.metrics_window, T)
            tests[cfg.name][name] = row
            if index != 0:
                continue
            # Sweeps on the ideal loop: the cost of sampling alone, and of delay alone.
            ideal = _only(own, [])
            slowest = rates[0]
            rate_out[name] = {}
            for rate in rates:
                k = round(rate / slowest)
                Tr = 1.0 / rate
                n = max(1, round(sim.t_final * slowest))
                res = run(name, _with(ideal, period=Tr), dt=Tr, t_end=n * k * Tr, save_every=k,
                          what=f"ideal loop at {rate:g} Hz")
                m = _metrics(res, sim.metrics_window, None)
                rate_out[name][f"{rate:g}"] = {k_: m[k_] for k_ in ("E2a_e", "Ema", "status")}
            delay_out[name] = {}
            for d in delays:
                res = run(name, _with(ideal, actuation_delay=int(d)), what=f"ideal loop, {d} periods of delay")
                m = _metrics(res, sim.metrics_window, None)
                delay_out[name][str(d)] = {k_: m[k_] for k_ in ("E2a_e", "Ema", "status")}
    first = configs[0]
    settings = {
        "tests": list(tests), "t_final": lengths, "period": float(first.implementation.period),
        "rates_Hz": rates, "delays_periods": list(delays), "seed": first.implementation.seed,
        "digital": {c.name: build(c).digital.describe() for c in configs},
        "jax": jax.__version__,
    }
    return StudyNumbers(tests, rate_out, delay_out, torque, settings)


# --- the paragraph -----------------------------------------------------------------


def _total(metric: list[float] | None) -> float:
    return float("nan") if metric is None else float(np.sum(metric))


def _ok(entry) -> bool:
    return entry.get("status", "completed") == "completed" and all(
        math.isfinite(x) for k in ("E2a_e", "Ema") for x in entry.get(k, [])
    )


def _ratio(entry, base, metric: str) -> float:
    """The largest per-joint ``entry / base`` of ``metric`` (inf for a run that stopped)."""
    if not _ok(entry):
        return math.inf
    ratios = [max(a, FLOOR) / max(b, FLOOR) for a, b in zip(entry[metric], base[metric], strict=True)]
    return max(ratios) if ratios else 1.0


def _worse(entry, base) -> tuple[float, str]:
    """``(ratio, metric)`` of whichever of E2a[e] and Ema grew more, per joint, against ``base``."""
    pairs = [(_ratio(entry, base, k), label) for k, label in (("E2a_e", "E2a[e]"), ("Ema", "Ema"))]
    return max(pairs)


def _times(ratio: float, metric: str, what: str) -> str:
    return "the run stops" if math.isinf(ratio) else f"{metric} is {ratio:.1f}x {what}"


def summarise(numbers: StudyNumbers) -> str:
    """A paragraph, computed from ``numbers``, on where each controller degrades and which effect dominates.

    Each comparison takes, per joint, the ratio of E2a[e] and of Ema to a
    reference run, each floored at ``FLOOR`` (0.1 mrad), and keeps the
    largest (a run that stopped counts as infinite). Rules, with ``DEGRADED`` = 2: a sampling rate degrades a
    controller when that ratio against the fastest rate exceeds 2; a delay
    when it exceeds 2 against no delay; the dominant effect of a test is the
    one whose run alone has the largest ratio against the ideal loop; the
    effects compound when all together exceed twice the dominant one's ratio.
    """
    sentences = []
    for name in sorted(set(numbers.rates) | set(numbers.delays) | {c for t in numbers.tests.values() for c in t}):
        parts = []
        rates = numbers.rates.get(name, {})
        if rates:
            ordered = sorted(rates, key=float)
            best = rates[ordered[-1]]
            bad = [r for r in ordered if _worse(rates[r], best)[0] > DEGRADED]
            if not bad:
                parts.append(f"keeps E2a[e] and Ema within {DEGRADED:g}x of their {ordered[-1]} Hz values "
                             f"down to {ordered[0]} Hz")
            else:
                worst = max(bad, key=float)
                above = [r for r in ordered if float(r) > float(worst)]
                ratio, metric = _worse(rates[worst], best)
                floor = f", so it needs {above[0]} Hz or faster" if above else ""
                parts.append(f"degrades at {worst} Hz and below (there {_times(ratio, metric, 'its')} "
                             f"{ordered[-1]} Hz value on the worse joint){floor}")
        delays = numbers.delays.get(name, {})
        if delays:
            ordered = sorted(delays, key=int)
            base = delays[ordered[0]]
            bad = [d for d in ordered if _worse(delays[d], base)[0] > DEGRADED]
            if bad:
                first = bad[0]
                ratio, metric = _worse(delays[first], base)
                if int(first) <= 1:
                    parts.append(f"tolerates no actuation delay ({first} period: {_times(ratio, metric, 'that')} "
                                 "without delay)")
                else:
                    n = int(first) - 1
                    parts.append(f"tolerates {n} period{'s' if n != 1 else ''} of actuation delay but not {first} "
                                 f"({_times(ratio, metric, 'that')} without delay)")
            else:
                parts.append(f"tolerates up to {ordered[-1]} periods of actuation delay "
                             f"(E2a[e] and Ema within {DEGRADED:g}x)")
        for test, per in numbers.tests.items():
            row = per.get(name)
            if not row or "ideal ZOH" not in row:
                continue
            ideal = row["ideal ZOH"]
            alone = {k[: -len(" alone")]: v for k, v in row.items() if k.endswith(" alone")}
            if not alone:
                continue
            ranked = {e: _worse(v, ideal) for e, v in alone.items()}
            top = max(ranked, key=lambda e: ranked[e][0])
            ratio, metric = ranked[top]
            versus = _times(ratio, metric, "the ideal loop's")
            text = f"in {test} the dominant effect is {top} ({versus})"
            together = row.get("all together")
            if together is not None:
                t_ratio, t_metric = _worse(together, ideal)
                text += f"; all together {_times(t_ratio, t_metric, '').rstrip()}"
                if t_ratio > DEGRADED * max(ratio, 1.0):
                    text += ", so the effects compound (none alone comes close)"
            cont = row.get("continuous")
            if cont is not None and _ok(cont):
                z_ratio, z_metric = _worse(ideal, cont)
                text += f"; the ideal sampled loop alone is {z_ratio:.1f}x the continuous run ({z_metric})"
            parts.append(text)
        if parts:
            sentences.append(f"{name} " + "; ".join(parts) + ".")
    return " ".join(sentences) if sentences else "No runs."


# --- writing -----------------------------------------------------------------------


def _fmt(values) -> str:
    return " / ".join(f"{v:.3g}" for v in values)


def table_markdown(numbers: StudyNumbers) -> str:
    """"Table 4": per test and controller, one row per variant."""
    lines = ["# Table 4: the paper's tests on a digital loop", ""]
    lines.append(f"Period {numbers.settings.get('period', float('nan')) * 1e3:g} ms unless the row says otherwise; "
                 "values per joint (joint 1 / joint 2); E2a[e], Ema in rad, E2a[U], max |U| in N m; saturation "
                 "time = period x periods with a limited command, s.")
    for test, per in numbers.tests.items():
        lines += ["", f"## {test} (Tf = {numbers.settings.get('t_final', {}).get(test, float('nan')):g} s)", ""]
        lines.append("| controller | variant | E2a[e] | Ema | E2a[U] | max abs U | saturation (s) | status |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for name, row in per.items():
            for variant, m in row.items():
                lines.append(
                    f"| {name} | {variant} | {_fmt(m['E2a_e'])} | {_fmt(m['Ema'])} | {_fmt(m['E2a_U'])} | "
                    f"{_fmt(m['max_U'])} | {m['saturation_s']:.3g} | {m['status']} |"
                )
    lines += ["", "## What the numbers say", "", summarise(numbers), ""]
    return "\n".join(lines)


def write_study(numbers: StudyNumbers, out: Path, *, figures: bool = True) -> list[Path]:
    """Write ``table4.md``, ``table4.json``, ``summary.md`` and (unless ``figures`` is False) the PNGs."""
    from phrikit.experiments.report import write_json

    out = Path(out)
    written = [out / "table4.md", out / "table4.json", out / "summary.md"]
    written[0].write_text(table_markdown(numbers), encoding="utf-8")
    write_json(numbers.to_json(), written[1])
    written[2].write_text(summarise(numbers) + "\n", encoding="utf-8")
    if figures:
        written += study_figures(numbers, out)
    return written


def study_figures(numbers: StudyNumbers, out: Path) -> list[Path]:
    """``digital_rate.png``, ``digital_delay.png`` and ``digital_torque.png`` (when their data exist)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from phrikit.analysis.plots import save_png

    paths = []
    for kind, data, xlabel in (("rate", numbers.rates, "sampling rate (Hz)"),
                               ("delay", numbers.delays, "actuation delay (periods)")):
        if not data:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
        for name, per in data.items():
            xs = sorted(per, key=float)
            for ax, metric in zip(axes, ("E2a_e", "Ema"), strict=True):
                ys = [_total(per[x][metric]) if _ok(per[x]) else np.nan for x in xs]
                ax.plot([float(x) for x in xs], ys, "o-", label=name)
                failed = [float(x) for x in xs if not _ok(per[x])]
                if failed:
                    ax.plot(failed, [np.nanmax(ys) if np.isfinite(np.nanmax(ys)) else 1.0] * len(failed), "x",
                            color=ax.lines[-1].get_color(), label=f"{name}: run stopped")
        for ax, metric in zip(axes, ("E2a[e], summed over joints (rad)", "Ema, summed over joints (rad)"),
                              strict=True):
            ax.set_xlabel(xlabel)
            ax.set_ylabel(metric)
            ax.set_yscale("log")
            if kind == "rate":
                ax.set_xscale("log")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
        test = numbers.settings.get("tests", ["?"])[0]
        what = "ideal sampled loop (ZOH), no other effect" if kind == "rate" else \
            f"ideal {numbers.settings.get('period', 1e-3) * 1e3:g} ms loop plus a pure actuation delay"
        fig.suptitle(f"{test}: {what}")
        path = out / f"digital_{kind}.png"
        save_png(fig, path, dpi=110)  # laid out once (its constrained layout)
        plt.close(fig)
        paths.append(path)
    if numbers.torque:
        names = list(numbers.torque)
        fig, axes = plt.subplots(len(names), 2, figsize=(11, 3.2 * len(names)), squeeze=False,
                                 constrained_layout=True)
        for i, name in enumerate(names):
            for j in range(2):
                ax = axes[i, j]
                for case, style in (("no limits", "-"), ("limits", "--"), ("limits + anti-windup", "-")):
                    if case in numbers.torque[name]:
                        d = numbers.torque[name][case]
                        ax.plot(d["t"], np.asarray(d["tau"])[:, j], style, lw=1.2, label=case)
                ax.set_title(f"{name}, joint {j + 1}")
                # The limits act in the start-up transient; the rest is the steady motion.
                t_end = max(d["t"][-1] for d in numbers.torque[name].values())
                ax.set_xlim(0, min(3.0, t_end))
                ax.set_xlabel("t (s)")
                ax.set_ylabel("torque sent (N m)")
                ax.grid(True, alpha=0.3)
                ax.legend(fontsize=8)
        fig.suptitle(f"{numbers.settings.get('tests', ['?'])[0]}: the torque sent, with and without the actuator "
                     "limits and anti-windup (first 3 s)")
        path = out / "digital_torque.png"
        save_png(fig, path, dpi=110)  # laid out once (its constrained layout)
        plt.close(fig)
        paths.append(path)
    return paths
