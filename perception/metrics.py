"""Pose-estimation errors: the paper's per-axis table, BOP's re/te, ADD and ADD-S.

All functions are pure (arrays in, numbers out). Poses are 4x4 homogeneous transforms
``T_cam_obj`` (object in camera). Errors are measured on the target's OPENING frame
(``T_cam_obj @ T_obj_opening``): its origin is the point the start pose depends on, and the
target's rotational symmetry (``Symmetry(order)``) is about the opening's z axis through that
origin, so a symmetric ambiguity changes the rotation but never the translation error. A
target with twin openings (``Symmetry.twins``: a plate with two identical holes) is measured
against the true opening nearest the estimate's: the twin pose is the same pose.

Euler convention (one for the whole project's pose tables): the error rotation
``R_err = R_gt^T R_est`` in the opening frame is decomposed as intrinsic Z-Y-X,
``R_err = Rz(roll) @ Ry(yaw) @ Rx(pitch)``: roll about the opening axis (the axis a symmetric
part is ambiguous about), yaw about y, pitch about x. Translation errors are per axis in the
camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from estac.core.frames import roll_yaw_pitch_deg, rot_z
from estac.models.catalogue import Symmetry


@dataclass(frozen=True)
class PoseError:
    """Errors of one estimate (degrees, metres)."""

    pitch_deg: float
    roll_deg: float
    yaw_deg: float
    trans_cam_m: NDArray  # (3,) est - gt of the opening origin, camera frame
    re_deg: float  # BOP rotation error: angle of R_gt^T R_est (symmetry-minimised)
    te_m: float  # BOP translation error: |t_est - t_gt| of the opening origin

    def within_basin(self, te_max_m: float = 2.5e-3, re_max_deg: float = 5.0) -> bool:
        """Whether the ESC can start from this estimate (its basin of attraction)."""
        return self.te_m <= te_max_m and self.re_deg <= re_max_deg


def rotation_angle_deg(R: NDArray) -> float:
    """Angle of a rotation matrix, in degrees (0..180); atan2 keeps small angles precise."""
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos = 0.5 * (np.trace(R) - 1.0)
    return float(np.degrees(np.arctan2(sin, cos)))


def symmetric_rotation_error(R_err: NDArray, symmetry: Symmetry) -> NDArray:
    """``R_err @ Rz(phi)`` for the symmetry angle phi that makes the error smallest.

    ``R_err = R_gt^T R_est`` in the opening frame; the estimate is equally right after any
    rotation about the opening's z axis that maps the target onto itself.
    """
    if symmetry.order < 0:
        raise ValueError(f"symmetry.order must be >= 0, got {symmetry.order}")
    if symmetry.order == 1:
        return R_err
    # trace(R_err Rz(phi)) = (A00 + A11) cos phi + (A01 - A10) sin phi + A22: maximised at
    best = float(np.arctan2(R_err[0, 1] - R_err[1, 0], R_err[0, 0] + R_err[1, 1]))
    if symmetry.order == 0:
        return R_err @ rot_z(best)
    step = 2.0 * np.pi / symmetry.order
    candidates = [R_err @ rot_z(step * k) for k in range(symmetry.order)]
    return min(candidates, key=lambda R: -np.trace(R))


def pose_error(
    T_cam_obj_est: NDArray,
    T_cam_obj_gt: NDArray,
    T_obj_opening: NDArray,
    symmetry: Symmetry,
) -> PoseError:
    """The paper's Euler and per-axis errors plus BOP re/te, symmetry-aware (see module doc)."""
    for name, T in (("T_cam_obj_est", T_cam_obj_est), ("T_cam_obj_gt", T_cam_obj_gt)):
        if np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"{name} must be a finite 4x4 transform")
    T_est = np.asarray(T_cam_obj_est) @ T_obj_opening
    T_gt = min(
        (np.asarray(T_cam_obj_gt) @ T for T in symmetry.openings(T_obj_opening)),
        key=lambda T: float(np.linalg.norm(T[:3, 3] - T_est[:3, 3])),
    )
    R_err = symmetric_rotation_error(T_gt[:3, :3].T @ T_est[:3, :3], symmetry)
    roll, yaw, pitch = roll_yaw_pitch_deg(R_err)
    trans = T_est[:3, 3] - T_gt[:3, 3]
    return PoseError(
        pitch_deg=float(pitch),
        roll_deg=float(roll),
        yaw_deg=float(yaw),
        trans_cam_m=trans,
        re_deg=rotation_angle_deg(R_err),
        te_m=float(np.linalg.norm(trans)),
    )


def _transform(T: NDArray, points: NDArray) -> NDArray:
    return points @ T[:3, :3].T + T[:3, 3]


def add_m(T_est: NDArray, T_gt: NDArray, points_obj: NDArray) -> float:
    """ADD: mean distance between model points under the two poses (metres)."""
    offsets = _transform(T_est, points_obj) - _transform(T_gt, points_obj)
    return float(np.mean(np.linalg.norm(offsets, axis=1)))


def adds_m(T_est: NDArray, T_gt: NDArray, points_obj: NDArray) -> float:
    """ADD-S: mean distance from each estimated model point to the closest true one."""
    distances, _ = cKDTree(_transform(T_gt, points_obj)).query(_transform(T_est, points_obj))
    return float(np.mean(distances))


def add_or_adds_m(T_est: NDArray, T_gt: NDArray, points_obj: NDArray, symmetry: Symmetry) -> float:
    """ADD for parts without symmetry, ADD-S for symmetric ones (BOP's ADD(-S))."""
    if symmetry.order == 1 and not symmetry.twins:
        return add_m(T_est, T_gt, points_obj)
    return adds_m(T_est, T_gt, points_obj)


def mean_std_abs(values: NDArray) -> tuple[float, float]:
    """Mean and standard deviation of absolute values: the paper's table entries."""
    absolute = np.abs(np.asarray(values, dtype=float))
    if absolute.size == 0:
        raise ValueError("no values to summarise")
    return float(absolute.mean()), float(absolute.std())
