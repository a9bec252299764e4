"""Run a tuning: each controller's parameters optimised on the training scenarios, then the report.

The optimisers move in unit coordinates: parameter ``k`` is ``p = lo + s (hi - lo)`` (transform ``affine``) or
``p = lo (hi / lo)^s`` (``log``) with ``s`` in [0, 1], so the bounds hold whatever the step. Adam takes
``s = sigmoid(u)`` with ``u`` unbounded; L-BFGS-B moves ``s`` itself with the box as its bounds; Optuna's TPE
samples ``p`` in its own log or linear space between the bounds; CMA-ES searches ``s`` in the unit box.
Every method evaluates the same objective (:class:`~phrikit.tuning.objective.Problem`); the gradient-free
ones evaluate ``batch`` trials at a time in one vectorised call. Budget: gradient evaluations (adam,
lbfgs) or trials (optuna, cmaes).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from phrikit.errors import ParameterError
from phrikit.tuning.objective import Problem, problem
from phrikit.tuning.spec import Tuning, check_gradient
from phrikit.tuning.store import Step, TuneStore

__all__ = ["Interrupted", "compare_controllers", "run_tuning", "tuning_hash"]


class Interrupted(Exception):
    """Raised by an ``on_step`` callback to stop a run after a committed step (what a kill leaves, cleanly)."""


def tuning_hash(tuning: Tuning) -> str:
    """SHA-256 of the file (title, description, method and budget aside) and its resolved scenario sets."""
    canon = json.dumps({"file": tuning.file.model_dump(mode="json", exclude={"title", "description", "method",
                                                                            "budget"}),
                        "train": tuning.train.hash, "held_out": tuning.held_out.hash}, sort_keys=True)
    return hashlib.sha256(canon.encode()).hexdigest()


class _Transform:
    """Unit coordinates ``s`` in [0, 1] <-> parameters ``p`` (physical units), and ``u = logit(s)``."""

    def __init__(self, specs):
        self.lo = np.array([s.bounds[0] for s in specs])
        self.hi = np.array([s.bounds[1] for s in specs])
        self.log = np.array([s.transform == "log" for s in specs])

    def p(self, s):
        s = np.asarray(s, float)
        with np.errstate(divide="ignore"):
            lin = self.lo + s * (self.hi - self.lo)
            geo = self.lo * np.exp(s * np.log(np.where(self.log, self.hi / self.lo, 1.0)))
        return np.where(self.log, geo, lin)

    def s(self, p):
        p = np.asarray(p, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            geo = np.log(p / self.lo) / np.log(self.hi / self.lo)
        return np.clip(np.where(self.log, geo, (p - self.lo) / (self.hi - self.lo)), 0.0, 1.0)

    def dp_ds(self, s):
        return np.where(self.log, self.p(s) * np.log(np.where(self.log, self.hi / self.lo, 1.0)), self.hi - self.lo)

    @staticmethod
    def sigmoid(u):
        return 1.0 / (1.0 + np.exp(-np.asarray(u, float)))

    @staticmethod
    def logit(s, edge: float = 1e-6):
        s = np.clip(np.asarray(s, float), edge, 1 - edge)
        return np.log(s / (1 - s))


def start_points(s0, n: int, seed: int) -> np.ndarray:
    """The gradient methods' ``n`` starts in unit coordinates: the file's base values ``s0``, then ``n - 1``
    points of a Latin hypercube in the unit box (``scipy.stats.qmc``, seeded by the file's ``seed``)."""
    s0 = np.clip(np.asarray(s0, float), 0.0, 1.0)
    if n == 1:
        return s0[None]
    from scipy.stats import qmc

    return np.vstack([s0, qmc.LatinHypercube(d=len(s0), seed=seed).random(n - 1)])


class _Spent(Exception):
    pass


def _multistart(pr: Problem, tr: _Transform, s0, budget: int, starts: int, seed: int, store: TuneStore,
                method: str, controller: str, on_step, to_su, run_one, coarse=None):
    """Multi-start: every start evaluated once (steps ``0 .. n-1``, start ``i`` at step ``i``), then the method
    run from each, the lowest first, until the budget (gradient evaluations, those ``n`` included) is spent.
    A start where a scenario failed is screened only (unless all are).

    Start ``j`` in that order gets ``(budget left) // (starts left)`` evaluations, its first included: one
    that stops early leaves the rest to those after it. Each step's state holds its start, its
    point ``s`` and its gradient in ``s``, so a resumed run finds where it was from the store alone.
    ``to_su(point) -> (s, u)`` places a start in the method's coordinates; ``run_one(s, rows, evaluate,
    smallest)`` runs the method from start point ``s`` (``rows``: the start's steps so far), calling
    ``evaluate(s, u=None) -> (f, g)`` until it raises :class:`_Spent` (or, L-BFGS-B, until its restart box
    is below ``smallest``; None: the method's own finest).

    ``coarse`` (L-BFGS-B with several starts): the starts are first run with ``smallest = coarse``, then again
    from their best points, the lowest best cost first, each with all the budget left, with ``smallest`` None
    (each step's state records its phase, 0 or 1, so a resumed run continues in its phase). A point within
    :data:`NEAR` of one evaluated is served that one's stored value and gradient.
    """
    n = min(starts, budget)
    first = int(store.remember(f"starts.{method}.{controller}", str(n)))
    if first != n:
        raise ParameterError("--starts", starts, f"{first} (this --out's {method} run of {controller} began with "
                             f"{first} starts; another number draws other starts: choose another --out)")
    points = [to_su(x) for x in start_points(s0, n, seed)]
    rows = store.steps(method, controller)
    k = len(rows)
    cache = {np.asarray(r.state["s"]).tobytes(): (r.cost, np.asarray(r.state["g"])) for r in rows}
    count = {i: sum(1 for r in rows if r.state["start"] == i) for i in range(n)}
    allowed = {"start": 0, "n": budget}
    phase = {"now": 0}

    def evaluate(s, u=None):
        nonlocal k
        s = np.clip(np.asarray(s, float), 0.0, 1.0)
        if cache:
            # A point evaluated, or within NEAR of one (unit coordinates), is served the stored value: L-BFGS-B's
            # first call at its start (the screening's evaluation), its line search backing off a failed trial to
            # a step of nearly 0, its restart at the best point (on the benchmark's problem a third of the
            # evaluations were such repeats, docs/tuning.md).
            seen = np.array([np.frombuffer(b) for b in cache])
            d = np.max(np.abs(seen - s), axis=1)
            if d.min() <= NEAR:
                return cache[seen[int(np.argmin(d))].tobytes()]
        i = allowed["start"]
        if k >= budget or count[i] >= allowed["n"]:
            raise _Spent
        started = time.perf_counter()
        f, g_p, n_failed = pr.gradient(tr.p(s))
        g = g_p * tr.dp_ds(s)
        u = tr.logit(s, LBFGS_EDGE) if u is None else np.asarray(u, float)
        store.add(method, controller, Step(k, u.tolist(), f, float(np.linalg.norm(g)), n_failed,
                                           {"start": i, "s": s.tolist(), "g": g.tolist(), "phase": phase["now"]},
                                           time.perf_counter() - started))
        cache[s.tobytes()] = (f, g)
        count[i] += 1
        on_step(k)
        k += 1
        return f, g

    for i in range(k, n):  # the screening: each start's first evaluation
        allowed["start"] = i
        evaluate(*points[i])
    rows = store.steps(method, controller)
    # The lowest first; a start where a scenario failed is not run on (its gradient is only the live
    # scenarios', toward a region that fails), unless every start failed somewhere.
    order = sorted((i for i in range(n) if rows[i].failed == 0), key=lambda i: rows[i].cost) or \
        sorted(range(n), key=lambda i: rows[i].cost)
    later = [order.index(r.state["start"]) for r in rows[n:] if r.state.get("phase", 0) == 0]
    polished = any(r.state.get("phase", 0) == 1 for r in rows[n:])
    phase["now"] = 0
    for j in range(max(later, default=0), len(order) if not polished else 0):
        i = order[j]
        allowed["start"] = i
        allowed["n"] = (budget - n + len(order) - sum(count[order[m]] for m in range(j))) // (len(order) - j)
        if count[i] >= allowed["n"]:
            continue
        try:
            run_one(points[i][0], [r for r in store.steps(method, controller) if r.state["start"] == i], evaluate,
                    coarse)
        except _Spent:
            pass
    if coarse is None:
        return
    # The second phase: the starts again, the lowest best cost first, each with all the budget left, polished
    # down to the method's finest restart box (one that converges leaves the rest to the next).
    phase["now"] = 1
    rows = store.steps(method, controller)
    best = {i: min(r.cost for r in rows if r.state["start"] == i) for i in order}
    second = sorted(order, key=lambda i: best[i])
    later = [second.index(r.state["start"]) for r in rows[n:] if r.state.get("phase", 0) == 1]
    for i in second[max(later, default=0):]:
        allowed["start"] = i
        allowed["n"] = count[i] + budget - k
        try:
            run_one(points[i][0], [r for r in store.steps(method, controller) if r.state["start"] == i], evaluate,
                    None)
        except _Spent:
            pass
        if k >= budget:
            return


def _adam(pr: Problem, tr: _Transform, s0, budget: int, starts: int, seed: int, lr: float, store: TuneStore,
          controller: str, on_step):
    """Adam on ``u = logit(s)`` from each start (:func:`_multistart`); its moments replayed from the stored
    gradients on a resume, so a resumed run continues exactly."""
    b1, b2, eps = 0.9, 0.999, 1e-8

    def run_one(_s, rows, evaluate, _coarse):
        m = v = np.zeros(len(s0))
        u, t = None, 0

        def update(u_k, g_s):
            nonlocal m, v, t
            s = tr.sigmoid(u_k)
            g = g_s * s * (1 - s)
            m = b1 * m + (1 - b1) * g
            v = b2 * v + (1 - b2) * g * g
            t += 1
            return u_k - lr * (m / (1 - b1 ** t)) / (np.sqrt(v / (1 - b2 ** t)) + eps)

        for r in rows:
            u = update(np.asarray(r.u), np.asarray(r.state["g"]))
        while True:
            u = update(u, evaluate(tr.sigmoid(u), u)[1])

    def to_su(x):
        u = tr.logit(x)
        return tr.sigmoid(u), u

    _multistart(pr, tr, s0, budget, starts, seed, store, "adam", controller, on_step, to_su, run_one)


def _lbfgs(pr: Problem, tr: _Transform, s0, budget: int, starts: int, seed: int, store: TuneStore, controller: str,
           on_step):
    """L-BFGS-B on the unit coordinates ``s`` with the box [0, 1] as its bounds, so an optimum on a bound is
    reached exactly (through ``sigmoid(u)`` the gradient vanishes there), from each start (:func:`_multistart`).
    Stored as ``u = logit(s)``, to 1e-15. L-BFGS-B keeps its curvature pairs in memory: a start resumed
    mid-run restarts from its best point."""
    from scipy.optimize import minimize

    def run_one(s, rows, evaluate, smallest):
        smallest = LBFGS_SMALLEST_BOX if smallest is None else smallest
        best = min(rows, key=lambda r: r.cost)
        best = [best.cost, np.asarray(best.state["s"])]

        def fun(x):
            f, g = evaluate(x)
            if f < best[0]:
                best[:] = [f, np.clip(np.asarray(x, float), 0.0, 1.0)]
            return f, g

        radius = 1.0
        while radius >= smallest:
            s = best[1]
            minimize(fun, s, jac=True, method="L-BFGS-B",
                     bounds=list(zip(np.maximum(s - radius, 0.0), np.minimum(s + radius, 1.0), strict=True)),
                     options={"maxfun": budget, "maxiter": budget, "gtol": 1e-12, "ftol": 1e-15})
            radius /= LBFGS_SHRINK

    _multistart(pr, tr, s0, budget, starts, seed, store, "lbfgs", controller, on_step,
                lambda x: (np.clip(x, 0.0, 1.0), None), run_one, LBFGS_COARSE_BOX if starts > 1 else None)


#: When L-BFGS-B stops with evaluations left to its start (a line search that met a failed point, or
#: convergence), it restarts from the start's best point in a box of half-width ``radius`` around it, the
#: radius divided by ``LBFGS_SHRINK`` each time (1, 1/4, 1/16, ...) down to ``LBFGS_SMALLEST_BOX``: the steps
#: shrink toward an optimum that lies against a cliff (a gain past which the loop rings and fails).
LBFGS_SHRINK = 4.0
LBFGS_SMALLEST_BOX = 1e-3
#: With several starts, each is first polished only down to this box (1, then 1/4: one restart), then the
#: starts again, the lowest best cost first, down to ``LBFGS_SMALLEST_BOX``: the budget goes to the basin
#: found best after a coarse look at every start, not to the fine steps of the first one polished.
LBFGS_COARSE_BOX = 1.0 / 4

#: Points within this distance (max over the unit coordinates) of an evaluated one are served its stored
#: objective and gradient instead of being evaluated again (a relative change of the parameters below about
#: 1e-6 in the log transform's decades).
NEAR = 1e-7

#: How close to a bound L-BFGS-B's stored ``u = logit(s)`` keeps ``s`` (it may sit on the bound itself).
LBFGS_EDGE = 1e-15


def _cmaes(pr: Problem, tr: _Transform, s0, budget: int, batch: int, seed: int, store: TuneStore, controller: str,
           on_step):
    from cmaes import CMA

    done = store.steps("cmaes", controller)
    if done:
        opt = done[-1].state
    else:
        opt = CMA(mean=np.clip(np.asarray(s0, float), 0.01, 0.99), sigma=0.2, bounds=np.tile([0.0, 1.0], (len(s0), 1)),
                  seed=seed, population_size=max(batch, 4 + math.floor(3 * math.log(len(s0)))))
    k = len(done) * opt.population_size
    g = len(done)
    while k < budget:
        started = time.perf_counter()
        xs = [opt.ask() for _ in range(opt.population_size)]
        values, _, metrics = pr.values(tr.p(np.array(xs)))
        opt.tell(list(zip(xs, values.tolist(), strict=True)))
        best = int(np.argmin(values))
        # One row per generation: its best trial, and the optimiser after telling it the generation.
        store.add("cmaes", controller, Step(g, tr.logit(xs[best]).tolist(), float(values[best]), None,
                                            int(np.sum(metrics["failed"][best])), opt,
                                            time.perf_counter() - started))
        on_step(g)
        g += 1
        k += opt.population_size


def _optuna(pr: Problem, tr: _Transform, tuning: Tuning, p0, budget: int, batch: int, seed: int, out: Path,
            controller: str, ks: list[int], on_step):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(out / 'optuna.sqlite').resolve()}"
    name = f"{tuning.name}.{controller}"
    study = optuna.create_study(study_name=name, storage=storage, load_if_exists=True, direction="minimize",
                                sampler=optuna.samplers.TPESampler(seed=seed))
    state = optuna.trial.TrialState
    for t in study.get_trials(deepcopy=False, states=(state.RUNNING,)):
        study.tell(t.number, state=state.FAIL)  # a trial whose process was killed before its value was told
    names = [tuning.path_for(controller, tuning.paths[k]) for k in ks]
    if not study.trials:
        study.enqueue_trial(dict(zip(names, (float(x) for x in p0), strict=True)))
    dists = {n: optuna.distributions.FloatDistribution(tuning.specs[k].bounds[0], tuning.specs[k].bounds[1],
                                                        log=tuning.specs[k].transform == "log")
             for n, k in zip(names, ks, strict=True)}
    while True:
        complete = len(study.get_trials(deepcopy=False, states=(state.COMPLETE,)))
        if complete >= budget:
            return study
        trials = [study.ask(dists) for _ in range(min(batch, budget - complete))]
        P = np.array([[t.params[n] for n in names] for t in trials])
        values, _, _ = pr.values(P)
        for t, val in zip(trials, values, strict=True):
            study.tell(t, float(val))
        on_step(complete)


