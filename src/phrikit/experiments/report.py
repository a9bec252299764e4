"""Writers of ``tables.md``, ``results.json`` and ``timings.json`` for ``phrikit reproduce``.

``results.json`` has exactly this shape (floats; rad and N m)::

    {"settings": {"dt": 0.001, "tracking_Tf": 20.0, "hri_Tf": 30.0},
     "tracking": {"SMC": {"joint1": {"E2a_e", "Ema", "E2a_U"}, "joint2": {...}},
                  "RISE": {...}, "ARINNSE": {...}},
     "hri": {"ARINNSE": {"joint1": {...}, "joint2": {...}}},
     "status": {"tracking": {"SMC": {"status", "message", "t_end"}, ...}, "hri": {...}}}

``status`` is ``"completed"``, ``"diverged"`` or ``"singular_reference"``;
a run that stopped early keeps its samples up to ``t_end`` (s) and its
metrics are over those samples only (marked ‡ in ``tables.md``; ``null``
where they are not finite).

``tables.md`` sets the paper's Tables 1-3 beside ours, marks every value
that is still moving with the step size (from a second run at a finer
step), and ends with what differs and why: the first half is computed
from the numbers (which values are within a factor 2 of the paper's, the
rankings, the step-size check), the second half is the fixed physical
account of what the paper leaves open. No parameter was tuned to copy a
number.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from phrikit.experiments.paper import CITATION, DOI, METRICS, TABLES, paper_text, paper_values
from phrikit.experiments.runner import ExperimentRun

__all__ = [
    "StepCheck",
    "applied_torque",
    "limited_time",
    "results_document",
    "run_document",
    "run_markdown",
    "step_checks",
    "tables_markdown",
    "write_json",
]

KEYS = tuple(m[0] for m in METRICS)
SYMBOL = {m[0]: m[1] for m in METRICS}
#: Relative change, when the step is refined, below which a metric counts as converged.
CONVERGED_REL = 1e-3
#: Relative change above which a metric counts as set by the step (chattering-limited), not nearly converged.
CHATTER_REL = 0.1
#: "Within a factor 2" of the paper.
FACTOR = 2.0


def _three(run: ExperimentRun) -> dict[str, dict[str, dict[str, float | None]]]:
    # A run that diverged can carry inf or NaN in its last samples: JSON has no such numbers, so null.
    return {
        name: {joint: {k: float(m[k]) if math.isfinite(m[k]) else None for k in KEYS} for joint, m in joints.items()}
        for name, joints in run.metrics().items()
    }


def _status(run: ExperimentRun) -> dict[str, dict[str, Any]]:
    """Controller -> how its run ended: ``{"status", "message", "t_end"}`` (``t_end``: last sample, s)."""
    return {
        name: {"status": r.status, "message": r.message or r.status, "t_end": float(r.t[-1])}
        for name, r in run.results.items()
    }


def results_document(runs: Mapping[str, ExperimentRun]) -> dict[str, Any]:
    """The ``results.json`` of ``phrikit reproduce`` (shape in the module docstring)."""
    tracking, hri = runs["tracking"], runs["hri"]
    return {
        "settings": {"dt": float(tracking.dt), "tracking_Tf": float(tracking.t_final), "hri_Tf": float(hri.t_final)},
        "tracking": _three(tracking),
        "hri": _three(hri),
        "status": {"tracking": _status(tracking), "hri": _status(hri)},
    }


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def applied_torque(run: ExperimentRun) -> dict[str, dict[str, float]]:
    """Controller -> joint -> ``E2a[tau]``, N m: the RMS of the torque the arm received.

    ``tau`` is ``U + tau_f`` in continuous time and, on a digital loop, the command after the
    actuator's limits, the delays and lost packets: beside ``E2a[U]`` it says how much of the law's
    output reached the arm.
    """
    from phrikit.analysis.metrics import e2a

    return {name: {f"joint{j + 1}": float(v) for j, v in enumerate(e2a(r.t, r.tau))} for name, r in run.results.items()}


def limited_time(run: ExperimentRun) -> dict[str, float] | None:
    """Controller -> time its command was limited by the actuator, s, on a digital loop; None in continuous time.

    The count of ``phrikit digital-study`` (:func:`~phrikit.experiments.digital_study.saturation_time`).
    """
    from phrikit.experiments.digital_study import saturation_time

    impl = run.config.implementation
    if impl is None or impl.mode != "digital":
        return None
    return {name: saturation_time(r, float(impl.period)) for name, r in run.results.items()}


def run_document(run: ExperimentRun) -> dict[str, Any]:
    """The ``results.json`` of ``phrikit run FILE``: settings, the metrics per controller and joint
    (the three of the paper and ``E2a_tau``, the RMS of the torque the arm received, N m), how each run
    ended (``"status"``: controller -> ``{"status", "message", "t_end"}``) and, on a digital loop,
    ``"limited_s"``: controller -> time the actuator limited its command, s."""
    metrics, tau = _three(run), applied_torque(run)
    for name, joints in metrics.items():
        for joint, m in joints.items():
            m["E2a_tau"] = _finite(tau[name][joint])
    document = {
        "settings": {"experiment": run.config.name, "dt": float(run.dt), "t_final": float(run.t_final),
                     "save_every": int(run.config.simulation.save_every)},
        run.config.name: metrics,
        "status": _status(run),
    }
    limited = limited_time(run)
    if limited is not None:
        document["limited_s"] = limited
    return document


def write_json(document: Mapping[str, Any], path: str | Path) -> Path:
    """Write ``document`` as indented JSON (non-finite numbers are refused, as JSON has none)."""
    path = Path(path)
    path.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


# --- step-size check -----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class StepCheck:
    """One metric at the run's step and at the check step."""

    section: str
    controller: str
    joint: str
    metric: str
    value: float
    check_value: float
    dt: float
    check_dt: float

    @property
    def rel_change(self) -> float:
        scale = max(abs(self.value), abs(self.check_value), 1e-300)
        return abs(self.check_value - self.value) / scale

    @property
    def converged(self) -> bool:
        return self.rel_change < CONVERGED_REL

    @property
    def ratio(self) -> float:
        """``value / check_value``: about ``dt / check_dt`` for an error proportional to the step."""
        return self.value / self.check_value if self.check_value != 0 else math.inf

    @property
    def order(self) -> float:
        """Observed order ``p`` of ``value ~ dt^p``: ``log(ratio) / log(dt / check_dt)`` (1: first order)."""
        if not (self.ratio > 0 and math.isfinite(self.ratio)) or self.dt == self.check_dt:
            return math.inf if self.ratio == math.inf else math.nan
        return math.log(self.ratio) / math.log(self.dt / self.check_dt)


