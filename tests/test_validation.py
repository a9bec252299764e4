"""Bad parameters: each raises one ParameterError naming the field, the value and what is allowed.

Covers controller gains, admittance matrices, arm parameters and the
arguments of simulate(). Every check runs in Python before anything is
compiled, so these tests are cheap. An unknown keyword is Python's TypeError.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import phrikit as pk
from phrikit.errors import ParameterError

NAN = float("nan")
ROBOT = pk.TwoLinkArm()
REF = pk.JointReference(pk.paper_tracking_trajectory())
PATH = pk.Constant([0.3, 0.3])


def sim(**kw):
    args = dict(q0=[0.0, 1.0], t_final=1.0)
    args.update(kw)
    robot = args.pop("robot", ROBOT)
    ctrl = args.pop("controller", pk.PDGravity())
    ref = args.pop("reference", REF)
    return pk.simulate(robot, ctrl, ref, **args)


# (id, thunk, field, repr of the value as the message shows it, fragment of "allowed")
CASES = [
    # controller gains
    ("arinnse-ks-negative", lambda: pk.ARINNSE(ks=-1.0), "ks", "-1.0", "> 0"),
    ("arinnse-ks-zero", lambda: pk.ARINNSE(ks=0.0), "ks", "0.0", "> 0"),
    ("arinnse-ks-nan", lambda: pk.ARINNSE(ks=NAN), "ks", "nan", "finite"),
    ("arinnse-xi-negative", lambda: pk.ARINNSE(xi=-20.0), "xi", "-20.0", "> 0"),
    ("arinnse-eta-negative", lambda: pk.ARINNSE(eta=-1.5), "eta", "-1.5", "> 0"),
    ("arinnse-eta-one-negative", lambda: pk.ARINNSE(eta=[1.5, -1.5]), "eta", "[1.5, -1.5]", "> 0"),
    ("arinnse-eta-wrong-length", lambda: pk.ARINNSE(eta=[1.5, 1.5, 1.5]), "eta", "[1.5, 1.5, 1.5]", "length 2"),
    ("arinnse-kn-negative", lambda: pk.ARINNSE(kn=-1.0), "kn", "-1.0", ">= 0"),
    ("arinnse-kw-negative", lambda: pk.ARINNSE(kw=-1.0), "kw", "-1.0", ">= 0"),
    ("arinnse-epsilon-negative", lambda: pk.ARINNSE(epsilon=-1e-3), "epsilon", "-0.001", ">= 0"),
    ("rise-beta-negative", lambda: pk.RISE(beta=-5.8), "beta", "-5.8", ">= 0"),
    ("rise-ks-negative", lambda: pk.RISE(ks=-20.0), "ks", "-20.0", "> 0"),
    ("rise-xi-negative", lambda: pk.RISE(xi=-1.0), "xi", "-1.0", "> 0"),
    ("rise-eta-negative", lambda: pk.RISE(eta=-1.5), "eta", "-1.5", "> 0"),
    ("smc-beta-negative", lambda: pk.SMC(beta=-1.5), "beta", "-1.5", ">= 0"),
    ("smc-lam-negative", lambda: pk.SMC(lam=-5.0), "lam", "-5.0", "> 0"),
    ("smc-boundary-negative", lambda: pk.SMC(boundary_layer=-0.1), "boundary_layer", "-0.1", ">= 0"),
    ("pd-kp-negative", lambda: pk.PDGravity(kp=-400.0), "kp", "-400.0", "> 0"),
    ("pd-kd-negative", lambda: pk.PDGravity(kd=[40.0, -1.0]), "kd", "[40.0, -1.0]", "> 0"),
    # admittance matrices
    (
        "md-not-positive-definite",
        lambda: pk.CartesianAdmittance(PATH, [[1.0, 0.0], [0.0, -1.0]], 10.0, 1.0),
        "Md", "[[1.0, 0.0], [0.0, -1.0]]", "positive definite",
    ),
    ("md-zero", lambda: pk.CartesianAdmittance(PATH, 0.0, 10.0, 1.0), "Md", "0.0", "positive definite"),
    (
        "md-asymmetric",
        lambda: pk.CartesianAdmittance(PATH, [[1.0, 0.5], [0.0, 1.0]], 10.0, 1.0),
        "Md", "[[1.0, 0.5], [0.0, 1.0]]", "symmetric",
    ),
    (
        "md-wrong-shape",
        lambda: pk.CartesianAdmittance(PATH, [1.0, 2.0, 3.0], 10.0, 1.0),
        "Md", "[1.0, 2.0, 3.0]", "2x2",
    ),
    ("cd-negative", lambda: pk.CartesianAdmittance(PATH, 10.0, -1.0, 1.0), "Cd", "-1.0", "semidefinite"),
    (
        "gd-indefinite",
        lambda: pk.CartesianAdmittance(PATH, 10.0, 10.0, [[1.0, 2.0], [2.0, 1.0]]),
        "Gd", "[[1.0, 2.0], [2.0, 1.0]]", "semidefinite",
    ),
    (
        "joint-md-asymmetric",
        lambda: pk.JointAdmittance(pk.paper_tracking_trajectory(), [[1.0, 0.5], [0.0, 1.0]], 1.0, 1.0),
        "Md", "[[1.0, 0.5], [0.0, 1.0]]", "symmetric",
    ),
    ("cartesian-path-not-signal", lambda: pk.CartesianAdmittance([0.3, 0.3], 1.0, 1.0, 1.0), "path", "[0.3, 0.3]",
     "Signal"),
    ("joint-trajectory-not-signal", lambda: pk.JointReference([0.0, 1.0]), "trajectory", "[0.0, 1.0]", "Signal"),
    # arm
    ("b3-squared-ge-b1-b2", lambda: pk.TwoLinkArm(b1=1.0, b2=1.0, b3=1.0), "b3", "1.0", "b3^2 < b1*b2"),
    ("b3-too-large-for-paper-arm", lambda: pk.TwoLinkArm(b3=0.9), "b3", "0.9", "positive definite"),
    ("b1-negative", lambda: pk.TwoLinkArm(b1=-3.473), "b1", "-3.473", "> 0"),
    ("l1-zero", lambda: pk.TwoLinkArm(l1=0.0), "l1", "0.0", "> 0"),
    ("singularity-margin-above-one", lambda: pk.TwoLinkArm(singularity_margin=1.5), "singularity_margin", "1.5",
     "(0, 1)"),
    # simulate() arguments
    ("dt-zero", lambda: sim(dt=0.0), "dt", "0.0", "> 0"),
    ("dt-negative", lambda: sim(dt=-1e-3), "dt", "-0.001", "> 0"),
    ("t-final-not-multiple", lambda: sim(t_final=1.0004), "t_final", "1.0004", "whole number"),
    ("t-final-negative", lambda: sim(t_final=-1.0), "t_final", "-1.0", "> 0"),
    ("q0-wrong-shape", lambda: sim(q0=[0.0, 1.0, 2.0]), "q0", "[0.0, 1.0, 2.0]", "length 2"),
    ("q0-matrix", lambda: sim(q0=[[0.0, 1.0]]), "q0", "[[0.0, 1.0]]", "length 2"),
    ("q0-nan", lambda: sim(q0=[NAN, 1.0]), "q0", "[nan, 1.0]", "finite"),
    ("qdot0-wrong-shape", lambda: sim(qdot0=[0.0]), "qdot0", "[0.0]", "length 2"),
    # A per-call vector has exactly n entries: no scalar broadcast (gains keep theirs).
    ("q0-scalar", lambda: sim(q0=0.5), "q0", "0.5", "length 2"),
    ("qdot0-scalar", lambda: sim(qdot0=0.0), "qdot0", "0.0", "length 2"),
    # Strings and booleans are never numbers, as in the experiment files.
    ("q0-booleans", lambda: sim(q0=[True, False]), "q0", "[True, False]", "not a string or a boolean"),
    ("dt-string", lambda: sim(dt="0.001"), "dt", "'0.001'", "not a string or a boolean"),
    ("t-final-string", lambda: sim(t_final="1"), "t_final", "'1'", "not a string or a boolean"),
    ("t0-boolean", lambda: sim(t0=False), "t0", "False", "not a string or a boolean"),
    ("arinnse-ks-boolean", lambda: pk.ARINNSE(ks=True), "ks", "True", "not a string or a boolean"),
    ("arinnse-eta-numpy-bool", lambda: pk.ARINNSE(eta=np.array([True, True])), "eta", "array([ True,  True])",
     "not a string or a boolean"),
    ("rise-beta-string", lambda: pk.RISE(beta="5.8"), "beta", "'5.8'", "not a string or a boolean"),
    ("md-string", lambda: pk.CartesianAdmittance(PATH, "10", 10.0, 1.0), "Md", "'10'", "not a string or a boolean"),
    ("l1-boolean", lambda: pk.TwoLinkArm(l1=True), "l1", "True", "not a string or a boolean"),
    ("save-every-not-dividing", lambda: sim(save_every=3), "save_every", "3", "dividing the 1000 steps"),
    ("save-every-zero", lambda: sim(save_every=0), "save_every", "0", "positive integer"),
    ("on-failure-unknown", lambda: sim(on_failure="explode"), "on_failure", "'explode'", "'raise', 'warn', 'ignore'"),
    ("metrics-window-zero", lambda: sim(metrics_window=0.0), "metrics_window", "0.0", "> 0"),
    ("unroll-zero", lambda: sim(unroll=0), "unroll", "0", ">= 1"),
    (
        "trajectory-wrong-dimension",
        lambda: sim(reference=pk.JointReference(pk.Sinusoid(amplitude=1.0, dim=3))),
        "trajectory", "<Sinusoid of dim 3>", "dimension 2",
    ),
    (
        "path-wrong-dimension",
        lambda: sim(reference=pk.CartesianAdmittance(pk.Constant([0.3, 0.3, 0.0]), 1.0, 1.0, 1.0)),
        "path", "<Constant of dim 3>", "dimension 2",
    ),
    (
        "disturbance-wrong-dimension",
        lambda: sim(interaction=pk.Interaction(disturbance=pk.Constant([1.0, 2.0, 3.0]))),
        "interaction.disturbance", "<signal of dimension 3>", "dimension 2",
    ),
    (
        "human-force-wrong-dimension",
        lambda: sim(interaction=pk.Interaction(human_force=pk.Constant([1.0]))),
        "interaction.human_force", "<signal of dimension 1>", "dimension 2",
    ),
    ("controller-wrong-type", lambda: sim(controller="ARINNSE"), "controller", "'ARINNSE'", "Controller"),
    ("robot-wrong-type", lambda: sim(robot=None), "robot", "None", "Robot"),
    ("interaction-wrong-type", lambda: sim(interaction=3.0), "interaction", "3.0", "Interaction"),
]


@pytest.mark.parametrize(("make", "field", "value", "allowed"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_parameter_raises_one_clear_parameter_error(make, field, value, allowed):
    with pytest.raises(ParameterError, match=rf"^{re.escape(field)} = {re.escape(value)} is invalid: ") as info:
        make()
    err = info.value
    assert type(err) is ParameterError
    assert isinstance(err, ValueError) and isinstance(err, pk.PhrikitError)
    assert err.field == field
    assert allowed in err.allowed, f"{err.allowed!r} does not say {allowed!r}"
    # One error, not a chain: no cause, and no visible context from an internal failure.
    assert err.__cause__ is None
    assert err.__context__ is None or err.__suppress_context__


def test_gains_still_broadcast_a_scalar_and_accept_numpy_and_jax_numbers():
    """The string/boolean refusal does not touch real numbers of any kind."""
    import jax.numpy as jnp

    ctrl = pk.ARINNSE(ks=np.float32(100), xi=jnp.asarray(100.0), eta=1.5, kn=1)
    np.testing.assert_array_equal(np.asarray(ctrl.eta), [1.5, 1.5])
    assert float(ctrl.ks) == 100.0 and float(ctrl.kn) == 1.0


def test_parameter_error_truncates_huge_values():
    with pytest.raises(ParameterError) as info:
        pk.ARINNSE(eta=list(np.arange(100.0)))
    assert len(str(info.value)) < 300


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError, match="t_finall"):
        pk.simulate(ROBOT, pk.PDGravity(), REF, q0=[0.0, 1.0], t_finall=1.0)
    with pytest.raises(TypeError, match="save_evry"):
        pk.simulate_batch(ROBOT, pk.PDGravity(), REF, q0=np.zeros((2, 2)), t_final=1.0, save_evry=1)


def test_positional_options_are_rejected():
    """Everything after the three objects is keyword-only."""
    with pytest.raises(TypeError):
        pk.simulate(ROBOT, pk.PDGravity(), REF, [0.0, 1.0], None, 1.0)
