"""Camera stage speed: a simulated D435 frame (target <= 50 ms at 848x480 RGB-D) and one ICP
pose estimate (target <= 0.5 s on one core). Both estimators run Open3D on one thread
(``estac.perception.reproducible``); pin the process too, ``taskset -c 0``, for numpy and the rest.

Baselines in the same run: rendering the same RGB and depth images without the noise model
(``SimRgbdCamera.render_ideal``, the floor the frame time cannot go below), and the textbook
Open3D pipeline (FPFH + RANSAC, then one point-to-plane ICP) on the same frames and masks;
both estimators' median errors are reported, so speed is compared at the accuracy it buys.

Example::

    OMP_NUM_THREADS=1 taskset -c 0 estac-bench camera --object 00015 --samples 10 --json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np
import open3d as o3d

from estac.core.camera import backproject
from estac.core.frames import invert
from estac.models.catalogue import get_object
from estac.perception.metrics import pose_error
from estac.perception.pose import (
    IcpConfig,
    IcpPoseEstimator,
    global_hypothesis,
    icp_point_to_plane,
    scene_coarse_cloud,
)
from estac.perception.reproducible import seeded_open3d
from estac.perception.segmentation import DepthSegmenter
from estac.pipeline.benchmarks.timing import median_ms
from estac.pipeline.pose_eval import sim_samples, target_symmetry

TARGET_FRAME_MS = 50.0
TARGET_ESTIMATE_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", default="00015", help="catalogue id (00015)")
    parser.add_argument("--samples", type=int, default=10, help="pose estimates (10)")
    parser.add_argument("--frames", type=int, default=20, help="rendered frames timed (20)")


def _textbook_estimate(frame, mask, model, config: IcpConfig) -> np.ndarray:
    """FPFH + RANSAC, then one point-to-plane ICP at the fine tolerance (T_cam_obj)."""
    points_cam = backproject(frame.depth_m, frame.K, mask)
    with seeded_open3d(config.seed):  # as our estimator runs it
        scene = scene_coarse_cloud(points_cam, config)
        T_obj_cam = global_hypothesis(scene, model, config)
        fine = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_cam))
        result = icp_point_to_plane(fine, model.fine, T_obj_cam, 3.0 * config.coarse_voxel_m,
                                    30)
    return invert(np.asarray(result.transformation))


def run(args: argparse.Namespace) -> dict:
    if args.samples < 1 or args.frames < 1:
        raise ValueError("--samples and --frames must be >= 1")
    obj = get_object(args.object)
    samples = list(sim_samples(obj, args.samples, seed=0))

    # frame time: SimRgbdCamera.read() against rendering the same two images without noise
    from estac.models.sim_camera import SimRgbdCamera
    from estac.models.viewing_scene import build_viewing_scene

    model, data = build_viewing_scene(obj, np.eye(4))
    camera = SimRgbdCamera(model, data, np.linalg.inv(samples[0].T_cam_target))
    with camera:
        frame_ms = median_ms(camera.read, args.frames)  # warm-up pays for the GL context
        render_ms = median_ms(camera.render_ideal, args.frames)

    symmetry = target_symmetry(obj)
    obj = dataclasses.replace(obj, symmetry=symmetry)  # as estac-pose-eval does
    estimator = IcpPoseEstimator()
    prepared = estimator.prepared(obj)
    segmenter = DepthSegmenter()
    ours_s, ours_cpu_s, ours_te, ours_re = [], [], [], []
    base_s, base_te, base_re = [], [], []
    for sample in samples:
        mask = segmenter.segment(sample.frame, sample.prompt)
        cpu_start_s = time.process_time()
        estimate = estimator.estimate(sample.frame, mask, obj)
        ours_cpu_s.append(time.process_time() - cpu_start_s)
        error = pose_error(estimate.T_cam_obj, sample.T_cam_target, obj.T_target_opening,
                           symmetry)
        ours_s.append(estimate.time_s)
        ours_te.append(error.te_m * 1e3)
        ours_re.append(error.re_deg)
        start = time.perf_counter()
        T_base = _textbook_estimate(sample.frame, mask, prepared, estimator.config)
        base_s.append(time.perf_counter() - start)
        error = pose_error(T_base, sample.T_cam_target, obj.T_target_opening, symmetry)
        base_te.append(error.te_m * 1e3)
        base_re.append(error.re_deg)
    return {
        "object": obj.object_id,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
        "sim_frame_ms": frame_ms,
        "baseline_render_only_ms": render_ms,
        "sim_frame_target_ms": TARGET_FRAME_MS,
        "icp_estimate_s_median": float(np.median(ours_s)),
        # CPU time: what one core spends, without the wait for a busy machine's cores
        "icp_estimate_cpu_s_median": float(np.median(ours_cpu_s)),
        "icp_te_mm_median": float(np.median(ours_te)),
        "icp_re_deg_median": float(np.median(ours_re)),
        "baseline_textbook_s_median": float(np.median(base_s)),
        "baseline_textbook_te_mm_median": float(np.median(base_te)),
        "baseline_textbook_re_deg_median": float(np.median(base_re)),
        "estimate_target_s": TARGET_ESTIMATE_S,
    }
