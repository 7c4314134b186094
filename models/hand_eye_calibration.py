"""The hand-eye calibration a real cell would have: a checkerboard seen from the wrist camera.

The twin does not draw the hand-eye error from an assumed spread: it runs the calibration a
user of the paper's cell runs (a checkerboard on the table, the arm taken to stations around
it, OpenCV's ``solvePnP`` on each view with the camera's factory intrinsics, then
``calibrateHandEye``) with the errors of that cell in its inputs:

- the corners are found with sub-pixel noise (``corner_sigma_px``);
- each station's TCP pose is reported with the arm's kinematic error;
- the views are taken through the unit's true lens and solved with the nominal one, so the
  calibration absorbs part of an intrinsics error as a mount offset, at the distance where
  it was taken (a principal point off sideways, a focal length off along the view).

The result is the believed camera frame in the true one; the twin's depth path does not see
the focal error the way a checkerboard does (depth comes from the stereo pair), which is a
real cell's inconsistency too. Geometry and sources: docs/simulation.md ("Vision error
budget").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from estac.core.frames import invert


@dataclass(frozen=True)
class CheckerboardCalibration:
    """How the calibration is taken (assumed: a common eye-in-hand routine; sources in
    docs/simulation.md)."""

    stations: int = 15  # views; MVTec HALCON's guide asks for at least 10
    inner_corners: tuple[int, int] = (9, 6)  # OpenCV's sample board
    square_m: float = 0.02
    distance_m: tuple[float, float] = (0.25, 0.40)  # the vision protocol's working range
    tilt_deg: float = 30.0  # the view's largest angle off the board's normal
    roll_deg: float = 45.0  # the largest turn about the view
    image_size_px: tuple[int, int] = (848, 480)
    margin_px: float = 10.0  # every corner this far inside the image
    # the wrist mount the calibration recovers: 120 mm behind the tip, 70 mm off its axis
    T_tcp_cam: tuple[tuple[float, ...], ...] = (
        (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, -0.07), (0.0, 0.0, 1.0, -0.12),
        (0.0, 0.0, 0.0, 1.0),
    )

    def board_points_m(self) -> NDArray:
        """The inner corners in the board's frame (z = 0), centred on the board."""
        cols, rows = self.inner_corners
        grid = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), axis=-1).reshape(-1, 2)
        centred = (grid - [(cols - 1) / 2, (rows - 1) / 2]) * self.square_m
        return np.column_stack([centred, np.zeros(len(centred))])


def small_transform(rng: np.random.Generator, sigma_m: float, sigma_rad: float) -> NDArray:
    """A rigid transform with Gaussian translation and rotation vector, per axis."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, sigma_rad, 3)).as_matrix()
    T[:3, 3] = rng.normal(0.0, sigma_m, 3)
    return T


def look_at_board(distance_m: float, tilt_rad: float, azimuth_rad: float,
                  roll_rad: float) -> NDArray:
    """``T_board_cam``: the camera ``distance_m`` from the board's centre, its view ``tilt_rad``
    off the board's normal (towards ``azimuth_rad``), turned ``roll_rad`` about the view."""
    direction = np.array([math.sin(tilt_rad) * math.cos(azimuth_rad),
                          math.sin(tilt_rad) * math.sin(azimuth_rad), math.cos(tilt_rad)])
    z_cam = -direction  # the optical axis looks at the centre
    x_cam = np.cross([0.0, 1.0, 0.0], z_cam)
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    R = np.column_stack([x_cam, y_cam, z_cam]) @ Rotation.from_rotvec([0, 0, roll_rad]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = distance_m * direction
    return T


def project(K: NDArray, T_cam_board: NDArray, points_board: NDArray) -> NDArray:
    """Pixel coordinates (N, 2) of board points through a pinhole without distortion."""
    points_cam = points_board @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
    uvw = points_cam @ np.asarray(K).T
    return uvw[:, :2] / uvw[:, 2:]


def _station_view(setup: CheckerboardCalibration, K_true: NDArray,
                  rng: np.random.Generator) -> NDArray:
    """A view whose corners all lie inside the image: ``T_board_cam`` (bounded redraws)."""
    width, height = setup.image_size_px
    points = setup.board_points_m()
    for _ in range(100):
        T_board_cam = look_at_board(
            rng.uniform(*setup.distance_m),
            math.radians(setup.tilt_deg) * math.sqrt(rng.uniform()),  # uniform in the cone
            rng.uniform(0.0, 2.0 * math.pi),
            math.radians(rng.uniform(-setup.roll_deg, setup.roll_deg)),
        )
        uv = project(K_true, invert(T_board_cam), points)
        inside = (uv > setup.margin_px) & (uv < np.array([width, height]) - setup.margin_px)
        if np.all(inside):
            return T_board_cam
    raise RuntimeError("no checkerboard view fits the image: the calibration's set-up is wrong")


def calibrate_hand_eye(
    K_true: NDArray,
    K_nominal: NDArray,
    corner_sigma_px: float,
    kinematic_sigma_m: float,
    kinematic_sigma_rad: float,
    rng: np.random.Generator,
    setup: CheckerboardCalibration = CheckerboardCalibration(),
) -> NDArray:
    """Run the checkerboard calibration; returns the believed camera frame in the true one
    (identity when every error is zero)."""
    T_tcp_cam = np.array(setup.T_tcp_cam, dtype=float)
    points = setup.board_points_m()
    R_base_tcp, t_base_tcp, R_cam_board, t_cam_board = [], [], [], []
    for _ in range(setup.stations):
        T_board_cam = _station_view(setup, K_true, rng)  # board frame = base frame
        T_base_tcp = T_board_cam @ invert(T_tcp_cam)
        reported = T_base_tcp @ small_transform(rng, kinematic_sigma_m, kinematic_sigma_rad)
        corners = project(K_true, invert(T_board_cam), points)
        corners = corners + rng.normal(0.0, corner_sigma_px, corners.shape)
        found, rvec, tvec = cv2.solvePnP(points, corners, np.asarray(K_nominal, dtype=float),
                                         None, flags=cv2.SOLVEPNP_ITERATIVE)
        if not found:
            raise RuntimeError("solvePnP found no board pose in a simulated view")
        R_base_tcp.append(reported[:3, :3])
        t_base_tcp.append(reported[:3, 3])
        R_cam_board.append(cv2.Rodrigues(rvec)[0])
        t_cam_board.append(tvec.ravel())
    R, t = cv2.calibrateHandEye(R_base_tcp, t_base_tcp, R_cam_board, t_cam_board)
    T_tcp_cam_calibrated = np.eye(4)
    T_tcp_cam_calibrated[:3, :3] = R
    T_tcp_cam_calibrated[:3, 3] = np.ravel(t)
    return invert(T_tcp_cam) @ T_tcp_cam_calibrated
