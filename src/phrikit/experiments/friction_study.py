"""The friction study: how much of the FR3's dry joint friction ARINNSE's network learns, against RISE.

Both controllers are model-free: gravity, the arm's dynamics and the joints'
dry friction (the plant's :meth:`~phrikit.robots.Arm.joint_friction`, from
the file's ``frictionloss``) are all unmodelled for them. To isolate the
friction, every controller tracks the same joint path twice, on the arm with
its friction and on the same arm with ``frictionloss`` set to 0 (same
program, other values), and the study compares the differences:

- tracking error: RMS of ``q - q_r`` over the run, rad, with and without friction;
- what the controller adds against the friction, ``dU = U_on - U_off``, N m,
  regressed on the torque that would cancel it, ``-tau_fr = f_loss tanh(qdot / v_s)``
  (along the friction run): its ``share`` (``<dU, -tau_fr> / <tau_fr, tau_fr>``,
  1 = all of it, per joint over the run's second half, after the adaptation's start);
- ARINNSE's network alone: its torque ``u_nn = -integral W_hat^T Psi(alpha) dt``
  (the network's part of ``U``, docs/model.md section 4), replayed from the
  recorded signals (the weight law (26) integrated along them by the
  trapezoidal rule; the replayed ``||W_hat||`` is checked against the
  recorded one), and the same share and the correlation of
  ``du_nn = u_nn,on - u_nn,off`` with ``-tau_fr``.

The runs are continuous (RK4 at ``dt``, every step recorded); the 1 kHz
digital loop adds its own effects, which the digital-loop study measures.
Units: SI (rad, rad/s, N m, s).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from phrikit import _validation as v
from phrikit.controllers.rise import filtered_error
from phrikit.errors import ParameterError

__all__ = ["FrictionStudy", "friction_study", "network_torque", "write_friction_study"]


@dataclasses.dataclass(frozen=True)
class FrictionStudy:
    """The study's numbers (arrays per joint, N m or rad) and the signals of its figure."""

    joint_names: tuple[str, ...]
    t_final: float
    rms_error: dict[str, dict[str, float]]  # controller -> {"off": rad, "on": rad}
    share: dict[str, np.ndarray]  # "ARINNSE", "RISE", "network": (n,) share of -tau_fr
    network_correlation: np.ndarray  # (n,) correlation of du_nn with -tau_fr (nan where that torque is constant)
    t: np.ndarray
    friction: np.ndarray  # (T, n) -tau_fr along ARINNSE's friction run, N m
    network_delta: np.ndarray  # (T, n) du_nn, N m
    error_norm: dict[str, dict[str, np.ndarray]]  # controller -> {"off", "on"}: (T,) |q - q_r|, rad


def network_torque(controller, result) -> tuple[np.ndarray, np.ndarray]:
    """ARINNSE's network torque ``u_nn = -integral W_hat^T Psi dt`` along ``result``: ``(u_nn (T, n), ||W_hat|| (T,))``.

    The weights follow (26), ``W_hat_dot = kn (xi Psi gamma^T - kw ||gamma||_1 W_hat)``, whose
    inputs ``alpha = [q, qdot, q_r, qdot_r, qddot_r, U]`` and ``gamma`` are all recorded; the
    replay integrates it by the trapezoidal rule over the result's samples (record every step).
    """
    from phrikit.controllers.base import Measurement
    from phrikit.interaction.admittance import Reference

    arrays = [jnp.asarray(getattr(result, k)) for k in ("q", "qdot", "q_r", "qdot_r", "qddot_r", "U")]
    h = jnp.diff(jnp.asarray(result.t))
    p, n = controller.network.n_nodes, controller.n_joints

    def rates(q, qdot, q_r, qdot_r, qddot_r, U, W):
        ref = Reference(q_r, qdot_r, qddot_r, q_r, None, None)
        _, gamma = filtered_error(Measurement(q, qdot, jnp.zeros(n)), ref, controller.eta)
        Psi = controller.network(jnp.concatenate([q, qdot, q_r, qdot_r, qddot_r, U]))
        dW = controller.kn * (controller.xi * jnp.outer(Psi, gamma) - controller.kw * jnp.sum(jnp.abs(gamma)) * W)
        return dW, W.T @ Psi, Psi, gamma

    @jax.jit
    def replay(arrays, h):
        def step(carry, k):
            W, u = carry
            now = [a[k] for a in arrays]
            nxt = [a[k + 1] for a in arrays]
            dW0, f0, *_ = rates(*now, W)
            # W_hat_dot is linear in W_hat: the implicit trapezoidal step solved in closed form per entry.
            _, _, Psi1, g1 = rates(*nxt, jnp.zeros((p, n)))
            a1 = controller.kn * controller.kw * jnp.sum(jnp.abs(g1))
            W1 = (W + h[k] / 2 * (dW0 + controller.kn * controller.xi * jnp.outer(Psi1, g1))) / (1 + h[k] / 2 * a1)
            f1 = W1.T @ Psi1
            u1 = u - h[k] / 2 * (f0 + f1)
            return (W1, u1), (u1, jnp.sqrt(jnp.sum(W1**2)))

        _, (u, norm) = jax.lax.scan(step, (jnp.zeros((p, n)), jnp.zeros(n)), jnp.arange(h.shape[0]))
        return jnp.concatenate([jnp.zeros((1, n)), u]), jnp.concatenate([jnp.zeros(1), norm])

    u, norm = replay(arrays, h)
    return np.asarray(u), np.asarray(norm)


