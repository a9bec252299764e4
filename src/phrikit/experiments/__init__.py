"""The paper-reproduction layer: experiment files, their runner, the paper's numbers, reports and figures.

- :mod:`~phrikit.experiments.schema`: pydantic models of an experiment file
  and :func:`load_experiment`, whose errors are one line each
  (``FILE: key.path = VALUE is invalid: WHAT IS ALLOWED``).
- :mod:`~phrikit.experiments.runner`: build the phrikit objects of a file
  and run every controller it lists (:func:`run_experiment`).
- :mod:`~phrikit.experiments.paper`: Tables 1-3 of Chen et al. (2025).
- :mod:`~phrikit.experiments.report`: ``tables.md``, ``results.json``.
- :mod:`~phrikit.experiments.figures`: the paper's Figures 5-18.
- :mod:`~phrikit.experiments.digital_study`: the paper's tests on a digital
  loop, one effect at a time ("Table 4", ``phrikit digital-study``).

The shipped files (Section 4.1 ``paper_tracking`` and Section 4.2
``paper_hri``, and the same tests on a 1 kHz digital loop, ``digital_loop``
and ``digital_loop_hri``) are listed by :func:`shipped_experiments`; in a source
checkout they are also under ``experiments/`` at the repository root.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from phrikit._lazy import lazy_attributes

#: Public name -> the module that defines it, imported on first access (PEP 562), so that the figure
#: workers can import :mod:`~phrikit.experiments.figures` without the schema, the runner and JAX.
#: (The friction study's function is not among them: its name is its module's, which the import system binds here
#: whenever ``phrikit.experiments.friction_study`` is imported, so it is ``friction_study.friction_study``.)
_EXPORTS = {
    **dict.fromkeys(("gain_study", "stability_map"), "phrikit.experiments.operator_study"),
    **dict.fromkeys(("ExperimentRun", "build", "run_experiment"), "phrikit.experiments.runner"),
    **dict.fromkeys(("Experiment", "ExperimentFileError", "load_experiment", "parse_experiment"),
                    "phrikit.experiments.schema"),
}

__all__ = [
    "Experiment",
    "ExperimentFileError",
    "ExperimentRun",
    "build",
    "gain_study",
    "load_experiment",
    "parse_experiment",
    "resolve_experiment",
    "run_experiment",
    "shipped_experiments",
    "stability_map",
]


def shipped_experiments() -> dict[str, Path]:
    """Name -> path of every experiment file shipped with phrikit, sorted by name."""
    folder = Path(str(resources.files("phrikit.experiments") / "data"))
    return {p.stem: p for p in sorted(folder.glob("*.yaml"))}


def resolve_experiment(name_or_path: str | Path) -> Path:
    """A path as given if it exists, else the shipped experiment of that name (``paper_hri``, ...).

    Raises
    ------
    ExperimentFileError
        Neither a file nor a shipped experiment.
    """
    path = Path(name_or_path)
    if path.exists():
        return path
    shipped = shipped_experiments()
    stem = path.stem if path.suffix in (".yaml", ".yml") and path.parent == Path(".") else str(name_or_path)
    if stem in shipped:
        return shipped[stem]
    names = ", ".join(shipped) or "none"
    from phrikit.experiments.schema import ExperimentFileError

    raise ExperimentFileError(
        str(name_or_path), "file", str(name_or_path), "",
        message=f"no such file, and not a shipped experiment (shipped: {names})",
    )


__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, globals())
