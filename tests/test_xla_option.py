"""The XLA option phrikit sets at import: added only when it can act, and it changes speed, not results."""

import json
import os
import subprocess
import sys

import pytest

PROBE = """
import json, os
import numpy as np
import phrikit as pk
r = pk.simulate(pk.TwoLinkArm(), pk.ARINNSE(), pk.JointReference(pk.paper_tracking_trajectory()),
                q0=[0.0, 1.0], t_final=0.5)
print(json.dumps({"flags": os.environ.get("XLA_FLAGS", ""), "q": r.q[-1].tolist(), "U": r.U[-1].tolist()}))
"""


def _probe(**env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PHRIKIT_XLA_DEFAULTS")}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True,
                         check=True, timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def default_and_off():
    return _probe(), _probe(PHRIKIT_XLA_DEFAULTS="1")


def test_option_added_by_default_and_not_when_switched_off(default_and_off):
    default, off = default_and_off
    assert "xla_cpu_small_while_loop_byte_threshold=" in default["flags"]
    assert off["flags"] == ""


def test_results_bit_identical_with_and_without_the_option(default_and_off):
    default, off = default_and_off
    assert default["q"] == off["q"] and default["U"] == off["U"]


def test_users_own_backend_options_are_left_alone():
    mine = "--xla_backend_extra_options=xla_cpu_disable_loop_unrolling=true"
    assert _probe(XLA_FLAGS=mine)["flags"] == mine