def _history(method: str, store: TuneStore, controller: str, study, tr: _Transform, names) -> list[dict]:
    if method == "optuna":
        import optuna

        rows = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        return [{"step": t.number, "p": [t.params[n] for n in names], "cost": t.value, "grad_norm": None}
                for t in rows]
    return [{"step": r.step, "p": tr.p(tr.sigmoid(r.u)).tolist(), "cost": r.cost, "grad_norm": r.grad_norm,
             "failed": r.failed, "wall_s": r.wall, **({"start": r.state["start"]} if method in ("adam", "lbfgs")
                                                      else {})}
            for r in store.steps(method, controller)]


def run_tuning(tuning: Tuning, out: str | Path, *, method: str | None = None, budget: int | None = None,
               starts: int | None = None, on_step: Callable[[str, int], None] | None = None) -> dict:
    """Tune every controller of ``tuning`` into ``out`` (resuming what its store holds); returns the report.

    Writes ``out/tune.sqlite`` (and ``optuna.sqlite``), ``out/tuned_<controller>.yaml`` (an experiment
    file ``phrikit run`` runs), ``out/report.json`` and ``out/convergence.png``. ``on_step(controller, k)``
    is called after each committed step (it may raise :class:`Interrupted`).
    """
    f = tuning.file
    method = f.method if method is None else method
    budget = f.budget if budget is None else budget
    starts = f.starts if starts is None else starts
    check_gradient(tuning, method)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = TuneStore(out, tuning_hash(tuning))
    report = {"name": tuning.name, "method": method, "budget": budget,
              **({"starts": min(starts, budget)} if method in ("adam", "lbfgs") else {}),
              "objective": f.objective.model_dump(),
              "failure_penalty": f.failure_penalty, "sign_width": f.sign_width, "controllers": {}}
    try:
        for c in tuning.controllers:
            ks = tuning.parameters_of(c)
            names = [tuning.path_for(c, tuning.paths[k]) for k in ks]
            tr = _Transform([tuning.specs[k] for k in ks])
            p0 = np.array([tuning.start(c, n) for n in names])
            pr = problem(tuning, c, tuning.train, ks, p0)
            step_cb = (lambda k, c=c: on_step(c, k)) if on_step is not None else (lambda k: None)
            started = time.perf_counter()
            study = None
            s0 = tr.s(p0)
            if method == "adam":
                _adam(pr, tr, s0, budget, starts, f.seed, f.learning_rate, store, c, step_cb)
            elif method == "lbfgs":
                _lbfgs(pr, tr, s0, budget, starts, f.seed, store, c, step_cb)
            elif method == "cmaes":
                _cmaes(pr, tr, s0, budget, f.batch, f.seed, store, c, step_cb)
            else:
                study = _optuna(pr, tr, tuning, p0, budget, f.batch, f.seed, out, c, ks, step_cb)
            wall = time.perf_counter() - started
            history = _history(method, store, c, study, tr, names)
            best = min(history, key=lambda r: r["cost"]) if history else {"p": p0.tolist()}
            p_best = np.asarray(best["p"])
            report["controllers"][c] = _compare(tuning, c, ks, pr, p0, p_best, names, history, wall, out)
    finally:
        store.close()
    if len(report["controllers"]) > 1:
        report["comparison"] = compare_controllers(report)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=float))
    _figure(report, out / "convergence.png")
    return report