def step_checks(runs: Mapping[str, ExperimentRun], checks: Mapping[str, ExperimentRun]) -> list[StepCheck]:
    """Every metric of ``runs`` beside the same metric of ``checks`` (same experiments, another dt)."""
    out = []
    for section, run in runs.items():
        if section not in checks:
            continue
        fine = checks[section].metrics()
        for name, joints in run.metrics().items():
            for joint, m in joints.items():
                for k in KEYS:
                    out.append(StepCheck(section, name, joint, k, float(m[k]), float(fine[name][joint][k]),
                                         run.dt, checks[section].dt))
    return out


# --- tables.md -----------------------------------------------------------------------


def _num(x: float) -> str:
    """Ours to 4 significant digits, in the paper's style (``2.9e-3`` below 0.01)."""
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    if abs(x) >= 1e-2:
        return f"{x:.4g}"
    return np.format_float_scientific(x, precision=3, exp_digits=1)


def _ratio(x: float) -> str:
    """Ours / paper: 3 significant digits near 1, fewer far from it."""
    if not math.isfinite(x):
        return str(x)
    if 0.1 <= x < 10:
        return f"{x:.3g}x"
    return f"{x:.2g}x" if x < 0.1 else f"{x:.0f}x"


@dataclasses.dataclass(frozen=True)
class _Row:
    table: int
    label: str
    section: str
    controller: str
    joint: str
    metric: str
    paper: float
    ours: float

    @property
    def ratio(self) -> float:
        return self.ours / self.paper if self.paper else math.inf

    @property
    def within(self) -> bool:
        return 1 / FACTOR <= self.ratio <= FACTOR

    @property
    def name(self) -> str:
        joint = self.joint.replace("joint", "joint ")
        return f"{self.controller} {joint}" if self.section == "tracking" else f"HRI {joint}"


