"""``estac-pose-eval``: the paper's vision-accuracy evaluation of the camera stage.

Example::

    estac-pose-eval --object 00015 --samples 100 --seed 0 --json

For each sample a camera pose is drawn by the paper's protocol (``estac.perception.protocol``), a
D435-like RGB-D frame is rendered (``--source sim``) or read from a BOP folder
(``--replay DIR``, which needs ``scene_gt.json``), the target is segmented from depth
(prompted at the projected opening, as an operator clicks it for SAM2) and its pose is
estimated. Errors are those of ``estac.perception.metrics``, symmetry-aware.

A progress line (total, ETA, the last sample's errors) goes to stderr unless ``--quiet``.
Each finished sample is appended to ``<out>/pose_eval.csv`` at once, with its index and the
run's ``spec_id`` (a hash of object, geometry, estimator, segmenter, seed or replay folder),
so a rerun of the same command skips the samples already there: Ctrl-C keeps them (exit
130) and the next run goes on; a run of another spec starts the file afresh. Then
``pose_eval.md`` and ``pose_eval.png`` are written from the run's samples in the CSV.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import io
import json
import logging
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from estac.core.camera import RgbdFrame
from estac.models.catalogue import InsertionObject, Symmetry, get_object
from estac.models.symmetry import detect_symmetry
from estac.models.vision_errors import VisionErrorBudget, VisionErrors, click_rng, session_errors
from estac.perception.cameras import ReplayCamera, write_bop_folder
from estac.perception.metrics import PoseError, add_or_adds_m, mean_std_abs, pose_error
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
from estac.pipeline.devices import add_sensor_arguments
from estac.pipeline.progress import ProgressBar, add_quiet_argument

log = logging.getLogger(__name__)

PROG = "estac-pose-eval"
CSV_NAME = "pose_eval.csv"
REPLAY_INDEX_FILES = ("scene_camera.json", "scene_gt.json")
OVERLAP_FRACTION = 0.01  # of an axis's span: markers closer than this would hide each other
LOG_FLOOR = 1e-6  # mm or deg: an exact 0 on the scatter's log axes, far below any error
MARKER_PT2 = 16.0  # marker area of one sample in the scatters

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
    errors: VisionErrors | None = None  # the session's vision error draw (None: none)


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
    start_te_mm: float  # where the tip is sent, against the opening (robot base frame)
    start_re_deg: float


RESULT_COLUMNS = tuple(SampleResult.__dataclass_fields__)
CSV_COLUMNS = ("sample", "spec_id", *RESULT_COLUMNS)  # sample: its index in the run

def _project(K: NDArray, point_cam: NDArray) -> tuple[float, float]:
    u, v, w = K @ point_cam
    return float(u / w), float(v / w)


def _prompt(T_cam_target: NDArray, obj: InsertionObject, K: NDArray) -> tuple[float, float]:
    return _project(K, (T_cam_target @ obj.T_target_opening)[:3, 3])


def sim_samples(obj: InsertionObject, count: int, seed: int,
                sensors: VisionErrorBudget | None = None) -> Iterator[Sample]:
    """Rendered frames from protocol camera poses; the target stands on the table at the
    origin. ``sensors``: a real cell's error budget, drawn once for the run (one calibrated
    cell): the lens, the depth bias and flying pixels in the frames, the click's noise, and
    the hand-eye and TCP errors that place the start."""
    from estac.models.sim_camera import D435_K_848x480, session_camera
    from estac.models.viewing_scene import build_viewing_scene

    T_world_target = np.eye(4)
    model, data = build_viewing_scene(obj, T_world_target)
    rng = np.random.default_rng(seed)
    errors = session_errors(sensors, seed, D435_K_848x480)
    camera = session_camera(model, data, seed, errors)
    hand = click_rng(seed)
    corners_world = trimesh.bounds.corners(obj.target_mesh.bounds)
    T_world_opening = T_world_target @ obj.T_target_opening
    poses = sample_camera_poses(
        T_world_opening, corners_world, camera.K_reported,
        (camera.config.width_px, camera.config.height_px), count, rng,
    )
    with camera:
        for T_world_cam in poses:
            camera.T_world_cam = T_world_cam
            frame = camera.read()
            T_cam_target = np.linalg.inv(T_world_cam) @ T_world_target
            click = np.array(_prompt(T_cam_target, obj, camera.K))  # on the true image
            if errors is not None:
                click += hand.normal(0.0, errors.click_sigma_px, 2)
            yield Sample(frame, T_cam_target, (float(click[0]), float(click[1])), errors)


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


def evaluate_sample(
    sample: Sample,
    obj: InsertionObject,
    estimator: PoseEstimator,
    segmenter: Segmenter,
    symmetry: Symmetry,
    points_obj: NDArray,
) -> SampleResult:
    """Segment, estimate and score one sample."""
    mask = segmenter.segment(sample.frame, sample.prompt)
    estimate = estimator.estimate(sample.frame, mask, obj)
    error = pose_error(estimate.T_cam_obj, sample.T_cam_target, obj.T_target_opening, symmetry)
    T_cam_opening = sample.T_cam_target @ obj.T_target_opening
    camera_pitch, camera_roll, camera_yaw = camera_angles_deg(T_cam_opening[:3, :3].T)
    add = add_or_adds_m(estimate.T_cam_obj, sample.T_cam_target, points_obj, symmetry)
    start = start_error(estimate.T_cam_obj, sample, obj.T_target_opening, symmetry)
    return SampleResult(
        pitch_deg=error.pitch_deg, roll_deg=error.roll_deg, yaw_deg=error.yaw_deg,
        x_m=float(error.trans_cam_m[0]), y_m=float(error.trans_cam_m[1]),
        z_m=float(error.trans_cam_m[2]), re_deg=error.re_deg, te_mm=error.te_m * 1e3,
        add_mm=add * 1e3, within_basin=bool(error.within_basin(BASIN_TE_M, BASIN_RE_DEG)),
        time_s=estimate.time_s, score=estimate.score, camera_pitch_deg=camera_pitch,
        camera_roll_deg=camera_roll, camera_yaw_deg=camera_yaw,
        start_te_mm=start.te_m * 1e3, start_re_deg=start.re_deg,
    )


def start_error(T_cam_target_est: NDArray, sample: Sample, T_target_opening: NDArray,
                symmetry: Symmetry) -> PoseError:
    """The start pose's error: where the tip goes when the arm is sent to the estimated
    opening, through the believed hand-eye and with the TCP offset error, against the true
    opening. In the camera's true frame, which gives the base frame's figures (a rigid change
    of frame keeps both). Without a budget it is the estimate's error at the opening."""
    T_cam_opening_est = np.asarray(T_cam_target_est) @ T_target_opening
    if sample.errors is not None:
        T_cam_opening_est = sample.errors.believed_start(T_cam_opening_est)
    return pose_error(T_cam_opening_est @ np.linalg.inv(T_target_opening), sample.T_cam_target,
                      T_target_opening, symmetry)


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
        result = evaluate_sample(sample, obj, estimator, segmenter, symmetry, points_obj)
        results.append(result)
        kept.append(sample)
        log.info("sample %d: %s", index, describe(result))
    if not results:
        raise ValueError("no samples to evaluate")
    return results, kept


