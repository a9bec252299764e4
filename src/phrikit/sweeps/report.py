"""The report of a sweep store: distributions, paired differences, sensitivity, failures, worst runs.

Statistics (NumPy and SciPy only):

- per controller and metric column: median, 5th and 95th percentiles of the completed runs;
- paired differences ``A - B`` between controllers on the same samples (common random numbers):
  the mean and median difference with percentile-bootstrap 95 % intervals
  (:func:`paired_bootstrap`: resampling the sample indices, so the pairing is kept), and the
  fraction of samples where each controller has the smaller value (lower is better for every metric);
- sensitivity: Spearman rank correlation of each metric with each factor (:func:`spearman`), and
  partial-dependence curves (binned medians) for the strongest factors;
- failures (status other than completed) per controller and status, and where they happen over
  the two factors most correlated with failing;
- the worst runs, each with the ``phrikit sweep rerun`` command that reruns it alone.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np

from phrikit.errors import ParameterError
from phrikit.sweeps.store import Store, StoreError

__all__ = ["export", "paired_bootstrap", "rerun_file", "spearman", "summarize", "write_report"]

HEADLINE = "E2a_e"  # docs/model.md section 6: the RMS tracking error, the paper's main index
N_BOOT = 2000


def paired_bootstrap(a, b, *, stat=np.mean, n_boot: int = N_BOOT, level: float = 0.95, seed: int = 0):
    """``(estimate, low, high)`` of ``stat(a - b)`` with a percentile-bootstrap interval.

    ``a`` and ``b`` are paired (same samples); the bootstrap resamples the
    pairs with replacement (``n_boot`` times, ``numpy.random.default_rng(seed)``).
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return np.nan, np.nan, np.nan
    rng = np.random.default_rng(seed)
    stats = np.empty(n_boot)
    block = max(1, min(n_boot, 4_000_000 // d.size))
    for s in range(0, n_boot, block):
        k = min(block, n_boot - s)
        idx = rng.integers(0, d.size, (k, d.size))
        stats[s:s + k] = stat(d[idx], axis=1)
    alpha = (1 - level) / 2
    return float(stat(d)), float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


def spearman(x, y) -> float:
    """Spearman rank correlation of ``x`` and ``y`` over their finite pairs (NaN if constant or < 3 pairs)."""
    from scipy import stats

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")
    return float(stats.spearmanr(x[ok], y[ok]).statistic)


def _open(store: str | Path) -> tuple[Store, dict]:
    s = Store(store, readonly=True)
    return s, s.table()


def summarize(store: str | Path, baseline: str | None = None) -> dict:
    """Every statistic of the report, as a JSON-ready dict (see the module docstring)."""
    s, tab = _open(store)
    with s:
        meta = dict(s.meta)
        factors, metrics = s.factor_columns, s.metric_columns
    if not len(tab["run"]):
        raise StoreError(f"{store}: the sweep store holds no runs yet, so there is nothing to report; run its "
                         f"sweep first (phrikit sweep {shlex.quote(meta['source'])} --out "
                         f"{shlex.quote(str(Path(store).parent))})")
    controllers = json.loads(meta["controllers"])
    if baseline is not None and baseline not in controllers:
        raise ParameterError("--baseline", baseline, f"one of the sweep's controllers: {', '.join(controllers)}")
    by = {}
    for c in controllers:
        m = tab["controller"] == c
        order = np.argsort(tab["run"][m])
        by[c] = {k: v[m][order] for k, v in tab.items()}
    out: dict = {"sweep": meta["name"], "hash": meta["hash"], "controllers": controllers, "factors": factors,
                 "runs": {c: len(by[c]["run"]) for c in controllers}, "distributions": {}, "paired": [],
                 "sensitivity": {}, "failures": {}, "worst": []}
    for c in controllers:
        ok = by[c]["status"] == "completed"
        out["distributions"][c] = {
            col: dict(zip(("p5", "median", "p95"), map(float, np.nanpercentile(by[c][col][ok], [5, 50, 95])),
                          strict=True))
            if ok.any() else {"p5": None, "median": None, "p95": None}
            for col in metrics
        }
        statuses, counts = np.unique(by[c]["status"], return_counts=True)
        n = max(len(by[c]["run"]), 1)
        out["failures"][c] = {str(st): {"runs": int(k), "fraction": k / n}
                              for st, k in zip(statuses, counts, strict=True) if st != "completed"}
        out["sensitivity"][c] = {col: {f: spearman(by[c][f], by[c][col]) for f in factors} for col in metrics}
        fail = (by[c]["status"] != "completed").astype(float)
        out["sensitivity"][c]["failed"] = {f: spearman(by[c][f], fail) for f in factors}
    ref = baseline or (controllers[1] if len(controllers) > 1 else None)
    if ref is not None:
        for c in controllers:
            if c == ref:
                continue
            a, b = by[c], by[ref]
            common = np.intersect1d(a["run"], b["run"])
            ia, ib = np.searchsorted(a["run"], common), np.searchsorted(b["run"], common)
            both = (a["status"][ia] == "completed") & (b["status"][ib] == "completed")
            for col in metrics:
                x, y = a[col][ia][both], b[col][ib][both]
                mean = paired_bootstrap(x, y)
                med = paired_bootstrap(x, y, stat=np.median)
                out["paired"].append({
                    "a": c, "b": ref, "metric": col, "n": int(both.sum()),
                    "mean_diff": mean[0], "mean_ci95": [mean[1], mean[2]],
                    "median_diff": med[0], "median_ci95": [med[1], med[2]],
                    "a_wins": float(np.mean(x < y)) if x.size else None,
                    "b_wins": float(np.mean(y < x)) if x.size else None,
                    "median_ratio": float(np.median(x / y)) if x.size else None,
                })
    # The worst runs: the first three failed ones, then the five highest headline errors (summed over joints).
    store_arg = shlex.quote(str(store))
    cols = [m for m in metrics if m.startswith(HEADLINE + "_")]
    for c in controllers:
        score = np.sum([by[c][m] for m in cols], axis=0)
        failed = np.flatnonzero(by[c]["status"] != "completed")[:3]
        done = np.flatnonzero(by[c]["status"] == "completed")
        worst = done[np.argsort(-score[done], kind="stable")[:5]]
        for i in [*failed, *worst]:
            run = int(by[c]["run"][i])
            out["worst"].append({
                "controller": c, "run": run, "status": str(by[c]["status"][i]),
                "message": by[c]["message"][i],
                HEADLINE: None if by[c]["status"][i] != "completed" else float(score[i]),
                "factors": {f: float(by[c][f][i]) for f in factors},
                "command": f"phrikit sweep rerun {store_arg} {run}:{c}",
            })
    out["_arrays"] = by
    return out


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{x:.4g}"


def _markdown(rep: dict) -> str:
    lines = [f"# Sweep report: {rep['sweep']}", "", f"Store hash `{rep['hash'][:12]}`; runs per controller: "
             + ", ".join(f"{c} {n:,}" for c, n in rep["runs"].items()) + ".", ""]
    lines += ["## Distributions (completed runs): median [5th, 95th percentile]", "",
              "| metric | " + " | ".join(rep["controllers"]) + " |", "|---|" + "---|" * len(rep["controllers"])]
    cols = list(next(iter(rep["distributions"].values())))
    for col in cols:
        cells = []
        for c in rep["controllers"]:
            d = rep["distributions"][c][col]
            cells.append(f"{_fmt(d['median'])} [{_fmt(d['p5'])}, {_fmt(d['p95'])}]")
        lines.append(f"| {col} | " + " | ".join(cells) + " |")
    if rep["paired"]:
        lines += ["", "## Paired differences A - B (same samples; bootstrap 95 % CI; lower is better)", "",
                  "| A - B | metric | n | mean diff [95 % CI] | median diff [95 % CI] | A better | B better |",
                  "|---|---|---|---|---|---|---|"]
        for p in rep["paired"]:
            lines.append(
                f"| {p['a']} - {p['b']} | {p['metric']} | {p['n']:,} | {_fmt(p['mean_diff'])} "
                f"[{_fmt(p['mean_ci95'][0])}, {_fmt(p['mean_ci95'][1])}] | {_fmt(p['median_diff'])} "
                f"[{_fmt(p['median_ci95'][0])}, {_fmt(p['median_ci95'][1])}] | "
                f"{_fmt(100 * p['a_wins']) if p['a_wins'] is not None else '-'} % | "
                f"{_fmt(100 * p['b_wins']) if p['b_wins'] is not None else '-'} % |"
            )
    lines += ["", "## Sensitivity: Spearman rank correlation with each factor", ""]
    for c in rep["controllers"]:
        sens = rep["sensitivity"][c]
        lines += [f"**{c}**", "", "| metric | " + " | ".join(rep["factors"]) + " |",
                  "|---|" + "---|" * len(rep["factors"])]
        for col, row in sens.items():
            if col.startswith(HEADLINE) or col == "failed":
                lines.append(f"| {col} | " + " | ".join(f"{row[f]:+.2f}" if np.isfinite(row[f]) else "-"
                                                        for f in rep["factors"]) + " |")
        lines.append("")
    lines += ["## Failures", "", "| controller | status | runs | fraction |", "|---|---|---|---|"]
    for c in rep["controllers"]:
        if not rep["failures"][c]:
            lines.append(f"| {c} | (none) | 0 | 0 % |")
        for st, d in rep["failures"][c].items():
            lines.append(f"| {c} | {st} | {d['runs']:,} | {100 * d['fraction']:.2f} % |")
    lines += ["", "## Worst runs (the first failed ones, then the highest summed E2a[e]); rerun one alone with its "
              "command", "",
              "| controller | run | status | E2a_e summed | command |", "|---|---|---|---|---|"]
    for w in rep["worst"]:
        lines.append(f"| {w['controller']} | {w['run']} | {w['status']} | {_fmt(w[HEADLINE])} | `{w['command']}` |")
    return "\n".join(lines) + "\n"


def _figures(rep: dict, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by, ctrls, factors = rep["_arrays"], rep["controllers"], rep["factors"]
    cols = list(next(iter(rep["distributions"].values())))
    files = []
    shown = [c for c in cols if c.split("_")[0] in ("E2a", "Ema")]
    fig, axes = plt.subplots(1, len(shown), figsize=(3.2 * len(shown), 3.6), squeeze=False)
    for ax, col in zip(axes[0], shown, strict=True):
        data = [by[c][col][(by[c]["status"] == "completed") & np.isfinite(by[c][col])] for c in ctrls]
        data = [np.log10(np.maximum(d, 1e-300)) if d.size else np.array([np.nan]) for d in data]
        keep = [i for i, d in enumerate(data) if np.isfinite(d).any()]
        if keep:
            ax.violinplot([data[i] for i in keep], positions=keep, showmedians=True)
        ax.set_xticks(range(len(ctrls)), ctrls, rotation=30)
        ax.set_title(f"log10 {col}")
    fig.suptitle(f"{rep['sweep']}: metric distributions per controller (completed runs)")
    fig.tight_layout()
    files.append(folder / "sweep_distributions.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    # Paired differences on the headline metric.
    head = [p for p in rep["paired"] if p["metric"].startswith(HEADLINE + "_")]
    if head:
        fig, axes = plt.subplots(1, len(head), figsize=(4 * len(head), 3.4), squeeze=False)
        for ax, p in zip(axes[0], head, strict=True):
            a, b = by[p["a"]], by[p["b"]]
            common = np.intersect1d(a["run"], b["run"])
            x = a[p["metric"]][np.searchsorted(a["run"], common)]
            y = b[p["metric"]][np.searchsorted(b["run"], common)]
            d = (x - y)[np.isfinite(x - y)]
            ax.hist(d, bins=60, color="0.6")
            ax.axvline(0, color="k", lw=0.8)
            ax.axvspan(*p["median_ci95"], color="tab:red", alpha=0.4, label="median, 95 % CI")
            ax.set_title(f"{p['a']} - {p['b']}: {p['metric']}", fontsize=9)
            ax.legend(fontsize=7)
        fig.tight_layout()
        files.append(folder / "sweep_paired.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    # Sensitivity heat map and partial dependence of the headline metric on the strongest factors.
    head_cols = [c for c in cols if c.startswith(HEADLINE + "_")]
    fig, axes = plt.subplots(1, len(ctrls), figsize=(1.2 + 0.9 * len(factors) * len(ctrls), 0.5 + 0.5 * len(head_cols)
                                                                                   + 1.8), squeeze=False)
    for ax, c in zip(axes[0], ctrls, strict=True):
        rho = np.array([[rep["sensitivity"][c][m][f] for f in factors] for m in [*head_cols, "failed"]])
        ax.imshow(np.nan_to_num(rho), cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
        ax.set_xticks(range(len(factors)), factors, rotation=60, ha="right", fontsize=7)
        ax.set_yticks(range(len(head_cols) + 1), [*head_cols, "failed"], fontsize=8)
        for (i, j), r in np.ndenumerate(rho):
            ax.text(j, i, "-" if not np.isfinite(r) else f"{r:+.2f}", ha="center", va="center", fontsize=6)
        ax.set_title(f"{c}: Spearman rho", fontsize=9)
    fig.tight_layout()
    files.append(folder / "sweep_sensitivity.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    strength = {f: max(abs(np.nan_to_num(rep["sensitivity"][c][m][f])) for c in ctrls for m in head_cols)
                for f in factors}
    top = sorted(factors, key=lambda f: -strength[f])[:3]
    metric = head_cols[0]
    fig, axes = plt.subplots(1, len(top), figsize=(3.6 * len(top), 3.2), squeeze=False)
    for ax, f in zip(axes[0], top, strict=True):
        for c in ctrls:
            x, y = by[c][f], by[c][metric]
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() < 2:
                continue
            edges = np.unique(np.quantile(x[ok], np.linspace(0, 1, 11)))
            k = np.clip(np.searchsorted(edges, x[ok], side="right") - 1, 0, len(edges) - 2)
            mids = [np.median(x[ok][k == i]) for i in range(len(edges) - 1) if np.any(k == i)]
            meds = [np.median(y[ok][k == i]) for i in range(len(edges) - 1) if np.any(k == i)]
            ax.plot(mids, meds, "o-", ms=3, label=c)
        ax.set_xlabel(f, fontsize=8)
        ax.set_ylabel(f"median {metric}", fontsize=8)
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    fig.suptitle("partial dependence (binned medians) on the strongest factors", fontsize=9)
    fig.tight_layout()
    files.append(folder / "sweep_partial.png")
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    # Failure map over the two factors most correlated with failing (or with the headline metric).
    fstrength = {f: max(abs(np.nan_to_num(rep["sensitivity"][c]["failed"][f])) for c in ctrls) for f in factors}
    pair = sorted(factors, key=lambda f: (-fstrength[f], -strength[f]))[:2]
    if len(pair) == 2:
        fig, axes = plt.subplots(1, len(ctrls), figsize=(3.6 * len(ctrls), 3.3), squeeze=False)
        for ax, c in zip(axes[0], ctrls, strict=True):
            bad = by[c]["status"] != "completed"
            ax.scatter(by[c][pair[0]][~bad], by[c][pair[1]][~bad], s=2, c="0.75", label="completed", rasterized=True)
            ax.scatter(by[c][pair[0]][bad], by[c][pair[1]][bad], s=6, c="tab:red", label=f"failed ({bad.sum()})")
            ax.set_xlabel(pair[0], fontsize=8)
            ax.set_ylabel(pair[1], fontsize=8)
            ax.set_title(c, fontsize=9)
            ax.legend(fontsize=7, markerscale=2)
        fig.tight_layout()
        files.append(folder / "sweep_failures.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def write_report(
    store: str | Path, folder: str | Path, *, baseline: str | None = None, summary: dict | None = None
) -> list[Path]:
    """Write ``report.md``, ``report.json`` and the ``sweep_*.png`` figures into ``folder``; returns the paths.

    ``summary``: what :func:`summarize` returned for ``store`` and ``baseline``, if already computed.
    """
    folder = Path(folder)
    rep = summarize(store, baseline) if summary is None else summary
    files = _figures(rep, folder)
    rep.pop("_arrays")
    (folder / "report.md").write_text(_markdown(rep))
    (folder / "report.json").write_text(json.dumps(rep, indent=1, default=float, allow_nan=True) + "\n")
    return [folder / "report.md", folder / "report.json", *files]


def export(store: str | Path, fmt: str, out: str | Path | None = None) -> Path:
    """Every row of ``store`` as ``fmt`` (``parquet`` or ``csv``); returns the file written."""
    s, tab = _open(store)
    with s:
        cols = s.columns()
    path = Path(out) if out is not None else Path(store).with_suffix(f".{fmt}")
    if fmt == "csv":
        import csv

        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for i in range(len(tab["run"])):
                w.writerow([tab[c][i] for c in cols])
        return path
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({c: list(tab[c]) if tab[c].dtype == object else tab[c] for c in cols}), path)
    return path


def rerun_file(store: str | Path, run_id: str, out: str | Path | None = None) -> tuple[Path, Path]:
    """Write the experiment file of one run (``INDEX:CONTROLLER``, or ``INDEX`` for every controller).

    Returns ``(file, folder)``: the YAML in ``folder`` (default ``rerun_INDEX[_CONTROLLER]`` beside the store).
    """
    import yaml

    from phrikit.sweeps.runner import ChunkPayload

    s = Store(store, readonly=True)
    with s:
        meta = dict(s.meta)
        factors = s.factor_columns
        index, _, ctrl = run_id.partition(":")
        controllers = json.loads(meta["controllers"])
        if not index.isdigit():
            raise ParameterError("RUN_ID", run_id, "INDEX:CONTROLLER (as the report lists it) or INDEX")
        if ctrl and ctrl not in controllers:
            raise ParameterError("RUN_ID", run_id,
                                 f"a controller of this sweep after the colon: {', '.join(controllers)}")
        row = s.db.execute(f"SELECT {', '.join(json.dumps(f) for f in factors)} FROM runs WHERE run = ? LIMIT 1",
                           (int(index),)).fetchone()
    if row is None:
        raise StoreError(f"{store}: run {index} is not in the store (not run yet?)")
    base = json.loads(meta["base"])
    payload = ChunkPayload(meta["hash"], base, meta["base_dir"], tuple(factors), tuple(json.loads(meta["scaled"])),
                           (), 1, 0)
    data = payload.experiment(ctrl, row) if ctrl else None
    if data is None:  # every controller, on the same sample
        data = payload.experiment(controllers[0], row)
        from phrikit.sweeps.runner import _for_controller

        full = _for_controller(base, controllers[0])
        full["controllers"] = base["controllers"]
        for k in data:
            if k != "controllers":
                full[k] = data[k]
        data = full
        from phrikit.sweeps.spec import set_path

        for k, path in enumerate(factors):
            if path.startswith("controllers"):
                set_path(data, path, float(row[k]), relative=json.loads(meta["scaled"])[k])
    data["name"] = f"{meta['name']}_run{index}" + (f"_{ctrl.lower()}" if ctrl else "")
    data["name"] = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in data["name"]).lower()
    data["title"] = f"sweep {meta['name']}, run {index}" + (f", {ctrl}" if ctrl else "")
    data["description"] = "Factor values: " + ", ".join(f"{f} = {v:.6g}" for f, v in zip(factors, row, strict=True))
    if data.get("implementation") is None:
        data.pop("implementation", None)
    folder = Path(out) if out is not None else Path(store).parent / (f"rerun_{index}" + (f"_{ctrl}" if ctrl else ""))
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "experiment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, folder