def _rows(runs: Mapping[str, ExperimentRun]) -> list[_Row]:
    paper = paper_values()
    ours = {section: run.metrics() for section, run in runs.items()}
    rows = []
    for table in TABLES:
        for label, controller, joint in table.rows:
            for k in KEYS:
                rows.append(_Row(table.number, label, table.section, controller, joint, k,
                                 paper[table.section][controller][joint][k],
                                 float(ours[table.section][controller][joint][k])))
    return rows


def tables_markdown(
    runs: Mapping[str, ExperimentRun],
    checks: Mapping[str, ExperimentRun] | None = None,
    *,
    version: str = "",
    shortened: bool = False,
) -> str:
    """The text of ``tables.md``: Tables 1-3 (paper beside ours), the step check, what differs and why.

    ``shortened`` (runs cut with ``--t-final-scale``) puts a warning on top:
    such tables do not compare like with like.
    """
    rows = _rows(runs)
    step = step_checks(runs, checks) if checks else []
    moving = {(c.section, c.controller, c.joint, c.metric) for c in step if not c.converged}
    tr, hri = runs["tracking"], runs["hri"]
    lines = [
        "# Chen et al. (2025), Section 4: the paper's tables beside phrikit's",
        "",
        f"Paper: {CITATION}, {DOI}.",
        "",
        f"Generated by `phrikit reproduce`{f' (phrikit {version})' if version else ''}: fixed-step RK4 over plant "
        f"and controller states, dt = {tr.dt:g} s; tracking test Tf = {tr.t_final:g} s, interaction test "
        f"Tf = {hri.t_final:g} s; experiment files `{tr.config.name}.yaml` and `{hri.config.name}.yaml`. "
        "Metrics per joint (docs/model.md section 6): E2a[e] = RMS of e = q - q_r over [0, Tf] (rad), "
        f"Ema = max |e| over the last {tr.config.simulation.metrics_window:g} s (rad), "
        "E2a[U] = RMS of the control output U (N m). "
        "Each of our cells gives our value and, in brackets, ours / paper.",
        "",
    ]
    if shortened:
        lines += [
            "**Warning: these runs were shortened (`--t-final-scale`); the paper's runs are 20 s and 30 s, "
            "so the comparison below is not like with like.**",
            "",
        ]
    cut = {(section, name): r for section, run in runs.items() for name, r in run.failed.items()}
    lines += _cut_notes(cut)
    if step:
        cdt = step[0].check_dt
        lines += [
            f"A dagger (†) marks a value of ours that changes by more than {CONVERGED_REL:.1%} when the step is "
            f"refined from dt = {tr.dt:g} s to {cdt:g} s, so it is not converged to about 3 significant digits; "
            "the step-size check below says which of these are step-limited (set by how finely the step "
            "resolves the switching of a sign function, not by the continuous-time closed loop).",
            "",
        ]
    for table in TABLES:
        lines += [f"## Table {table.number}: {table.caption}", ""]
        head = "| " + ("Method" if table.section == "tracking" else "Arm joint") + " |"
        sep = "|---|"
        for _, sym, unit in METRICS:
            head += f" {sym} paper ({unit}) | {sym} ours ({unit}) |"
            sep += "---:|---:|"
        lines += [head, sep]
        for label, controller, joint in table.rows:
            cells = [label]
            for k in KEYS:
                r = next(x for x in rows if (x.table, x.label, x.metric) == (table.number, label, k))
                dagger = " †" if (r.section, controller, joint, k) in moving else ""
                dagger += " ‡" if (r.section, controller) in cut else ""
                printed = paper_text()[table.section][controller][joint][k]
                cells += [printed, f"{_num(r.ours)}{dagger} ({_ratio(r.ratio)})"]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if step:
        lines += _step_section(step, runs)
    lines += _differences(rows, step, runs)
    return "\n".join(lines) + "\n"


#: Observed orders p (Ema ~ dt^p) and how they are worded; the bounds sit halfway between integers.
_ORDERS = (
    (-math.inf, 0.0, "larger at the finer step (not converging at these steps)"),
    (0.0, 0.5, "nearly independent of dt"),
    (0.5, 1.5, "about proportional to dt (first order)"),
    (1.5, math.inf, "shrinking faster than dt (order 2 or more)"),
)


def _by_order(checks: list[StepCheck]) -> list[tuple[str, list[StepCheck]]]:
    """``checks`` grouped by their observed order, in the order of :data:`_ORDERS`."""
    groups = [(text, [c for c in checks if lo < c.order <= hi or (lo == -math.inf and c.order <= hi)])
              for lo, hi, text in _ORDERS]
    return [(text, group) for text, group in groups if group]


