"""Gain tuning through the differentiable closed loop: ``phrikit tune`` (docs/tuning.md)."""

from phrikit.tuning.spec import Tuning, TuningFile, load_tuning, parse_tuning

__all__ = ["Tuning", "TuningFile", "load_tuning", "parse_tuning"]
