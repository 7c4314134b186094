"""Rotational symmetry of a part about its opening's axis, measured on surface samples.

One measurement for the catalogue (which records each target's symmetry) and the pose
metrics (which must not count a symmetric part's roll as an error).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from models.catalogue import Symmetry


def rot_z(angle_rad: float) -> NDArray:
    """Rotation matrix (3, 3) about z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def detect_symmetry(
    points_obj: NDArray,
    T_obj_opening: NDArray,
    tolerance_m: float,
    orders: tuple[int, ...] = (8, 6, 4, 3, 2),
    percentile: float = 99.0,
) -> Symmetry:
    """The rotational symmetry of a sampled surface about the opening's z axis.

    ``points_obj`` (N, 3) are surface samples in the object frame. A rotation by 2 pi / n is a
    symmetry when the rotated points lie within ``tolerance_m`` of the samples for all but
    ``100 - percentile`` % of them (a high percentile, so that small features such as a
    keyway or a hexagonal recess break the symmetry); continuous (order 0) when several
    irrational-ish angles all pass. The highest order that passes wins; 1 when none does.
    """
    points_open = (np.asarray(points_obj) - T_obj_opening[:3, 3]) @ T_obj_opening[:3, :3]
    tree = cKDTree(points_open)

    def maps_onto_itself(angle_rad: float) -> bool:
        distances, _ = tree.query(points_open @ rot_z(angle_rad).T)
        return float(np.percentile(distances, percentile)) <= tolerance_m

    if all(maps_onto_itself(np.radians(a)) for a in (17.0, 33.0, 71.0, 137.0)):
        return Symmetry(0)
    for order in orders:
        if maps_onto_itself(2.0 * np.pi / order):
            return Symmetry(order)
    return Symmetry(1)
