"""Pose metrics on hand-made cases: Euler table entries, BOP re/te, ADD/ADD-S, symmetries."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from estac.models.catalogue import Symmetry
from estac.models.symmetry import _maps_onto_itself, detect_symmetry, detect_twins
from estac.perception.metrics import (
    add_m,
    add_or_adds_m,
    adds_m,
    mean_std_abs,
    pose_error,
    rotation_angle_deg,
)


def pose(rotvec=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.3)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def about_opening_z(T_cam_obj: np.ndarray, T_obj_opening: np.ndarray, deg: float) -> np.ndarray:
    """``T_cam_obj`` turned by ``deg`` about the opening's z axis (through its origin)."""
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    return T_cam_obj @ T_obj_opening @ turn @ np.linalg.inv(T_obj_opening)


OPENING = pose(t=(0.01, -0.005, 0.02))  # off the object origin, to test the lever arm


def test_exact_estimate_has_no_error():
    gt = pose((0.3, -0.2, 0.1))
    error = pose_error(gt, gt, OPENING, Symmetry(1))
    assert error.re_deg == pytest.approx(0.0, abs=1e-6) and error.te_m == pytest.approx(0.0)
    assert error.within_basin()


@pytest.mark.parametrize(("axis", "field"), [("x", "pitch_deg"), ("y", "yaw_deg"),
                                             ("z", "roll_deg")])
def test_a_single_axis_error_shows_in_its_euler_angle(axis, field):
    gt = pose((0.2, 0.1, -0.4))
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler(axis, 3.0, degrees=True).as_matrix()
    est = gt @ OPENING @ turn @ np.linalg.inv(OPENING)
    error = pose_error(est, gt, OPENING, Symmetry(1))
    assert getattr(error, field) == pytest.approx(3.0, abs=1e-9)
    others = {"pitch_deg", "yaw_deg", "roll_deg"} - {field}
    assert all(abs(getattr(error, name)) < 1e-9 for name in others)
    assert error.re_deg == pytest.approx(3.0) and error.te_m == pytest.approx(0.0, abs=1e-12)


def test_translation_error_is_per_axis_in_the_camera_frame():
    gt = pose((0.5, 0.0, 0.0))
    est = gt.copy()
    est[:3, 3] += [0.001, -0.002, 0.0005]
    error = pose_error(est, gt, OPENING, Symmetry(1))
    np.testing.assert_allclose(error.trans_cam_m, [0.001, -0.002, 0.0005], atol=1e-12)
    assert error.te_m == pytest.approx(np.sqrt(0.001**2 + 0.002**2 + 0.0005**2))
    assert not error.within_basin(te_max_m=2e-3)


@pytest.mark.parametrize(("order", "turn_deg", "expected_re_deg"), [
    (0, 73.0, 0.0),  # continuous: any roll is free
    (4, 90.0, 0.0),
    (4, 92.0, 2.0),  # 2 deg past a symmetry
    (2, 90.0, 90.0),  # 2-fold: 90 deg is a real error
    (1, 180.0, 180.0),
])
def test_symmetric_roll_errors_are_not_errors(order, turn_deg, expected_re_deg):
    gt = pose((0.1, 0.7, -0.3))
    est = about_opening_z(gt, OPENING, turn_deg)
    error = pose_error(est, gt, OPENING, Symmetry(order))
    assert error.re_deg == pytest.approx(expected_re_deg, abs=1e-6)
    assert error.te_m == pytest.approx(0.0, abs=1e-12)  # the opening centre did not move


def test_continuous_symmetry_keeps_the_tilt_error():
    gt = pose((0.1, 0.7, -0.3))
    tilt = np.eye(4)
    tilt[:3, :3] = Rotation.from_euler("zx", [40.0, 4.0], degrees=True).as_matrix()
    est = gt @ OPENING @ tilt @ np.linalg.inv(OPENING)
    assert pose_error(est, gt, OPENING, Symmetry(0)).re_deg == pytest.approx(4.0, abs=1e-6)


def test_add_and_adds_on_a_box():
    points = trimesh.creation.box((0.02, 0.02, 0.01)).sample(3000, return_index=False)
    gt = pose()
    shifted = gt.copy()
    shifted[0, 3] += 0.001
    assert add_m(shifted, gt, points) == pytest.approx(0.001)
    flipped = about_opening_z(gt, np.eye(4), 90.0)  # a square box maps onto itself
    assert add_m(flipped, gt, points) > 0.005
    assert adds_m(flipped, gt, points) < 0.001
    assert add_or_adds_m(flipped, gt, points, Symmetry(4)) == adds_m(flipped, gt, points)
    assert add_or_adds_m(flipped, gt, points, Symmetry(1)) == add_m(flipped, gt, points)


def test_detect_symmetry_of_primitives():
    cylinder, _ = trimesh.sample.sample_surface(trimesh.creation.cylinder(0.01, 0.02), 8000,
                                                seed=0)
    square, _ = trimesh.sample.sample_surface(trimesh.creation.box((0.02, 0.02, 0.01)), 8000,
                                              seed=0)
    oblong, _ = trimesh.sample.sample_surface(trimesh.creation.box((0.03, 0.02, 0.01)), 8000,
                                              seed=0)
    assert detect_symmetry(cylinder, np.eye(4), 1.5e-3).order == 0
    assert detect_symmetry(square, np.eye(4), 1.5e-3).order == 4
    assert detect_symmetry(oblong, np.eye(4), 1.5e-3).order == 2
    off_axis = np.eye(4)
    off_axis[0, 3] = 0.004  # about an axis that is not the box's: no symmetry
    assert detect_symmetry(oblong, off_axis, 1.5e-3).order == 1
    notched = square[~((square[:, 0] > 0.006) & (np.abs(square[:, 1]) < 0.002))]  # a keyway
    assert detect_symmetry(notched, np.eye(4), 1.5e-3).order == 1


