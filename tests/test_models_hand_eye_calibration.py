"""The simulated checkerboard hand-eye calibration: exact without errors, absorbs a lens error
where it was taken, and averages its noise down with more stations."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from estac.core.frames import invert
from estac.models.hand_eye_calibration import (
    CheckerboardCalibration,
    calibrate_hand_eye,
    look_at_board,
    project,
)
from estac.models.sim_camera import D435_K_848x480

K = np.array(D435_K_848x480)


def _lens(cx_px: float = 0.0, focal_scale: float = 1.0) -> np.ndarray:
    K_true = K.copy()
    K_true[0, 0] *= focal_scale
    K_true[1, 1] *= focal_scale
    K_true[0, 2] += cx_px
    return K_true


def test_without_errors_the_calibration_is_exact() -> None:
    T = calibrate_hand_eye(K, K, 0.0, 0.0, 0.0, np.random.default_rng(0))
    np.testing.assert_allclose(T, np.eye(4), atol=1e-7)


@pytest.mark.parametrize("lens", [dict(cx_px=2.0), dict(focal_scale=1.005)])
def test_a_lens_error_is_absorbed_at_the_calibrations_distance(lens: dict) -> None:
    """A board solved through the nominal lens is off in the believed camera frame; mapped
    through the calibrated frame it lands near its true place, as the calibration's own views
    did (the views straddle 0.325 m)."""
    K_true = _lens(**lens)
    T_cam_believed = calibrate_hand_eye(K_true, K, 0.0, 0.0, 0.0, np.random.default_rng(1))
    setup = CheckerboardCalibration()
    points = setup.board_points_m()
    T_cam_board = invert(look_at_board(0.325, math.radians(10), 0.3, 0.2))
    _, rvec, tvec = cv2.solvePnP(points, project(K_true, T_cam_board, points), K, None)
    T_believed_board = np.eye(4)
    T_believed_board[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_believed_board[:3, 3] = tvec.ravel()
    raw_m = np.linalg.norm(T_believed_board[:3, 3] - T_cam_board[:3, 3])
    calibrated_m = np.linalg.norm((T_cam_believed @ T_believed_board)[:3, 3] - T_cam_board[:3, 3])
    assert raw_m > 4e-4  # the lens error alone: about a millimetre
    assert calibrated_m < 0.3 * raw_m


def test_more_stations_average_the_noise_down() -> None:
    def spread_mm(stations: int) -> float:
        setup = dataclasses.replace(CheckerboardCalibration(), stations=stations)
        offsets = [calibrate_hand_eye(K, K, 0.2, 5e-4, math.radians(0.05),
                                      np.random.default_rng(seed), setup)[:3, 3]
                   for seed in range(30)]
        return float(np.std(offsets) * 1e3)

    few, many = spread_mm(6), spread_mm(30)
    assert 0.05 < many < few < 3.0


def test_a_board_that_never_fits_the_image_is_an_error() -> None:
    setup = dataclasses.replace(CheckerboardCalibration(), image_size_px=(40, 30))
    with pytest.raises(RuntimeError, match="fits the image"):
        calibrate_hand_eye(K, K, 0.0, 0.0, 0.0, np.random.default_rng(0), setup)
