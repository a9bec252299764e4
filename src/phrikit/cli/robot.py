"""``phrikit robot``: an experiment's controller side on a Franka (see docs/robot.md).

``phrikit robot run FILE --robot-ip IP`` runs the preflight (one line per
problem; ``--dry-run`` stops after it), then the controller at 1 kHz, and
writes the log into ``--out``; ``phrikit robot compare LOG`` replays the log's
experiment on phrikit's digital loop from the logged start state and prints
the differences. :func:`register` adds the group to the ``phrikit`` app.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.text import Text

from phrikit.cli.common import OutOption, check_out, errors_to_exit, resolve_experiment_file, stderr

__all__ = ["register", "robot_app"]

robot_app = typer.Typer(
    name="robot", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None,
    help="A real Franka: phrikit robot run FILE --robot-ip IP; phrikit robot compare LOG.",
)


@robot_app.command(name="run")
@errors_to_exit
def run_cmd(
    file: Annotated[str, typer.Argument(help="An experiment file whose robot is franka_fr3 or franka_panda.")],
    robot_ip: Annotated[str, typer.Option("--robot-ip", help="The robot's FCI address (franky-sim: 127.0.0.1).")],
    duration: Annotated[
        float | None, typer.Option("--duration", help="Run length, s (default the file's t_final).")
    ] = None,
    out: OutOption = Path("results-robot"),
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Stop after the preflight.")] = False,
    controller: Annotated[
        str | None, typer.Option("--controller", help="The controller's label (default the file's first).")
    ] = None,
    force: Annotated[
        str, typer.Option("--force", help="Human force from 'robot' (O_F_ext_hat_K) or 'observer' (momentum).")
    ] = "robot",
    no_realtime: Annotated[
        bool, typer.Option("--no-realtime", help="Do not ask for real-time scheduling (a simulator only).")
    ] = False,
    no_observer: Annotated[
        bool, typer.Option("--no-observer", help="Skip the momentum observer (not with --force observer).")
    ] = False,
) -> None:
    """Run the preflight, then the experiment's controller on the robot; the log goes into OUT."""
    import jax

    from phrikit.hardware import PreflightError, run_on_robot
    from phrikit.hardware.franka import CTRL_C

    # Every compiled tick runs in the calling thread (the control loop's), not in JAX's thread pool.
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    console = stderr()
    path = resolve_experiment_file(file)
    if not dry_run:
        check_out(out)
    try:
        run = run_on_robot(path, robot_ip, controller=controller, duration=duration, out=None if dry_run else out,
                           dry_run=dry_run, force=force, realtime=not no_realtime, observer=not no_observer,
                           echo=console.print)
    except PreflightError:
        # Its lines are printed already, one per problem.
        console.print(Text("error: preflight failed; the robot did not move", style="bold red"), soft_wrap=True)
        raise typer.Exit(2) from None
    if run.path is not None:
        console.print(f"log: {run.path}", soft_wrap=True)
    if run.stop == CTRL_C:
        raise typer.Exit(130)  # as every phrikit command ends on Ctrl-C
    if run.stop:
        raise typer.Exit(1)


@robot_app.command(name="compare")
@errors_to_exit
def compare_cmd(
    log: Annotated[Path, typer.Argument(help="A log written by phrikit robot run (.npz).")],
    experiment: Annotated[
        str | None, typer.Option("--experiment", help="Its experiment file (default: the one the log names).")
    ] = None,
) -> None:
    """Replay LOG's experiment on phrikit's digital loop from the logged start state; print the differences."""
    from phrikit.hardware import replay

    _, report = replay(log, experiment)
    for key, value in report.items():
        typer.echo(f"{key}: {value:.6g}")


def register(app: typer.Typer) -> None:
    """Add ``phrikit robot`` and its sub-commands to ``app``."""
    app.add_typer(robot_app)
