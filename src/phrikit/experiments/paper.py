"""The paper's published numbers: Tables 1-3 of Chen et al. (2025), Section 4.

Source: Chen et al., "Human-Robot Interaction for a Manipulator Based on a Neural Adaptive RISE
Controller Using Admittance Model", *Electronics* 2025, 14(24), 4862,
https://doi.org/10.3390/electronics14244862 (Tables 1, 2 and 3, restated in
docs/model.md section 7). The text dump of the paper lost the minus signs of the
exponents; ``2.9 x 10^3 rad`` over the last 2 s of a run whose error
"remains below 0.01 rad" can only be ``2.9e-3``, and likewise for the others.

Units: E2a[e] and Ema in rad, E2a[U] in N m. Everything here is immutable;
:func:`paper_values` returns a fresh nested dict.
"""

from __future__ import annotations

import dataclasses

__all__ = [
    "CITATION", "DOI", "EXPERIMENTS", "FIGURE_GROUPS", "METRICS", "TABLES", "PaperTable", "paper_text", "paper_values",
]

CITATION = (
    'Chen et al., "Human-Robot Interaction for a Manipulator Based on a Neural Adaptive RISE '
    'Controller Using Admittance Model", Electronics 2025, 14(24), 4862'
)
DOI = "https://doi.org/10.3390/electronics14244862"

#: The metrics the paper tabulates, with their symbols and units.
METRICS: tuple[tuple[str, str, str], ...] = (
    ("E2a_e", "E2a[e]", "rad"),
    ("Ema", "Ema", "rad"),
    ("E2a_U", "E2a[U]", "N m"),
)

#: results.json section -> shipped experiment file (without .yaml).
EXPERIMENTS: tuple[tuple[str, str], ...] = (("tracking", "paper_tracking"), ("hri", "paper_hri"))

#: section -> (function of :mod:`phrikit.experiments.figures` that draws it, its first figure number,
#: how many figures it draws): Figures 5-10 and 11-18.
FIGURE_GROUPS: dict[str, tuple[str, int, int]] = {
    "tracking": ("tracking_figures", 5, 6),
    "hri": ("hri_figures", 11, 8),
}

# (section, controller, joint) -> (E2a_e, Ema, E2a_U), as printed (strings keep the printed digits).
_VALUES: tuple[tuple[str, str, str, tuple[str, str, str]], ...] = (
    # Table 1: joint 1, tracking test (Section 4.1)
    ("tracking", "SMC", "joint1", ("0.1065", "2.9e-3", "28.6725")),
    ("tracking", "RISE", "joint1", ("0.0893", "5.3e-3", "28.1323")),
    ("tracking", "ARINNSE", "joint1", ("0.0515", "2.2e-3", "28.0857")),
    # Table 2: joint 2, tracking test (Section 4.1)
    ("tracking", "SMC", "joint2", ("0.0003", "0.5e-3", "1.6721")),
    ("tracking", "RISE", "joint2", ("0.0352", "0.4e-3", "1.6079")),
    ("tracking", "ARINNSE", "joint2", ("0.0204", "0.3e-3", "1.6167")),
    # Table 3: human-robot interaction test (Section 4.2), ARINNSE
    ("hri", "ARINNSE", "joint1", ("0.0120", "1.84e-6", "29.1672")),
    ("hri", "ARINNSE", "joint2", ("0.0151", "1.2661e-4", "7.2041")),
)


@dataclasses.dataclass(frozen=True)
class PaperTable:
    """One of the paper's tables: which experiment, and which rows.

    ``rows`` are ``(row label, controller, joint)``.
    """

    number: int
    caption: str
    section: str
    rows: tuple[tuple[str, str, str], ...]


TABLES: tuple[PaperTable, ...] = (
    PaperTable(
        1, "Performance indexes for joint 1 tracking test", "tracking",
        (("SMC", "SMC", "joint1"), ("RISE", "RISE", "joint1"), ("ARINNSE", "ARINNSE", "joint1")),
    ),
    PaperTable(
        2, "Performance indexes for joint 2 tracking test", "tracking",
        (("SMC", "SMC", "joint2"), ("RISE", "RISE", "joint2"), ("ARINNSE", "ARINNSE", "joint2")),
    ),
    PaperTable(
        3, "Performance indexes of human-robot interaction test", "hri",
        (("joint 1", "ARINNSE", "joint1"), ("joint 2", "ARINNSE", "joint2")),
    ),
)


def paper_values() -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """``{section: {controller: {joint: {"E2a_e", "Ema", "E2a_U"}}}}``, the shape of ``results.json``."""
    return _nest(float)


def paper_text() -> dict[str, dict[str, dict[str, dict[str, str]]]]:
    """The same values as printed in the paper (``"0.0120"``, ``"0.5e-3"``), for tables."""
    return _nest(str)


def _nest(convert) -> dict:
    out: dict = {}
    for section, controller, joint, numbers in _VALUES:
        row = {m[0]: convert(x) for m, x in zip(METRICS, numbers, strict=True)}
        out.setdefault(section, {}).setdefault(controller, {})[joint] = row
    return out