def _moved_by(offsets_m: list[float]) -> tuple[cKDTree, np.ndarray]:
    """Points 1 m apart and the same points moved by ``offsets_m`` (their distances to the
    originals, which stay the nearest)."""
    points = np.zeros((len(offsets_m), 3))
    points[:, 0] = np.arange(len(offsets_m))
    moved = points.copy()
    moved[:, 1] = offsets_m
    return cKDTree(points), moved


@pytest.mark.parametrize(
    ("upper_m", "lower_m", "expected"),
    [
        (1.0e-3, 0.8e-3, True),  # both order statistics within the search bound (2 mm)
        (10e-3, 0.8e-3, False),  # the upper one beyond: the clipped search would say True
        (2.5e-3, 0.0, True),  # the upper one beyond, the percentile still within tolerance
        (10e-3, 5e-3, False),  # the lower one beyond
    ],
)
def test_bounded_search_gives_the_exact_percentile_test(upper_m, lower_m, expected):
    # 101 distances: 94 zeros, then lower_m, then 6 x upper_m; the 94.1th percentile
    # interpolates between the 95th and 96th smallest (lower_m and upper_m) by 0.1
    tree, moved = _moved_by([0.0] * 94 + [lower_m] + [upper_m] * 6)
    exact = np.percentile(tree.query(moved)[0], 94.1) <= 1e-3
    assert exact is np.bool_(expected)
    assert _maps_onto_itself(tree, moved, 1e-3, 94.1) is expected


def test_bounded_search_agrees_with_the_unbounded_one_on_random_clouds():
    rng = np.random.default_rng(1)
    for _ in range(100):
        points = rng.uniform(-0.01, 0.01, (int(rng.integers(5, 300)), 3))
        moved = points + rng.normal(0.0, rng.choice([1e-4, 5e-4, 1e-3, 3e-3]), points.shape)
        tree = cKDTree(points)
        exact_m = np.percentile(tree.query(moved)[0], [50.0, 95.0, 100.0])
        for percentile, distance_m in zip((50.0, 95.0, 100.0), exact_m, strict=True):
            for tolerance_m in (2e-4, 1e-3):
                assert _maps_onto_itself(tree, moved, tolerance_m, percentile) == (
                    distance_m <= tolerance_m
                )


def _plate_with_two_holes(notched: bool) -> np.ndarray:
    """Surface samples of a 60 x 20 x 4 mm plate, holes of 4 mm radius at x = 0 and -12 mm."""
    points, _ = trimesh.sample.sample_surface(trimesh.creation.box((0.06, 0.02, 0.004)), 20000,
                                              seed=0)
    points[:, 0] -= 0.006  # the plate's middle at x = -6 mm
    keep = np.ones(len(points), bool)
    for x in (0.0, -0.012):
        keep &= np.hypot(points[:, 0] - x, points[:, 1]) > 0.004
    if notched:  # a notch at one end breaks the half turn
        keep &= ~((points[:, 0] > 0.018) & (np.abs(points[:, 1]) < 0.004))
    return points[keep]


def test_twin_holes_are_found_and_measured_as_the_same_pose():
    T_obj_opening = np.eye(4)
    T_obj_opening[2, 3] = 0.002  # the hole at x = 0
    (twin,) = detect_twins(_plate_with_two_holes(False), T_obj_opening, 1.5e-3)
    np.testing.assert_allclose(Symmetry(1, (twin,)).openings(T_obj_opening)[1][:3, 3],
                               [-0.012, 0.0, 0.002], atol=2e-4)
    assert detect_twins(_plate_with_two_holes(True), T_obj_opening, 1.5e-3) == ()
    gt = pose((0.3, -0.2, 0.1))
    at_twin = gt @ twin  # the camera sees the plate turned: its hole is where the twin was
    plain = pose_error(at_twin, gt, T_obj_opening, Symmetry(1))
    assert plain.te_m == pytest.approx(0.012, abs=2e-4) and plain.re_deg > 170.0
    twinned = pose_error(at_twin, gt, T_obj_opening, Symmetry(1, (twin,)))
    assert twinned.te_m < 1e-4 and twinned.re_deg < 0.1
    with pytest.raises(ValueError, match="twins"):
        Symmetry(1, (np.eye(3),))


def test_summaries_and_bad_input():
    assert mean_std_abs(np.array([-1.0, 1.0, 3.0])) == pytest.approx((5 / 3, np.std([1, 1, 3])))
    assert rotation_angle_deg(Rotation.from_euler("x", 30, degrees=True).as_matrix()) == (
        pytest.approx(30.0))
    with pytest.raises(ValueError, match="no values"):
        mean_std_abs(np.array([]))
    with pytest.raises(ValueError, match="T_cam_obj_est"):
        pose_error(np.eye(3), np.eye(4), np.eye(4), Symmetry(1))
