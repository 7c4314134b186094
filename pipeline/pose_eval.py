"""``estac-pose-eval``: the paper's vision-accuracy evaluation of the camera stage.

Example::

    estac-pose-eval --object 00015 --samples 100 --seed 0 --json

For each sample a camera pose is drawn by the paper's protocol (``estac.perception.protocol``), a
D435-like RGB-D frame is rendered (``--source sim``) or read from a BOP folder
(``--replay DIR``, which needs ``scene_gt.json``), the target is segmented from depth
(prompted at the projected opening, as an operator clicks it for SAM2) and its pose is
estimated. Errors are those of ``estac.perception.metrics``, symmetry-aware. Writes
``<out>/pose_eval.md``, ``pose_eval.csv`` (one row per sample) and ``pose_eval.png``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from estac.core.camera import RgbdFrame
from estac.models.catalogue import InsertionObject, Symmetry, get_object
from estac.models.symmetry import detect_symmetry
from estac.perception.cameras import ReplayCamera, write_bop_folder
from estac.perception.metrics import add_or_adds_m, mean_std_abs, pose_error
from estac.perception.pose import PoseEstimator, make_estimator
from estac.perception.protocol import camera_angles_deg, sample_camera_poses
from estac.perception.segmentation import Segmenter, make_segmenter
from estac.pipeline.cli import (
    add_common_arguments,
    add_perception_arguments,
    check_seed,
    run_tool,
    segmenter_options,
)

log = logging.getLogger(__name__)

BASIN_TE_M = 2.5e-3  # the ESC's basin of attraction (issue 5)
BASIN_RE_DEG = 5.0
# a rotation is a symmetry when 99% of the visible surface moves onto itself within 0.5 mm
SYMMETRY_TOLERANCE_M = 5e-4
SYMMETRY_PERCENTILE = 99.0


@dataclass(frozen=True)
class Sample:
    frame: RgbdFrame
    T_cam_target: NDArray  # ground truth
    prompt: tuple[float, float]  # pixel of the opening's centre (the operator's click)


@dataclass(frozen=True)
class SampleResult:
    pitch_deg: float
    roll_deg: float
    yaw_deg: float
    x_m: float
    y_m: float
    z_m: float
    re_deg: float
    te_mm: float
    add_mm: float
    within_basin: bool
    time_s: float
    score: float
    camera_pitch_deg: float
    camera_roll_deg: float
    camera_yaw_deg: float


def _project(K: NDArray, point_cam: NDArray) -> tuple[float, float]:
    u, v, w = K @ point_cam
    return float(u / w), float(v / w)


def _prompt(T_cam_target: NDArray, obj: InsertionObject, K: NDArray) -> tuple[float, float]:
    return _project(K, (T_cam_target @ obj.T_target_opening)[:3, 3])


def sim_samples(obj: InsertionObject, count: int, seed: int) -> Iterator[Sample]:
    """Rendered frames from protocol camera poses; the target stands on the table at the origin."""
    from estac.models.sim_camera import SimCameraConfig, SimRgbdCamera
    from estac.models.viewing_scene import build_viewing_scene

    T_world_target = np.eye(4)
    model, data = build_viewing_scene(obj, T_world_target)
    rng = np.random.default_rng(seed)
    camera = SimRgbdCamera(model, data, np.eye(4), config=SimCameraConfig(seed=seed))
    corners_world = trimesh.bounds.corners(obj.target_mesh.bounds)
    T_world_opening = T_world_target @ obj.T_target_opening
    poses = sample_camera_poses(
        T_world_opening, corners_world, camera.K,
        (camera.config.width_px, camera.config.height_px), count, rng,
    )
    with camera:
        for T_world_cam in poses:
            camera.T_world_cam = T_world_cam
            frame = camera.read()
            T_cam_target = np.linalg.inv(T_world_cam) @ T_world_target
            yield Sample(frame, T_cam_target, _prompt(T_cam_target, obj, frame.K))


def replay_samples(folder: Path, obj: InsertionObject, count: int) -> Iterator[Sample]:
    """Frames of a BOP folder with the target's ground truth from ``scene_gt.json``."""
    camera = ReplayCamera(folder)
    with camera:
        for _ in range(min(count, len(camera))):
            frame = camera.read()
            poses = camera.ground_truth(camera.last_frame_id or "")
            key = str(int(obj.object_id)) if obj.object_id.isdigit() else obj.object_id
            if key not in poses:
                raise LookupError(
                    f"{folder}: frame {camera.last_frame_id} has no ground truth for object "
                    f"{obj.object_id} in scene_gt.json (needed to measure errors)"
                )
            yield Sample(frame, poses[key], _prompt(poses[key], obj, frame.K))


