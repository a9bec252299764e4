"""The composition matrix of issue #21, cell by cell: each runs at a short horizon or is refused as stated.

The matrix is {two-link arm, Panda} x {continuous, digital loop} x {JAX,
MuJoCo plant} x {scripted force, impedance operator} x {no shaper, safety
layer + modes + emergency stop} x {simulate, simulate_batch, RealtimeLoop,
sandbox, sweep}. :func:`cells` lists every cell with its status: ``"runs"``
or the one line of its refusal, which is also the line the code raises
(checked here before anything compiles). docs/composition.md prints this
table (``python tests/test_matrix.py`` writes it;
``test_the_docs_table_is_this_matrix`` checks it is current).

What a running cell checks, at 50 ms: the run completes with finite
states; the scripted push or the operator's pull is the force the loop
recorded; with the shapers on, their latches and the safety layer's margin
are recorded; a batch's member equals the same single run; the real-time
loop ticks without a fault. Compiled programs are shared through module
fixtures: one per structure.

Each cell compiles its own program (4-20 s on a 2-core machine; the Panda's
about 20 s), more than the suite's time allows for 160 cells. So the
default suite runs the rows of :data:`COVERING` through ``simulate``: every
pair of values of any two factors (arm, loop, plant, force, shaper) meets in
at least one of them, and the last rows have everything on at once. The
other columns run those of the rows that are two-link cells (the batch, the
sandbox: the Panda's sandbox program is compiled by
tests/test_sandbox_browser.py; the batch: those with the shapers on; the
sweep: the digital one with the shapers on; ``RealtimeLoop``: those that
run at all). Every
other running cell is skipped with its reason, and
``PHRIKIT_FULL_MATRIX=1`` runs them all.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import yaml

import phrikit as pk
from phrikit.interaction.modes import CooperationModes
from phrikit.safety.estop import EmergencyStop
from phrikit.safety.layer import SafetyLayer

ROOT = Path(__file__).resolve().parents[1]
FULL = os.environ.get("PHRIKIT_FULL_MATRIX") == "1"

ARMS = ("two_link", "panda")
LOOPS = ("continuous", "digital")
PLANTS = ("jax", "mujoco")
FORCES = ("scripted", "operator")
SHAPERS = ("none", "stack")
ENTRIES = ("simulate", "simulate_batch", "RealtimeLoop", "sandbox", "sweep")

T_FINAL = 0.05  # s
PANDA_Q0 = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])
TWO_LINK_Q0 = np.array([0.5, 0.9])

#: The one line of each refusal, by the two values that make it; the code raises it (test_refusals_...).
REFUSALS = {
    ("plant", "mujoco", "arm", "two_link"): "TwoLinkArm has none (give MujocoPlant(path))",
    ("plant", "mujoco", "loop", "continuous"): "the MuJoCo plant runs the controller as a digital loop",
}

#: Cells that are no combination at all: the real-time loop runs beside a real arm and a real person.
NOT_COMBINATIONS = {
    ("entry", "RealtimeLoop", "plant", "mujoco"): "RealtimeLoop has no plant: the arm beside it is its plant",
    ("entry", "RealtimeLoop", "force", "operator"): (
        "RealtimeLoop has no simulated person: it reads the force of the real one"
    ),
    ("entry", "sandbox", "force", "scripted"): "the sandbox's person is the one at the mouse (its spring)",
    ("entry", "sandbox", "loop", "continuous"): (
        "the sandbox is a real-time loop: its controller is sampled (the ideal DigitalLoop at 1 kHz when its "
        "digital loop is off)"
    ),
}

#: Cells not built yet, with what is missing: the table says so; each must go.
PENDING: dict[tuple, str] = {}


#: (arm, loop, plant, force, shaper) rows the default suite runs: a covering array of strength 2 over the cells
#: that run (checked by test_the_default_rows_cover_every_pair), the Panda in as few rows as that allows.
COVERING = (
    ("two_link", "continuous", "jax", "scripted", "none"),
    ("two_link", "continuous", "jax", "operator", "stack"),
    ("two_link", "digital", "jax", "scripted", "stack"),
    ("two_link", "digital", "jax", "operator", "none"),
    ("panda", "continuous", "jax", "scripted", "none"),
    ("panda", "digital", "mujoco", "scripted", "none"),
    ("panda", "digital", "jax", "operator", "stack"),
    ("panda", "digital", "mujoco", "operator", "stack"),
)
FACTORS = ("arm", "loop", "plant", "force", "shaper")


def _status(cell: dict) -> str:
    for table, word in ((REFUSALS, "refused"), (NOT_COMBINATIONS, "not a combination"), (PENDING, "pending")):
        for (d1, v1, d2, v2), line in table.items():
            if cell[d1] == v1 and cell[d2] == v2:
                return f'{word}: "{line}"'
    return "runs"


def cells() -> list[dict]:
    """Every cell of the matrix with its status and whether the default suite runs it."""
    out = []
    for arm, loop, plant, force, shaper, entry in itertools.product(ARMS, LOOPS, PLANTS, FORCES, SHAPERS, ENTRIES):
        cell = dict(arm=arm, loop=loop, plant=plant, force=force, shaper=shaper, entry=entry)
        cell["status"] = _status(cell)
        cell["default"] = (arm, loop, plant, force, shaper) in COVERING
        if entry == "simulate_batch":
            # A batch is simulate's program vectorised: the two-link rows with the shapers cover both loops
            # and both forces; the Panda's batch programs (45-80 s each here) run with PHRIKIT_FULL_MATRIX=1.
            cell["default"] = cell["default"] and arm == "two_link" and shaper == "stack"
        if entry == "RealtimeLoop":
            # The 7-joint tick (10 s to compile) runs in tests/test_franka.py: the FR3 through RealtimeLoop.
            cell["default"] = cell["default"] and arm == "two_link"
        if entry == "sweep":
            # A sweep runs its chunks through simulate_batch: the digital two-link row with the shapers on.
            cell["default"] = cell["default"] and arm == "two_link" and shaper == "stack" and loop == "digital"
        if entry == "sandbox":
            # The sandbox's Panda program is compiled (about 50 s) by test_sandbox_browser.py's Panda session;
            # its MuJoCo plant runs a 3-joint file in tests/test_sandbox.py (against the JAX plant).
            cell["default"] = arm == "two_link"
        out.append(cell)
    return out


def _id(cell: dict) -> str:
    return "-".join(cell[k] for k in ("arm", "loop", "plant", "force", "shaper", "entry"))


def _running(entry: str):
    params = []
    for cell in cells():
        if cell["entry"] != entry or cell["status"] != "runs":
            continue
        marks = [] if cell["default"] or FULL else [pytest.mark.skip(reason="PHRIKIT_FULL_MATRIX=1 runs it")]
        params.append(pytest.param(cell, id=_id(cell), marks=marks))
    return params


# --- the problem of each cell ----------------------------------------------------------------


@pytest.fixture(scope="module")
def arms():
    two_link, panda = pk.TwoLinkArm(), pk.franka_panda()
    return {
        "two_link": (two_link, TWO_LINK_Q0, pk.RISE()),
        "panda": (panda, PANDA_Q0, pk.RISE(n_joints=7)),
    }


def _shapers(robot, x0, n_task):
    box = 0.2 * np.ones(n_task)
    return [
        SafetyLayer(speed_limit=0.5, box_lower=x0 - box, box_upper=x0 + box),
        CooperationModes(), EmergencyStop(),
    ]


def _problem(arms, cell):
    robot, q0, controller = arms[cell["arm"]]
    x0 = np.asarray(robot.forward_kinematics(q0))
    d = x0.shape[0]
    shapers = _shapers(robot, x0, d) if cell["shaper"] == "stack" else ()
    reference = pk.CartesianAdmittance(pk.Constant(x0), Md=5.0, Cd=60.0, Gd=200.0, shapers=shapers)
    push = np.zeros(d)
    push[0] = 4.0  # N, along x: under the stop's threshold, above the modes' assist threshold
    if cell["force"] == "scripted":
        interaction = pk.Interaction(human_force=pk.HalfSinePulse(push, 0.0, 2 * T_FINAL))
    else:
        # A hand 2 cm off the end-effector along x, held by the operator's grasp: it pulls along +x.
        interaction = pk.Interaction(operator=pk.ImpedanceOperator(pk.Constant(x0 + 0.02 * np.eye(d)[0])))
    digital = {"digital": pk.DigitalLoop(), "key": 0} if cell["loop"] == "digital" else {}
    if cell["plant"] == "mujoco":
        digital["plant"] = pk.MujocoPlant()
    return robot, controller, reference, interaction, q0, digital


_RUNS: dict[str, object] = {}


def _single(arms, cell):
    """The cell's run through ``simulate``, made once per problem (the batch cell compares with it)."""
    key = _id({**cell, "entry": "simulate"})
    if key not in _RUNS:
        robot, controller, reference, interaction, q0, digital = _problem(arms, cell)
        _RUNS[key] = pk.simulate(robot, controller, reference, q0=q0, t_final=T_FINAL, interaction=interaction,
                                 save_every=10, **digital)
    return _RUNS[key]


