"""Pose estimation on rendered frames: recovers known poses, replays identically from a BOP
folder, and refuses bad input with a clear message."""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import pytest
import trimesh
from perception_scenes import render_protocol_samples
from scipy.spatial.transform import Rotation

from estac.core.camera import RgbdFrame
from estac.models.catalogue import InsertionObject, Symmetry, get_object
from estac.perception.cameras import ReplayCamera, write_bop_folder
from estac.perception.metrics import pose_error
from estac.perception.optional import MissingDependencyError
from estac.perception.pose import (
    IcpConfig,
    IcpPoseEstimator,
    depth_discrepancy,
    depth_window,
    make_estimator,
    orientation_hypotheses,
    prepare_model,
    roll_alternatives,
)
from estac.perception.reproducible import seeded_open3d
from estac.perception.segmentation import DepthSegmenter

# 00320: a plate without symmetry; 00296: a part on a boss, 2-fold about the opening axis
CASES = {"00320": Symmetry(1), "00296": Symmetry(2)}


@pytest.fixture(scope="module")
def estimator() -> IcpPoseEstimator:
    return IcpPoseEstimator()


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    obj = dataclasses.replace(get_object(request.param), symmetry=CASES[request.param])
    return obj, render_protocol_samples(obj, count=2, seed=7)


def test_recovers_known_poses_on_rendered_frames(case, estimator):
    obj, samples = case
    for sample in samples:
        mask = DepthSegmenter().segment(sample.frame, sample.prompt)
        estimate = estimator.estimate(sample.frame, mask, obj)
        error = pose_error(estimate.T_cam_obj, sample.T_cam_target, obj.T_target_opening,
                           obj.symmetry)
        assert error.te_m < 1e-3, obj.object_id
        assert error.re_deg < 2.0, obj.object_id
        assert estimate.score > 0.5 and estimate.time_s > 0


def test_bop_replay_gives_the_same_estimates(case, estimator, tmp_path):
    obj, samples = case
    folder = write_bop_folder(tmp_path / "scene", [s.frame for s in samples],
                              [s.T_cam_target for s in samples], obj.object_id)
    with ReplayCamera(folder) as replay:
        for sample in samples:
            frame = replay.read()
            live = estimator.estimate(sample.frame, sample.target_mask, obj)
            replayed = estimator.estimate(frame, sample.target_mask, obj)
            np.testing.assert_array_equal(replayed.T_cam_obj, live.T_cam_obj)
            np.testing.assert_allclose(
                replay.ground_truth(replay.last_frame_id)[str(int(obj.object_id))],
                sample.T_cam_target, atol=1e-9)


def test_the_same_frame_gives_the_same_mask_and_pose_to_the_last_bit(case):
    """Open3D's threads would split RANSAC draws and ICP sums by scheduling (on two cores
    repeated estimates differed in the last bits, under load by micrometres)."""
    obj, samples = case
    sample = samples[0]
    masks = [DepthSegmenter().segment(sample.frame, sample.prompt) for _ in range(3)]
    poses = [IcpPoseEstimator().estimate(sample.frame, masks[0], obj).T_cam_obj
             for _ in range(3)]
    for mask, T_cam_obj in zip(masks[1:], poses[1:], strict=True):
        np.testing.assert_array_equal(mask, masks[0])
        np.testing.assert_array_equal(T_cam_obj, poses[0])


def test_seeded_open3d_runs_one_thread_and_restores_the_limit():
    o3d.utility.set_max_threads(2)
    try:
        with pytest.raises(RuntimeError, match="inside"), seeded_open3d(0):
            assert o3d.utility.get_max_threads() == 1
            raise RuntimeError("inside")
        assert o3d.utility.get_max_threads() == 2
    finally:
        o3d.utility.set_max_threads(0)


def test_bad_inputs_give_clear_errors(case, estimator):
    obj, samples = case
    sample = samples[0]
    frame, mask = sample.frame, sample.target_mask
    with pytest.raises(ValueError, match="mask is empty"):
        estimator.estimate(frame, np.zeros_like(mask), obj)
    no_depth = dataclasses.replace(frame, depth_m=np.zeros_like(frame.depth_m))
    with pytest.raises(ValueError, match="no valid depth inside the mask"):
        estimator.estimate(no_depth, mask, obj)
    with pytest.raises(ValueError, match="does not match depth"):
        estimator.estimate(frame, mask[:-1], obj)
    small_rgb = RgbdFrame(frame.t_s, frame.rgb[::2, ::2], frame.depth_m, frame.K)
    with pytest.raises(ValueError, match="rgb shape"):
        estimator.estimate(small_rgb, mask, obj)
    in_mm = dataclasses.replace(obj, target_mesh=obj.target_mesh.copy().apply_scale(1000.0))
    with pytest.raises(ValueError, match="millimetres"):
        estimator.estimate(frame, mask, in_mm)


def test_registry_names_and_missing_foundationpose():
    assert isinstance(make_estimator("icp"), IcpPoseEstimator)
    with pytest.raises(LookupError, match=r"unknown pose estimator 'nope'.*icp.*foundationpose"):
        make_estimator("nope")
    with pytest.raises(MissingDependencyError, match="FoundationPose"):
        make_estimator("foundationpose")