def target_symmetry(obj: InsertionObject) -> Symmetry:
    """The catalogue's symmetry, or, when it says none, the one the protocol's cameras see.

    The test runs on the surface visible from the protocol's range of elevations, all round
    (``estac.models.viewing_scene.visible_surface_points``): features only seen from the side or
    from below (such as notches at the foot of 00340's disc) cannot be told apart from above,
    so they do not break the symmetry the evaluation grants. A lock's symmetry is its
    keyway's, known by design: a turn that maps its body onto itself but not its keyway (the
    slot for L3's nub) is an error however small the feature.
    """
    if obj.symmetry.order != 1 or obj.kind == "lock":
        return obj.symmetry
    from estac.models.viewing_scene import visible_surface_points

    seen = detect_symmetry(visible_surface_points(obj), obj.T_target_opening,
                           SYMMETRY_TOLERANCE_M, percentile=SYMMETRY_PERCENTILE)
    return Symmetry(seen.order, obj.symmetry.twins)


def surface_points(mesh: trimesh.Trimesh, count: int, seed: int) -> NDArray:
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points)


def evaluate(
    samples: Iterator[Sample],
    obj: InsertionObject,
    estimator: PoseEstimator,
    segmenter: Segmenter,
    symmetry: Symmetry,
    points_obj: NDArray,
) -> tuple[list[SampleResult], list[Sample]]:
    """Segment, estimate and score every sample; returns the results and the samples."""
    results, kept = [], []
    for index, sample in enumerate(samples):
        mask = segmenter.segment(sample.frame, sample.prompt)
        estimate = estimator.estimate(sample.frame, mask, obj)
        error = pose_error(estimate.T_cam_obj, sample.T_cam_target, obj.T_target_opening, symmetry)
        T_cam_opening = sample.T_cam_target @ obj.T_target_opening
        camera_pitch, camera_roll, camera_yaw = camera_angles_deg(T_cam_opening[:3, :3].T)
        add = add_or_adds_m(estimate.T_cam_obj, sample.T_cam_target, points_obj, symmetry)
        results.append(SampleResult(
            pitch_deg=error.pitch_deg, roll_deg=error.roll_deg, yaw_deg=error.yaw_deg,
            x_m=float(error.trans_cam_m[0]), y_m=float(error.trans_cam_m[1]),
            z_m=float(error.trans_cam_m[2]), re_deg=error.re_deg, te_mm=error.te_m * 1e3,
            add_mm=add * 1e3, within_basin=error.within_basin(BASIN_TE_M, BASIN_RE_DEG),
            time_s=estimate.time_s, score=estimate.score, camera_pitch_deg=camera_pitch,
            camera_roll_deg=camera_roll, camera_yaw_deg=camera_yaw,
        ))
        kept.append(sample)
        log.info("sample %d: te %.2f mm, re %.2f deg, %.3f s", index, error.te_m * 1e3,
                 error.re_deg, estimate.time_s)
    if not results:
        raise ValueError("no samples to evaluate")
    return results, kept


def summarise(results: Sequence[SampleResult], object_id: str, estimator: str) -> dict:
    """The JSON figures (keys fixed by issue 5)."""
    column = {name: np.array([getattr(r, name) for r in results])
              for name in SampleResult.__dataclass_fields__}
    return {
        "object": object_id,
        "samples": len(results),
        "estimator": estimator,
        "rot_err_deg": {axis: list(mean_std_abs(column[f"{axis}_deg"]))
                        for axis in ("pitch", "roll", "yaw")},
        "trans_err_m": {axis: list(mean_std_abs(column[f"{axis}_m"])) for axis in ("x", "y", "z")},
        "re_deg_median": float(np.median(column["re_deg"])),
        "te_mm_median": float(np.median(column["te_mm"])),
        "within_basin": float(np.mean(column["within_basin"])),
        "time_s_median": float(np.median(column["time_s"])),
    }


