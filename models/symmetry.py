"""Symmetries of a part, measured on surface samples: rotations about its opening's axis, and
twins (rotations about a parallel axis that carry the opening onto an identical one).

One measurement for the catalogue (which records each target's symmetry) and the pose
metrics (which must not count a symmetric part's roll, or its twin hole, as an error).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from estac.core.frames import rot_z
from estac.models.catalogue import Symmetry


def _maps_onto_itself(
    tree: cKDTree, moved: NDArray, tolerance_m: float, percentile: float
) -> bool:
    """Whether the ``percentile`` of the moved points' distances to ``tree`` is within
    ``tolerance_m``: the same answer as an unbounded search, at a fraction of its cost.

    The search gives up beyond twice the tolerance (8x faster on 00320's socket, whose
    rotations leave most points far from any other). numpy's percentile interpolates the
    order statistics at ``floor(q)`` and ``floor(q) + 1``, ``q = percentile / 100 (n - 1)``:
    both within the bound, the bounded distances give it exactly; the lower one beyond it,
    the percentile exceeds the tolerance; only the lower one within and the upper one beyond
    needs the unbounded search.
    """
    bound_m = 2.0 * tolerance_m
    distances, _ = tree.query(moved, distance_upper_bound=bound_m)
    within = int(np.count_nonzero(np.isfinite(distances)))
    lower = math.floor(percentile / 100.0 * (len(distances) - 1))
    if lower >= within:
        return False
    if lower + 1 < within or within == len(distances):
        return float(np.percentile(np.minimum(distances, bound_m), percentile)) <= tolerance_m
    distances, _ = tree.query(moved)
    return float(np.percentile(distances, percentile)) <= tolerance_m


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
        return _maps_onto_itself(tree, points_open @ rot_z(angle_rad).T, tolerance_m, percentile)

    if all(maps_onto_itself(np.radians(a)) for a in (17.0, 33.0, 71.0, 137.0)):
        return Symmetry(0)
    for order in orders:
        if maps_onto_itself(2.0 * np.pi / order):
            return Symmetry(order)
    return Symmetry(1)


def detect_twins(
    points_obj: NDArray,
    T_obj_opening: NDArray,
    tolerance_m: float,
    orders: tuple[int, ...] = (2, 3, 4, 6),
    percentile: float = 99.0,
    min_shift_m: float = 2e-3,
) -> tuple[NDArray, ...]:
    """Rigid motions (4x4, object frame) that map the sampled surface onto itself and move the
    opening by more than ``min_shift_m``: rotations by 2 pi k / n about the axis parallel to the
    opening's z through the centre of the surface's footprint (a plate with two identical
    holes turns a half turn about its middle). The same test as :func:`detect_symmetry`."""
    points_obj = np.asarray(points_obj, dtype=float)
    T_obj_opening = np.asarray(T_obj_opening, dtype=float)
    R_axis = T_obj_opening[:3, :3]
    points_axis = points_obj @ R_axis  # coordinates along the opening's x, y, z
    centre = R_axis @ np.append(0.5 * (points_axis[:, :2].min(0) + points_axis[:, :2].max(0)), 0)
    tree = cKDTree(points_obj)
    twins: list[NDArray] = []
    for order in orders:
        for k in range(1, order):
            T = np.eye(4)
            T[:3, :3] = R_axis @ rot_z(2.0 * np.pi * k / order) @ R_axis.T
            T[:3, 3] = centre - T[:3, :3] @ centre
            shift_m = np.linalg.norm(T[:3, :3] @ T_obj_opening[:3, 3] + T[:3, 3]
                                     - T_obj_opening[:3, 3])  # fmt: skip
            known = any(np.allclose(T, S, atol=1e-9) for S in twins)
            if shift_m > min_shift_m and not known and _maps_onto_itself(
                tree, points_obj @ T[:3, :3].T + T[:3, 3], tolerance_m, percentile
            ):
                twins.append(T)
    return tuple(twins)
