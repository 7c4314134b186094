"""Simulation speed: simulated seconds per wall second while wiggling in contact.

Example::

    estac-bench sim --json

For a lock and an AutoMate assembly, the tool is placed 1.5 mm off the axis (beyond the
clearance) and lowered until the tip presses on the rim or chamfer with 2 N (or has slid half
way in along a wall), then wiggled with the paper's dither (0.2 / 0.5 / 0.2 mm at 0.9 / 0.7 /
0.83 Hz, 0.675 deg at 1.05 / 1.0 / 0.95 Hz), one servo command per tactile frame; every frame
(15 Hz) is rendered by ``SimGelSight`` and tracked by ``estac.tactile.strain.StrainEstimator``, as
in the insertion loop.

- ``realtime_factor_*``: simulated seconds / wall seconds of that loop (target: >= 20), the
  median of ``--repeats`` runs from a fresh world each (this machine's speed wanders by up to
  a third from one second to the next; one run's figure said more about its neighbours than
  about the code); the ground truth read each frame for ``max_penetration_mm_*`` is left out
  of the wall time, as the insertion loop has no such read.
- ``physics_only_realtime_factor_*``: the same motion without tactile frames (the named
  baseline: what the physics alone allows), its runs alternating with the tactile ones.
- ``gel_read_ms_median_*`` (physics up to the next frame + rendering it) and
  ``track_ms_median_*`` split the cost of one frame.
- ``*_automate_coacd_pieces``: the AutoMate object's two factors on CoACD's pieces alone, not
  fitted to the opening (the baseline of the fitted pieces; ``pieces_automate`` and
  ``pieces_automate_coacd`` count them).
- ``rgbd_ms_median``: one 848x480 RGB-D frame of ``SimRgbdCamera`` (target: <= 50 ms).

One core: OpenCV is limited to one thread; MuJoCo steps single-threaded.
"""

from __future__ import annotations

import argparse
import logging
import time

import cv2
import numpy as np
from numpy.typing import NDArray

from estac.core.frames import euler_to_matrix, matrix_to_ur_pose
from estac.models.catalogue import InsertionObject, get_object
from estac.models.collision import CollisionGeometry, collision_geometry
from estac.models.sim_arm import SimArm
from estac.models.sim_camera import SimRgbdCamera
from estac.models.sim_gelsight import SimGelSight, SimGelSightConfig
from estac.models.world import SimWorld
from estac.tactile.strain import StrainEstimator

log = logging.getLogger(__name__)

TARGET_REALTIME_FACTOR = 20.0
TARGET_RGBD_MS = 50.0
# the paper's dither, in the opening frame: x, y lateral, z along the axis; rotations about x, y, z
DITHER_AMPLITUDE = np.array([0.0002, 0.0002, 0.0005, *[3 * np.pi / 800] * 3])
DITHER_FREQUENCY_HZ = np.array([0.9, 0.83, 0.7, 1.05, 1.0, 0.95])
OFF_AXIS_M = 0.0015  # beyond the clearances, so the tip meets the rim or the chamfer
PRESS_FORCE_N = 2.0  # the set-up descends until the contact carries this (~0.7 mm of gel slip)
PRESS_STEP_M = 1e-4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--lock", default="L1", help="lock id (default L1)")
    parser.add_argument("--automate", default="00015", help="AutoMate id (default 00015)")
    parser.add_argument("--assets", default=None, help="AutoMate meshes directory")
    parser.add_argument(
        "--sim-seconds", type=float, default=8.0, help="simulated seconds of wiggling per object"
    )
    parser.add_argument("--rgbd-frames", type=int, default=10, help="RGB-D frames to time")
    parser.add_argument(
        "--repeats", type=int, default=5, help="runs per figure, the median reported (default 5)"
    )


