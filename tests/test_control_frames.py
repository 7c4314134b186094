"""Frame conventions: closed-form rotations against scipy, task frame round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from estac.core.frames import (
    TaskFrame,
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_rotvec,
    matrix_to_ur_pose,
    rotvec_to_matrix,
    task_pose_from_opening,
    transform,
    ur_pose_to_matrix,
)

unit = st.floats(-1.0, 1.0)
rotvecs = st.tuples(unit, unit, unit, st.floats(0.0, math.pi)).map(
    lambda v: np.array(v[:3]) / (np.linalg.norm(v[:3]) or 1.0) * v[3]
)
eulers = st.tuples(
    st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi)
).map(np.array)
poses = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), rotvecs).map(
    lambda v: np.concatenate([v[:3], v[3]])
)
thetas = st.tuples(*[st.floats(-0.02, 0.02)] * 3, *[st.floats(-0.5, 0.5)] * 3).map(np.array)


def angle_between(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(R_a.T @ R_b).as_rotvec()))


@settings(max_examples=300, deadline=None)
@given(rotvecs)
def test_rotvec_matches_scipy_including_near_pi(rotvec):
    R = rotvec_to_matrix(rotvec)
    np.testing.assert_allclose(R, Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-12)
    back = matrix_to_rotvec(R)
    assert np.linalg.norm(back) <= math.pi + 1e-12
    assert angle_between(rotvec_to_matrix(back), R) < 1e-9


@settings(max_examples=300, deadline=None)
@given(eulers)
def test_euler_is_scipys_intrinsic_xyz(angles):
    R = euler_to_matrix(angles)
    np.testing.assert_allclose(R, Rotation.from_euler("XYZ", angles).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(R)), R, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(poses, thetas)
def test_theta_round_trips_and_rotates_about_the_tip(start_pose, theta):
    frame = TaskFrame.from_start_pose(start_pose, np.array([0.3, -0.2, -1.0]))
    np.testing.assert_allclose(frame.tcp_pose(np.zeros(6))[:3], start_pose[:3], atol=1e-12)
    T_start = ur_pose_to_matrix(start_pose)
    assert (
        angle_between(ur_pose_to_matrix(frame.tcp_pose(np.zeros(6)))[:3, :3], T_start[:3, :3])
        < 1e-9
    )
    np.testing.assert_allclose(frame.theta(frame.tcp_pose(theta)), theta, atol=1e-9)
    turned = theta.copy()
    turned[3:] = 0.0
    np.testing.assert_allclose(frame.tcp_pose(theta)[:3], frame.tcp_pose(turned)[:3], atol=1e-12)


def test_plus_y_is_the_insertion_direction():
    start = np.array([0.4, 0.0, 0.3, 0.0, math.pi, 0.0])
    frame = TaskFrame.from_start_pose(start, np.array([0.0, 0.0, -2.0]))
    moved = frame.tcp_pose(np.array([0.0, 0.001, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(moved[:3] - start[:3], [0.0, 0.0, -0.001], atol=1e-12)


def test_task_frame_from_an_opening_inserts_along_minus_z_of_the_opening():
    R_base_opening = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    T_base_opening = transform(R_base_opening, np.array([0.6, 0.1, 0.05]))
    T_base_task = task_pose_from_opening(T_base_opening)
    np.testing.assert_allclose(T_base_task[:3, 1], -R_base_opening[:, 2], atol=1e-12)
    np.testing.assert_allclose(T_base_task[:3, 0], R_base_opening[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(T_base_task[:3, :3]), 1.0)
    np.testing.assert_allclose(T_base_task[:3, 3], T_base_opening[:3, 3])
    tip = np.array([0.6, 0.1, 0.06])
    np.testing.assert_allclose(task_pose_from_opening(T_base_opening, tip)[:3, 3], tip)
    start = matrix_to_ur_pose(transform(R_base_opening, tip))
    frame = TaskFrame.from_opening(T_base_opening, start)
    deeper = frame.tcp_pose(np.array([0.0, 0.002, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(deeper[:3] - tip, -0.002 * R_base_opening[:, 2], atol=1e-12)


def test_bad_shapes_and_axes_are_refused():
    with pytest.raises(ValueError, match="pose"):
        ur_pose_to_matrix(np.zeros(5))
    with pytest.raises(ValueError, match="insertion_axis_base"):
        TaskFrame.from_start_pose(np.zeros(6), np.zeros(3))
