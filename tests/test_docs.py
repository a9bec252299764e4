"""docs/design.md's map of the package names things that exist where it says.

The table under "Where each concept lives" has the columns
``| folder (src/phrikit/) | concept | main names |``. Rule for its "main
names" column (the only column checked): every backticked entry is either

- a Python name (not a submodule), imported with
  ``from phrikit.<folder> import <name>`` and listed in that package's
  ``__all__``; or
- a shell command, written ``phrikit <command>``, which must be a command of
  the ``phrikit`` CLI.

Anything else in that column (a method such as ``Robot.mass_matrix``, a file
name) fails the test: such names belong in the "concept" column, which is
prose and is not checked. The table is parsed from the file, so a name added
to it is checked without touching this test.
"""

import importlib
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest

DESIGN = Path(__file__).resolve().parents[1] / "docs" / "design.md"
HEADER = re.compile(r"^\|\s*folder \(`src/phrikit/`\)\s*\|\s*concept\s*\|\s*main names\s*\|\s*$")
IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
COMMAND = re.compile(r"^phrikit ([a-z][a-z0-9-]*)$")


def _table_rows():
    """``(folder, [main names])`` for each row of the table, in file order."""
    lines = DESIGN.read_text(encoding="utf-8").splitlines()
    starts = [i for i, line in enumerate(lines) if HEADER.match(line)]
    assert len(starts) == 1, f"{DESIGN.name}: want one table headed | folder (src/phrikit/) | concept | main names |"
    rows = []
    for line in lines[starts[0] + 2 :]:  # skip the header and the |---| line
        if not line.startswith("|"):
            break
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        assert len(cells) == 3, f"{DESIGN.name}: a table row without three cells: {line!r}"
        folder = re.fullmatch(r"`([a-z_]+)/`", cells[0])
        assert folder, f"{DESIGN.name}: folder cell {cells[0]!r} is not `name/`"
        rows.append((folder.group(1), re.findall(r"`([^`]+)`", cells[2])))
    return rows


ROWS = _table_rows()
NAMES = [(folder, name) for folder, names in ROWS for name in names]


def test_the_table_is_parsed():
    # Guards the parametrised test below against checking nothing.
    assert len(ROWS) >= 8
    assert all(names for _, names in ROWS)


@pytest.mark.parametrize(("folder", "name"), NAMES, ids=[f"{f}:{n}" for f, n in NAMES])
def test_every_main_name_exists_where_the_table_says(folder, name):
    module = importlib.import_module(f"phrikit.{folder}")
    if IDENTIFIER.match(name):
        # getattr is what ``from phrikit.<folder> import <name>`` does (a lazy
        # module __getattr__ included), less its fallback to a submodule.
        assert hasattr(module, name), f"from phrikit.{folder} import {name} fails"
        assert not isinstance(getattr(module, name), types.ModuleType), f"phrikit.{folder}.{name} is a module"
        assert name in getattr(module, "__all__", ()), f"phrikit.{folder}.__all__ lacks {name}"
        return
    command = COMMAND.match(name)
    assert command, (
        f"{DESIGN.name}: main name `{name}` (folder {folder}/) is neither a Python name nor `phrikit <command>`"
    )
    import typer.main

    from phrikit.cli.main import app

    assert command.group(1) in typer.main.get_command(app).commands, f"`{name}` is not a phrikit command"


def test_exporting_plot_result_keeps_matplotlib_out_of_import_phrikit():
    """``phrikit.analysis`` exports ``plot_result`` lazily: ``import phrikit`` does not pay for matplotlib."""
    code = (
        "import sys, phrikit, phrikit.analysis; assert 'matplotlib' not in sys.modules; "
        "from phrikit.analysis import plot_result; assert 'matplotlib' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "MPLBACKEND": "Agg"})
