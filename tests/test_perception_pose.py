"""Pose estimation on rendered frames: recovers known poses, replays identically from a BOP
folder, and refuses bad input with a clear message."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from perception_scenes import render_protocol_samples
from scipy.spatial.transform import Rotation

from models.catalogue import InsertionObject, Symmetry, get_object
from perception.cameras import ReplayCamera, RgbdFrame, write_bop_folder
from perception.metrics import pose_error
from perception.optional import MissingDependencyError
from perception.pose import (
    IcpConfig,
    IcpPoseEstimator,
    make_estimator,
    orientation_hypotheses,
    prepare_model,
    roll_alternatives,
)
from perception.segmentation import DepthSegmenter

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
            np.testing.assert_allclose(replayed.T_cam_obj, live.T_cam_obj, atol=1e-9)
            np.testing.assert_allclose(
                replay.ground_truth(replay.last_frame_id)[str(int(obj.object_id))],
                sample.T_cam_target, atol=1e-9)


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
    alternatives = roll_alternatives(np.linalg.inv(T_cam_wrong), model, sample.frame.depth_m,
                                     sample.frame.K, estimator.config)
    assert alternatives
    best = pose_error(np.linalg.inv(alternatives[0]), sample.T_cam_target, opening, Symmetry(1))
    assert best.re_deg < 1.0 and best.te_m < 1e-4