def wiggle_pose(T_world_opening: NDArray, depth_m: float, t_s: float) -> NDArray:
    """The commanded TCP pose at ``t_s``: ``depth_m`` in, off the axis, dithered (UR pose)."""
    dither = DITHER_AMPLITUDE * np.sin(2 * np.pi * DITHER_FREQUENCY_HZ * t_s)
    T_opening_tcp = np.eye(4)
    T_opening_tcp[:3, :3] = euler_to_matrix(dither[3:])  # the ESC's convention, and 4x cheaper
    T_opening_tcp[:3, 3] = dither[:3] + np.array([OFF_AXIS_M, 0.0, -depth_m])
    return matrix_to_ur_pose(T_world_opening @ T_opening_tcp)


class NoRimContact(RuntimeError):
    """The set-up found nothing to press on 1.5 mm off the axis (a part whose mouth is wider)."""


def press_on_rim(world: SimWorld, arm: SimArm) -> float:
    """Set-up (judged by ground truth, no controller): lower the tool off the axis until the
    contact force reaches ``PRESS_FORCE_N``; returns that depth past the mouth."""
    depth_m = -0.002
    arm.move_to(wiggle_pose(world.T_world_opening, depth_m, 0.0), 0.02)
    max_depth_m = 0.5 * world.obj.depth_m  # sliding in along a wall is contact too
    while world.ground_truth().contact_force_n < PRESS_FORCE_N and depth_m < max_depth_m:
        depth_m += PRESS_STEP_M
        arm.servo(wiggle_pose(world.T_world_opening, depth_m, 0.0))
        world.advance(0.02)
    if world.ground_truth().contact_force_n == 0.0:
        raise NoRimContact(f"{world.obj.object_id}: no contact 1.5 mm off the axis")
    return depth_m


def time_wiggling(world: SimWorld, sim_seconds: float, *, tactile: bool) -> dict[str, float]:
    """Wall time of ``sim_seconds`` of wiggling at 15 Hz, with or without tactile frames."""
    arm = SimArm(world)
    arm.connect()
    depth_m = press_on_rim(world, arm)
    gel = SimGelSight(world) if tactile else None
    estimator = None
    if gel is not None:
        gel.connect()
        estimator = StrainEstimator(gel.read().image)
    period_s = 1.0 / SimGelSightConfig().frame_rate_hz
    t0_s, strain_px, frames, penetration_m = world.time_s, 0.0, 0, 0.0
    read_ms, track_ms = [], []
    judge_s = 0.0  # ground truth read for the report, not part of the loop: not timed
    wall0 = time.perf_counter()
    try:
        while world.time_s - t0_s < sim_seconds:
            arm.servo(wiggle_pose(world.T_world_opening, depth_m, world.time_s - t0_s))
            if gel is None or estimator is None:
                world.advance(period_s)
            else:
                start = time.perf_counter()
                image = gel.read().image
                read_ms.append(1e3 * (time.perf_counter() - start))
                reading = estimator.update(image)
                track_ms.append(1e3 * (time.perf_counter() - start) - read_ms[-1])
                strain_px = max(strain_px, reading.raw_strain_px)
            frames += 1
            start = time.perf_counter()
            penetration_m = max(penetration_m, world.ground_truth().max_penetration_m)
            judge_s += time.perf_counter() - start
    finally:
        arm.stop()
    wall_s = time.perf_counter() - wall0 - judge_s
    return {
        "realtime_factor": (world.time_s - t0_s) / wall_s,
        "frames": frames,
        "max_strain_px": strain_px,
        "max_penetration_mm": penetration_m * 1e3,
        "gel_read_ms_median": float(np.median(read_ms)) if read_ms else 0.0,
        "track_ms_median": float(np.median(track_ms)) if track_ms else 0.0,
    }