def compare_controllers(report: dict) -> dict:
    """Each tuned controller against the first, on the held-out scenarios (the same for all: paired).

    Per controller: the mean held-out objective difference ``controller - first`` before and after tuning
    and ``E2a_e`` per joint after, each with its paired bootstrap 95 % interval
    (:func:`phrikit.sweeps.report.paired_bootstrap`), and the ratio of the means.
    """
    from phrikit.sweeps.report import paired_bootstrap

    names = list(report["controllers"])
    ref = report["controllers"][names[0]]["held_out"]
    out = {"reference": names[0], "set": "held_out", "controllers": {}}
    for c in names[1:]:
        h = report["controllers"][c]["held_out"]
        row = {}
        for when in ("before", "after"):
            a, b = np.asarray(h[f"costs_{when}"]), np.asarray(ref[f"costs_{when}"])
            est, lo, hi = paired_bootstrap(a, b)
            row[f"objective_{when}"] = {"difference": est, "low": lo, "high": hi, "ratio": float(a.mean() / b.mean())}
        a, b = np.asarray(h["E2a_e_after"]), np.asarray(ref["E2a_e_after"])
        row["E2a_e_after"] = [
            {"joint": j + 1, "ratio": float(a[:, j].mean() / b[:, j].mean()),
             **dict(zip(("difference", "low", "high"), paired_bootstrap(a[:, j], b[:, j]), strict=True))}
            for j in range(a.shape[1])]
        out["controllers"][c] = row
    return out