def _check_run(run, cell):
    assert run.status == "completed", run.message
    assert np.all(np.isfinite(run.q)) and np.all(np.isfinite(run.tau))
    F = np.asarray(run.F_h)
    assert np.max(np.abs(F[:, 0])) > 0.1  # the push or the pull reached the loop (N)
    if cell["force"] == "operator":
        # The hand starts on the end-effector and moves to its target 2 cm ahead along +x: its first pull is +x.
        assert F[1, 0] > 0.1
    if cell["shaper"] == "stack":
        assert {"mode", "estop"} <= set(run.outer)
        assert np.all(np.asarray(run.outer["estop"]) == 0)  # 4 N is under the stop's threshold


@pytest.mark.parametrize("cell", _running("simulate"))
def test_simulate(arms, cell):
    _check_run(_single(arms, cell), cell)


@pytest.mark.parametrize("cell", _running("simulate_batch"))
def test_simulate_batch(arms, cell):
    robot, controller, reference, interaction, q0, digital = _problem(arms, cell)
    if digital:
        digital = {"digital": digital["digital"], "keys": [0, 0]}
    batch = pk.simulate_batch(robot, controller, reference, q0=np.stack([q0, q0]), t_final=T_FINAL,
                              interaction=interaction, save_every=10, workers=1, **digital)
    single = _single(arms, cell)
    for b in range(2):
        run = batch.run(b)
        _check_run(run, cell)
        # The same run alone and in a batch: one program's arithmetic, vectorised (about 1e-14 apart).
        np.testing.assert_allclose(run.q, single.q, rtol=0, atol=1e-10)