def _share(delta: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per joint, the regression coefficient of ``delta`` on ``target`` (1: all of ``target``)."""
    den = np.sum(target * target, axis=0)
    return np.where(den > 0, np.sum(delta * target, axis=0) / np.where(den > 0, den, 1.0), np.nan)


def _correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a - a.mean(axis=0), b - b.mean(axis=0)
    den = np.sqrt(np.sum(a * a, axis=0) * np.sum(b * b, axis=0))
    return np.where(den > 0, np.sum(a * b, axis=0) / np.where(den > 0, den, 1.0), np.nan)


def default_path(robot) -> Any:
    """The study's joint path: a sinusoid of 0.2-0.4 rad about the arm's home, 0.5-1.1 rad/s, every joint reversing."""
    from phrikit.trajectories import Sinusoid

    n = robot.n_joints
    home = np.asarray(robot.home, dtype=float)
    amplitude = 0.2 + 0.2 * (np.arange(n) % 2)
    omega = 0.5 + 0.6 * np.arange(n) / max(n - 1, 1)
    return Sinusoid(amplitude=amplitude.tolist(), omega=omega.tolist(), phase=[0.0] * n, offset=home.tolist())


def default_controllers(robot) -> dict[str, Any]:
    """ARINNSE and RISE with panda_hri.yaml's gains (ks = xi = 50, eta = 5), sized for a 7-joint arm."""
    from phrikit.controllers import ARINNSE, RISE, RBFNetwork

    n = robot.n_joints
    network = RBFNetwork.grid(n_nodes=9, n_joints=n, low=-2.0, high=2.0, sigma=3.0, u_scale=20.0)
    return {
        "ARINNSE": ARINNSE(ks=50.0, kw=1.0, kn=1.0, xi=50.0, eta=[5.0] * n, epsilon=1e-3, network=network,
                           n_joints=n),
        "RISE": RISE(ks=50.0, beta=1.0, xi=50.0, eta=[5.0] * n, n_joints=n),
    }


def friction_study(robot=None, *, t_final: float = 10.0, dt: float = 1e-3, path=None, controllers=None,
                   on_run=None) -> FrictionStudy:
    """Run the study (module docstring) on ``robot`` (default the FR3, ``phrikit.franka_fr3()``).

    Parameters
    ----------
    robot : Arm, optional
        An arm with dry friction (``robot.frictionloss`` not None).
    t_final, dt : float
        Run length and RK4 step, s (every step is recorded).
    path : Signal, optional
        The joint path ``q_d(t)``, rad (default :func:`default_path`).
    controllers : dict, optional
        ``{"ARINNSE": ..., "RISE": ...}`` (default :func:`default_controllers`).
    on_run : callable, optional
        Called with a line after each run (progress).
    """
    from phrikit.interaction import JointReference
    from phrikit.robots import franka_fr3
    from phrikit.simulation.entry import simulate

    robot = franka_fr3() if robot is None else robot
    if getattr(robot, "frictionloss", None) is None:
        raise ParameterError("robot", getattr(robot, "name", type(robot).__name__),
                             "an arm with dry joint friction (from_mjcf(..., frictionloss=\"model\") on a file "
                             "whose joints have frictionloss)")
    t_final = v.number("t_final", t_final, positive=True)
    dt = v.number("dt", dt, positive=True)
    controllers = default_controllers(robot) if controllers is None else controllers
    for key in ("ARINNSE", "RISE"):
        if key not in controllers:
            raise ParameterError("controllers", sorted(controllers), "a mapping with ARINNSE and RISE")
    path = default_path(robot) if path is None else path
    reference = JointReference(path)
    # The same arm with zero friction: the same program (a leaf's value changes, not the structure).
    frictionless = eqx.tree_at(lambda a: a.frictionloss, robot, jnp.zeros_like(robot.frictionloss))
    q0 = np.asarray(path.value(0.0))  # on the path at rest: the error starts at -qdot_d(0) only
    runs: dict[str, dict[str, Any]] = {}
    for name in ("ARINNSE", "RISE"):
        controller = controllers[name]
        runs[name] = {}
        for label, arm in (("off", frictionless), ("on", robot)):
            result = simulate(arm, controller, reference, q0=q0, t_final=t_final, dt=dt, save_every=1,
                              on_failure="warn")
            if not result.completed:
                raise ParameterError("friction_study", f"{name} with friction {label}", (
                    f"runs that complete (it stopped: {result.message})"))
            runs[name][label] = result
            if on_run is not None:
                on_run(f"{name}, friction {label}: RMS error {_rms(result):.3g} rad")
    t = runs["ARINNSE"]["on"].t
    qdot_on = {name: runs[name]["on"].qdot for name in runs}
    cancel = {name: -np.asarray(jax.vmap(robot.joint_friction)(jnp.asarray(qdot_on[name]))) for name in runs}
    half = t >= t[0] + (t[-1] - t[0]) / 2
    share = {name: _share((runs[name]["on"].U - runs[name]["off"].U)[half], cancel[name][half]) for name in runs}
    arinnse = controllers["ARINNSE"]
    u_on, norm_on = network_torque(arinnse, runs["ARINNSE"]["on"])
    u_off, _ = network_torque(arinnse, runs["ARINNSE"]["off"])
    recorded = np.asarray(runs["ARINNSE"]["on"].W_hat_norm)
    if not np.allclose(norm_on, recorded, rtol=1e-2, atol=1e-6 + 1e-2 * float(np.max(recorded))):
        raise ParameterError("friction_study.replay", float(np.max(np.abs(norm_on - recorded))),
                             "a network replay within 1 % of the recorded ||W_hat|| (use a smaller dt)")
    delta = u_on - u_off
    share["network"] = _share(delta[half], cancel["ARINNSE"][half])
    return FrictionStudy(
        joint_names=tuple(getattr(robot, "joint_names", ())) or tuple(f"joint{i + 1}" for i in range(robot.n_joints)),
        t_final=t_final,
        rms_error={name: {k: _rms(r) for k, r in runs[name].items()} for name in runs},
        share=share,
        network_correlation=_correlation(delta[half], cancel["ARINNSE"][half]),
        t=np.asarray(t),
        friction=cancel["ARINNSE"],
        network_delta=delta,
        error_norm={name: {k: np.linalg.norm(r.q - r.q_r, axis=1) for k, r in runs[name].items()} for name in runs},
    )


def _rms(result) -> float:
    return float(np.sqrt(np.mean(np.sum((result.q - result.q_r) ** 2, axis=1))))


def table_markdown(study: FrictionStudy) -> str:
    """The study's table: tracking error with and without friction, and the shares of the friction torque."""
    lines = [
        f"Friction study, {study.t_final:g} s (shares over the second half; 1 = the whole friction torque)",
        "",
        "| controller | RMS error, no friction (rad) | RMS error, friction (rad) | ratio |",
        "|---|---|---|---|",
    ]
    for name, e in study.rms_error.items():
        lines.append(f"| {name} | {e['off']:.4g} | {e['on']:.4g} | {e['on'] / e['off']:.3g} |")
    lines += ["", "| joint | ARINNSE dU share | ARINNSE network share | network correlation | RISE dU share |",
              "|---|---|---|---|---|"]
    for i, joint in enumerate(study.joint_names):
        lines.append(f"| {joint} | {study.share['ARINNSE'][i]:.3g} | {study.share['network'][i]:.3g} | "
                     f"{study.network_correlation[i]:.3g} | {study.share['RISE'][i]:.3g} |")
    return "\n".join(lines) + "\n"


def write_friction_study(study: FrictionStudy, out: str | Path, *, figure: bool = True) -> list[Path]:
    """Write ``friction_study.md``, ``friction_study.json`` and (``figure``) ``friction_study.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "friction_study.md", out / "friction_study.json"]
    written[0].write_text(table_markdown(study))
    numbers = {
        "t_final": study.t_final, "joints": list(study.joint_names), "rms_error_rad": study.rms_error,
        "share": {k: np.asarray(val).tolist() for k, val in study.share.items()},
        "network_correlation": study.network_correlation.tolist(),
    }
    written[1].write_text(json.dumps(numbers, indent=2) + "\n")
    if figure:
        written.append(plot_friction_study(study, out / "friction_study.png"))
    return written


def plot_friction_study(study: FrictionStudy, path: str | Path) -> Path:
    """Per joint: the torque cancelling the friction against what ARINNSE's network adds; the tracking errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from phrikit.analysis.plots import save_png

    n = len(study.joint_names)
    fig, axes = plt.subplots(n + 1, 1, figsize=(8, 1.6 * (n + 1)), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axes[:n]):
        ax.plot(study.t, study.friction[:, i], color="0.3", lw=1.0, label=r"$-\tau_{fr}$ (friction to cancel)")
        ax.plot(study.t, study.network_delta[:, i], color="C0", lw=1.0, label=r"$\Delta u_{nn}$ (network, on - off)")
        ax.set_ylabel(f"{study.joint_names[i]}\nN m", fontsize=8)
    axes[0].legend(fontsize=7, loc="upper right")
    ax = axes[n]
    for k, (name, errors) in enumerate(study.error_norm.items()):
        ax.plot(study.t, errors["on"], color=f"C{k + 1}", lw=1.0, label=f"{name}, friction")
        ax.plot(study.t, errors["off"], color=f"C{k + 1}", lw=0.8, ls="--", label=f"{name}, none")
    ax.set_ylabel(r"$\|q - q_r\|$, rad", fontsize=8)
    ax.set_xlabel("t, s")
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    save_png(fig, path, dpi=110)  # laid out once (its constrained layout)
    plt.close(fig)
    return Path(path)
