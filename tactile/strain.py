"""Strain-like measurement from the tracked gel patch (the paper's L_strain, in px).

``strain_px`` is the Euclidean norm of the four corner displacements from the template; a
pure shift by ``s`` gives ``2 |s|``. ``StrainEstimator`` wraps the tracker, zeroes readings
inside the deadband (the paper: below 3 px reads 0) and flags readings above the abort
threshold (the paper: 15 px) for the control loop to stop on. ``TrackingLost`` propagates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from estac.core.strain_limits import PAPER_STRAIN_LIMITS, StrainLimits
from estac.tactile.tracker import HomographyTracker


def strain_px(corners: NDArray, corners0: NDArray) -> float:
    """sqrt(sum_i ||p_i - p0_i||^2) over the (4, 2) corners, px."""
    corners, corners0 = np.asarray(corners, dtype=np.float64), np.asarray(corners0, np.float64)
    if corners.shape != (4, 2) or corners0.shape != (4, 2):
        raise ValueError(
            f"corners and corners0 must have shape (4, 2), got {corners.shape} and {corners0.shape}"
        )
    return math.sqrt(float(np.sum((corners - corners0) ** 2)))


@dataclass(frozen=True)
class StrainReading:
    """One strain measurement."""

    strain_px: float  # after the deadband: 0 when raw_strain_px < deadband_px
    raw_strain_px: float  # strain_px(corners_px, corners0) before the deadband
    corners_px: NDArray[np.float64]  # (4, 2) tracked corners TL, TR, BR, BL
    over_limit: bool  # raw_strain_px > abort_px: the control loop must stop


class StrainEstimator:
    """Tracker + deadband + abort flag: ``update(image) -> StrainReading``.

    ``template`` is the first frame after grasping (grey or BGR, any size the tracker
    accepts); ``margin`` the patch margin per side; readings with raw strain below
    ``limits.deadband_px`` read 0; readings above ``limits.abort_px`` are flagged ``over_limit``.
    """

    def __init__(
        self,
        template: NDArray,
        margin: float = 0.1,
        limits: StrainLimits = PAPER_STRAIN_LIMITS,
    ) -> None:
        self.deadband_px = limits.deadband_px
        self.abort_px = limits.abort_px
        self._tracker = HomographyTracker(template, margin)

    @property
    def corners0(self) -> NDArray[np.float64]:
        """(4, 2) patch corners in the template, px."""
        return self._tracker.corners0

    def update(self, image: NDArray) -> StrainReading:
        """Track ``image`` and measure the strain; ``TrackingLost`` propagates."""
        corners = self._tracker.update(image)
        raw = strain_px(corners, self._tracker.corners0)
        return StrainReading(
            strain_px=raw if raw >= self.deadband_px else 0.0,
            raw_strain_px=raw,
            corners_px=corners,
            over_limit=raw > self.abort_px,
        )

    def reset(self, template: NDArray) -> None:
        """Start over with a new template (strain 0)."""
        self._tracker.reset(template)