def describe(result: SampleResult) -> str:
    """One sample's errors, as the progress line and the log show them."""
    return f"te {result.te_mm:.2f} mm re {result.re_deg:.2f} deg ({result.time_s:.2f} s)"


def run_spec(obj: InsertionObject, args: argparse.Namespace) -> dict[str, str]:
    """What decides the samples of a run, but not how many: sample i of a run is the same
    whatever ``--samples`` (the protocol draws its poses in sequence, a replay reads its frames
    in order), so a rerun asking for more goes on from the rows it finds."""
    return {
        "object": obj.object_id,
        "geometry_source": obj.geometry_source,
        "estimator": args.estimator,
        "segmenter": args.segmenter,
        "sam2_checkpoint": str(args.sam2_checkpoint or ""),
        "sam2_config": str(args.sam2_config or ""),
        "source": f"sim seed {args.seed}" if args.replay is None else _replay_source(args.replay),
        "sensors": (repr(VisionErrorBudget()) if args.sensor_errors and args.replay is None
                    else "ideal"),
    }


def _replay_source(folder: Path) -> str:
    """The folder and a hash of its BOP index files, so a folder written anew is a new run."""
    digest = hashlib.sha256()
    for name in REPLAY_INDEX_FILES:
        if (folder / name).is_file():
            digest.update((folder / name).read_bytes())
    return f"replay {folder.resolve()} sha256:{digest.hexdigest()[:16]}"


