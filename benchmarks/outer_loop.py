"""Cost of the outer loop: the two-link arm's closed-form IK against differential IK, in one process.

Usage: ``python benchmarks/outer_loop.py``. Two figures per case, every one a ratio
to the first row (machines differ, so read the ratios):

- in-loop: one ``CartesianAdmittance.__call__`` inside a compiled ``fori_loop``
  (the state advanced by Euler so nothing is loop-invariant), best of 5, us;
- closed loop: a warm 2 s ``simulate`` (RK4 at dt = 1e-3, PD + gravity) of the
  same arm with that outer loop against ``JointReference`` (no IK), s.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import phrikit as pk
from phrikit.interaction import DifferentialIK

N = 20000
Q_PANDA = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def in_loop_us(robot, adm, q0, F):
    s0 = adm.init(0.0, jnp.asarray(q0), robot)

    def body(i, c):
        t, s = c
        ref, d, margin = adm(t, s, robot, F)
        s = jax.tree.map(lambda a, b: a + 1e-5 * b, s, d)
        # Every output is used, as the simulator records them.
        s = jax.tree.map(lambda a: a + 0 * (margin + jnp.sum(ref.qddot_r) + jnp.sum(ref.q_d)), s)
        return t + 1e-5, s

    loop = jax.jit(lambda s: jax.lax.fori_loop(0, N, body, (0.0, s)))
    jax.block_until_ready(loop(s0))
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(loop(s0))
        best = min(best, (time.perf_counter() - t) / N)
    return best * 1e6


def closed_loop_s(robot, reference, q0, F):
    ctrl = pk.PDGravity(kp=100.0, kd=20.0, model=robot)
    inter = pk.Interaction(human_force=pk.HalfSinePulse(F, 0.2, 1.2))
    kw = dict(q0=q0, t_final=2.0, interaction=inter)
    t = time.perf_counter()
    pk.simulate(robot, ctrl, reference, **kw)
    compile_s = time.perf_counter() - t
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        pk.simulate(robot, ctrl, reference, **kw)
        best = min(best, time.perf_counter() - t)
    return best, compile_s


def main():
    two = pk.TwoLinkArm()
    q2 = np.asarray(two.inverse_kinematics(np.array([0.3, 0.3]), 1.0)[0])
    panda = pk.robots.franka_panda()
    cases = [("two-link, closed form", two, q2, None), ("two-link, DifferentialIK()", two, q2, DifferentialIK()),
             ("Panda, 3-D position", panda, Q_PANDA, None),
             ("Panda, 6-D pose", panda, Q_PANDA, DifferentialIK(orientation=True))]
    rows = []
    for name, robot, q0, ik in cases:
        x0 = np.asarray(robot.forward_kinematics(jnp.asarray(q0)))
        F = np.full(x0.shape[0], 0.5)
        adm = pk.CartesianAdmittance(pk.minimum_jerk(x0, x0 + 0.05, 2.0), 2.0, 10.0, 20.0, ik=ik)
        joint = pk.JointReference(pk.Constant(q0))
        run, comp = closed_loop_s(robot, adm, q0, F)
        run_j, comp_j = closed_loop_s(robot, joint, q0, F)
        rows.append((name, in_loop_us(robot, adm, q0, jnp.asarray(F)), run, comp, run_j, comp_j))
    base = rows[0][1]
    for name, us, run, comp, run_j, comp_j in rows:
        print(f"{name:28s} outer loop {us:6.3f} us ({us / base:5.1f}x)   2 s run {run:6.3f} s "
              f"(JointReference {run_j:6.3f} s, {run / run_j:4.2f}x)   "
              f"compile {comp:5.1f} s (JointReference {comp_j:5.1f} s)")


if __name__ == "__main__":
    main()