def _cut_notes(cut: Mapping[tuple[str, str], Any]) -> list[str]:
    """A warning per run that stopped early: its values (marked ‡) cover only the samples it has."""
    if not cut:
        return []
    lines = []
    for (section, name), r in cut.items():
        lines.append(
            f"**‡ {section} {name} stopped early ({r.status}) at t = {float(r.t[-1]):g} s: {r.message}. Its "
            f"values are computed over [0, {float(r.t[-1]):g} s] only (Ema over the last window of that).**"
        )
        lines.append("")
    return lines


def _step_section(step: list[StepCheck], runs: Mapping[str, ExperimentRun]) -> list[str]:
    dt, cdt = step[0].dt, step[0].check_dt
    lines = [
        "## Step-size check",
        "",
        f"Every run repeated at dt = {cdt:g} s, with the metrics taken on the same {dt:g} s sample grid, "
        "so only the integration step differs. Each cell: relative change of the metric; for Ema also "
        f"the ratio Ema(dt = {dt:g}) / Ema(dt = {cdt:g}): a ratio near {dt / cdt:g} means Ema is proportional "
        f"to dt (first order), near {(dt / cdt) ** 2:g} proportional to dt^2, near 1 independent of dt, and "
        f"below 1 that Ema grew when dt was refined. Changes below {CONVERGED_REL:.1%} count as converged.",
        "",
        "| Test | Controller | Joint | E2a[e] change | Ema change (ratio) | E2a[U] change |",
        "|---|---|---|---:|---:|---:|",
    ]
    keyed = {(c.section, c.controller, c.joint, c.metric): c for c in step}
    seen = []
    for c in step:
        key = (c.section, c.controller, c.joint)
        if key in seen:
            continue
        seen.append(key)
        cells = [c.section, c.controller, c.joint.replace("joint", "")]
        for k in KEYS:
            x = keyed[(*key, k)]
            text = f"{x.rel_change:.1e}" + ("" if x.converged else " †")
            if k == "Ema":
                text += f" ({x.ratio:.2g})"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    e2a_moving = [c for c in step if c.metric != "Ema" and not c.converged]
    ema_moving = [c for c in step if c.metric == "Ema" and c.rel_change > CHATTER_REL]
    ema_near = [c for c in step if c.metric == "Ema" and not c.converged and c.rel_change <= CHATTER_REL]
    ema_still = [c for c in step if c.metric == "Ema" and c.converged]
    lines.append("")
    if e2a_moving:
        names = ", ".join(f"{c.section} {c.controller} {c.joint} {SYMBOL[c.metric]}" for c in e2a_moving)
        lines.append(
            f"E2a values agree to about 3 significant digits between the two steps except {names}: "
            "these come from chattering of a discontinuous control term, whose amplitude is set by the step."
        )
    else:
        lines.append("Every E2a value agrees to about 3 significant digits between the two steps.")
    if ema_moving:
        lines.append(
            f"Step-limited Ema values (they move by more than {CHATTER_REL:.0%} when dt is refined; ratio and "
            "the observed order p = log(ratio) / log(dt ratio) in brackets), by how they move: "
            + "; ".join(
                f"{kind}: " + ", ".join(
                    f"{c.section} {c.controller} {c.joint} ({c.ratio:.2g}, p = {c.order:.2g})" for c in group
                )
                for kind, group in _by_order(ema_moving)
            )
            + ". Their size says how finely the run resolves the sign switching, not how accurate the controller "
            "is."
        )
    if ema_near:
        names = ", ".join(f"{c.section} {c.controller} {c.joint} ({c.rel_change:.1%})" for c in ema_near)
        lines.append(
            f"Nearly converged Ema values (they move by {CONVERGED_REL:.1%} to {CHATTER_REL:.0%}; change in "
            f"brackets): {names}."
        )
    if ema_still:
        names = ", ".join(f"{c.section} {c.controller} {c.joint}" for c in ema_still)
        lines.append(f"Converged Ema values (a property of the closed loop): {names}.")
    lines.append("")
    return lines


