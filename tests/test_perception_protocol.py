"""The paper's camera-pose protocol and the start pose derived from an estimate."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estac.core.frames import matrix_to_ur_pose, ur_pose_to_matrix
from estac.models.sim_camera import D435_K_848x480
from estac.perception.protocol import (
    ProtocolConfig,
    camera_angles_deg,
    projects_inside,
    sample_camera_poses,
)
from estac.perception.start_pose import start_pose

T_WORLD_OPENING = np.eye(4)
T_WORLD_OPENING[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
T_WORLD_OPENING[:3, 3] = [0.1, -0.2, 0.03]
CORNERS_WORLD = np.array([[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01)
                          for z in (-0.03, 0.0)]) + T_WORLD_OPENING[:3, 3]


def sample(count: int, seed: int) -> list[np.ndarray]:
    return sample_camera_poses(T_WORLD_OPENING, CORNERS_WORLD, D435_K_848x480, (848, 480), count,
                               np.random.default_rng(seed))


def test_poses_follow_the_protocol():
    poses = sample(40, seed=0)
    rolls, yaws, pitches = [], [], []
    for T_world_cam in poses:
        offset = T_WORLD_OPENING[:3, :3].T @ (T_world_cam[:3, 3] - T_WORLD_OPENING[:3, 3])
        assert np.all(np.abs(offset[:2]) <= 0.1) and 0.2 <= offset[2] <= 0.4
        points_cam = (CORNERS_WORLD - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
        assert projects_inside(points_cam, D435_K_848x480, 848, 480, 10.0)
        pitch, roll, yaw = camera_angles_deg(T_WORLD_OPENING[:3, :3].T @ T_world_cam[:3, :3])
        rolls.append(roll)
        yaws.append(yaw)
        pitches.append(pitch)
    assert max(np.abs(rolls)) <= 45.0
    assert max(np.abs(rolls)) > 20.0  # orientations vary, not just a fixed look-down
    assert max(np.abs(yaws)) > 10.0 and max(np.abs(pitches)) > 10.0


def test_sampling_is_seeded():
    first, again, other = sample(3, 5), sample(3, 5), sample(3, 6)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not np.allclose(first[0], other[0])


def test_sampling_fails_clearly_when_the_target_cannot_fit():
    huge = (CORNERS_WORLD - T_WORLD_OPENING[:3, 3]) * 50.0 + T_WORLD_OPENING[:3, 3]
    with pytest.raises(RuntimeError, match="found 0 of 1 poses"):
        sample_camera_poses(T_WORLD_OPENING, huge, D435_K_848x480, (848, 480), 1,
                            np.random.default_rng(0), ProtocolConfig(max_draws=2000))
    with pytest.raises(ValueError, match="cube_size_m"):
        ProtocolConfig(cube_size_m=0.0)


def test_start_pose_puts_the_tip_on_the_estimated_opening():
    rng = np.random.default_rng(1)
    T_base_tcp_capture = ur_pose_to_matrix(np.r_[0.4, 0.1, 0.5, rng.normal(size=3) * 0.5])
    T_tcp_cam = ur_pose_to_matrix(np.array([0.05, 0.0, 0.02, 0.0, 0.1, 0.0]))
    T_target_opening = np.eye(4)
    T_target_opening[2, 3] = 0.025
    T_base_target = ur_pose_to_matrix(np.array([0.6, -0.1, 0.0, 0.0, 0.0, 0.7]))
    T_cam_target = np.linalg.inv(T_base_tcp_capture @ T_tcp_cam) @ T_base_target
    T_tcp_tip = ur_pose_to_matrix(np.array([0.0, 0.0, 0.15, 0.0, 0.0, 0.0]))

    start = start_pose(T_cam_target, T_target_opening, T_tcp_cam,
                       matrix_to_ur_pose(T_base_tcp_capture), T_tcp_tip, standoff_m=0.004)
    T_base_opening = T_base_target @ T_target_opening
    np.testing.assert_allclose(start.T_base_opening, T_base_opening, atol=1e-12)
    T_base_tip = start.T_base_tcp @ T_tcp_tip
    np.testing.assert_allclose(T_base_tip[:3, :3], T_base_opening[:3, :3], atol=1e-12)
    np.testing.assert_allclose(T_base_tip[:3, 3],
                               T_base_opening[:3, 3] + 0.004 * T_base_opening[:3, 2], atol=1e-12)
    np.testing.assert_allclose(ur_pose_to_matrix(start.tcp_pose), start.T_base_tcp, atol=1e-12)


def test_start_pose_rejects_bad_input():
    with pytest.raises(ValueError, match="standoff_m"):
        start_pose(np.eye(4), np.eye(4), np.eye(4), np.zeros(6), standoff_m=-0.001)
    with pytest.raises(ValueError, match="T_cam_target"):
        start_pose(np.full((4, 4), np.nan), np.eye(4), np.eye(4), np.zeros(6))
