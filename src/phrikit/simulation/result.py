"""Result objects: time series as NumPy arrays, metrics, plots, save and load."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from phrikit.analysis import metrics as _metrics
from phrikit.errors import ParameterError

__all__ = ["BatchResult", "DigitalResult", "SimulationResult"]

#: Recorded channels and their units, in the order of :class:`~phrikit.simulation.system.Sample`.
CHANNELS: dict[str, str] = {
    "q": "rad",
    "qdot": "rad/s",
    "q_r": "rad",
    "qdot_r": "rad/s",
    "qddot_r": "rad/s^2",
    "q_d": "rad",
    "x": "m",
    "x_r": "m",
    "x_d": "m",
    "U": "N m",
    "tau": "N m",
    "F_h": "N",
    "W_hat_norm": "N m/s",
    "beta": "N m/s",
}

#: Prefix of the outer loop's recorded signals (:attr:`SimulationResult.outer`) in a saved file and in
#: :attr:`BatchResult.series`.
OUTER_PREFIX = "outer."


def outer_series(samples, n_valid: int | None = None, pick=np.asarray) -> dict[str, np.ndarray]:
    """The outer loop's recorded signals of a recorded :class:`~phrikit.simulation.system.Sample`,
    as NumPy arrays cut to ``n_valid`` rows (``pick`` selects a run of a batch)."""
    outer = samples.outer
    if outer is None:
        return {}
    return {k: val[:n_valid] for k, val in outer.split(pick(outer.flat)).items()}


@dataclasses.dataclass(frozen=True)
class SimulationResult:
    """One run's time series, cut at the last valid sample if the run stopped early.

    Attributes
    ----------
    t : (T,) time, s
    q, qdot, q_r, qdot_r, qddot_r, q_d : (T, n) joint signals (rad, rad/s, rad/s^2)
    x, x_r, x_d : (T, m) end-effector position, its reference and the desired path, m
    U : (T, n) controller output ``U = tau - tau_f``, N m
    tau : (T, n) actuator torque, N m
    F_h : (T, m) human force on the end-effector, N
    W_hat_norm : (T,) Frobenius norm of the network weights, N m/s (0 without a network)
    beta : (T,) robust gain, N m/s for RISE and ARINNSE (it multiplies sign(gamma) inside the integral
        of U); SMC reports its switching gain, which acts on U directly, in N m
    status : "completed", "diverged", "singular_reference", "joint_limit" or (digital loop) "packet_loss"
    message : human-readable account of how the run ended
    info : metadata (controller, dt, t_final, ...)
    outer : dict of (T, ...) arrays the outer loop recorded besides the reference (the
        cooperation mode, the safety layer's factors, ...: each stage documents its own; empty
        for an outer loop without such stages)
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    q_r: np.ndarray
    qdot_r: np.ndarray
    qddot_r: np.ndarray
    q_d: np.ndarray
    x: np.ndarray
    x_r: np.ndarray
    x_d: np.ndarray
    U: np.ndarray
    tau: np.ndarray
    F_h: np.ndarray
    W_hat_norm: np.ndarray
    beta: np.ndarray
    status: str = "completed"
    message: str = ""
    info: dict[str, Any] = dataclasses.field(default_factory=dict)
    outer: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    @property
    def F_env(self) -> np.ndarray:
        """``(T, 3)`` the environment's force on the end-effector, N, world frame, at each sample.

        Recorded by the MuJoCo plant (``signals["F_env"]`` of its
        :class:`DigitalResult`: the contact planes' total force); the JAX
        plant has no environment, so it is zero there.
        """
        recorded = getattr(self, "signals", {}).get("F_env")
        return np.zeros((self.t.shape[0], 3)) if recorded is None else recorded

    @property
    def error(self) -> np.ndarray:
        """Tracking error ``e = q - q_r``, rad (the paper's (11))."""
        return self.q - self.q_r

    def metrics(self, window: float = 2.0) -> dict[str, dict[str, float]]:
        """docs/model.md section 6 indices per joint; see :func:`phrikit.analysis.performance_indices`."""
        return _metrics.performance_indices(self, window)

    def plot(self, kind: str = "overview", ax=None):
        """Plot the run; see :func:`phrikit.analysis.plots.plot_result` for ``kind``."""
        from phrikit.analysis.plots import plot_result

        return plot_result(self, kind=kind, ax=ax)

    def _arrays(self) -> dict[str, np.ndarray]:
        """The arrays :meth:`save` writes, by their names in the file."""
        arrays = {name: getattr(self, name) for name in ("t", *CHANNELS)}
        arrays.update({OUTER_PREFIX + k: val for k, val in self.outer.items()})
        return arrays

    def _meta(self) -> dict[str, Any]:
        return {"status": self.status, "message": self.message, "info": self.info}

    def save(self, path: str | Path) -> Path:
        """Write the result to a ``.npz`` file (arrays plus JSON metadata); return the file's path.

        NumPy appends ``.npz`` when ``path`` lacks it. The folder must exist:
        a missing one is far more often a mistyped path than a wish for a new
        tree, so it is a :class:`~phrikit.errors.ParameterError` naming the
        folder rather than a silently created directory.
        """
        path = Path(path)
        if not path.parent.is_dir():
            raise ParameterError("path", str(path), f"a file in an existing folder ({path.parent} is not one)")
        try:
            np.savez_compressed(path, **self._arrays(), _meta=np.array(json.dumps(self._meta())))
        except OSError as err:
            raise ParameterError("path", str(path), f"a writable file ({err.strerror or err})") from None
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a result written by :meth:`save`: a :class:`DigitalResult` where it has a digital run's signals.

        Anything else at ``path`` (nothing, a folder, a file that is not an
        ``.npz`` archive, an archive without phrikit's channels) is one
        :class:`~phrikit.errors.ParameterError` naming the path.
        """
        path = Path(path)
        wanted = "an existing .npz file written by SimulationResult.save"
        if not path.is_file():
            what = "a folder" if path.is_dir() else "nothing"
            raise ParameterError("path", str(path), f"{wanted} (found {what} there)")
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            # A file NumPy cannot read (text, a pickle, a truncated archive).
            raise ParameterError("path", str(path), f"{wanted} (it is not a NumPy archive)") from None
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ParameterError("path", str(path), f"{wanted} (it holds a single .npy array)")
        with data:
            missing = [k for k in ("t", *CHANNELS, "_meta") if k not in data]
            if missing:
                raise ParameterError("path", str(path), f"a phrikit result file (missing {missing})")
            try:
                arrays = {k: data[k] for k in ("t", *CHANNELS)}
                outer = {k[len(OUTER_PREFIX):]: data[k] for k in data.files if k.startswith(OUTER_PREFIX)}
                signals = {k[len("digital_"):]: data[k] for k in data.files if k.startswith("digital_")}
                meta = json.loads(str(data["_meta"]))
                status, message, info = meta["status"], meta["message"], meta["info"]
            except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
                raise ParameterError("path", str(path), f"{wanted} (its contents are damaged)") from None
        if signals or issubclass(cls, DigitalResult):
            # A digital run's file keeps what the controller saw, and the MuJoCo plant's contact force.
            return DigitalResult(**arrays, status=status, message=message, info=info, outer=outer, signals=signals)
        return cls(**arrays, status=status, message=message, info=info, outer=outer)


@dataclasses.dataclass(frozen=True)
class DigitalResult(SimulationResult):
    """A :class:`SimulationResult` of a digital run, with what the controller saw and sent.

    ``t`` is the controller's clock; ``q``, ``qdot`` and ``F_h`` are the true
    plant signals at the start of each period, ``U`` the law's output, ``tau``
    the torque the plant received during the period. ``signals`` holds the
    :class:`~phrikit.digital.core.DigitalSignals` channels (units in
    :data:`phrikit.digital.core.SIGNALS`): ``t_true``, ``q_meas``,
    ``qdot_meas``, ``F_meas``, ``tau_request``, ``tau_command``, ``excess``, ``lost``
    (the time the command was limited is ``T_s`` times the number of
    samples where ``excess`` is not 0), and on the MuJoCo plant ``F_env``
    (N, world frame: the contact force, :attr:`SimulationResult.F_env`).
    All are saved and loaded with the result (as ``digital_<name>``).
    """

    signals: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        arrays = self._arrays()
        arrays.update({f"digital_{k}": val for k, val in self.signals.items()})
        np.savez_compressed(path, **arrays, _meta=np.array(json.dumps(self._meta())))
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


@dataclasses.dataclass(frozen=True)
class BatchResult:
    """Many runs of one problem: decimated series, online metrics, final states.

    Attributes
    ----------
    t : (T,) saved sample times, s (shared by all runs)
    series : dict of (B, T, ...) arrays, the channels of :data:`CHANNELS`, and the outer loop's
        signals (:attr:`SimulationResult.outer`) under ``"outer." + name``; on the MuJoCo plant
        also ``"F_env"`` (the contact force, N, world frame; :attr:`SimulationResult.F_env`)
    status : (B,) status string per run
    metrics : dict of (B, n) arrays ``E2a_e, Ema, E2a_U, max_e, max_U``
        from full-resolution online accumulators (NaN for runs that stopped)
    final_q, final_qdot : (B, n) state at the final time (last valid state for stopped runs)
    messages : (B,) how each run ended
    """

    t: np.ndarray
    series: dict[str, np.ndarray]
    status: np.ndarray
    metrics: dict[str, np.ndarray]
    final_q: np.ndarray
    final_qdot: np.ndarray
    messages: tuple[str, ...]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return self.status.shape[0]

    @property
    def n_completed(self) -> int:
        return int(np.sum(self.status == "completed"))

    def run(self, i: int) -> SimulationResult:
        """Run ``i`` as a :class:`SimulationResult` on the saved grid, cut if it stopped (a
        :class:`DigitalResult` with the contact force in its ``signals`` on the MuJoCo plant)."""
        if not -len(self) <= i < len(self):
            raise ParameterError("i", i, f"an index in [0, {len(self)})")
        keep = int(self.info["n_valid"][i])
        arrays = {k: self.series[k][i, :keep] for k in CHANNELS}
        outer = {k[len(OUTER_PREFIX):]: v[i, :keep] for k, v in self.series.items() if k.startswith(OUTER_PREFIX)}
        kw = dict(t=self.t[:keep], **arrays, status=str(self.status[i]), message=self.messages[i],
                  info={k: val for k, val in self.info.items() if k != "n_valid"}, outer=outer)
        if "F_env" in self.series:
            return DigitalResult(**kw, signals={"F_env": self.series["F_env"][i, :keep]})
        return SimulationResult(**kw)