def _differences(rows: list[_Row], step: list[StepCheck], runs: Mapping[str, ExperimentRun]) -> list[str]:
    lines = ["## What differs and why", "", "**From the numbers above.**", ""]
    within = [r for r in rows if r.within]
    lines.append(
        f"- {len(within)} of our {len(rows)} values are within a factor {FACTOR:g} of the paper's."
    )
    for k in KEYS:
        group = [r for r in rows if r.metric == k]
        inside = [r for r in group if r.within]
        lo, hi = min(group, key=lambda r: r.ratio), max(group, key=lambda r: r.ratio)
        text = (
            f"- {SYMBOL[k]}: {len(inside)} of {len(group)} within a factor {FACTOR:g}; ours / paper ranges from "
            f"{_ratio(lo.ratio)} ({lo.name}) to {_ratio(hi.ratio)} ({hi.name})"
        )
        outside = [r for r in group if not r.within]
        if outside and len(outside) < len(group):
            text += "; outside: " + ", ".join(f"{r.name} ({_ratio(r.ratio)})" for r in outside)
        if k == "E2a_U":
            close = [r for r in group if abs(r.ratio - 1) <= 0.1]
            far = [r for r in group if abs(r.ratio - 1) > 0.1]
            text += f"; {len(close)} of {len(group)} within 10%"
            if far:
                text += " (not: " + ", ".join(f"{r.name} {_ratio(r.ratio)}" for r in far) + ")"
        lines.append(text + ".")
    lines += _rankings(rows)
    ours = {(r.controller, r.joint, r.metric): r for r in rows if r.section == "tracking"}
    if ("ARINNSE", "joint1", "E2a_e") in ours and ("RISE", "joint1", "E2a_e") in ours:
        a, b = ours[("ARINNSE", "joint1", "E2a_e")], ours[("RISE", "joint1", "E2a_e")]
        lines.append(
            f"- The network's gain over plain RISE on joint 1: the paper's ARINNSE lowers E2a[e] by "
            f"{1 - a.paper / b.paper:.1%} relative to RISE; ours by {1 - a.ours / b.ours:.1%}."
        )
    moving = [c for c in step if not c.converged]
    if step:
        lines.append(
            f"- {len(moving)} of our {len(step)} values move by more than {CONVERGED_REL:.1%} when dt is refined "
            "(marked †); comparing those with the paper compares step sizes as much as controllers."
        )
    hri = runs["hri"]
    window = hri.config.interaction.human_force
    lines += [
        "",
        "**Why.** What the paper does not state, and what we chose instead (docs/model.md section 8); "
        "no parameter was tuned to move a number toward the paper's.",
        "",
        "- Initial velocity: the paper gives q(0) but not qdot(0). We start at rest, qdot(0) = 0, while "
        "q_d = [sin t, cos t] starts at qdot_d(0) = [1, 0] rad/s, so every tracking run opens with a 1 rad/s "
        "velocity error on joint 1; E2a[e] over the run is dominated by that transient and its size depends "
        "directly on this unstated choice (and on the unstated run length Tf that it is averaged over). "
        "Joint 2 starts exactly on its reference (q2(0) = q_d2(0) = 1 rad, qdot_d2(0) = 0) and is disturbed "
        "only through the coupling; the paper's joint-2 E2a[e] for RISE and ARINNSE (0.0352 and 0.0204 rad, "
        "70-90 times its own Ema) implies a large early joint-2 transient that the stated initial conditions "
        "do not produce, which points to a different, unstated start.",
        "- RBF network: the paper gives no node count, centres, width or input scaling. Ours is a 9-node "
        "grid on the diagonal of the scaled input cube (sigma = 3, U scaled by 20 N m, W(0) = 0). What the "
        "network adds over RISE therefore differs from the paper's, and so do ARINNSE's E2a[e] and Ema.",
        "- SMC law: the paper names only lambda = diag(5, 5) and beta = 1.5. We reconstructed a model-based "
        "law with the exact arm model (a model-free law with 1.5 N m cannot hold gravity, b1 g = 34 N m). "
        "With an exact model, once the initial transient is over the error is governed by the pure sign "
        "switching, hence the tiny, step-limited SMC steady-state errors (Ema); the paper's SMC must differ in "
        "form or model. The switching term (±1.5 N m) also adds to the effort, visible on joint 2 whose smooth "
        "torque is only about 1.6 N m RMS.",
        "- Step size and integrator: the paper says only 'a sufficiently small fixed step'. We use RK4 at "
        f"dt = {runs['tracking'].dt:g} s; values limited by sign switching move with dt (†; the step-size check "
        "says how), so step-limited Ema values cannot be compared across implementations at all.",
        "- Link lengths (Section 4.2 only): not given; l1 = 0.26 m, l2 = 0.286 m are the pair that puts the "
        "arm at q(0) = [0.5, 0.9] on the path start x_d(0). They set the Jacobian and so the joint "
        "references and torques of Table 3.",
    ]
    arinnse = hri.results.get("ARINNSE")
    hri_ema = [c for c in step if c.section == "hri" and c.metric == "Ema"]
    converged_note = " (it does not move with dt)" if hri_ema and all(c.converged for c in hri_ema) else ""
    disturbance = hri.config.interaction.disturbance
    if arinnse is not None and disturbance is not None:
        beta_end = float(arinnse.beta[-1])
        # beta multiplies sign(gamma) in dU/dt, so it is a torque rate and is set beside the rate of d(t).
        amp = np.abs(np.asarray(getattr(disturbance, "amplitude", [np.nan]), dtype=float))
        omega = np.abs(np.asarray(getattr(disturbance, "omega", [np.nan]), dtype=float))
        d_rate = float(np.max(amp * omega))
        lines.append(
            f"- Interaction test accuracy: our adaptive gain grows only through the dead-zoned integral of "
            f"||gamma||_1 and reaches beta(Tf) = {beta_end:.3g} N m/s at Tf. beta multiplies sign(gamma) in "
            "dU/dt (docs/model.md section 4), so it is a torque rate, in N m/s (ARINNSE builds it from "
            "||gamma||_1, in rad/s, with the paper's implied gain of 1 N m/rad), and the like-for-like comparison "
            f"is with the rate of the disturbance, |dd/dt| up to {d_rate:g} N m/s (amplitude {float(np.max(amp)):g} "
            f"N m times {float(np.max(omega)):g} rad/s). "
            + (f"beta stays below that, so the sign term never dominates d(t): our Ema is the converged steady "
               f"response to d(t){converged_note}, not a switching floor. " if beta_end < d_rate else
               "beta exceeds it, so the sign term can dominate d(t) and Ema may be set by its switching. ")
            + "The paper's Ema "
            "of 1.84e-6 rad on joint 1, with an E2a[e] 6500 times larger, again suggests a large initial transient "
            "followed by near-exact tracking, which our matched start (Psi(q(0)) = x_d(0)) does not have."
        )
    if window is not None:
        amp = getattr(window, "amplitude", None)
        lines.append(
            f"- Human force (Section 4.2): the paper gives only the 10-15 s window. Ours is a "
            f"{window.type.replace('_', ' ')} of amplitude {amp} N; with Gd = 1 N/m a larger push would move "
            "x_r out of the workspace. The joint disturbance d(t) = 10 sin t [1, 1] N m is the paper's."
        )
    lines += [
        "- What agrees, and why it should: E2a[U] is set by the gravity and inertia torques needed to move "
        "the arm along the fully specified trajectory, independent of the unstated choices above; its "
        "agreement checks that the plant, the trajectories and the metric definitions match the paper's.",
        "",
    ]
    return lines


