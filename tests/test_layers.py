"""Imports run one way: every module imports only its own layer or the layers below (docs/design.md).

The layers, bottom up: shared helpers; the components (robots, signals,
controllers, the outer loop and its shapers); the closed loop, its results,
the stepper contract with its harness and the continuous stepper; the digital
loop's components; the digital stepper and the input checks; the entry points
and the MuJoCo host stepper; what reads results; and the applications
(experiments, sweeps, sandbox, CLI). Package ``__init__`` files only
re-export and are left out. No module imports another package's private name.
"""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "phrikit"

#: Module (dotted, without ``phrikit.``) or package prefix -> layer; the longest matching prefix wins.
LAYERS = {
    "_validation": 0, "_math": 0, "_xla": 0, "_linalg": 0, "_lazy": 0, "errors": 0, "yamlfile": 0,
    "robots": 1, "trajectories": 1,
    # Drawing arrays is a leaf too: results (layer 3) draw themselves with it.
    "analysis": 1,
    "controllers": 2, "interaction": 2, "safety": 2,
    "simulation.system": 3, "simulation.result": 3, "simulation.harness": 3, "simulation.integrate": 3,
    "simulation.programs": 3,
    "digital.components": 4, "digital.loop": 4, "digital.firmware": 4,
    # A package imported whole is its __init__'s layer: what it re-exports.
    "digital.core": 5, "simulation.checks": 5, "digital": 5,
    "simulation.entry": 6, "simulation.realtime": 6, "simulation.mujoco_plant": 6, "simulation": 6,
    # The analytic stability oracle linearizes the closed loop and the digital loop's period.
    "stability": 7,
    "experiments": 8, "sweeps": 8, "tuning": 8, "sandbox": 8, "hardware": 8, "envs": 8, "cli": 9,
}


def _layer(module: str) -> int:
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        key = ".".join(parts[:k])
        if key in LAYERS:
            return LAYERS[key]
    raise KeyError(f"phrikit.{module} has no layer in tests/test_layers.py: give it one")


def _modules():
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).with_suffix("")
        if rel.name == "__init__" or rel.parts[0] == "__main__":
            continue
        yield ".".join(rel.parts), path


def _imports(path: Path):
    """``(module imported, names taken from it)`` for every phrikit import in the file, lazy ones included."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("phrikit"):
            base = node.module.removeprefix("phrikit").lstrip(".")
            for alias in node.names:
                sub = f"{base}.{alias.name}" if base else alias.name
                where = SRC / Path(*sub.split("."))
                is_module = where.with_suffix(".py").exists() or where.is_dir()
                yield (sub, ()) if is_module else (base, (alias.name,))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("phrikit."):
                    yield alias.name.removeprefix("phrikit."), ()


MODULES = dict(_modules())


@pytest.mark.parametrize("module", sorted(MODULES))
def test_a_module_imports_no_layer_above_its_own(module):
    own = _layer(module)
    above = [(m, _layer(m)) for m, _ in _imports(MODULES[module]) if m and _layer(m) > own]
    assert not above, f"phrikit.{module} (layer {own}) imports from above: {above}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_imports_another_packages_private_name(module):
    package = module.split(".")[0]
    private = [(m, n) for m, names in _imports(MODULES[module]) for n in names
               if n.startswith("_") and m.split(".")[0] != package]
    private += [(m, ()) for m, _ in _imports(MODULES[module])
                if m.split(".")[-1].startswith("_") and m.split(".")[0] not in (package, "_validation", "_math",
                                                                                   "_xla", "_linalg", "_lazy")]
    assert not private, f"phrikit.{module} imports private names of other packages: {private}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m.startswith("cli.")))
def test_a_cli_module_takes_no_private_name_of_another(module):
    """The command files share ``cli/common.py``'s public names: none takes another cli module's private
    name, and none imports ``cli/main.py``, which builds the app and registers the others' commands."""
    taken = list(_imports(MODULES[module]))
    private = [(m, n) for m, names in taken if m.startswith("cli.") and m != module for n in names
               if n.startswith("_")]
    assert not private, f"phrikit.{module} imports private names of other cli modules: {private}"
    assert module == "cli.main" or "cli.main" not in {m for m, _ in taken}, f"phrikit.{module} imports cli.main"