def test_symmetric_parts_trade_rolls_for_axis_directions(case):
    obj, _ = case
    config = IcpConfig(axis_directions=4, roll_step_deg=60.0, model_samples=2000)
    axes, counts = {}, {}
    for order in (1, 2, 0):
        model = prepare_model(obj.target_mesh, obj.T_target_opening, Symmetry(order), config)
        rotations = orientation_hypotheses(model, config.axis_directions, config.roll_step_deg)
        assert all(np.allclose(R @ R.T, np.eye(3)) for R in rotations)
        opening_axes = [R @ obj.T_target_opening[:3, 2] for R in rotations]
        axes[order] = len(np.unique(np.round(opening_axes, 6), axis=0))
        counts[order] = len(rotations)
    assert counts == {1: 24, 2: 24, 0: 12}  # at most the budget of a part without symmetry,
    assert axes == {1: 4, 2: 8, 0: 12}  # spent on rolls or on a finer axis grid


def test_icp_config_validation_names_the_field():
    with pytest.raises(ValueError, match="roll_step_deg"):
        IcpConfig(roll_step_deg=0.0)
    with pytest.raises(ValueError, match="fine_voxel_m"):
        IcpConfig(fine_voxel_m=0.01)


def test_a_small_feature_decides_between_look_alike_rolls():
    """A square block with a small corner post: ICP alone cannot tell its four rolls apart
    from the outline, the fine depth agreement of ``roll_alternatives`` can."""
    block = trimesh.creation.box((0.03, 0.03, 0.01))
    block.apply_translation((0.0, 0.0, 0.005))
    post = trimesh.creation.box((0.004, 0.004, 0.004))
    post.apply_translation((0.011, 0.011, 0.012))
    mesh = trimesh.util.concatenate([block, post])
    opening = np.eye(4)
    opening[2, 3] = 0.01
    obj = InsertionObject("post", "post", mesh, mesh, opening, 0.005, "parametric")
    (sample,) = render_protocol_samples(obj, count=1, seed=2)
    estimator = IcpPoseEstimator()
    model = estimator.prepared(obj)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    T_cam_wrong = sample.T_cam_target @ opening @ turn @ np.linalg.inv(opening)
    window = depth_window(sample.frame.depth_m, sample.target_mask, margin_px=8)
    alternatives = roll_alternatives(np.linalg.inv(T_cam_wrong), model, window,
                                     sample.frame.K, estimator.config)
    assert alternatives
    best = pose_error(np.linalg.inv(alternatives[0]), sample.T_cam_target, opening, Symmetry(1))
    assert best.re_deg < 1.0 and best.te_m < 1e-4


def test_rendering_sees_a_face_fitted_to_a_surface_behind_it():
    """The true pose renders close to the image; the same pose 5 mm farther away (the face
    fitted to a surface inside the part) and a wrong roll render worse."""
    obj = get_object("L4")
    (sample,) = render_protocol_samples(obj, count=1, seed=3)
    estimator = IcpPoseEstimator()
    model, config = estimator.prepared(obj), estimator.config
    window = depth_window(sample.frame.depth_m, sample.target_mask, config.render_margin_px)

    def discrepancy(T_cam_obj):
        return depth_discrepancy(T_cam_obj, model.raycaster, window, sample.frame.K,
                                 config.render_tolerance_m)

    deeper = sample.T_cam_target.copy()
    deeper[:3, 3] *= 1.0 + 0.005 / np.linalg.norm(deeper[:3, 3])
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    opening = obj.T_target_opening
    turned = sample.T_cam_target @ opening @ turn @ np.linalg.inv(opening)
    truth = discrepancy(sample.T_cam_target)
    assert 0.0 <= truth < 0.5
    assert discrepancy(deeper) > truth + 0.3
    assert discrepancy(turned) > truth + 0.01


def test_the_model_keeps_only_surface_a_camera_can_see():
    """Convex pieces that touch (as the locks are built) around a blind hole 0.2 mm square and
    10 mm deep: the touching faces, the hole's lower half and the underside are dropped, the
    top and the outer sides kept."""
    def box(lo_mm, hi_mm):
        piece = trimesh.creation.box(np.subtract(hi_mm, lo_mm) * 1e-3)
        piece.apply_translation(np.add(lo_mm, hi_mm) * 0.5e-3)
        return piece

    mesh = trimesh.util.concatenate([
        box((-10, -10, 0), (0, 10, 10)), box((0.2, -10, 0), (10, 10, 10)),
        box((0, -10, 0), (0.2, 0, 10)), box((0, 0.2, 0), (0.2, 10, 10)),
        box((-10, -10, -1), (10, 10, 0)),  # the floor under them all
    ])
    opening = np.eye(4)
    opening[:2, 3], opening[2, 3] = 1e-4, 0.01
    model = prepare_model(mesh, opening, Symmetry(1), IcpConfig(model_samples=20000))
    points, normals = model.points, model.normals
    assert np.all(normals[:, 2] > -0.5)  # no underside
    floor_top = (np.abs(points[:, 2]) < 1e-6) & np.isclose(normals[:, 2], 1.0)
    assert not floor_top.any()  # it lies under the pieces
    inner = np.all(np.abs(points[:, :2]) < 0.0099, axis=1) & (points[:, 2] < 0.0099)
    assert not (inner & (points[:, 2] < 0.005)).any()  # touching faces, the hole deep down
    top = np.isclose(normals[:, 2], 1.0) & (points[:, 2] > 0.0099)
    side = np.isclose(np.abs(normals[:, 0]), 1.0) & (np.abs(points[:, 0]) > 0.0099)
    assert top.sum() > 1000 and side.sum() > 500