def spec_id(spec: dict[str, str]) -> str:
    """The hash a CSV row carries: a row counts for a run only with the run's ``spec_id``."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def _result_of(row: dict[str, str]) -> SampleResult:
    if row["within_basin"] not in ("True", "False"):
        raise ValueError(f"within_basin: {row['within_basin']!r}")
    values: dict[str, object] = {name: float(row[name]) for name in RESULT_COLUMNS
                                 if name != "within_basin"}
    return SampleResult(**values, within_basin=row["within_basin"] == "True")


def read_finished(path: Path, run_id: str) -> tuple[dict[int, SampleResult], int]:
    """The samples of run ``run_id`` in the CSV at ``path``, by index, and how many rows of
    other runs (or of an older layout) it holds. A last line without its newline was cut
    short by a kill mid-write: it is skipped, as is a row that does not parse."""
    if not path.is_file():
        return {}, 0
    text = path.read_text()
    reader = csv.DictReader(io.StringIO(text[: text.rfind("\n") + 1]))
    rows = list(reader)
    if not set(CSV_COLUMNS) <= set(reader.fieldnames or ()):
        return {}, len(rows)
    finished, others = {}, 0
    for row in rows:
        if row["spec_id"] != run_id:
            others += 1
            continue
        try:
            finished[int(row["sample"])] = _result_of(row)
        except (TypeError, ValueError):  # a field missing or cut short
            continue
    return finished, others


class SampleLog:
    """``pose_eval.csv``, rewritten with the rows kept, then one row per sample appended and
    flushed as it finishes, so an interrupt loses none."""

    def __init__(self, path: Path, run_id: str, kept: dict[int, SampleResult]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._run_id = run_id
        self._stream = path.open("w", newline="")
        self._writer = csv.writer(self._stream)
        self._writer.writerow(CSV_COLUMNS)
        for index in sorted(kept):
            self._writer.writerow(self._row(index, kept[index]))
        self._stream.flush()

    def _row(self, index: int, result: SampleResult) -> list[object]:
        return [index, self._run_id, *(getattr(result, name) for name in RESULT_COLUMNS)]

    def append(self, index: int, result: SampleResult) -> None:
        self._writer.writerow(self._row(index, result))
        self._stream.flush()

    def __enter__(self) -> SampleLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self._stream.close()


def evaluate_missing(
    samples: Iterable[Sample],
    finished: dict[int, SampleResult],
    score: Callable[[Sample], SampleResult],
    on_result: Callable[[int, SampleResult], None],
) -> list[Sample]:
    """Score the samples not in ``finished`` (by index), adding them to it and telling
    ``on_result``; returns every sample iterated. The finished ones are still drawn: a
    rendered frame's noise comes from one generator for the whole run."""
    seen = []
    for index, sample in enumerate(samples):
        seen.append(sample)
        if index not in finished:
            finished[index] = score(sample)
            on_result(index, finished[index])
    return seen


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
        "start_te_mm_median": float(np.median(column["start_te_mm"])),
        "start_re_deg_median": float(np.median(column["start_re_deg"])),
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


