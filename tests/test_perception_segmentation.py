"""Depth segmentation on rendered frames: the target's pixels, the prompted object among two,
and clear errors; SAM2 without its package or checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from perception_scenes import looking_down, target_mask

from estac.core.camera import RgbdFrame
from estac.models.catalogue import InsertionObject
from estac.models.sim_camera import SimRgbdCamera
from estac.models.viewing_scene import build_viewing_scene
from estac.perception.optional import MissingDependencyError
from estac.perception.segmentation import DepthSegmenter, DepthSegmenterConfig, Sam2Segmenter


def two_boxes() -> InsertionObject:
    """A 20 mm cube at the origin and a 10 mm one 60 mm away along +x (one "target" mesh)."""
    big = trimesh.creation.box((0.02, 0.02, 0.02))
    big.apply_translation((0.0, 0.0, 0.01))
    small = trimesh.creation.box((0.01, 0.01, 0.01))
    small.apply_translation((0.06, 0.0, 0.005))
    both = trimesh.util.concatenate([big, small])
    return InsertionObject("boxes", "boxes", both, both, np.eye(4), 0.01, "parametric")


@pytest.fixture(scope="module")
def rendered():
    model, data = build_viewing_scene(two_boxes(), np.eye(4))
    T_world_cam = looking_down(0.35, x_m=0.025)
    with SimRgbdCamera(model, data, T_world_cam) as camera:
        frame = camera.read()
        _, ideal = camera.render_ideal()
    return frame, target_mask(ideal, frame.K, T_world_cam), T_world_cam


def _pixel(frame: RgbdFrame, T_world_cam: np.ndarray, point_world) -> tuple[float, float]:
    point_cam = np.linalg.inv(T_world_cam) @ np.r_[point_world, 1.0]
    u, v, w = frame.K @ point_cam[:3]
    return u / w, v / w


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.count_nonzero(a & b) / np.count_nonzero(a | b))


def test_the_prompt_selects_its_object(rendered):
    frame, truth, T_world_cam = rendered
    segmenter = DepthSegmenter()
    big = segmenter.segment(frame, _pixel(frame, T_world_cam, (0.0, 0.0, 0.02)))
    small = segmenter.segment(frame, _pixel(frame, T_world_cam, (0.06, 0.0, 0.01)))
    assert not np.any(big & small)
    assert iou(big | small, truth) > 0.9
    assert np.count_nonzero(big) > 3 * np.count_nonzero(small)


def test_without_prompt_the_object_nearest_the_centre(rendered):
    frame, _, T_world_cam = rendered
    segmenter = DepthSegmenter()
    # the camera is above x = 25 mm: the big cube (x = 0) is nearer the centre than the small
    expected = segmenter.segment(frame, _pixel(frame, T_world_cam, (0.0, 0.0, 0.02)))
    assert np.array_equal(segmenter.segment(frame), expected)


def test_segmentation_errors_are_clear(rendered):
    frame, _, _ = rendered
    segmenter = DepthSegmenter()
    with pytest.raises(ValueError, match="outside the 848x480 image"):
        segmenter.segment(frame, (900.0, 10.0))
    empty = RgbdFrame(frame.t_s, frame.rgb, np.zeros_like(frame.depth_m), frame.K)
    with pytest.raises(ValueError, match="no valid pixels"):
        segmenter.segment(empty)
    table_only = np.full_like(frame.depth_m, 0.35)
    with pytest.raises(ValueError, match="nothing stands above the table"):
        segmenter.segment(RgbdFrame(frame.t_s, frame.rgb, table_only, frame.K))
    with pytest.raises(ValueError, match="cluster_eps_m"):
        DepthSegmenterConfig(cluster_eps_m=0.0)


def test_sam2_needs_a_checkpoint_and_the_package(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="SAM2 checkpoint not found"):
        Sam2Segmenter(tmp_path / "missing.pt", "configs/sam2.1/sam2.1_hiera_s.yaml")
    checkpoint = tmp_path / "sam2.pt"
    checkpoint.write_bytes(b"")
    monkeypatch.setitem(__import__("sys").modules, "sam2", None)
    with pytest.raises(MissingDependencyError, match="sam2"):
        Sam2Segmenter(checkpoint, "configs/sam2.1/sam2.1_hiera_s.yaml")


def test_a_part_split_by_its_own_depth_edges_stays_one_mask():
    """A post on a disc, clicked on the post: the post's wall is a depth edge that splits the
    3D clusters, the image keeps them together."""
    disc = trimesh.creation.cylinder(radius=0.03, height=0.004)
    disc.apply_translation((0.0, 0.0, 0.002))
    post = trimesh.creation.cylinder(radius=0.004, height=0.03)
    post.apply_translation((0.0, 0.0, 0.019))
    part = trimesh.util.concatenate([disc, post])
    obj = InsertionObject("post", "post", part, part, np.eye(4), 0.01, "parametric")
    model, data = build_viewing_scene(obj, np.eye(4))
    T_world_cam = looking_down(0.25, x_m=0.001)  # above the post: its wall is out of sight
    with SimRgbdCamera(model, data, T_world_cam) as camera:
        frame = camera.read()
        _, ideal = camera.render_ideal()
    truth = target_mask(ideal, frame.K, T_world_cam)
    mask = DepthSegmenter().segment(frame, _pixel(frame, T_world_cam, (0.0, 0.0, 0.034)))
    assert iou(mask, truth) > 0.9
