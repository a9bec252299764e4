"""The FR3's dry friction on the JAX plant against MuJoCo's friction constraint, over 10 s (issue #22 item 2).

ARINNSE tracks ``q_d = home + 0.1 sin(t + 0.3 i)`` rad on the ideal 1 kHz loop (``fr3_run``'s problem),
once on the JAX plant for each friction velocity scale ``v_s`` given (rad/s; phrikit's default 0.01)
and once in the MuJoCo C loop (``run.mujoco_loop``: the same file, whose ``frictionloss`` MuJoCo
applies as its soft friction constraint), plus the JAX plant without friction. Prints, per ``v_s``, the
largest ``|q_jax - q_mujoco|`` against the friction's own effect on the path ``|q_jax - q_frictionless|``.

    python benchmarks/friction_crosscheck.py [T_FINAL] [V_S ...]
"""

from __future__ import annotations

import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import phrikit as pk
from run import DT, mujoco_loop  # benchmarks/run.py: the script's own folder is first on sys.path


def main(argv: list[str]) -> int:
    t_final = float(argv[0]) if argv else 10.0
    scales = [float(x) for x in argv[1:]] or [pk.robots.FRICTION_VELOCITY]
    arm = pk.franka_fr3()
    home = np.asarray(arm.home)
    ref = pk.JointReference(pk.Sinusoid(amplitude=0.1, omega=1.0, phase=0.3 * np.arange(7), offset=home))
    q0 = home + 0.1 * np.sin(0.3 * np.arange(7))
    ctrl, loop = pk.ARINNSE(n_joints=7), pk.digital.DigitalLoop(period=DT)
    Q, _, _ = mujoco_loop(arm, ctrl, ref, loop, q0)(q0, np.zeros(7), t_final)
    for v_s in scales:
        plant = pk.franka_fr3(friction_velocity=v_s)
        on = pk.simulate(plant, ctrl, ref, q0=q0, t_final=t_final, dt=DT, digital=loop)
        off = pk.simulate(eqx.tree_at(lambda a: a.frictionloss, plant, jnp.zeros(7)), ctrl, ref, q0=q0,
                          t_final=t_final, dt=DT, digital=loop)
        gap, effect = float(np.max(np.abs(on.q - Q))), float(np.max(np.abs(on.q - off.q)))
        print(f"v_s = {v_s:g} rad/s, {t_final:g} s: |q_jax - q_mujoco| <= {gap:.2e} rad, friction's effect "
              f"{effect:.2e} rad ({gap / effect:.1%})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
