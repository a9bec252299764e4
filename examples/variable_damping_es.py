"""A worked example of phrikit.envs (docs/envs.md): a linear variable-damping policy found by an evolution strategy.

``python examples/variable_damping_es.py [--generations 30]``

What it is: a proof of the interface, not a result. The policy maps
AdmittanceHRI-v0's observation (9 numbers, scaled) linearly, through a
sigmoid, to the damping ratio ``lambda`` in [0.1, 3]. The search is the
antithetic evolution strategy of Salimans et al. (2017) with rank-shaped
returns, plain gradient steps, every candidate scored on the same training
operators (drawn from seeds 0..63, a different batch each generation). The
whole population's episodes are one ``vmap`` of the functional environment
inside one ``lax.scan``; no RL library is involved. It then compares the
policy with the fixed admittance (``lambda = 1``, the file's ``Cd``) on 64
held-out operators (seeds 100,000 on), on the operator's effort
(``integral of |F_h|^2 dt``, N^2 s) and on intent tracking (RMS of
``x - x_i``, mm), both read back from the environment's reward and
observation. Units: SI unless named.
"""

from __future__ import annotations

import argparse
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit.envs import make

#: Observation scales (x_error, xdot, x_r_error in m and m/s; F_h in N; phase): each feature about 1.
SCALE = jnp.asarray([100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 1.0, 1.0, 1.0])


def policy(theta, obs, low, high):
    """``lambda`` in [low, high] from a linear map of the scaled observation (``theta``: 9 weights, 1 bias)."""
    z = theta[:-1] @ (obs * SCALE) + theta[-1]
    return low + (high - low) * jax.nn.sigmoid(z)[None]


def build(env):
    params, static = eqx.partition(env, eqx.is_array)
    n = int(env.max_steps)

    def episode(theta, key, fixed):
        """``(return, effort N^2 s, sum of |x - x_i|^2 dt m^2 s)`` of one episode; ``fixed`` uses lambda = 1."""
        e = eqx.combine(params, static)
        obs, state = e.reset(key)

        def body(c, _):
            obs, state = c
            a = jnp.where(fixed, jnp.ones(1), policy(theta, obs, e.low, e.high))
            obs, state, reward, *_ = e.step(state, a)
            F2 = jnp.sum(obs[6:8] ** 2)
            # reward = -T (|F_h|^2 + 1e4 |x - x_i|^2): the tracking term is what the force term leaves.
            track = (-reward / e.control_period - F2) / 1e4
            return (obs, state), (reward, F2 * e.control_period, track * e.control_period)

        _, (r, effort, track) = jax.lax.scan(body, (obs, state), None, length=n)
        return r.sum(), effort.sum(), track.sum()

    batch = jax.jit(jax.vmap(episode, in_axes=(0, 0, None)))
    return batch, n


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generations", type=int, default=30)
    parser.add_argument("--pairs", type=int, default=8, help="antithetic pairs per generation")
    parser.add_argument("--operators", type=int, default=4, help="training operators per candidate")
    parser.add_argument("--sigma", type=float, default=0.3)
    parser.add_argument("--lr", type=float, default=0.3)
    args = parser.parse_args(argv)
    env, _ = make("admittance_hri")
    batch, n_steps = build(env)
    low, high = float(env.low[0]), float(env.high[0])
    theta = np.zeros(10)
    theta[-1] = np.log((1 - low) / (high - 1))  # sigmoid -> lambda = 1: the search starts at the fixed admittance
    rng = np.random.default_rng(0)
    P, K = args.pairs, args.operators
    start = time.perf_counter()
    for g in range(args.generations):
        eps = rng.standard_normal((P, 10))
        cands = np.concatenate([theta + args.sigma * eps, theta - args.sigma * eps])
        seeds = rng.choice(64, K, replace=False)
        keys = jnp.stack([jax.random.key(int(s)) for s in seeds])
        thetas = jnp.asarray(np.repeat(cands, K, axis=0))
        ret, _, _ = batch(thetas, jnp.tile(keys, 2 * P), False)
        fitness = np.asarray(ret).reshape(2 * P, K).mean(axis=1)
        ranks = np.argsort(np.argsort(fitness)) / (2 * P - 1) - 0.5  # rank shaping: scale-free steps
        grad = ((ranks[:P] - ranks[P:])[:, None] * eps).sum(axis=0) / (P * args.sigma)
        theta = theta + args.lr * grad
        print(f"generation {g:2d}: mean return {fitness.mean():8.4f}, best {fitness.max():8.4f} "
              f"({time.perf_counter() - start:.0f} s)", flush=True)
    held = jnp.stack([jax.random.key(100_000 + i) for i in range(64)])
    thetas = jnp.broadcast_to(jnp.asarray(theta), (64, 10))
    rows = {}
    for name, fixed in (("fixed admittance (lambda = 1)", True), ("ES linear policy", False)):
        ret, effort, track = (np.asarray(x) for x in batch(thetas, held, fixed))
        T = n_steps * env.control_period
        rows[name] = (ret.mean(), effort.mean(), 1e3 * np.sqrt(track.mean() / T))
    print(f"\nheld-out operators (64, seeds 100000-100063), {n_steps} steps of {env.control_period} s each:")
    print(f"{'':32s} {'return':>10s} {'effort N^2 s':>13s} {'intent RMS mm':>14s}")
    for name, (r, e, t) in rows.items():
        print(f"{name:32s} {r:10.4f} {e:13.4f} {t:14.3f}")
    print(f"policy theta = {np.round(theta, 3).tolist()}")


if __name__ == "__main__":
    main()
