"""The insertion objective (paper, "Control Objective").

L_insertion = |y - (y0 + d)|: distance of the MEASURED tip (the arm's TCP, not the command)
from full depth along the task frame's +y (the insertion direction; the paper's base-frame Y
pointed out of the lock, hence its ``Y(t0) - d``). L = L_insertion + lambda * L_strain.
Works on floats and on arrays alike.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

SUCCESS_TOLERANCE_M = 0.0005  # the paper's success test: L_insertion < 0.5 mm


def insertion_error_m(
    y_tip_m: ArrayLike, y_start_m: ArrayLike, depth_m: ArrayLike
) -> float | NDArray:
    """L_insertion (m) of a measured tip at ``y_tip_m``, started at ``y_start_m``."""
    return np.abs(np.asarray(y_tip_m) - (np.asarray(y_start_m) + np.asarray(depth_m)))


def objective(
    insertion_error_m: ArrayLike, strain_px: ArrayLike, strain_weight_m_per_px: float
) -> float | NDArray:
    """L = L_insertion + lambda * L_strain (m)."""
    return np.asarray(insertion_error_m) + strain_weight_m_per_px * np.asarray(strain_px)


def is_inserted(
    insertion_error_m: ArrayLike, tolerance_m: float = SUCCESS_TOLERANCE_M
) -> bool | NDArray:
    """The paper's success test, L_insertion < ``tolerance_m``: depth along the axis only
    (the controllers also bound the tip across it: ``InsertionConfig.is_success``)."""
    inserted = np.asarray(insertion_error_m) < tolerance_m
    return inserted if inserted.ndim else bool(inserted)
