"""franky-sim, libfranka's network protocol on loopback with MuJoCo physics, as a child process.

:class:`SimulatedFranka` starts ``python -m phrikit.hardware.franka_sim`` (one
simulated FR3 on a loopback address) and stops it again: the stand-in for a
robot in the tests, the benchmark and a first try of ``phrikit robot run``
without one. The simulator adds the robot's gravity model to every torque
command, as the robot does, and reports ``O_F_ext_hat_K`` as zero. A scripted
push (``push=``) is applied in its physics at the tool centre point (the hand's
TCP, 0.1034 m along the hand's z axis) as a half-sine pulse in motion time (the
time since the first torque command), and the force applied at every step is
written to ``push_log`` when the process ends. Needs the ``[robot]`` extra.
Units: SI (rad, N, s).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["SimulatedFranka"]

#: Offset of the tool centre point from franky-sim's ``hand`` body, in the hand's frame, m.
TCP_OFFSET = (0.0, 0.0, 0.1034)
READY = "phrikit-franka-sim ready"


class SimulatedFranka:
    """A franky-sim server in a child process (a context manager).

    Parameters
    ----------
    host : str
        Loopback address to serve on (default ``127.0.0.1``; another ``127.x.y.z`` for a second one).
    q0 : (7,) array_like, optional
        Start joint angles, rad (default franky-sim's ``(0, 0, 0, -1.57, 0, 1.57, 0.785)``).
    push : (amplitude (3,), t_start, t_end), optional
        Half-sine force pulse on the TCP, N, between ``t_start`` and ``t_end`` s of motion time.
    push_log : path, optional
        Where the child writes ``t`` (motion time of each step, s) and ``F`` (the force applied, N).
    startup_timeout : float
        Seconds to wait for the server to listen (default 60: the first import of MuJoCo and
        pinocchio on a cold disk).
    """

    def __init__(self, host: str = "127.0.0.1", q0=None, push=None, push_log=None, startup_timeout: float = 60.0):
        # Run as a script, not as phrikit.hardware.franka_sim: the child then imports neither phrikit nor JAX.
        args = [sys.executable, str(Path(__file__)), "--host", host]
        if q0 is not None:
            args += ["--q0", *(repr(float(x)) for x in q0)]
        if push is not None:
            amplitude, t0, t1 = push
            args += ["--push", *(repr(float(x)) for x in (*amplitude, t0, t1))]
        if push_log is not None:
            args += ["--push-log", str(push_log)]
        self.host = host
        self.process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + startup_timeout
        lines = []
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line and self.process.poll() is not None:
                break
            lines.append(line)
            if READY in line:
                return
        self.close()
        raise RuntimeError(f"franky-sim did not start on {host}: {''.join(lines[-5:]).strip()}")

    @property
    def pid(self) -> int:
        return self.process.pid

    def pause(self) -> None:
        """Freeze the simulator (SIGSTOP): the robot stops sending states, as a cut cable does."""
        os.kill(self.process.pid, signal.SIGSTOP)

    def resume(self) -> None:
        os.kill(self.process.pid, signal.SIGCONT)

    def close(self) -> None:
        """Stop the child (SIGINT, then SIGKILL after 10 s) and reap it."""
        if self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGCONT)
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(10.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()

    def __enter__(self) -> SimulatedFranka:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _serve(host: str, q0, push, push_log) -> None:
    import franky_sim
    import mujoco
    from franky_sim.mujoco_simulator import MujocoSimulator

    steps: list[int] = [0]
    forces: list[np.ndarray] = []
    with MujocoSimulator() as sim:
        robot = sim.add_robot(**({} if q0 is None else {"initial_q": tuple(q0)}))
        command, nested = robot.torque_control, [False]

        def counted(*args, **kwargs):
            # Motion time: one simulator step (1 ms) per torque command received from the client; the server's
            # own holding controller (joint position or velocity control) reaches torque_control too.
            if not nested[0]:
                steps[0] += 1
            return command(*args, **kwargs)

        def holding(control):
            def wrapped(*args, **kwargs):
                nested[0] = True
                try:
                    return control(*args, **kwargs)
                finally:
                    nested[0] = False

            return wrapped

        robot.torque_control = counted
        robot.joint_position_control = holding(robot.joint_position_control)
        robot.joint_velocity_control = holding(robot.joint_velocity_control)
        if push is not None:
            amplitude, t0, t1 = np.asarray(push[:3]), push[3], push[4]

            def apply_push(s):
                t = steps[0] * 1e-3
                F = amplitude * np.sin(np.pi * (t - t0) / (t1 - t0)) if t0 <= t <= t1 else np.zeros(3)
                body = mujoco.mj_name2id(s.model, mujoco.mjtObj.mjOBJ_BODY, "robot0_hand")
                R = s.data.xmat[body].reshape(3, 3)
                point = s.data.xpos[body] + R @ np.asarray(TCP_OFFSET)
                s.data.xfrc_applied[body, :3] = F
                s.data.xfrc_applied[body, 3:] = np.cross(point - s.data.xipos[body], F)
                if steps[0]:
                    forces.append(np.concatenate([[t], F]))

            sim.register_pre_step_callback(apply_push)
        with franky_sim.SimulationServer(sim, hostname_candidates=[host]) as server:
            print(READY, flush=True)
            try:
                server.run_forever()
            except KeyboardInterrupt:
                pass
    if push_log is not None:
        rows = np.array(forces).reshape(-1, 4)
        np.savez(Path(push_log), t=rows[:, 0], F=rows[:, 1:])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="One simulated FR3 (franky-sim) on a loopback address.")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--q0", type=float, nargs=7)
    parser.add_argument("--push", type=float, nargs=5, metavar=("FX", "FY", "FZ", "T_START", "T_END"))
    parser.add_argument("--push-log")
    args = parser.parse_args(argv)
    _serve(args.host, args.q0, args.push, args.push_log)


if __name__ == "__main__":
    main()
