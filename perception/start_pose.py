"""From the camera's estimate of the target to the ESC's start pose (the paper's theta0).

Chain (``T_a_b`` = frame b in frame a, conventions of ``estac.core.frames``)::

    T_base_opening = T_base_tcp(at capture) @ T_tcp_cam (hand-eye) @ T_cam_target
                     @ T_target_opening
    T_base_tip     = T_base_opening @ Tz(standoff_m)          # tip on the axis, above the mouth
    T_base_tcp     = T_base_tip @ inv(T_tcp_tip)

The held part's tip frame has the opening frame's orientation when assembled
(``estac.models.catalogue``), so placing the tip frame on the opening frame aligns the part with
the hole. The paper starts with no stand-off (``standoff_m = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from estac.core.frames import invert, matrix_to_ur_pose, ur_pose_to_matrix


@dataclass(frozen=True)
class StartPose:
    T_base_opening: NDArray  # (4, 4) estimated opening in the robot base frame
    T_base_tcp: NDArray  # (4, 4) TCP pose that puts the tip at the start
    tcp_pose: NDArray  # (6,) the same as a UR pose [x, y, z, rx, ry, rz]


def start_pose(
    T_cam_target: NDArray,
    T_target_opening: NDArray,
    T_tcp_cam: NDArray,
    tcp_pose_at_capture: NDArray,
    T_tcp_tip: NDArray | None = None,
    standoff_m: float = 0.0,
) -> StartPose:
    """The start TCP pose for an estimate ``T_cam_target`` taken at ``tcp_pose_at_capture``.

    ``T_tcp_cam`` is the hand-eye calibration; ``T_tcp_tip`` the held part's tip in the TCP
    frame (identity when the TCP is set to the tip, as ``estac.core.frames`` assumes).
    ``standoff_m`` (>= 0) keeps the tip that far out of the hole along the opening axis.
    """
    for name, T in (("T_cam_target", T_cam_target), ("T_target_opening", T_target_opening),
                    ("T_tcp_cam", T_tcp_cam)):
        if np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"{name} must be a finite 4x4 transform")
    if not np.isfinite(standoff_m) or standoff_m < 0:
        raise ValueError(f"standoff_m must be >= 0, got {standoff_m}")
    T_tcp_tip = np.eye(4) if T_tcp_tip is None else np.asarray(T_tcp_tip, dtype=float)
    T_base_cam = ur_pose_to_matrix(np.asarray(tcp_pose_at_capture, dtype=float)) @ T_tcp_cam
    T_base_opening = T_base_cam @ T_cam_target @ T_target_opening
    standoff = np.eye(4)
    standoff[2, 3] = standoff_m
    T_base_tcp = T_base_opening @ standoff @ invert(T_tcp_tip)
    return StartPose(T_base_opening, T_base_tcp, matrix_to_ur_pose(T_base_tcp))