def look_at(eye: NDArray, target: NDArray) -> NDArray:
    """T_world_cam (OpenCV: z forward, y down) at ``eye`` looking at ``target``, world z up."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, np.cross(forward, right), forward])
    T[:3, 3] = eye
    return T


def time_rgbd(world: SimWorld, n_frames: int) -> float:
    """Median wall ms of one 848x480 RGB-D frame (render + noise) of ``world``."""
    target = world.T_world_opening[:3, 3]
    eye = target + np.array([0.2, -0.2, 0.25])
    camera = SimRgbdCamera(world.model, world.data, look_at(eye, target))
    camera.connect()
    try:
        camera.read()  # the first frame pays for the GL context
        times_ms = []
        for _ in range(n_frames):
            start = time.perf_counter()
            camera.read()
            times_ms.append(1e3 * (time.perf_counter() - start))
    finally:
        camera.disconnect()
    return float(np.median(times_ms))


def median_runs(obj: InsertionObject, sim_seconds: float, repeats: int,
                pieces: CollisionGeometry | None = None) -> tuple[dict, dict]:
    """``time_wiggling`` ``repeats`` times with and without tactile frames, each from a fresh
    world (colliding ``pieces``, default the object's own): the figures of the run with the
    median realtime factor, for each.

    The two kinds alternate, so both medians sample the same stretch of this machine's
    wandering speed and their ratio says what the tactile frames cost."""
    with_tactile, physics_only = [], []
    for _ in range(repeats):
        with_tactile.append(time_wiggling(SimWorld(obj, pieces=pieces), sim_seconds,
                                          tactile=True))
        physics_only.append(time_wiggling(SimWorld(obj, pieces=pieces), sim_seconds,
                                          tactile=False))
    return _median(with_tactile), _median(physics_only)


def _median(runs: list[dict]) -> dict:
    """The run with the median realtime factor (the runs are identical but for the machine)."""
    return sorted(runs, key=lambda figures: figures["realtime_factor"])[len(runs) // 2]


def run(args: argparse.Namespace) -> dict:
    if not args.sim_seconds > 0 or args.rgbd_frames < 1 or args.repeats < 1:
        raise ValueError("--sim-seconds must be > 0, --rgbd-frames and --repeats >= 1")
    cv2.setNumThreads(1)
    figures: dict[str, object] = {}
    for key, object_id in (("lock", args.lock), ("automate", args.automate)):
        obj = get_object(object_id, assets_dir=args.assets)
        log.info("%s: %s (%s)", key, obj.name, obj.geometry_source)
        tactile, physics = median_runs(obj, args.sim_seconds, args.repeats)
        figures[f"realtime_factor_{key}"] = tactile["realtime_factor"]
        figures[f"physics_only_realtime_factor_{key}"] = physics["realtime_factor"]
        figures[f"gel_read_ms_median_{key}"] = tactile["gel_read_ms_median"]
        figures[f"track_ms_median_{key}"] = tactile["track_ms_median"]
        figures[f"max_strain_px_{key}"] = tactile["max_strain_px"]
        figures[f"max_penetration_mm_{key}"] = tactile["max_penetration_mm"]
        figures[f"object_{key}"] = f"{object_id} ({obj.geometry_source})"
        if not (obj.held_pieces and obj.target_pieces):  # decomposed: CoACD's own pieces too
            baseline = collision_geometry(obj, fitted=False)
            tactile, physics = median_runs(obj, args.sim_seconds, args.repeats, baseline)
            figures[f"realtime_factor_{key}_coacd_pieces"] = tactile["realtime_factor"]
            figures[f"physics_only_realtime_factor_{key}_coacd_pieces"] = physics[
                "realtime_factor"]
            fitted = collision_geometry(obj)
            figures[f"pieces_{key}"] = len(fitted.held) + len(fitted.target)
            figures[f"pieces_{key}_coacd"] = len(baseline.held) + len(baseline.target)
    figures["repeats"] = args.repeats
    figures["rgbd_ms_median"] = time_rgbd(SimWorld(get_object(args.lock)), args.rgbd_frames)
    figures["target_realtime_factor"] = TARGET_REALTIME_FACTOR
    figures["target_rgbd_ms"] = TARGET_RGBD_MS
    return figures