def overlap_groups(x: NDArray, y: NDArray, span: tuple[float, float], *, log: bool = False
                   ) -> tuple[NDArray, NDArray, NDArray]:
    """Points that would hide each other, merged: (x, y, count) per group.

    Points fall in one group when they share a cell of a grid ``OVERLAP_FRACTION`` of the
    axes' ``span`` (x, y; in decades on a log axis) on a side: closer than a marker's width,
    they would draw as one. A group sits at its members' mean (geometric on a log axis)."""
    u, v = (_log10(x), _log10(y)) if log else (np.asarray(x, float), np.asarray(y, float))
    cells = np.stack([_cell(u, span[0]), _cell(v, span[1])], axis=1)
    _, group, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    mean_u = np.bincount(group, weights=u) / counts
    mean_v = np.bincount(group, weights=v) / counts
    if log:
        return 10.0**mean_u, 10.0**mean_v, counts
    return mean_u, mean_v, counts


def _cell(values: NDArray, span: float) -> NDArray:
    step = span * OVERLAP_FRACTION if span > 0 else 1.0  # no spread: any step, one cell
    return np.floor(values / step).astype(int)


def _span(*values: NDArray, log: bool = False) -> tuple[float, ...]:
    return tuple(float(np.ptp(_log10(v) if log else v)) for v in values)


def _log10(values: NDArray) -> NDArray:
    """log10 with an exact 0 (an estimate right on the truth) at the log axis' floor."""
    return np.log10(np.maximum(np.asarray(values, float), LOG_FLOOR))


def _scatter_groups(axes, x: NDArray, y: NDArray, span: tuple[float, float], *,
                    log: bool = False, **style) -> None:
    """Hollow markers whose area grows with the number of samples they stand for, an ``xN``
    beside every marker of more than one: no sample hides behind another unnoticed."""
    if not len(x):
        return
    gx, gy, counts = overlap_groups(x, y, span, log=log)
    axes.scatter(gx, gy, s=MARKER_PT2 * counts, facecolors="none", alpha=0.8, **style)
    for px, py, n in zip(gx, gy, counts, strict=True):
        if n > 1:
            axes.annotate(f"x{n}", (px, py), xytext=(4, 4), textcoords="offset points",
                          fontsize=7)


def report_figure(results: Sequence[SampleResult], object_id: str):
    """The two scatters of ``pose_eval.png``: BOP errors against the basin, and the opening's
    translation error across the camera's view."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4))
    left, right = figure.subplots(1, 2)
    inside = np.array([r.within_basin for r in results])
    te = np.array([r.te_mm for r in results])
    re = np.array([r.re_deg for r in results])
    span = _span(te, re, log=True)
    _scatter_groups(left, te[inside], re[inside], span, log=True, edgecolors="C0",
                    label="in basin")
    _scatter_groups(left, te[~inside], re[~inside], span, log=True, edgecolors="r",
                    label="outside")
    left.axvline(BASIN_TE_M * 1e3, ls="--", c="grey")
    left.axhline(BASIN_RE_DEG, ls="--", c="grey")
    left.set(xlabel="te (mm)", ylabel="re (deg)", xscale="log", yscale="log",
             title=f"{object_id}: BOP errors ({len(results)} samples; xN: N overlapping)")
    left.legend()
    x_mm = np.array([r.x_m * 1e3 for r in results])
    y_mm = np.array([r.y_m * 1e3 for r in results])
    _scatter_groups(right, x_mm, y_mm, _span(x_mm, y_mm), edgecolors="C0")
    right.set(xlabel="X error (mm, camera)", ylabel="Y error (mm, camera)",
              title="translation error of the opening")
    figure.tight_layout()
    return figure


def write_reports(out_dir: Path, results: Sequence[SampleResult], summary: dict,
                  symmetry: Symmetry) -> None:
    """``pose_eval.md`` and ``pose_eval.png`` (the CSV is written as samples finish)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    add_median = float(np.median([r.add_mm for r in results]))
    (out_dir / "pose_eval.md").write_text(markdown_table(summary, symmetry, add_median))
    report_figure(results, summary["object"]).savefig(out_dir / "pose_eval.png", dpi=100)