@pytest.mark.parametrize("cell", _running("RealtimeLoop"))
def test_realtime_loop(arms, cell):
    robot, controller, reference, _interaction, q0, digital = _problem(arms, cell)
    loop = pk.RealtimeLoop(robot, controller, reference, digital=digital.get("digital"))
    reset, step = loop.compile(q0, np.zeros_like(q0), np.zeros(robot.task_dim))
    F = np.zeros(robot.task_dim)
    F[0] = 4.0
    x = reset(0.0, q0, np.zeros_like(q0), np.zeros(robot.task_dim))
    for _ in range(20):
        tau, x, margin, fault = step(x, q0, np.zeros_like(q0), F)
        assert fault == 0, loop.fault_reason(fault)
    assert np.all(np.isfinite(tau)) and margin > 0
    state = loop.unflatten(x, q0, np.zeros_like(q0))
    assert float(loop.time(state)) == pytest.approx(20 * float(loop.dt))


@pytest.mark.parametrize("cell", _running("sandbox"))
def test_sandbox(cell):
    """A session of the cell's arm: the mouse drags the end-effector 3 cm along x through the spring."""
    from phrikit.sandbox.session import SandboxConfig, Session
    from test_sandbox import FakeClock

    config = SandboxConfig.from_experiment("paper_hri" if cell["arm"] == "two_link" else "panda_hri")
    if cell["plant"] == "mujoco":
        config = dataclasses.replace(config, plant=pk.MujocoPlant())
    x0 = np.asarray(config.path.value(0.0))
    if cell["shaper"] == "stack":
        box = {"box_lower": (x0 - 0.2).tolist(), "box_upper": (x0 + 0.2).tolist()}
        config = dataclasses.replace(config, safety=box, modes={"F_assist": 0.5, "F_manual": 2.0, "F_release": 0.2})
    clock = FakeClock()
    session = Session(config, clock=clock)
    clock.now += 0.05
    start = np.asarray(session.frame()["x"])
    session.grab, session.cursor = True, start + 0.03 * np.eye(start.shape[0])[0]
    for _ in range(10):
        clock.now += 0.02
        state = session.frame()
    assert state["fault"] == 0
    F_h, dx = np.asarray(state["F_h"]), np.asarray(state["x_r"]) - np.asarray(state["x_d"])
    assert F_h[0] > 0.1 and abs(F_h[1]) < F_h[0]  # the spring pulls along +x, towards the cursor (N)
    assert dx[0] > 0  # and the admittance yields that way (m)
    assert (state["mode"] is not None) == (cell["shaper"] == "stack")


