"""Why the operator-study map has a growing oscillation near Md = 0.21 kg that the stability oracle does not predict.

docs/passivity.md, "The operator-study map against the oracle". The map's
cells at Md = 0.21 kg and K_h = 100-1,150 N/m grow in simulation while every
mode of the linearized loop decays. This script runs three of those cells
(K_h = 100, 300, 1000 N/m; 6 s, dt = 1e-3 s, the map's intent push and
criterion: the peak |F_h| of the last quarter over the third) with:

- ARINNSE as paper_hri has it, with and without the 10 sin t N m disturbance;
- ARINNSE with its network frozen (kn = 0), or without leakage (kw = 0);
- ARINNSE with a 100x wider dead zone of its adaptive robust gain (epsilon);
- RISE with ARINNSE's ks, xi, eta, and a constant beta of 5.8 or 0.

A ratio above 1 is a growing cell. Run: ``python examples/md_band_diagnosis.py`` (about 2-4 min on 2 cores).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import phrikit as pk
from phrikit.experiments import load_experiment, shipped_experiments
from phrikit.experiments.runner import build

STIFFNESS = (100.0, 300.0, 1000.0)  # N/m
MD = 0.21  # kg


def growth(controller, disturbance, experiment, built) -> np.ndarray:
    """The map's criterion for each stiffness: peak |F_h| over the last quarter / over the third quarter."""
    ref0 = built.reference
    refs = [pk.CartesianAdmittance(ref0.path, MD, ref0.Cd, ref0.Gd, desired_force=ref0.desired_force)
            for _ in STIFFNESS]
    push = pk.HalfSinePulse(np.array([0.02, 0.0]), 0.2, 1.2)
    interactions = [pk.Interaction(disturbance=disturbance,
                                   operator=pk.ImpedanceOperator(ref0.path, stiffness=k, intent_offset=push))
                    for k in STIFFNESS]
    q0 = np.tile(np.asarray(experiment.initial_state.q0), (len(STIFFNESS), 1))
    res = pk.simulate_batch(built.robot, controller, refs, q0=q0, t_final=6.0, dt=1e-3, interaction=interactions,
                            save_every=10)
    F = np.linalg.norm(res.series["F_h"], axis=-1)
    n = F.shape[1]
    return F[:, 3 * n // 4 :].max(axis=1) / F[:, n // 2 : 3 * n // 4].max(axis=1)


def main() -> None:
    experiment = load_experiment(shipped_experiments()["paper_hri"])
    built = build(experiment)
    arinnse = next(c for c in built.controllers.values() if type(c).__name__ == "ARINNSE")
    d = built.interaction.disturbance
    cases = {
        "ARINNSE (paper_hri)": (arinnse, d),
        "ARINNSE, no disturbance": (arinnse, None),
        "ARINNSE, kn = 0 (network frozen)": (eqx.tree_at(lambda c: c.kn, arinnse, jnp.zeros(())), None),
        "ARINNSE, kw = 0 (no leakage)": (eqx.tree_at(lambda c: c.kw, arinnse, jnp.zeros(())), None),
        "ARINNSE, epsilon x 100": (eqx.tree_at(lambda c: c.epsilon, arinnse, arinnse.epsilon * 100), None),
        "RISE (ARINNSE's ks, xi, eta), beta = 5.8": (
            pk.RISE(ks=float(arinnse.ks), beta=5.8, xi=float(arinnse.xi), eta=arinnse.eta), None),
        "RISE (ARINNSE's ks, xi, eta), beta = 0": (
            pk.RISE(ks=float(arinnse.ks), beta=0.0, xi=float(arinnse.xi), eta=arinnse.eta), None),
    }
    print(f"Md = {MD} kg; growth ratio at K_h = {', '.join(f'{k:g}' for k in STIFFNESS)} N/m")
    for label, (controller, disturbance) in cases.items():
        print(f"{label:45s}", np.round(growth(controller, disturbance, experiment, built), 3))


if __name__ == "__main__":
    main()
