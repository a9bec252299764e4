"""Human safety: checks of a run against limits on what the arm may do to a person.

What this room holds now (all of it reads recorded results, NumPy on the host;
nothing here runs inside the compiled loop):

- :mod:`~phrikit.safety.iso15066`: the ISO/TS 15066:2016 Annex A body-region
  table (``data/iso_ts_15066_body_regions.csv``, with its source; check it
  against your own copy of the standard), the arm's effective mass along a
  direction, the reduced mass, permitted speed and transferred energy, and
  :func:`audit`, the power-and-force-limiting audit of a run
  (``phrikit audit``).
- :mod:`~phrikit.safety.indices`: :func:`safety_indices`, the result-level
  indices (peak human force, exchanged power, kinetic energy, worst ISO
  margin, torque saturation margin).

- :mod:`~phrikit.safety.layer`: :class:`SafetyLayer`, the outer loop's
  safety layer (speed, power, kinetic-energy, joint and workspace-box limits
  as barrier rows on the reference acceleration, docs/model.md section 12);
  unlike the rest of this room it runs inside the compiled loop, as a
  :class:`~phrikit.interaction.shaping.ReferenceShaper`.

What may be touched: add new result-level checks as new modules here; keep the shipped table a data file, never
numbers in code, and keep :func:`audit` free of controller or simulator
imports so it can read any saved result.
"""

from phrikit.safety.estop import EmergencyStop
from phrikit.safety.indices import SafetyIndices, constraint_time, safety_indices
from phrikit.safety.iso15066 import (
    CONTACTS,
    AuditResult,
    BodyRegion,
    audit,
    body_regions,
    effective_mass,
    permitted_speed,
    reduced_mass,
    select_regions,
    transferred_energy,
)
from phrikit.safety.layer import SafetyLayer

__all__ = [
    "CONTACTS",
    "AuditResult",
    "BodyRegion",
    "EmergencyStop",
    "SafetyIndices",
    "SafetyLayer",
    "audit",
    "body_regions",
    "constraint_time",
    "effective_mass",
    "permitted_speed",
    "reduced_mass",
    "safety_indices",
    "select_regions",
    "transferred_energy",
]
