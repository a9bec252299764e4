"""Digital-loop batch throughput against the continuous batch, in one process.

``python benchmarks/digital_batch.py [VARIANT ...]`` (default: all of them).
256 perturbed Section 4.1 RISE runs (``q0 = [0, 1] + 0.1 N(0, 1)``,
``qdot0 = 0.1 N(0, 1)``, ``numpy.random.default_rng(0)``), 20 s at
``dt = T_s = 1e-3``, ``save_every`` default, keys ``split(key(0), 256)``.
Each variant is compiled by one untimed call, then timed ``REP`` times
(environment, default 3) by the process's CPU time, which a machine shared
with other work disturbs less than the wall clock; the best is kept. The
ratio is continuous time over the variant's (throughput relative to the
continuous batch; the issue asks >= 0.7 for ``all``, goal 0.9).

``all``: Encoder(614,400), VelocityEstimator("butterworth", 100 Hz),
ForceSensor(0.2 N, bias [0.1, -0.1] N), ForceFilter() (exponential, 0.05),
one period of sensing and of actuation delay, Jitter(0.1),
PacketLoss(1e-3, 20), Actuator(torque_limit=[80, 20] N m, 1000 N m/s,
100 Hz), AntiWindup() (clamping). ``all-no*`` drop one effect from it.
"""

import os
import sys
import time

import jax
import numpy as np

import phrikit as pk
from phrikit.digital import (
    Actuator,
    AntiWindup,
    DigitalLoop,
    Encoder,
    ForceFilter,
    ForceSensor,
    Jitter,
    PacketLoss,
    VelocityEstimator,
)

B, T_FINAL, REP = 256, 20.0, int(os.environ.get("REP", 3))


def every(**over):
    kw = dict(
        encoder=Encoder(614_400), velocity=VelocityEstimator("butterworth", 100.0),
        force_sensor=ForceSensor(0.2, [0.1, -0.1]), force_filter=ForceFilter(), sensing_delay=1, actuation_delay=1,
        jitter=Jitter(0.1), packet_loss=PacketLoss(1e-3), actuator=Actuator(torque_limit=[80, 20]),
        anti_windup=AntiWindup(),
    )
    kw.update(over)
    return DigitalLoop(**kw)


VARIANTS = {
    "continuous": None,
    "ideal": DigitalLoop(),
    "jitter": DigitalLoop(jitter=Jitter(0.1)),
    "loss": DigitalLoop(packet_loss=PacketLoss(1e-3)),
    "delay": DigitalLoop(sensing_delay=1, actuation_delay=1),
    "all": every(),
    "all-nojitter": every(jitter=None),
    "all-noloss": every(packet_loss=None),
    "all-nodelay": every(sensing_delay=0, actuation_delay=0),
    "all-noactuator": every(actuator=None, anti_windup=None),
    "all-novelocity": every(velocity=None),
    "all-noforce": every(force_sensor=None, force_filter=None),
    "all-noencoder": every(encoder=None),
}


def main(names):
    arm, ref = pk.TwoLinkArm(), pk.JointReference(pk.paper_tracking_trajectory())
    rng = np.random.default_rng(0)
    q0 = np.array([0.0, 1.0]) + 0.1 * rng.standard_normal((B, 2))
    qdot0 = 0.1 * rng.standard_normal((B, 2))
    keys = jax.random.split(jax.random.key(0), B)

    def call(loop):
        kw = {} if loop is None else dict(digital=loop, keys=keys)
        return pk.simulate_batch(arm, pk.RISE(), ref, q0=q0, qdot0=qdot0, t_final=T_FINAL, dt=1e-3, **kw)

    best = {}
    for name in ["continuous", *(n for n in names if n != "continuous")]:
        res = call(VARIANTS[name])
        times = []
        for _ in range(REP):
            start = time.process_time()
            res = call(VARIANTS[name])
            times.append(time.process_time() - start)
        best[name] = min(times)
        print(
            f"{name:15s} {best[name]:6.2f} s CPU  ratio {best['continuous'] / best[name]:.3f}  "
            f"completed {int(np.sum(res.status == 'completed'))}/{B}  load {os.getloadavg()[0]:.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:] or list(VARIANTS))