def _experiment_file(cell, folder: Path) -> Path:
    """The cell as an experiment file: a shipped one (paper_hri or panda_hri) with the cell's sections."""
    name = "paper_hri" if cell["arm"] == "two_link" else "panda_hri"
    data = yaml.safe_load((ROOT / "src" / "phrikit" / "experiments" / "data" / f"{name}.yaml").read_text())
    arm = pk.TwoLinkArm() if cell["arm"] == "two_link" else pk.franka_panda()
    q0 = np.asarray(data["initial_state"]["q0"])
    x0 = np.asarray(arm.forward_kinematics(q0))
    d = x0.shape[0]
    data["simulation"].update(t_final=T_FINAL, metrics_window=T_FINAL)
    data["controllers"] = [c for c in data["controllers"] if c["type"] == "RISE"] or [
        {"type": "RISE", "name": "RISE", "ks": 100.0, "beta": 5.8, "xi": 100.0, "eta": [1.5] * len(q0)}]
    data["reference"]["path"] = {"type": "constant", "level": x0.tolist()}
    push = [4.0] + [0.0] * (d - 1)
    if cell["force"] == "scripted":
        data["interaction"]["human_force"] = {"type": "half_sine_pulse", "amplitude": push, "t_start": 0.0,
                                              "t_end": 2 * T_FINAL}
    else:
        data["interaction"]["human_force"] = None
        data["interaction"]["operator"] = {
            "type": "impedance", "mass": 1.5, "damping": 25.0, "stiffness": 300.0, "grasp_stiffness": 2.0e4,
            "grasp_damping": 150.0, "intent": None,
            "intent_offset": {"type": "constant", "level": [0.02] + [0.0] * (d - 1)},
        }
    if cell["shaper"] == "stack":
        data["reference"]["safety"] = {"speed_limit": 0.5, "box_lower": (x0 - 0.2).tolist(),
                                       "box_upper": (x0 + 0.2).tolist()}
        data["reference"]["modes"] = {}
        data["reference"]["emergency_stop"] = {}
    if cell["loop"] == "digital":
        data["implementation"] = {"mode": "digital", "period": 1e-3, "seed": 0}
    if cell["plant"] == "mujoco":
        data["plant"] = {"type": "mujoco"}
    path = folder / "cell.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("cell", _running("sweep"))