def _compare(tuning, c, ks, pr, p0, p_best, names, history, wall, out: Path) -> dict:
    """Before/after on the training and held-out scenarios (paired, bootstrap intervals), and the tuned file."""
    import yaml

    from phrikit.sweeps.report import paired_bootstrap
    from phrikit.sweeps.spec import set_path

    held = problem(tuning, c, tuning.held_out, ks, p0, inj=pr.inj)
    sets = {}
    for label, prob in (("train", pr), ("held_out", held)):
        obj, costs, metrics = prob.values(np.stack([p0, p_best]))
        est, lo, hi = paired_bootstrap(costs[1], costs[0])
        sets[label] = {
            "objective_before": float(obj[0]), "objective_after": float(obj[1]),
            "scenario_cost_difference": {"mean": est, "low": lo, "high": hi},
            "failed_before": int(np.sum(metrics["failed"][0])), "failed_after": int(np.sum(metrics["failed"][1])),
            "metrics_before": {k: np.mean(v[0], axis=0).tolist() for k, v in metrics.items() if k != "failed"},
            "metrics_after": {k: np.mean(v[1], axis=0).tolist() for k, v in metrics.items() if k != "failed"},
            # Per scenario (the same scenarios for every controller: pairs for the comparison).
            "costs_before": costs[0].tolist(), "costs_after": costs[1].tolist(),
            "E2a_e_before": metrics["E2a_e"][0].tolist(), "E2a_e_after": metrics["E2a_e"][1].tolist(),
        }
    data = tuning.train.for_controller(c)
    for path, value in zip(names, p_best, strict=True):
        set_path(data, path, float(value))
    data["name"] = f"{tuning.name}_{re.sub(r'[^a-z0-9_]', '_', c.lower())}"
    data["title"] = f"{c} tuned by phrikit tune ({tuning.name})"
    tuned = out / f"tuned_{c}.yaml"
    tuned.write_text(yaml.safe_dump(data, sort_keys=False))
    return {"parameters": names, "start": p0.tolist(), "tuned": p_best.tolist(), "wall_s": wall,
            "tuned_file": str(tuned), "history": history, **sets}


def _figure(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for c, rep in report["controllers"].items():
        h = rep["history"]
        if not h:
            continue
        steps = [r["step"] for r in h]
        cost = np.array([r["cost"] for r in h])
        ax1.plot(steps, cost, ".", alpha=0.4, label=f"{c}: each step")
        ax1.plot(steps, np.minimum.accumulate(cost), "-", label=f"{c}: best so far")
        g = [r["grad_norm"] for r in h]
        if all(x is not None for x in g):
            ax2.semilogy(steps, np.maximum(g, 1e-300), label=c)
    ax1.set_xlabel("step (gradient evaluation, or trial)")
    ax1.set_ylabel("objective (training scenarios)")
    ax1.legend(fontsize=7)
    ax2.set_xlabel("step")
    ax2.set_ylabel("|gradient| (unit coordinates)")
    if ax2.lines:
        ax2.legend(fontsize=7)
    fig.suptitle(f"phrikit tune {report['name']}: {report['method']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
