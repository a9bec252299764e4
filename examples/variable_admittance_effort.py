"""The human effort with the variable admittance against the fixed one, on the shipped operator experiment.

docs/passivity.md, "Against the issue". experiments/hri_operator.yaml as
shipped (the paper's admittance, ARINNSE, the impedance operator whose intent
leaves the path by 2.5 cm from 10 to 20 s, the safety layer on) against the
same file with ``reference.variable_admittance`` (Lecours et al.'s intent law,
its defaults: ``a_ref = 0.1 m/s^2``, ``lambda`` in [0.2, 2]) and the energy tank
that meters it (``reference.tank``, its defaults), both before the safety
layer in the chain; and the same pair without the file's safety layer.
Printed: the effort ``int |F_h| dt`` (N s) over the run and over the push
(10-20 s), the RMS distance of the end-effector from the operator's intent
(mm), the tank's lowest level (J) and its balance ``level + drained - filled
- initial`` (J). Run:
``python examples/variable_admittance_effort.py`` (a few minutes on 2 cores);
``python examples/variable_admittance_effort.py force_derivative`` for Duchaine and
Gosselin's force-derivative law (``law: force_derivative``, its defaults: ``Fdot_ref =
1 N/s``, ``tau_f = 20 ms``) instead of Lecours et al.'s.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

import phrikit as pk
from phrikit.experiments import parse_experiment, resolve_experiment
from phrikit.experiments.runner import build

LAYERS = "  variable_admittance: {}\n  tank: {}\n"
KEY = "  safety:"


def run(text: str):
    config = parse_experiment(text, "hri_operator.yaml")
    b = build(config)
    (controller,) = b.controllers.values()
    return pk.simulate(
        b.robot,
        controller,
        b.reference,
        q0=config.initial_state.q0,
        interaction=b.interaction,
        t_final=config.simulation.t_final,
        dt=config.simulation.dt,
    ), b


def summary(r, b) -> dict[str, float]:
    t, F = np.asarray(r.t), np.linalg.norm(np.asarray(r.F_h), axis=1)
    dt = np.diff(t, prepend=t[0])
    push = (t >= 10.0) & (t < 20.0)
    intent = np.asarray(jax.vmap(lambda tk: b.interaction.operator.intended(tk)[0])(jnp.asarray(t)))
    out = {"effort_Ns": float(np.sum(F * dt)), "push_effort_Ns": float(np.sum((F * dt)[push])), "status": r.status}
    out["intent_rms_mm"] = 1e3 * float(np.sqrt(np.mean(np.sum((np.asarray(r.x) - intent) ** 2, axis=1))))
    if "tank_level" in r.outer:
        o = r.outer
        out["tank_min_J"] = float(np.min(o["tank_level"]))
        out["balance_J"] = float(np.max(np.abs(o["tank_level"] + o["tank_drained"] - o["tank_filled"] - 1.0)))
        out["ratio_min"] = float(np.min(o["damping_ratio"]))
    return out


def main() -> None:
    law = sys.argv[1] if len(sys.argv) > 1 else "acceleration"
    layers = LAYERS.replace("variable_admittance: {}", f"variable_admittance: {{law: {law}}}")
    text = resolve_experiment("hri_operator").read_text()
    assert text.count(KEY) == 1
    # The file without its safety layer too: its workspace box (x_r <= 0.278 m, the intent reaches 0.282 m) holds
    # the reference at the box face for most of the push, where no admittance law changes the hand's force.
    start, end = text.index(KEY), text.index("\ninteraction:")
    free = text[:start] + text[end:]
    for label, base_text in (("as shipped", text), ("without the safety layer", free)):
        base = None
        for name, t in (
            ("fixed admittance", base_text),
            ("variable admittance + tank", base_text.replace("  path:  ", layers + "  path:  ", 1)),
        ):
            r, b = run(t)
            s = summary(r, b)
            base = base or s
            rise = 100 * (s["effort_Ns"] / base["effort_Ns"] - 1)
            push = 100 * (s["push_effort_Ns"] / base["push_effort_Ns"] - 1)
            print(f"{law} law, {label}, {name}: {s}; effort {rise:+.1f} %, over the push {push:+.1f} %", flush=True)


if __name__ == "__main__":
    main()