def _rankings(rows: list[_Row]) -> list[str]:
    lines = []
    for table in (t for t in TABLES if t.section == "tracking"):
        group = [r for r in rows if r.table == table.number and r.metric == "E2a_e"]
        paper = " < ".join(r.controller for r in sorted(group, key=lambda r: r.paper))
        ours = " < ".join(r.controller for r in sorted(group, key=lambda r: r.ours))
        verdict = "the same order" if paper == ours else "a different order"
        lines.append(f"- Table {table.number}, E2a[e]: the paper ranks {paper}; ours ranks {ours} ({verdict}).")
    return lines


def run_markdown(run: ExperimentRun, check: ExperimentRun | None = None) -> str:
    """The ``tables.md`` of ``phrikit run FILE``: our metrics per controller and joint (and the step check)."""
    step = step_checks({"run": run}, {"run": check}) if check is not None else []
    moving = {(c.controller, c.joint, c.metric) for c in step if not c.converged}
    sim = run.config.simulation
    tau, limited = applied_torque(run), limited_time(run)
    unit = "periods" if limited is not None else "steps"
    recorded = "" if sim.save_every == 1 else f", recorded (and the metrics taken) every {sim.save_every} {unit}"
    lines = [
        f"# {run.config.title}",
        "",
        f"Experiment `{run.config.name}`: fixed-step RK4, dt = {run.dt:g} s, Tf = {run.t_final:g} s{recorded}. "
        f"E2a[e], E2a[U] and E2a[tau]: RMS over [0, Tf]; Ema: max |e| over the last {sim.metrics_window:g} s. "
        "U is the law's output, tau the torque the arm received (U + tau_f"
        + (", after the actuator's limits, the delays and lost packets" if limited is not None else "")
        + ")" + ("; limited: time the actuator limited the command." if limited is not None else "."),
        "",
    ]
    impl = run.config.implementation
    if impl is not None and impl.mode == "digital":
        on = [k for k in ("encoder", "velocity", "force_sensor", "force_filter", "jitter", "packet_loss", "actuator",
                          "anti_windup") if getattr(impl, k) is not None]
        delays = [f"{k.replace('_', ' ')} {getattr(impl, k)} periods" for k in ("sensing_delay", "actuation_delay")
                  if getattr(impl, k)]
        lines += [
            f"Digital loop: period {impl.period:g} s ({impl.discretization}), dt is the plant's RK4 sub-step; "
            f"effects: {', '.join(on + delays) or 'none (ideal sampling)'}; seed {impl.seed}.",
            "",
        ]
    if step:
        lines += [f"† changes by more than {CONVERGED_REL:.1%} at dt = {check.dt:g} s (step-limited).", ""]
    lines += _cut_notes({(run.config.name, name): r for name, r in run.failed.items()})
    extra = ["E2a[tau] (N m)", *(["limited (s)"] if limited is not None else [])]
    head = "| Controller | Joint | Status |" + "".join(f" {sym} ({unit}) |" for _, sym, unit in METRICS)
    head += "".join(f" {x} |" for x in extra)
    lines += [head, "|---|---|---|" + "---:|" * (len(METRICS) + len(extra))]
    for name, joints in run.metrics().items():
        result = run.results[name]
        status = "completed" if result.status == "completed" else f"{result.status} at t = {float(result.t[-1]):g} s ‡"
        for joint, m in joints.items():
            cells = [name, joint.replace("joint", ""), status]
            cells += [_num(float(m[k])) + (" †" if (name, joint, k) in moving else "") for k in KEYS]
            cells.append(_num(tau[name][joint]))
            if limited is not None:
                cells.append(f"{limited[name]:.3g}")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines + _iso_lines(run) + _constraint_lines(run)) + "\n"


