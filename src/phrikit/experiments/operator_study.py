"""The coupled-stability boundary of the admittance loop with a simulated operator (docs/model.md section 11).

:func:`stability_map` runs one batch over a grid of (virtual mass ``Md``,
human arm stiffness ``K_h``): the paper's HRI task (``paper_hri``: the
two-link arm, its minimum-jerk path, the joint disturbance, ARINNSE with the
paper's gains, ``Cd`` and ``Gd`` of the paper), the scripted push replaced by
an :class:`~phrikit.interaction.ImpedanceOperator` of stiffness ``K_h``
whose intent leaves ``x_d`` by ``offset`` along x for ``push`` seconds
(a half-sine, so the intent is smooth), then returns to it.

Criterion (stated once, here): after the push the intent is ``x_d`` again,
so a stable loop lets ``F_h`` decay to what the disturbance-driven tracking
error leaves (a few hundredths of a newton). A run is **unstable** when

- it stops early: the state diverged, or the reference left the reachable
  workspace (the arm is thrown out by a growing oscillation), or
- ``F_h`` grows over the final half of the window: the peak ``|F_h|`` over
  the last quarter exceeds ``growth`` (default 1.25) times the peak over the
  quarter before it, and is above ``floor`` (default 0.05 N, the level the
  disturbance alone leaves), so a run that has settled to its noise is not
  called unstable for a ratio of two tiny numbers.

The figure colours ``log10`` of the peak ``|F_h|`` over the last quarter
(failed runs at the top of the scale), draws the boundary of the unstable
set and marks the paper's setting.

What the model shows (continuous loop, dt = 1e-3 s, reported in README and
docs/model.md section 11): with the paper's ``Md = 10 kg`` the loop is stable
for a relaxed or moderately stiff arm (100 to about 6,000 N/m) and goes
unstable above about 10 kN/m; at ``Md`` of 1-2 kg the boundary drops to
about 3-6 kN/m, the stiffness of a co-contracted arm. Near ``Md = 0.2 kg``
(a virtual mass lighter than the 1.5 kg hand) a slow growing oscillation
appears even with a relaxed arm, which the linearization at rest does not
predict: ARINNSE's adaptive robust gain drifts on the limit cycle its sign
term sustains, which :mod:`phrikit.stability.relay` predicts (the
``--analytic`` report's second agreement; docs/passivity.md). The inner
loop's tracking lag alone destabilises the loop: no sampling or sensing
delay is needed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.errors import ParameterError

__all__ = [
    "AGREEMENT_BAND", "LAYERS", "PAPER_MD", "TYPICAL_STIFFNESS", "GainStudy", "LayerStudy", "StabilityMap",
    "analytic_margin", "digital_loop", "gain_study", "layer_shapers", "layer_study", "plot_gain_study",
    "plot_layer_study", "plot_operator_run", "plot_stability_map", "stability_map", "write_gain_study",
    "write_layer_study", "write_stability_map",
]

#: The paper's virtual mass, kg (docs/model.md section 8).
PAPER_MD = 10.0
#: A typical relaxed-to-moderate human arm endpoint stiffness, N/m (docs/model.md section 11).
TYPICAL_STIFFNESS = 300.0

DEFAULT_MD = tuple(float(x) for x in np.geomspace(0.1, 20.0, 8))
DEFAULT_STIFFNESS = tuple(float(x) for x in np.geomspace(100.0, 3.0e4, 8))
#: The band on the unstable side of the analytic boundary left out of the agreement, 1/s: a cell whose
#: fastest-growing mode grows slower than this (``0 < max Re lambda <= AGREEMENT_BAND``) changes ``|F_h|``
#: by less than e^1.5 over the 1.5 s between the criterion's two quarters, so the criterion cannot call it.
#: Stable cells all show ``max Re lambda`` of about -3e-7 1/s (the network's marginal adaptation modes,
#: which no run can show), so the band is one-sided.
AGREEMENT_BAND = 1.0


@dataclasses.dataclass(frozen=True)
class StabilityMap:
    """The result of :func:`stability_map`, arrays of shape ``(len(Md), len(stiffness))``.

    Attributes
    ----------
    Md, stiffness : np.ndarray
        The grid's virtual masses (kg) and operator stiffnesses (N/m).
    status : np.ndarray of str
        Each run's status (``completed``, ``diverged``, ``singular_reference``).
    peak_late, peak_before : np.ndarray
        Peak ``|F_h|`` (N) over the window's last quarter and the quarter before (NaN for a failed run).
    growth : np.ndarray
        ``log10(peak_late / peak_before)``; ``+inf`` for a failed run.
    unstable : np.ndarray of bool
        The criterion of the module docstring.
    settings : dict
        ``t_final``, ``dt``, ``offset``, ``push``, ``growth``, ``floor``.
    analytic : np.ndarray or None
        The analytic oracle's ``max Re(lambda)`` per cell, 1/s (> 0 unstable; :func:`analytic_margin`),
        None where it was not computed.
    effort : np.ndarray or None
        The human's effort ``int |F_h| dt`` over the run, N s (NaN for a failed run).
    intent_rms : np.ndarray or None
        The intent tracking: RMS over the run of ``|x - x_i|``, the arm's distance from the operator's
        intent, m (NaN for a failed run).
    relay_gain : np.ndarray or None
        The oracle's critical gain ``n*`` of the controller's sign channel (N m/s per rad/s;
        :mod:`phrikit.stability.relay`), None where not computed.
    beta_push : np.ndarray or None
        The adaptive robust gain ``beta`` where the push leaves it (at its end), N m/s.
    """

    Md: np.ndarray
    stiffness: np.ndarray
    status: np.ndarray
    peak_late: np.ndarray
    peak_before: np.ndarray
    growth: np.ndarray
    unstable: np.ndarray
    settings: dict
    analytic: np.ndarray | None = None
    effort: np.ndarray | None = None
    intent_rms: np.ndarray | None = None
    relay_gain: np.ndarray | None = None
    beta_push: np.ndarray | None = None

    @property
    def drift(self) -> np.ndarray | None:
        """Where the sign term's limit cycle at the gain the push left exceeds the adaptive gain's dead zone,
        ``4 beta / (pi n*) > epsilon`` (:func:`phrikit.stability.relay.drifts`): ``beta`` then drifts up
        and the oscillation with it. None without :attr:`relay_gain`."""
        if self.relay_gain is None or self.beta_push is None:
            return None
        from phrikit.stability.relay import drifts

        eps = self.settings.get("epsilon", 0.0)
        return np.vectorize(lambda b, n: drifts(b, n, eps), otypes=[bool])(self.beta_push, self.relay_gain)

    def predicted(self, relay: bool = True) -> np.ndarray | None:
        """The oracle's class per cell: unstable where ``analytic > 0``, or (``relay``, where computed) where
        the robust gain drifts (:attr:`drift`). None without :attr:`analytic`."""
        if self.analytic is None:
            return None
        drift = self.drift if relay else None
        return (self.analytic > 0) | (False if drift is None else drift)

    def agreement(self, band: float = AGREEMENT_BAND, relay: bool = False) -> tuple[float, int]:
        """``(fraction, cells)``: how many cells outside the band agree with the oracle, and how many there are.

        The band is ``0 < analytic <= band`` (1/s, :data:`AGREEMENT_BAND`); the analytic class is
        :meth:`predicted` (``relay`` False: the linearization at rest alone). NaN and 0 cells without
        :attr:`analytic`.
        """
        if self.analytic is None:
            return float("nan"), 0
        outside = ~((self.analytic > 0) & (self.analytic <= band))
        n = int(np.sum(outside))
        if n == 0:
            return float("nan"), 0
        return float(np.mean(self.predicted(relay)[outside] == self.unstable[outside])), n

    def is_unstable(self, Md: float, stiffness: float) -> bool:
        """The classification of the grid point nearest (in log scale) to ``(Md, stiffness)``."""
        i = int(np.argmin(np.abs(np.log(self.Md) - np.log(Md))))
        j = int(np.argmin(np.abs(np.log(self.stiffness) - np.log(stiffness))))
        return bool(self.unstable[i, j])

    def table_markdown(self) -> str:
        """The classification as a Markdown table (rows ``Md``, columns ``K_h``; U unstable, s stable)."""
        head = "| Md (kg) \\ K_h (N/m) | " + " | ".join(f"{k:.3g}" for k in self.stiffness) + " |"
        rule = "|" + "---|" * (len(self.stiffness) + 1)
        rows = [
            f"| {m:.3g} | " + " | ".join("U" if u else "s" for u in row) + " |"
            for m, row in zip(self.Md, self.unstable, strict=True)
        ]
        return "\n".join([head, rule, *rows])


#: The passivity layers a map can run with (:func:`layer_shapers`).
LAYERS = ("none", "tank", "observer", "variable")
#: What each layer is, for tables and figures.
LAYER_LABELS = {
    "none": "plain loop",
    "tank": "energy tank",
    "observer": "passivity observer + controller",
    "variable": "variable admittance + tank",
}
#: The digital loop's period of the maps with a delay, s (1 kHz).
DIGITAL_PERIOD = 1e-3
#: The largest actuation delay a map runs, s (the issue's 0-5 ms).
MAX_DELAY = 5e-3


#: The layers' largest damping as a step ratio, ``d_max dt / Md``: the strongest damping the admittance's
#: explicit integration renders without ringing (RK4 is stable on a damper to 2.79, Euler to 2), with margin.
DAMPING_STEP = 1.0

#: The observer's initial energy ``E_0`` on the maps, J (docs/passivity.md (O2)): 4 times the largest deficit
#: the plain loop's port showed in a stable cell of the 4 x 4 grid (24 mJ, 3.42 kg against 4,480 N/m).
OBSERVER_RESERVE = 0.1


def layer_shapers(layer: str, Md: float = PAPER_MD, dt: float = 1e-3) -> list:
    """The shapers of ``layer`` (one of :data:`LAYERS`) for virtual mass ``Md`` (kg) at step ``dt`` (s).

    ``"tank"``: :class:`~phrikit.interaction.passivity.EnergyTank` on the measured port (T1)-(T6);
    ``"observer"``: :class:`~phrikit.interaction.passivity.PassivityObserver` (O1)-(O4) with the initial energy
    :data:`OBSERVER_RESERVE`;
    ``"variable"``: :class:`~phrikit.interaction.variable.VariableAdmittance` (V1)-(V3) metered by the
    same tank; ``"none"``: no shaper. Each with its defaults (docs/passivity.md) but the largest damping,
    ``d_max = DAMPING_STEP Md / dt`` (:data:`DAMPING_STEP`): the defaults' 200 N s/m is a few percent of what
    a stiff operator's force needs at ``Md`` of 10 kg, and more than the integration renders at 0.1 kg.
    """
    from phrikit.interaction.passivity import EnergyTank, PassivityObserver
    from phrikit.interaction.variable import VariableAdmittance

    if layer not in LAYERS:
        raise ParameterError("layer", layer, f"one of {', '.join(LAYERS)}")
    d_max = DAMPING_STEP * v.number("Md", Md, positive=True) / v.number("dt", dt, positive=True)
    if layer == "none":
        return []
    if layer == "observer":
        return [PassivityObserver(max_damping=d_max, initial_energy=OBSERVER_RESERVE)]
    tank = EnergyTank(max_damping=d_max)
    return [tank] if layer == "tank" else [VariableAdmittance(), tank]


def digital_loop(delay: float | None):
    """None for ``delay`` None (the continuous loop), else the ideal 1 kHz :class:`~phrikit.digital.DigitalLoop`
    with ``delay`` (s, 0 to :data:`MAX_DELAY`) of actuation delay in whole periods."""
    from phrikit.digital import DigitalLoop

    if delay is None:
        return None
    d = v.number("delay", delay, nonnegative=True)
    if d > MAX_DELAY + 1e-12:
        raise ParameterError("delay", delay, f"a delay from 0 to {MAX_DELAY:g} s")
    return DigitalLoop(period=DIGITAL_PERIOD, actuation_delay=round(d / DIGITAL_PERIOD))


def _grid(name: str, values) -> np.ndarray:
    arr = v.np_array(name, values)
    if arr.ndim != 1 or arr.size < 1 or not np.all(arr > 0):
        raise ParameterError(name, values, "a non-empty list of numbers > 0")
    return arr


def stability_map(
    Md: Sequence[float] = DEFAULT_MD,
    stiffness: Sequence[float] = DEFAULT_STIFFNESS,
    *,
    t_final: float = 6.0,
    dt: float = 1e-3,
    offset: float = 0.02,
    push: tuple[float, float] = (0.2, 1.2),
    growth: float = 1.25,
    floor: float = 0.05,
    experiment=None,
    workers: int | None = None,
    analytic: bool = False,
    layer: str = "none",
    delay: float | None = None,
) -> StabilityMap:
    """Classify the coupled loop over the grid ``Md x stiffness`` (one batch; see the module docstring).

    Parameters
    ----------
    Md : sequence of float
        Virtual masses, kg (both axes; ``Cd``, ``Gd`` stay the experiment's).
    stiffness : sequence of float
        Operator arm stiffnesses ``K_h``, N/m (both axes; the other operator
        values are :class:`~phrikit.interaction.ImpedanceOperator`'s typical defaults).
    t_final, dt : float
        Run length and step, s (``t_final`` must leave time after the push: at least ``2 push[1]``).
    offset : float
        Peak offset of the intent from ``x_d`` along x, m.
    push : (float, float)
        Start and end of the offset (a half-sine), s.
    growth, floor : float
        The criterion's growth ratio (> 0) and force floor (N, >= 0).
    experiment : phrikit.experiments.Experiment, optional
        The task (default: the shipped ``paper_hri``); its first ARINNSE controller runs, or its first controller.
    workers : int, optional
        As in :func:`phrikit.simulate_batch`.
    analytic : bool
        Also linearize every cell (:func:`analytic_margin`) into :attr:`StabilityMap.analytic`.
    layer : str
        The passivity layer on the admittance port, one of :data:`LAYERS` (:func:`layer_shapers`; default
        ``"none"``, the plain loop).
    delay : float, optional
        None (default): the continuous loop. A number: the 1 kHz digital loop (:data:`DIGITAL_PERIOD`) with
        this actuation delay, s (rounded to whole periods, 0 to :data:`MAX_DELAY`).
    """
    import phrikit as pk
    from phrikit.experiments import load_experiment, shipped_experiments
    from phrikit.experiments.runner import build
    from phrikit.interaction import CartesianAdmittance, HalfSinePulse, ImpedanceOperator, Interaction

    Md_arr, K_arr = _grid("Md", Md), _grid("stiffness", stiffness)
    t_final = v.number("t_final", t_final, positive=True)
    v.number("dt", dt, positive=True)
    offset = v.number("offset", offset)
    growth = v.number("growth", growth, positive=True)
    floor = v.number("floor", floor, nonnegative=True)
    if not (isinstance(push, Sequence) and len(push) == 2):
        raise ParameterError("push", push, "a pair (t_start, t_end) of times, s")
    t0, t1 = (v.number("push", p, nonnegative=True) for p in push)
    if not t1 > t0:
        raise ParameterError("push", push, "t_end > t_start")
    if not t_final >= 2 * t1:
        raise ParameterError("t_final", t_final, f"a run at least twice as long as the push's end, >= {2 * t1} s")
    layer_shapers(layer)  # one clear line for a bad name before anything runs
    digital = digital_loop(delay)
    if experiment is None:
        experiment = load_experiment(shipped_experiments()["paper_hri"])
    built = build(experiment)
    if not isinstance(built.reference, CartesianAdmittance):
        raise ParameterError("experiment", experiment.name, "an experiment with a Cartesian admittance reference")
    names = [c.label for c in experiment.controllers if c.type == "ARINNSE"] or [experiment.controllers[0].label]
    controller = built.controllers[names[0]]
    ref0, robot = built.reference, built.robot
    m = robot.task_dim
    direction = np.zeros(m)
    direction[0] = 1.0
    refs, interactions = [], []
    intent_offset = HalfSinePulse(offset * direction, t0, t1)
    for md in Md_arr:
        for k in K_arr:
            refs.append(CartesianAdmittance(ref0.path, float(md), ref0.Cd, ref0.Gd, desired_force=ref0.desired_force,
                                            shapers=layer_shapers(layer, float(md), dt)))
            op = ImpedanceOperator(ref0.path, stiffness=float(k), intent_offset=intent_offset)
            interactions.append(Interaction(disturbance=built.interaction.disturbance, operator=op))
    B = len(refs)
    q0 = np.tile(np.asarray(experiment.initial_state.q0), (B, 1))
    qdot0 = np.tile(np.asarray(experiment.initial_state.qdot0), (B, 1))
    keys = None if digital is None else jax.random.split(jax.random.key(0), B)  # an ideal loop: keys unused
    save_every = _save_every(t_final, dt)
    result = pk.simulate_batch(
        robot, controller, refs, q0=q0, qdot0=qdot0, t_final=t_final, dt=dt, interaction=interactions,
        save_every=save_every, workers=workers, digital=digital, keys=keys,
    )
    with np.errstate(over="ignore", invalid="ignore"):  # a failed run's record ends in huge values
        F = np.linalg.norm(result.series["F_h"], axis=-1)  # (B, samples)
        # The human's effort and how far the arm is from the intent (the same intent in every cell).
        t_rec = np.asarray(result.t)
        x_i = np.asarray(jax.vmap(lambda s: interactions[0].operator.intended(s)[0])(jnp.asarray(t_rec)))
        miss = np.linalg.norm(result.series["x"] - x_i[None], axis=-1)
        effort = np.trapezoid(F, t_rec, axis=1)
        intent_rms = np.sqrt(np.trapezoid(miss**2, t_rec, axis=1) / (t_rec[-1] - t_rec[0]))
    n = F.shape[1]
    late = np.max(F[:, 3 * n // 4:], axis=1)
    before = np.max(F[:, n // 2: 3 * n // 4], axis=1)
    failed = result.status != "completed"
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log10(late / np.maximum(before, 1e-300))
    ratio = np.where(failed, np.inf, ratio)
    unstable = failed | ((late > growth * before) & (late > floor))
    shape = (len(Md_arr), len(K_arr))
    margin = None
    relay = beta_push = None
    if analytic:
        margin, relay = analytic_margin(robot, controller, refs, interactions, experiment.initial_state.q0,
                                        digital=digital, dt=dt, relay=True)
        margin = margin.reshape(shape)
        relay = None if relay is None else relay.reshape(shape)
        # The adaptive gain where the push leaves it (the last sample at or before its end), N m/s.
        at = int(np.searchsorted(t_rec, t1, side="right")) - 1
        beta_push = np.asarray(result.series["beta"])[:, at].reshape(shape)
    return StabilityMap(
        Md_arr, K_arr, result.status.reshape(shape), np.where(failed, np.nan, late).reshape(shape),
        np.where(failed, np.nan, before).reshape(shape), ratio.reshape(shape), unstable.reshape(shape),
        {"t_final": t_final, "dt": dt, "offset": offset, "push": (t0, t1), "growth": growth, "floor": floor,
         "controller": names[0], "experiment": experiment.name, "layer": layer, "delay": delay,
         "epsilon": float(getattr(controller, "epsilon", 0.0))}, margin,
        np.where(failed, np.nan, effort).reshape(shape), np.where(failed, np.nan, intent_rms).reshape(shape),
        relay, beta_push,
    )


def analytic_margin(robot, controller, references, interactions, q0, t: float = 0.0, *, digital=None,
                    dt: float = 1e-3, relay: bool = False):
    """The oracle's ``max Re(lambda)`` (1/s) for each pair of ``references`` and ``interactions``.

    Each loop is linearized (:mod:`phrikit.stability`) at its rest point with time frozen at ``t`` (s;
    the paper's path starts at rest, so at ``t = 0`` it is an equilibrium of the frozen loop), the operator's
    hand on the end-effector and its intent there. With ``digital`` (a :class:`~phrikit.digital.DigitalLoop`,
    plant sub-step ``dt``, s) one period of the sampled loop is linearized and its eigenvalues ``z`` are
    given as continuous rates, ``max Re(log z) / T_s = log(rho) / T_s`` (1/s), so one band serves both
    forms. The loops share one structure, so one compiled settling and one compiled Jacobian serve them all.

    With ``relay`` it returns ``(margin, n_star)``: also the critical gain of the sign channel
    (:func:`phrikit.stability.relay.critical_gain`, N m/s per rad/s) of each continuous loop whose controller
    is RISE-type, ``n_star`` None where it is not (or with ``digital``).
    """
    from phrikit.simulation.system import ClosedLoop
    from phrikit.stability import analyse, linearize, operating_point
    from phrikit.stability.relay import critical_gain, sign_channel

    with_relay = relay and digital is None and hasattr(controller, "eta") and hasattr(controller, "ks")
    out, gains = [], []
    for ref, interaction in zip(references, interactions, strict=True):
        if digital is None:
            loop = ClosedLoop(robot, controller, ref, interaction)
            state = operating_point(loop, q0, t=t, dt=dt)
            lam = linearize(loop, state, t=t).eigenvalues()
            if with_relay:
                gains.append(critical_gain(sign_channel(loop, state, t=t)))
        else:
            # max Re(log z) / T_s = log(rho) / T_s (a delay buffer's z = 0 is -inf: it never grows).
            lin = analyse(robot, controller, ref, q0=q0, interaction=interaction, digital=digital, t=t, dt=dt)
            rho = max(float(np.max(np.abs(lin.eigenvalues()))) if lin.matrix.size else 0.0, 1e-300)
            out.append(float(np.log(rho) / lin.period))
            continue
        out.append(float(np.max(lam.real)) if lam.size else -np.inf)
    if not relay:
        return np.asarray(out)
    return np.asarray(out), (np.asarray(gains) if with_relay else None)


def _save_every(t_final: float, dt: float) -> int:
    """A sample every 5 ms (the peaks of a growing oscillation at tens of Hz), dividing the steps."""
    n = round(t_final / dt)
    k = max(1, round(5e-3 / dt))
    while k > 1 and n % k:
        k -= 1
    return k


def _loop_name(delay) -> str:
    """``"continuous loop"`` or ``"1 kHz digital loop, N ms delay"``."""
    if delay is None:
        return "continuous loop"
    return f"{1 / DIGITAL_PERIOD / 1e3:g} kHz digital loop, {1e3 * delay:g} ms delay"


def _draw_map(fig, ax, smap: StabilityMap, top: float | None = None, colorbar: bool = True):
    """One map on ``ax``: ``log10`` of the late peak ``|F_h|`` (failed runs at the top of the scale), the
    simulated boundary, the unstable cells, the oracle's boundary where computed, the paper's setting."""
    # Colour: the force left over the last quarter (a settled loop leaves hundredths of a newton).
    with np.errstate(divide="ignore"):
        level = np.log10(np.maximum(smap.peak_late, 1e-4))
    if top is None:
        top = max(2.0, float(np.nanmax(level)) if np.any(np.isfinite(level)) else 2.0)
    shown = np.where(np.isnan(level), top, level)
    K, M = smap.stiffness, smap.Md
    mesh = ax.pcolormesh(K, M, shown, shading="nearest", cmap="magma_r", vmin=-3.0, vmax=top)
    if colorbar:
        fig.colorbar(mesh, ax=ax, label="log10 peak |F_h| over the last quarter (N); failed runs at the top")
    if len(K) > 1 and len(M) > 1 and np.any(smap.unstable) and not np.all(smap.unstable):
        ax.contour(K, M, smap.unstable.astype(float), levels=[0.5], colors="tab:cyan", linewidths=2.0)
    if smap.analytic is not None and len(K) > 1 and len(M) > 1:
        ax.contour(K, M, smap.analytic, levels=[0.0], colors="tab:green", linewidths=2.0, linestyles="--")
        ax.plot([], [], "--", color="tab:green", label="analytic boundary (max Re lambda = 0)")
    ii, jj = np.nonzero(smap.unstable)
    ax.plot(K[jj], M[ii], "x", color="tab:cyan", mew=2, ms=7, ls="none", label="unstable")
    ax.plot([TYPICAL_STIFFNESS], [PAPER_MD], marker="*", color="gold", mec="k", ms=16, ls="none",
            label=f"paper: Md = {PAPER_MD:g} kg, K_h = {TYPICAL_STIFFNESS:g} N/m")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("operator arm stiffness K_h (N/m)")
    ax.set_ylabel("virtual mass Md (kg)")
    return mesh


def plot_stability_map(smap: StabilityMap, path: str | Path) -> Path:
    """Draw the map: the growth of ``|F_h|`` over (``Md``, ``K_h``), the boundary, the paper's setting marked."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    _draw_map(fig, ax, smap)
    s = smap.settings
    ax.set_title(f"Coupled stability, {s['controller']} ({_loop_name(s.get('delay'))}, {s['t_final']:g} s)",
                 fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_stability_map(smap: StabilityMap, out: str | Path) -> list[Path]:
    """``operator_stability.png`` and ``operator_stability.md`` (the classification table) into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig = plot_stability_map(smap, out / "operator_stability.png")
    s = smap.settings
    text = (
        f"# Coupled stability: admittance + {s['controller']} with an impedance operator\n\n"
        f"Task {s['experiment']}; intent offset {s['offset']} m along x on {s['push'][0]:g}-{s['push'][1]:g} s; "
        f"{s['t_final']:g} s at dt = {s['dt']:g} s. U: unstable (failed, or peak |F_h| over the last quarter "
        f"> {s['growth']:g} x the quarter before and > {s['floor']:g} N), s: stable.\n\n"
        + smap.table_markdown() + "\n"
    )
    if smap.analytic is not None:
        fraction, cells = smap.agreement()
        text += (
            f"\nAnalytic oracle (phrikit.stability, linearized at the rest point): agrees with the simulated "
            f"class in {fraction:.1%} of the {cells} cells outside 0 < max Re lambda <= {AGREEMENT_BAND:g} 1/s "
            f"(docs/passivity.md explains the others).\n\n"
            + _analytic_table(smap) + "\n"
        )
        if smap.drift is not None:
            fraction, cells = smap.agreement(relay=True)
            text += (
                f"\nWith the sign term as a relay (phrikit.stability.relay: unstable also where the limit cycle "
                f"4 beta / (pi n*) at the gain beta the push leaves exceeds the dead zone epsilon = "
                f"{s['epsilon']:g} rad/s, so beta drifts): agrees in {fraction:.1%} of the same {cells} cells. "
                f"D: drifts.\n\n" + _drift_table(smap) + "\n"
            )
    table = out / "operator_stability.md"
    table.write_text(text)
    return [fig, table]


def _analytic_table(smap: StabilityMap) -> str:
    """The oracle's ``max Re(lambda)`` per cell (1/s) as Markdown, rows ``Md``, columns ``K_h``."""
    head = "| Md (kg) \\ K_h (N/m) | " + " | ".join(f"{k:.3g}" for k in smap.stiffness) + " |"
    rule = "|" + "---|" * (len(smap.stiffness) + 1)
    rows = [f"| {m:.3g} | " + " | ".join(f"{x:.3g}" for x in row) + " |"
            for m, row in zip(smap.Md, smap.analytic, strict=True)]
    return "\n".join([head, rule, *rows])


def _drift_table(smap: StabilityMap) -> str:
    """Per cell ``n*`` (N m/s per rad/s) / ``beta`` after the push (N m/s), D where the gain drifts."""
    head = "| Md (kg) \\ K_h (N/m) | " + " | ".join(f"{k:.3g}" for k in smap.stiffness) + " |"
    rule = "|" + "---|" * (len(smap.stiffness) + 1)
    rows = [f"| {m:.3g} | " + " | ".join(f"{n:.3g} / {b:.3g}{' D' if d else ''}" for n, b, d in zip(nr, br, dr,
                                                                                                  strict=True)) + " |"
            for m, nr, br, dr in zip(smap.Md, smap.relay_gain, smap.beta_push, smap.drift, strict=True)]
    return "\n".join([head, rule, *rows])


# --- the map with each passivity layer ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LayerStudy:
    """The result of :func:`layer_study`: one :class:`StabilityMap` per (layer, loop).

    Attributes
    ----------
    layers : tuple of str
        The layers run (of :data:`LAYERS`), ``"none"`` first.
    delays : tuple
        The loops: None for the continuous loop, else the 1 kHz digital loop's actuation delay, s.
    maps : dict
        ``(layer, delay) -> StabilityMap``; the plain (``"none"``) maps carry the oracle's margin.
    """

    layers: tuple[str, ...]
    delays: tuple
    maps: dict

    def counts(self, layer: str, delay=None) -> tuple[int, int, int]:
        """``(unstable, failed, cells)`` of one map: cells the criterion calls unstable, of those how many
        runs failed outright (diverged or thrown out of the workspace), and the grid's size."""
        m = self.maps[(layer, delay)]
        return int(np.sum(m.unstable)), int(np.sum(m.status != "completed")), int(m.unstable.size)

    def transparency(self, layer: str, delay=None) -> dict:
        """What ``layer`` costs where the plain loop (same loop) is stable and both runs completed.

        ``cells``; ``effort_rise`` and ``effort_rise_max``: the median and the largest relative rise of the
        human's effort ``int |F_h| dt`` against the plain run of the same cell (0.1 = 10 % more);
        ``intent_rise``: the median relative rise of the RMS distance from the intent; ``lost``: stable plain
        cells that ``layer`` makes unstable.
        """
        plain, m = self.maps[("none", delay)], self.maps[(layer, delay)]
        ok = ~plain.unstable & (plain.status == "completed") & (m.status == "completed")
        cells = int(np.sum(ok))
        lost = int(np.sum(~plain.unstable & m.unstable))
        if cells == 0:
            return {"cells": 0, "effort_rise": np.nan, "effort_rise_max": np.nan, "intent_rise": np.nan,
                    "lost": lost}
        rise = m.effort[ok] / plain.effort[ok] - 1.0
        intent = m.intent_rms[ok] / plain.intent_rms[ok] - 1.0
        return {"cells": cells, "effort_rise": float(np.median(rise)), "effort_rise_max": float(np.max(rise)),
                "intent_rise": float(np.median(intent)), "lost": lost}

    def table_markdown(self) -> str:
        """Per layer and loop: unstable and failed cells, and the transparency cost, as Markdown."""
        head = ("| loop | layer | unstable cells | of which failed | effort rise, median / max | "
                "intent RMS rise, median | stable cells lost |")
        rows = [head, "|---|---|---:|---:|---:|---:|---:|"]
        for delay in self.delays:
            for layer in self.layers:
                bad, failed, n = self.counts(layer, delay)
                price = "- | - | -"
                if layer != "none":
                    c = self.transparency(layer, delay)
                    price = (f"{c['effort_rise']:+.1%} / {c['effort_rise_max']:+.1%} | {c['intent_rise']:+.1%} "
                             f"| {c['lost']}")
                rows.append(f"| {_loop_name(delay)} | {LAYER_LABELS[layer]} | {bad} / {n} | {failed} | {price} |")
        return "\n".join(rows)


def layer_study(
    Md: Sequence[float] = DEFAULT_MD,
    stiffness: Sequence[float] = DEFAULT_STIFFNESS,
    *,
    layers: Sequence[str] = LAYERS,
    delays: Sequence = (None,),
    analytic: bool = True,
    **kwargs,
) -> LayerStudy:
    """:func:`stability_map` with each passivity layer of ``layers`` on each loop of ``delays`` (side by side).

    ``layers`` (of :data:`LAYERS`; ``"none"``, the plain loop, is always run, first: it is the reference of
    the transparency and carries the oracle's margin where ``analytic``); ``delays`` as
    :func:`stability_map`'s ``delay`` (None: continuous). ``kwargs`` go to :func:`stability_map` (the grid's
    run length, push and criterion are the same for every map). One batch (and one compilation) per map.
    """
    chosen = ["none"] + [name for name in layers if name != "none"]
    for name in chosen:
        layer_shapers(name)  # one clear line for a bad name before anything runs
    loops = tuple(None if d is None else v.number("delay", d, nonnegative=True) for d in delays) or (None,)
    for d in loops:
        digital_loop(d)
    maps = {}
    for delay in loops:
        for name in chosen:
            maps[(name, delay)] = stability_map(Md, stiffness, layer=name, delay=delay,
                                                analytic=analytic and name == "none", **kwargs)
    return LayerStudy(tuple(chosen), loops, maps)


def plot_layer_study(study: LayerStudy, path: str | Path) -> Path:
    """The maps side by side: a column per layer, a row per loop, one colour scale; the oracle's boundary on
    the plain maps."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from phrikit.analysis.plots import save_png

    path = Path(path)
    rows, cols = len(study.delays), len(study.layers)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols + 1.2, 3.2 * rows), squeeze=False,
                             sharex=True, sharey=True, layout="constrained")
    levels = [np.log10(np.maximum(m.peak_late, 1e-4)) for m in study.maps.values()]
    finite = [float(np.nanmax(x)) for x in levels if np.any(np.isfinite(x))]
    top = max([2.0, *finite])
    mesh = None
    for i, delay in enumerate(study.delays):
        for j, layer in enumerate(study.layers):
            ax = axes[i, j]
            m = study.maps[(layer, delay)]
            mesh = _draw_map(fig, ax, m, top=top, colorbar=False)
            bad, _, n = study.counts(layer, delay)
            loop = "continuous" if delay is None else f"1 kHz, {1e3 * delay:g} ms delay"
            ax.set_title(f"{LAYER_LABELS[layer]}\n{loop}: {bad}/{n} unstable", fontsize=8)
            if i < rows - 1:
                ax.set_xlabel("")
            if j > 0:
                ax.set_ylabel("")
    axes[0, 0].legend(loc="lower left", fontsize=7)
    # Shorter than the single map's label, which ran off a one-row figure (failed runs: the top of the scale).
    fig.colorbar(mesh, ax=axes, label="log10 peak |F_h|, last quarter (N)")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_png(fig, path, dpi=110)  # laid out once (its constrained layout)
    plt.close(fig)
    return path


def write_layer_study(study: LayerStudy, out: str | Path) -> list[Path]:
    """``operator_layers.png`` (the maps side by side) and ``operator_layers.md`` (counts, transparency, each
    map's table) into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig = plot_layer_study(study, out / "operator_layers.png")
    first = next(iter(study.maps.values()))
    s = first.settings
    text = (
        f"# Coupled stability with each passivity layer: admittance + {s['controller']} with an impedance "
        f"operator\n\nTask {s['experiment']}; {len(first.Md)} x {len(first.stiffness)} grid (Md "
        f"{first.Md.min():.3g}-{first.Md.max():.3g} kg, K_h {first.stiffness.min():.3g}-"
        f"{first.stiffness.max():.3g} N/m); intent offset {s['offset']} m along x on {s['push'][0]:g}-"
        f"{s['push'][1]:g} s; {s['t_final']:g} s at dt = {s['dt']:g} s. Unstable: failed, or peak |F_h| over "
        f"the last quarter > {s['growth']:g} x the quarter before and > {s['floor']:g} N. Transparency: over the "
        f"cells where the plain loop is stable, the rise of int |F_h| dt and of the RMS distance from the "
        f"operator's intent against the plain run of the same cell.\n\n" + study.table_markdown() + "\n"
    )
    for (layer, delay), m in study.maps.items():
        text += f"\n## {LAYER_LABELS[layer]}, {_loop_name(delay)}\n\n" + m.table_markdown() + "\n"
        if m.analytic is not None:
            fraction, cells = m.agreement()
            text += (f"\nAnalytic oracle: agrees in {fraction:.1%} of the {cells} cells outside its band"
                     + ("" if m.drift is None else f", {m.agreement(relay=True)[0]:.1%} with the sign term's relay")
                     + ".\n\n" + _analytic_table(m) + "\n")
    table = out / "operator_layers.md"
    table.write_text(text)
    return [fig, table]


def plot_operator_run(result, operator, path: str | Path, axis: int = 0) -> Path:
    """One run with an operator: its intent ``x_i``, the reference ``x_r``, the arm ``x`` and ``x_d`` along
    ``axis`` (top, mm from ``x_d``), and ``F_h`` (bottom, N)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    t = np.asarray(result.t)
    x_i = np.asarray(jax.vmap(lambda s: operator.intended(s)[0])(t))
    x_d = np.asarray(result.x_d)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8.0, 5.2), sharex=True)
    for y, style, label in ((x_i, "k--", "operator's intent x_i"), (np.asarray(result.x_r), "C3-", "reference x_r"),
                            (np.asarray(result.x), "C0:", "arm x")):
        top.plot(t, 1e3 * (y[:, axis] - x_d[:, axis]), style, label=label)
    top.axhline(0.0, color="0.5", lw=0.8)
    top.set_ylabel(f"deviation from x_d,{axis + 1} (mm)")
    top.legend(fontsize=8)
    for j in range(result.F_h.shape[1]):
        bottom.plot(t, result.F_h[:, j], label=f"F_h,{j + 1}")
    bottom.set_ylabel("F_h (N)")
    bottom.set_xlabel("time t (s)")
    bottom.legend(fontsize=8)
    top.set_title("Impedance operator: intent, reference and arm; the force it exerts", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- adaptation gains against safety indices ---------------------------------------------------------

#: Per-joint torque limit of the gain study, N m: the shipped digital_loop_hri.yaml's actuator limits
#: (1.5 x the largest |U| of the paper's HRI run; the paper states none).
GAIN_STUDY_TORQUE_LIMIT = (60.0, 16.0)
DEFAULT_KN = (0.1, 0.3, 1.0, 3.0, 10.0)
DEFAULT_KS = (25.0, 50.0, 100.0, 200.0, 400.0)
#: Where :attr:`GainStudy.peak_force_after_start` starts, s.
START_S = 1.0


@dataclasses.dataclass(frozen=True)
class GainStudy:
    """The result of :func:`gain_study`, arrays of shape ``(len(kn), len(ks))``.

    Attributes
    ----------
    kn, ks : np.ndarray
        ARINNSE's network gain ``kn`` and robust gain ``ks`` of each row and column.
    status : np.ndarray of str
        Each run's status.
    peak_force : np.ndarray
        Peak ``|F_h|`` over the run, N (NaN for a failed run).
    t_peak_force : np.ndarray
        When it happens, s.
    peak_force_after_start : np.ndarray
        Peak ``|F_h|`` from ``START_S`` on, N: past the hand's reaction to the arm's start-up transient
        (NaN for a run shorter than that).
    torque_margin : np.ndarray
        Smallest ``1 - |tau_i| / tau_max,i`` over the run and joints (1 idle, 0 at the limit, < 0 beyond).
    peak_power : np.ndarray
        Peak ``|F_h . xdot|``, W.
    settings : dict
        ``experiment``, ``t_final``, ``torque_limit``.
    """

    kn: np.ndarray
    ks: np.ndarray
    status: np.ndarray
    peak_force: np.ndarray
    t_peak_force: np.ndarray
    peak_force_after_start: np.ndarray
    torque_margin: np.ndarray
    peak_power: np.ndarray
    settings: dict

    def table_markdown(self) -> str:
        """Peak force (N), peak force after the start (N) and torque margin per ``(kn, ks)``, as Markdown."""
        head = "| kn \\ ks | " + " | ".join(f"{k:.3g}" for k in self.ks) + " |"
        rule = "|" + "---|" * (len(self.ks) + 1)
        rows = [
            f"| {kn:.3g} | " + " | ".join(
                f"{f:.3g} N / {a:.3g} N / {m:.3f}" if s == "completed" else s
                for f, a, m, s in zip(fr, ar, mr, sr, strict=True)
            ) + " |"
            for kn, fr, ar, mr, sr in zip(self.kn, self.peak_force, self.peak_force_after_start, self.torque_margin,
                                          self.status, strict=True)
        ]
        return "\n".join([head, rule, *rows])


def gain_study(
    kn: Sequence[float] = DEFAULT_KN,
    ks: Sequence[float] = DEFAULT_KS,
    *,
    experiment=None,
    t_final: float | None = None,
    torque_limit=GAIN_STUDY_TORQUE_LIMIT,
    workers: int | None = None,
) -> GainStudy:
    """Peak interaction force and torque saturation margin against ARINNSE's ``kn`` and ``ks`` (one batch).

    The paper's conclusion asks how the adaptation gains relate to safety indices. With a scripted
    force ``F_h`` would be the same in every run; here the operator of the shipped ``hri_operator``
    (default ``experiment``) holds the arm, so ``F_h`` depends on how the controller tracks. Each run is
    the experiment's first ARINNSE controller with ``kn`` and ``ks`` replaced; the indices come from
    :func:`phrikit.safety.safety_indices` on the run's record (a sample every 5 ms).

    Parameters
    ----------
    kn, ks : sequence of float
        The gains of the grid (> 0).
    experiment : phrikit.experiments.Experiment, optional
        A task with an ARINNSE controller (default: the shipped ``hri_operator``).
    t_final : float, optional
        Run length, s (default: the experiment's).
    torque_limit : array_like
        Per-joint limit for the torque margin, N m (default :data:`GAIN_STUDY_TORQUE_LIMIT`).
    workers : int, optional
        As in :func:`phrikit.simulate_batch`.
    """
    import phrikit as pk
    from phrikit.experiments import load_experiment, shipped_experiments
    from phrikit.experiments import schema as s
    from phrikit.experiments.runner import build, build_controller
    from phrikit.safety import safety_indices

    kn_arr, ks_arr = _grid("kn", kn), _grid("ks", ks)
    if experiment is None:
        experiment = load_experiment(shipped_experiments()["hri_operator"])
    if t_final is not None:
        experiment = experiment.with_overrides(t_final=t_final)
    base = next((c for c in experiment.controllers if isinstance(c, s.ARINNSEConfig)), None)
    if base is None:
        raise ParameterError("experiment", experiment.name, "an experiment with an ARINNSE controller")
    built = build(experiment)
    robot = built.robot
    limit = v.np_vector("torque_limit", torque_limit, robot.n_joints)
    if not np.all(limit > 0):
        raise ParameterError("torque_limit", torque_limit, f"{robot.n_joints} numbers > 0, N m")
    controllers = [build_controller(base.model_copy(update={"kn": float(a), "ks": float(b)}), robot)
                   for a in kn_arr for b in ks_arr]
    B = len(controllers)
    sim = experiment.simulation
    q0 = np.tile(np.asarray(experiment.initial_state.q0), (B, 1))
    qdot0 = np.tile(np.asarray(experiment.initial_state.qdot0), (B, 1))
    batch = pk.simulate_batch(
        robot, controllers, built.reference, q0=q0, qdot0=qdot0, t_final=sim.t_final, dt=sim.dt,
        interaction=built.interaction, save_every=_save_every(sim.t_final, sim.dt), workers=workers,
    )
    force, t_force, after, margin, power = (np.full(B, np.nan) for _ in range(5))
    late = batch.t >= START_S
    for i in range(B):
        if batch.status[i] != "completed":
            continue
        run = batch.run(i)
        ind = safety_indices(run, robot, torque_limit=limit)
        force[i], t_force[i], margin[i], power[i] = ind.peak_force, ind.t_peak_force, ind.torque_margin, ind.peak_power
        if np.any(late[: len(run.t)]):
            after[i] = float(np.max(np.linalg.norm(run.F_h[late[: len(run.t)]], axis=1)))
    shape = (len(kn_arr), len(ks_arr))
    return GainStudy(
        kn_arr, ks_arr, batch.status.reshape(shape), force.reshape(shape), t_force.reshape(shape),
        after.reshape(shape), margin.reshape(shape), power.reshape(shape),
        {"experiment": experiment.name, "t_final": sim.t_final, "torque_limit": limit.tolist(),
         "paper": (float(base.kn), float(base.ks))},
    )


def plot_gain_study(study: GainStudy, path: str | Path) -> Path:
    """Peak ``|F_h|`` and the torque margin over (``kn``, ``ks``), side by side, the file's gains marked."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.2))
    kn0, ks0 = study.settings["paper"]
    panels = ((study.peak_force, "peak |F_h| (N)", "viridis"), (study.torque_margin, "torque margin 1 - |tau|/tau_max",
                                                               "RdYlGn"))
    # Cells on index coordinates, labelled with the gains: the grids need not be evenly spaced.
    jx, iy = np.arange(len(study.ks)), np.arange(len(study.kn))

    def at(values, x):
        return float(np.interp(np.log(x), np.log(values), np.arange(len(values))))

    for ax, (z, label, cmap) in zip(axes, panels, strict=True):
        mesh = ax.pcolormesh(jx, iy, z, shading="nearest", cmap=cmap)
        fig.colorbar(mesh, ax=ax, label=label)
        for i, j in zip(*np.nonzero(study.status != "completed"), strict=True):
            ax.plot(j, i, "kx", ms=8)
        ax.plot([at(study.ks, ks0)], [at(study.kn, kn0)], marker="*", color="gold", mec="k", ms=15, ls="none",
                label=f"file: kn = {kn0:g}, ks = {ks0:g}")
        ax.set_xticks(jx, [f"{k:g}" for k in study.ks])
        ax.set_yticks(iy, [f"{k:g}" for k in study.kn])
        ax.set_xlabel("ks (robust gain)")
        ax.set_ylabel("kn (network gain)")
        ax.legend(loc="lower left", fontsize=8)
    fig.suptitle(f"ARINNSE gains against safety indices ({study.settings['experiment']}, "
                 f"{study.settings['t_final']:g} s, operator in the loop)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_gain_study(study: GainStudy, out: str | Path) -> list[Path]:
    """``gain_safety.png`` and ``gain_safety.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig = plot_gain_study(study, out / "gain_safety.png")
    s = study.settings
    text = (
        f"# ARINNSE's adaptation gains against safety indices\n\n"
        f"Task {s['experiment']} ({s['t_final']:g} s, impedance operator in the loop); torque limit "
        f"{s['torque_limit']} N m. Each cell: peak |F_h| over the run / peak |F_h| from {START_S:g} s on (past the "
        f"hand's reaction to the arm's start-up transient) / smallest torque margin 1 - |tau| / tau_max.\n\n"
        + study.table_markdown() + "\n"
    )
    table = out / "gain_safety.md"
    table.write_text(text)
    return [fig, table]
