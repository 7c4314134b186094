"""The strain thresholds the paper runs with, defined once for the tracker, the loop and reports.

The authors' tracker reports strains below 3 px as 0 (a dead band that hides the tracker's
noise and the gel's settling), and their loop aborts when the strain exceeds 15 px, about
2.4 N on the twin's 5 N/mm gel (docs/simulation.md). Everything that needs either value takes
it from ``PAPER_STRAIN_LIMITS``, so a changed threshold changes everywhere at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class StrainLimits:
    """Strain thresholds in tracker pixels (the 320 x 240 tactile image)."""

    deadband_px: float = 3.0  # a strain below this reads as 0
    abort_px: float = 15.0  # above this the control loop stops and backs off

    def __post_init__(self) -> None:
        if not (math.isfinite(self.deadband_px) and self.deadband_px >= 0):
            raise ValueError(f"deadband_px must be >= 0, got {self.deadband_px}")
        if not (math.isfinite(self.abort_px) and self.abort_px > self.deadband_px):
            raise ValueError(
                f"abort_px must exceed deadband_px ({self.deadband_px}), got {self.abort_px}"
            )


PAPER_STRAIN_LIMITS = StrainLimits()