def _constraint_lines(run: ExperimentRun) -> list[str]:
    """Time on each safety-layer constraint of each run (none without ``reference.safety``)."""
    from phrikit.safety import constraint_time

    times = {name: constraint_time(r) for name, r in run.results.items()}
    groups = sorted({g for t in times.values() for g in t})
    if not groups:
        return []
    lines = [
        "",
        "Safety layer (reference.safety, docs/model.md section 12): time with a row of each constraint active, s.",
        "",
        "| Controller | " + " | ".join(groups) + " |",
        "|---|" + "---:|" * len(groups),
    ]
    for name, t in times.items():
        lines.append(f"| {name} | " + " | ".join(f"{t.get(g, 0.0):.3g}" for g in groups) + " |")
    return lines


def _iso_lines(run: ExperimentRun) -> list[str]:
    """The worst ISO/TS 15066 margin of each run (transient contact, no payload; ``phrikit audit`` for more)."""
    from phrikit.errors import ParameterError
    from phrikit.experiments.runner import build_robot
    from phrikit.safety import audit

    robot = build_robot(run.config.robot)
    lines = [
        "",
        "ISO/TS 15066 power-and-force limits, transient contact, no payload: the worst margin 1 - v / v_max "
        "(v = |J qdot|) over the body regions that allow transient contact. Skull/forehead and face allow no "
        "transient contact at all, so any moving arm is flagged for them; they are not repeated here. "
        "`phrikit audit` gives every region and a figure.",
        "",
        "| Controller | Worst ISO margin | t (s) | Region |",
        "|---|---:|---:|---|",
    ]
    for name, result in run.results.items():
        try:
            found = audit(result, robot, label=name)
        except ParameterError:  # a run cut before its first sample has nothing to audit
            lines.append(f"| {name} | n/a | | |")
            continue
        lines.append(f"| {name} | {found.worst_margin:.3f} | {found.worst_time:g} | {found.worst_region} |")
    return lines