def markdown_table(summary: dict, symmetry: Symmetry, add_mm_median: float) -> str:
    """The paper's table row (mean +- std of absolute errors) plus the BOP-style figures."""
    rot, trans = summary["rot_err_deg"], summary["trans_err_m"]
    cells = [f"{rot[a][0]:.2f} ± {rot[a][1]:.2f}" for a in ("pitch", "roll", "yaw")]
    cells += [f"{trans[a][0]:.5f} ± {trans[a][1]:.5f}" for a in ("x", "y", "z")]
    cells += [f"{summary['re_deg_median']:.2f}", f"{summary['te_mm_median']:.2f}",
              f"{add_mm_median:.2f}", f"{100 * summary['within_basin']:.0f}%",
              f"{summary['time_s_median']:.3f}"]
    header = ("| object | symmetry | pitch (deg) | roll (deg) | yaw (deg) | X (m) | Y (m) | Z (m) "
              "| re median (deg) | te median (mm) | ADD(-S) median (mm) | in basin | time (s) |")
    return "\n".join([
        f"Pose estimation ({summary['estimator']}), {summary['samples']} samples; errors are "
        "mean ± std of absolute values, rotation gt⁻¹·est as Z-Y-X Euler (roll about the "
        "opening axis), translation of the opening centre in the camera frame. In basin: "
        f"te <= {BASIN_TE_M * 1e3} mm and re <= {BASIN_RE_DEG} deg.",
        "",
        header,
        "|" + "---|" * 13,
        f"| {summary['object']} | {symmetry.order} | " + " | ".join(cells) + " |",
        "",
    ])


def write_reports(out_dir: Path, results: Sequence[SampleResult], summary: dict,
                  symmetry: Symmetry) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    add_median = float(np.median([r.add_mm for r in results]))
    (out_dir / "pose_eval.md").write_text(markdown_table(summary, symmetry, add_median))
    names = list(SampleResult.__dataclass_fields__)
    with open(out_dir / "pose_eval.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(names)
        writer.writerows([getattr(r, n) for n in names] for r in results)
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    inside = np.array([r.within_basin for r in results])
    te = np.array([r.te_mm for r in results])
    re = np.array([r.re_deg for r in results])
    left.scatter(te[inside], re[inside], s=12, label="in basin")
    left.scatter(te[~inside], re[~inside], s=12, c="r", label="outside")
    left.axvline(BASIN_TE_M * 1e3, ls="--", c="grey")
    left.axhline(BASIN_RE_DEG, ls="--", c="grey")
    left.set(xlabel="te (mm)", ylabel="re (deg)", xscale="log", yscale="log",
             title=f"{summary['object']}: BOP errors")
    left.legend()
    right.scatter([r.x_m * 1e3 for r in results], [r.y_m * 1e3 for r in results], s=12)
    right.set(xlabel="X error (mm, camera)", ylabel="Y error (mm, camera)",
              title="translation error of the opening")
    figure.tight_layout()
    figure.savefig(out_dir / "pose_eval.png", dpi=100)
    plt.close(figure)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="estac-pose-eval", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_common_arguments(parser)
    parser.add_argument("--object", required=True, help="catalogue id, e.g. 00015 or L1")
    parser.add_argument("--samples", type=int, default=100, help="camera poses (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of poses and noise")
    add_perception_arguments(parser)
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--source", choices=["sim"], default="sim", help="rendered frames")
    source.add_argument("--replay", type=Path, metavar="DIR",
                        help="a BOP scene folder with scene_gt.json")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default: ./pose_eval/<object>)")
    parser.add_argument("--save-bop", action="store_true",
                        help="also write the frames and ground truth as a BOP folder <out>/bop")
    return parser


def _body(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    check_seed(args.seed)
    obj = get_object(args.object)
    estimator = make_estimator(args.estimator)
    segmenter = make_segmenter(args.segmenter, segmenter_options(args))
    points_obj = surface_points(obj.target_mesh, 20000, seed=0)
    symmetry = target_symmetry(obj)
    obj = dataclasses.replace(obj, symmetry=symmetry)  # the estimator's hypotheses use it too
    log.info("%s: symmetry order %d (catalogue %d)", obj.object_id, symmetry.order,
             obj.symmetry.order)
    if args.replay is not None:
        samples = replay_samples(args.replay, obj, args.samples)
    else:
        samples = sim_samples(obj, args.samples, args.seed)
    results, kept = evaluate(samples, obj, estimator, segmenter, symmetry, points_obj)
    summary = summarise(results, obj.object_id, args.estimator)
    out_dir = args.out or Path("pose_eval") / obj.object_id
    write_reports(out_dir, results, summary, symmetry)
    if args.save_bop:
        write_bop_folder(out_dir / "bop", [s.frame for s in kept],
                         [s.T_cam_target for s in kept], obj.object_id)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print((out_dir / "pose_eval.md").read_text())
        print(f"reports in {out_dir}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-pose-eval", _build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
