"""Shared helpers for the phrikit test suite.

JAX compiles each new simulation configuration once (1-3 s on CPU). The
compiled cores are cached per process by ``eqx.filter_jit``, keyed on the
pytree structure and the static grid (``dt``, ``t_final``, ``save_every``,
...), so tests that share the constants below share compilations across
files too.
"""

from __future__ import annotations

import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import phrikit as pk
from phrikit.controllers import ControlInfo, Controller
from phrikit.simulation import CHANNELS

# A shell's background job (bash without job control: `.ci/run &`) starts with SIGINT ignored, and every process
# it starts inherits that; the Ctrl-C tests (test_cli.py, test_sweep.py) need it handled, as in a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

#: The short horizon most simulator tests use (s) and the default step.
T_SHORT = 2.0
DT = 1e-3

#: docs/model.md section 2 parameters of the paper's arm.
B1, B2, B3, GRAV = 3.473, 0.196, 0.242, 9.8
L1, L2 = 0.26, 0.286


class ZeroTorque(Controller):
    """A controller that applies no torque: the plant alone, for energy tests."""

    @property
    def n_joints(self) -> int:
        return 2

    def init(self, t0, measurement, reference):
        return ()

    def __call__(self, t, state, measurement, reference):
        return jnp.zeros(2), (), ControlInfo(jnp.zeros(()), jnp.zeros(()))


def wrap_angle(a):
    """Map angles to (-pi, pi]."""
    return np.angle(np.exp(1j * np.asarray(a)))


def assert_results_close(a, b, rtol=1e-12, channels=("t", *CHANNELS)):
    """Every channel of ``a`` equals ``b`` to ``rtol``, relative to the channel's scale.

    Vectorised (``vmap``) and single runs may differ in the last bits, since
    XLA fuses them differently; values near zero are compared against the
    largest magnitude in the channel.
    """
    for name in channels:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape, f"{name}: shape {x.shape} != {y.shape}"
        scale = max(float(np.max(np.abs(y), initial=0.0)), 1e-300)
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * scale, err_msg=name)


@pytest.fixture(scope="session")
def robot():
    return pk.TwoLinkArm()


@pytest.fixture(scope="session")
def tracking_reference():
    """docs/model.md section 7, test 1: ``q_r = q_d = [sin t, cos t]``."""
    return pk.JointReference(pk.paper_tracking_trajectory())


#: JAX's persistent-cache folder when the session started (None: no folder, so no stored simulators either).
_CACHE_DIR_AT_START = jax.config.jax_compilation_cache_dir


@pytest.fixture(autouse=True)
def _cache_folder_as_found():
    """A command run in-process (:func:`invoke`) sets JAX's persistent-cache folder for the whole worker process,
    and with it phrikit's stored simulators (simulation/programs.py), which every later test of that worker
    would then export and write, one new structure after another (+30 % on test_experiments.py after
    test_cli.py, measured). Each test that wants the folder sets it; afterwards it is put back."""
    yield
    if jax.config.jax_compilation_cache_dir != _CACHE_DIR_AT_START:
        jax.config.update("jax_compilation_cache_dir", _CACHE_DIR_AT_START)


def invoke(*args):
    """The ``phrikit`` command in-process (typer's test runner), exceptions not caught."""
    from typer.testing import CliRunner

    from phrikit.cli.main import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def assert_clean_failure(result, *expected: str) -> None:
    """Exit status 2, one red line naming the problem, no traceback."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    for part in expected:
        assert part in lines[0], lines[0]


#: A small 3-joint MJCF arm with a tool site (tests of n-joint controllers, files and figures).
THREE_JOINT_XML = """<mujoco model="three"><worldbody>
  <body name="l1" pos="0 0 0.1"><joint name="j1" axis="0 0 1" damping="0.5" armature="0.1"/>
    <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1.0"/>
    <body name="l2" pos="0.3 0 0"><joint name="j2" axis="0 1 0" damping="0.5" armature="0.1"/>
      <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.025" mass="0.7"/>
      <body name="l3" pos="0.25 0 0"><joint name="j3" axis="0 1 0" damping="0.5" armature="0.1"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" mass="0.4"/><site name="tool" pos="0.2 0 0"/>
      </body></body></body>
</worldbody></mujoco>"""


def two_hinge_xml(range1: str, range2: str, *, radian: bool = True, joint_extra: str = "") -> str:
    """A two-hinge MJCF arm (tool site at 0.9 m) with joint ranges ``range1``, ``range2`` (as the file writes them).

    ``radian=False`` leaves out ``<compiler angle="radian"/>``, so MuJoCo reads the ranges in degrees;
    ``joint_extra`` adds attributes to both joints (an actuator force range).
    """
    compiler = '<compiler angle="radian"/>' if radian else ""
    return f"""<mujoco model="two_hinge">
  {compiler}
  <worldbody>
    <body name="l1">
      <joint name="j1" type="hinge" axis="0 1 0" range="{range1}" limited="true" {joint_extra}/>
      <inertial pos="0.25 0 0" mass="2" diaginertia="0.01 0.04 0.04"/>
      <body name="l2" pos="0.5 0 0">
        <joint name="j2" type="hinge" axis="0 1 0" range="{range2}" limited="true" {joint_extra}/>
        <inertial pos="0.2 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <site name="tool" pos="0.4 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


#: The files that take longest (mostly compilation, measured on 2 cores), started first: with one file per
#: worker (``--dist loadfile``), a long file started last is a tail that one worker runs alone.
LONGEST_FIRST = (
    "test_matrix.py", "test_experiments.py", "test_sandbox_browser.py", "test_mujoco_plant.py", "test_sweep.py",
    "test_diffik.py", "test_arms.py", "test_digital_study.py", "test_safety_layer.py", "test_operator_digital.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