def _build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog, description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.set_defaults(prog=prog)
    add_common_arguments(parser)
    add_quiet_argument(parser)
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
    add_sensor_arguments(parser, "rendered frames and start poses")
    parser.add_argument("--save-bop", action="store_true",
                        help="also write the frames and ground truth as a BOP folder <out>/bop")
    return parser


def _note(args: argparse.Namespace, message: str) -> None:
    print(f"{args.prog}: {message}", file=sys.stderr)


def _sample_count(args: argparse.Namespace) -> int:
    """The samples this run evaluates: ``--samples``, or fewer when a replay has fewer."""
    if args.replay is None:
        return args.samples
    with ReplayCamera(args.replay) as camera:
        return min(args.samples, len(camera))


def _samples(args: argparse.Namespace, obj: InsertionObject, count: int) -> Iterable[Sample]:
    if count == 0:  # all finished: not even the scene to build
        return ()
    if args.replay is not None:
        return replay_samples(args.replay, obj, count)
    sensors = VisionErrorBudget() if args.sensor_errors else None
    return sim_samples(obj, count, args.seed, sensors)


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
    count = _sample_count(args)
    out_dir = args.out or Path("pose_eval") / obj.object_id
    csv_path = out_dir / CSV_NAME
    run_id = spec_id(run_spec(obj, args))
    finished, others = read_finished(csv_path, run_id)
    done = sum(index < count for index in finished)
    if others:  # said even with --quiet: rows are dropped
        _note(args, f"{csv_path}: {others} sample(s) of another run (object, estimator, "
              f"segmenter, seed or source differ) dropped{'' if done else ': starting afresh'}")
    if done and not args.quiet:
        _note(args, f"resuming: {done} of {count} samples already in {csv_path}")
    todo = [index for index in range(count) if index not in finished]
    # past the last sample to score, only --save-bop needs the frames
    needed = count if args.save_bop else max(todo, default=-1) + 1
    samples = _samples(args, obj, needed)
    progress = None if args.quiet else ProgressBar(count, done=done)

    def on_result(index: int, result: SampleResult) -> None:
        sample_log.append(index, result)
        if progress is not None:
            progress.advance(describe(result))

    with SampleLog(csv_path, run_id, finished) as sample_log:
        try:
            seen = evaluate_missing(
                samples, finished,
                lambda s: evaluate_sample(s, obj, estimator, segmenter, symmetry, points_obj),
                on_result,
            )
        except KeyboardInterrupt:
            if progress is not None:
                progress.close()
            kept = sum(index < count for index in finished)
            _note(args, f"interrupted: {kept} of {count} samples kept in {csv_path}; run the "
                  "same command again to resume")
            return 130
    results = [finished[index] for index in range(count)]
    summary = summarise(results, obj.object_id, args.estimator)
    write_reports(out_dir, results, summary, symmetry)
    if args.save_bop:
        write_bop_folder(out_dir / "bop", [s.frame for s in seen],
                         [s.T_cam_target for s in seen], obj.object_id)
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print((out_dir / "pose_eval.md").read_text())
        print(f"reports in {out_dir}")
    return 0


def main(argv: Sequence[str] | None = None, prog: str = PROG) -> int:
    """``prog``: the tool named in messages (``estac-replay`` replays BOP folders through here)."""
    return run_tool(prog, _build_parser(prog), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