def test_sweep(cell, tmp_path):
    """A two-sample sweep of the cell's experiment file over Md, in this process: both runs complete."""
    from phrikit.sweeps import load_sweep, run_sweep

    base = _experiment_file(cell, tmp_path)
    spec = tmp_path / "sweep.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "cell", "base": str(base), "controllers": ["RISE"], "factors": {"reference.Md": {"relative": 10}},
        "design": "random", "samples": 2, "chunk": 2, "seed": 0,
    }, sort_keys=False))
    progress = run_sweep(load_sweep(spec), tmp_path / "out", workers=0)
    db = sqlite3.connect(tmp_path / "out" / "sweep.sqlite")
    try:
        rows = db.execute("SELECT status, message FROM runs").fetchall()
    finally:
        db.close()
    assert len(rows) == 2 and all(status == "completed" for status, _ in rows), (rows, progress)


# --- the refusals and the table ------------------------------------------------------------


@pytest.mark.parametrize("rule", list(REFUSALS), ids=lambda r: f"{r[1]}-{r[3]}")
def test_refusals_raise_their_line(arms, rule):
    """A cell refused for this reason alone raises its line before anything compiles."""
    def alone(c):
        return [r for r in REFUSALS if c[r[0]] == r[1] and c[r[2]] == r[3]] == [rule]

    cell = next(c for c in cells() if alone(c) and c["entry"] == "simulate")
    robot, controller, reference, interaction, q0, digital = _problem(arms, cell)
    with pytest.raises(pk.errors.ParameterError) as err:
        pk.simulate(robot, controller, reference, q0=q0, t_final=T_FINAL, interaction=interaction, **digital)
    assert REFUSALS[rule] in str(err.value)



def test_the_default_rows_cover_every_pair():
    """Each pair of values of two factors that some cell not refused has, a default row has too."""
    rows = {tuple(c[k] for k in FACTORS) for c in cells()
            if not c["status"].startswith(("refused", "not a")) and c["entry"] == "simulate"}
    assert set(COVERING) <= rows
    for i, j in itertools.combinations(range(len(FACTORS)), 2):
        assert {(r[i], r[j]) for r in rows} == {(r[i], r[j]) for r in COVERING}, (FACTORS[i], FACTORS[j])


def test_every_cell_has_a_status():
    table = cells()
    assert len(table) == 2 * 2 * 2 * 2 * 2 * 5
    assert all(c["status"] == "runs" or c["status"].startswith(("refused: ", "not a combination: ", "pending: "))
               for c in table)


def table_markdown() -> str:
    """The matrix as docs/composition.md prints it: a row per status, with its cells' count."""
    groups: dict[str, list[dict]] = {}
    for c in cells():
        groups.setdefault(c["status"], []).append(c)
    lines = ["| cells | count | run by default |", "|---|---:|---:|"]
    for status, group in sorted(groups.items(), key=lambda kv: (kv[0] != "runs", kv[0])):
        default = sum(c["default"] for c in group) if status == "runs" else 0
        said = "runs: `test_matrix.py`" if status == "runs" else status
        lines.append(f"| {said} | {len(group)} | {default} |")
    return "\n".join(lines)


def test_the_docs_table_is_this_matrix():
    """docs/composition.md holds :func:`table_markdown` between its markers (``python tests/test_matrix.py``)."""
    text = (ROOT / "docs" / "composition.md").read_text()
    start, end = text.index(MARK_START) + len(MARK_START), text.index(MARK_END)
    assert text[start:end].strip() == table_markdown()


MARK_START, MARK_END = "<!-- matrix: start -->", "<!-- matrix: end -->"


if __name__ == "__main__":  # rewrite the table in docs/composition.md
    path = ROOT / "docs" / "composition.md"
    text = path.read_text()
    head, rest = text.split(MARK_START)
    path.write_text(f"{head}{MARK_START}\n{table_markdown()}\n{MARK_END}{rest.split(MARK_END)[1]}")
