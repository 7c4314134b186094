"""One insertion trial, the same code path in simulation and on the robot.

Phases: **vision** (read an RGB-D frame, segment, estimate ``T_cam_target``; skipped for
the ``aligned``/``random6dof``/``perturb`` starts, which need ground truth and so exist only
in simulation), **start pose** (the held tip on the opening, ``estac.perception.start_pose``),
**approach** (guarded moves: 20 mm back along the axis, then the start; a vision start's last
5 mm felt for, ``estac.control.approach``), **insert** (the ESC
or the CMA-ES baseline, ``control``), **judge** (ground truth, simulation only).

Only :class:`Devices` differs between simulation and hardware (``estac.pipeline.devices``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from estac.control.approach import ContactGuard, feel_to_start
from estac.control.controllers import CONTROLLERS
from estac.control.insertion import InsertionConfig, IterationSample, StrainSource
from estac.control.safety import GuardedArm, SafetyConfig, SafetyEnvelope, StopReason
from estac.core.frames import TaskFrame, matrix_to_ur_pose, theta_to_matrix
from estac.models.catalogue import InsertionObject
from estac.perception.metrics import pose_error
from estac.perception.plausibility import check_estimate, target_radius_m
from estac.perception.pose import ESTIMATORS, PoseEstimator, make_estimator
from estac.perception.segmentation import (
    SEGMENTERS,
    Segmenter,
    SegmenterOptions,
    make_segmenter,
)
from estac.perception.start_pose import start_pose
from estac.pipeline.devices import Devices
from estac.pipeline.failure_modes import failure_mode

log = logging.getLogger(__name__)

INIT_MODES = ("vision", "aligned", "random6dof", "perturb")
PERTURB_AXES = {"x": 0, "y": 1, "z": 2, "rx": 3, "ry": 4, "rz": 5}  # mm for x/y/z, deg for r*
RANDOM_TRANSLATION_M = 0.0025  # the paper's random 6-DoF starts: lateral +-2.5 mm ...
RANDOM_ROTATION_RAD = math.radians(10.0)  # ... and +-10 deg about each axis
PRE_APPROACH_M = 0.02  # the approach stops this far back along the axis before the start
APPROACH_SPEED_M_S = 0.02
FINAL_APPROACH_SPEED_M_S = 0.005
CONTACT_GUARD = ContactGuard()  # a vision start's last 5 mm, felt for in 0.2 mm steps
START_CLEARANCE_M = 0.0005  # perturbed starts rest at least this far from the target ...
STANDOFF_STEP_M = 0.00025  # ... found by backing off along the axis in these steps ...
MAX_STANDOFF_M = 0.015  # ... up to this far
PENETRATION_TOLERANCE_M = 1e-5
# A vision start's opening may lie this far either side along the axis: the paper's largest
# per-axis mean error is 7 mm (00320 and 00346, camera z); the twin's error budget put starts
# up to 7.0 mm short of and 4.9 mm into the opening (280 vision trials, docs/decisions.md)
VISION_DEPTH_UNCERTAINTY_M = 0.008
JUDGE_DEPTH_TOLERANCE_M = 0.0015  # ground truth: inserted when this close to full depth ...
JUDGE_LATERAL_TOLERANCE_M = 0.001  # ... on a hole's axis (this hole or a twin: 00346) ...
# ... or farther off where the fit's play lets it be (a loose pocket: 00444 has 2 mm of play
# in six of its eight directions): a slide back to the axis, checked every step, that cuts no
# deeper into the target than the tip rests now, up to the tolerance (the play survey's
# interference: 0.1 mm; walls are thicker)
JUDGE_SLIDE_STEP_M = 5e-5
JUDGE_SLIDE_TOLERANCE_M = 1e-4
INSERTED, NOT_INSERTED = "inserted", "not inserted"  # the judge's verdicts


class PerceptionFailed(RuntimeError):
    """The camera stage found no usable estimate of the target."""


@dataclass(frozen=True)
class InitSpec:
    """How the trial starts: ``mode`` in INIT_MODES; ``theta_m_rad`` (6,) for ``perturb``."""

    mode: str = "vision"
    theta_m_rad: tuple[float, ...] = (0.0,) * 6

    def __post_init__(self) -> None:
        if self.mode not in INIT_MODES:
            raise ValueError(f"init mode must be one of {', '.join(INIT_MODES)}, not {self.mode!r}")
        if len(self.theta_m_rad) != 6 or not all(math.isfinite(v) for v in self.theta_m_rad):
            raise ValueError("init perturbation must be 6 finite numbers")
        self._check_inside_arena()

    def _check_inside_arena(self) -> None:
        """Refuse a start from which the opening lies outside the safety arena.

        The envelope allows only commands inside its arena, relative to the start pose
        (``SafetyConfig.arena``): the opening, ``-theta`` from the start, must lie inside it on
        every axis, or no allowed command could ever reach it. With the defaults: x and z
        within 10 mm, angles within 0.5 rad (28.6 deg), y from 25 mm back to 10 mm in. These
        hold for every trial, so no device is needed to check them: ``SafetyConfig.for_depth``
        only lengthens the arena forward, and the stand-off found later moves the start back
        along the axis only (the trial's arena is lengthened by it), never sideways or round.
        """
        lower, upper = SafetyConfig().arena()
        for name, axis in PERTURB_AXES.items():
            value, low, high = self.theta_m_rad[axis], -upper[axis], -lower[axis]
            if low <= value <= high:
                continue
            unit, scale = ("deg", math.degrees(1.0)) if axis >= 3 else ("mm", 1e3)
            raise ValueError(
                f"start perturbation {name}={value * scale:g} {unit} is outside the safety "
                f"arena (allowed: {name} from {low * scale:.3g} to {high * scale:.3g} {unit}): "
                "no command the envelope allows could reach the opening"
            )

    @classmethod
    def parse(cls, words: list[str]) -> InitSpec:
        """``["vision"]``, ``["perturb", "x=2.5", "rz=-5"]`` (mm, deg) or ``["perturb:x=2.5"]``."""
        words = [part for word in words for part in word.replace(":", " ").split()]
        if not words:
            raise ValueError("--init needs a mode")
        mode, assignments = words[0], words[1:]
        if mode != "perturb" and assignments:
            raise ValueError(f"--init {mode} takes no AXIS=VALUE (only perturb does)")
        if mode == "perturb" and not assignments:
            raise ValueError("--init perturb needs AXIS=VALUE, e.g. perturb x=2.5 or rz=-5")
        theta = [0.0] * 6
        for assignment in assignments:
            match = re.fullmatch(r"(rx|ry|rz|x|y|z)=([-+]?[0-9.]+(?:e[-+]?\d+)?)", assignment)
            if match is None:
                axes = ", ".join(PERTURB_AXES)
                raise ValueError(f"bad perturbation {assignment!r}: use AXIS=VALUE, AXIS in {axes}")
            axis, value = PERTURB_AXES[match[1]], float(match[2])
            theta[axis] = math.radians(value) if axis >= 3 else value * 1e-3
        return cls(mode, tuple(theta))

    def start_theta(self, rng: np.random.Generator) -> NDArray:
        """The start's offset from the true opening, task frame (zeros for vision/aligned)."""
        if self.mode == "random6dof":
            lateral = rng.uniform(-RANDOM_TRANSLATION_M, RANDOM_TRANSLATION_M, 2)
            angles = rng.uniform(-RANDOM_ROTATION_RAD, RANDOM_ROTATION_RAD, 3)
            return np.array([lateral[0], 0.0, lateral[1], *angles])
        return np.array(self.theta_m_rad, dtype=float)


@dataclass(frozen=True)
class TrialSpec:
    """What to run; the object itself is resolved by the caller (catalogue or file)."""

    seed: int = 0
    init: InitSpec = field(default_factory=InitSpec)
    controller: str = "esc"  # a name in estac.control.controllers.CONTROLLERS
    estimator: str = "icp"  # a name in estac.perception.pose.ESTIMATORS
    segmenter: str = "depth"  # a name in estac.perception.segmentation.SEGMENTERS
    segmenter_options: SegmenterOptions = field(default_factory=SegmenterOptions)
    max_time_s: float = 900.0  # insertion time budget, the sensor's clock
    standoff_m: float = 0.0  # start this far out of the hole along the axis (paper: 0)
    # the travel past the mouth that counts as in (d of L_insertion, and the judge's full
    # depth); None: the object's whole depth. The geometry stays as it is.
    depth_m: float | None = None

    def __post_init__(self) -> None:
        for registry, name in ((CONTROLLERS, self.controller), (ESTIMATORS, self.estimator),
                               (SEGMENTERS, self.segmenter)):
            registry[name]  # an unknown name lists the valid ones
        if not (math.isfinite(self.max_time_s) and self.max_time_s > 0):
            raise ValueError(f"max_time_s must be > 0, got {self.max_time_s}")
        if not (math.isfinite(self.standoff_m) and self.standoff_m >= 0):
            raise ValueError(f"standoff_m must be >= 0, got {self.standoff_m}")
        if self.depth_m is not None and not (math.isfinite(self.depth_m) and self.depth_m > 0):
            raise ValueError(f"depth_m must be > 0, got {self.depth_m}")

    def required_depth_m(self, obj: InsertionObject) -> float:
        """The travel that counts as in: ``depth_m``, at most the object's whole depth."""
        if self.depth_m is None:
            return obj.depth_m
        if self.depth_m > obj.depth_m + 1e-9:
            raise ValueError(f"depth_m {self.depth_m * 1e3:g} mm is deeper than "
                             f"{obj.object_id} goes ({obj.depth_m * 1e3:g} mm)")
        return self.depth_m


@dataclass
class TrialResult:
    """The outcome; ``to_json()`` gives the keys of ``estac-pipeline --json``."""

    object_id: str
    geometry_source: str
    stop_reason: str  # why the controller stopped: "success" or "seated" is its claim
    controller_success: bool  # that claim (measured TCP): StopReason.is_success
    judge: str | None  # ground truth's verdict (INSERTED, NOT_INSERTED); None on hardware
    success: bool  # the verdict of the trial: the controller's claim, confirmed by the judge
    insertion_time_s: float  # sensor clock (simulated seconds in simulation)
    wall_time_s: float
    final_depth_mm: float  # past the (estimated) mouth along the axis, from the measured TCP
    true_depth_mm: float | None  # ground truth, simulation only
    true_lateral_mm: float | None  # tip to the nearest hole axis (a twin counts), ground truth
    max_strain_px: float
    pose_error: dict[str, float] | None  # te_mm, re_deg of the vision estimate (simulation)
    series: dict[str, NDArray] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict[str, object]:
        return {
            "object": self.object_id,
            "success": self.success,
            "stop_reason": self.stop_reason,
            "controller_success": self.controller_success,
            "insertion_time_s": self.insertion_time_s,
            "wall_time_s": self.wall_time_s,
            "final_depth_mm": self.final_depth_mm,
            "true_depth_mm": self.true_depth_mm,
            "true_lateral_mm": self.true_lateral_mm,
            "max_strain_px": self.max_strain_px,
            "pose_error": self.pose_error,
            "geometry_source": self.geometry_source,
            "judge": self.judge,
            "failure_mode": None if self.success else failure_mode(
                self.stop_reason, self.true_depth_mm, self.true_lateral_mm),
        }


Progress = Callable[[str, dict[str, object]], None]  # phase, figures (numbers or arrays)


@dataclass(frozen=True)
class CameraStage:
    """The registered segmenter and pose estimator of a vision start, built before anything
    moves, so that a missing model or package stops the trial first."""

    segmenter: Segmenter
    estimator: PoseEstimator

    @classmethod
    def of(cls, spec: TrialSpec) -> CameraStage:
        return cls(make_segmenter(spec.segmenter, spec.segmenter_options),
                   make_estimator(spec.estimator))


def _estimate_opening(
    devices: Devices, obj: InsertionObject, camera_stage: CameraStage, progress: Progress
) -> tuple[NDArray, dict[str, float] | None]:
    """Vision: the opening's pose in the base frame, and its error when ground truth exists."""
    progress("vision", {})
    frame = devices.camera.read()
    tcp_at_capture = devices.arm.tcp_pose()
    prompt_px = devices.operator_click(frame)
    mask = camera_stage.segmenter.segment(frame, prompt_px)
    if not mask.any():
        raise PerceptionFailed("perception failed: the segmenter found no target in the view")
    estimate = camera_stage.estimator.estimate(frame, mask, obj)
    check_estimate(estimate.T_cam_obj, estimate.score, obj.T_target_opening,
                   target_radius_m(obj.target_mesh.vertices, obj.T_target_opening), frame.K,
                   prompt_px)
    start = start_pose(estimate.T_cam_obj, obj.T_target_opening, devices.T_tcp_cam, tcp_at_capture)
    error = None
    truth = devices.ground_truth_T_cam_target(tcp_at_capture)
    if truth is not None:
        found = pose_error(estimate.T_cam_obj, truth, obj.T_target_opening, obj.symmetry)
        error = {"te_mm": found.te_m * 1e3, "re_deg": found.re_deg}
        start_error = devices.ground_truth_start_error(start.T_base_opening, obj)
        if start_error is not None:  # in the base frame, where the tip is sent
            error.update(start_te_mm=start_error[0] * 1e3, start_re_deg=start_error[1])
    progress("vision", {
        "score": estimate.score, "time_s": estimate.time_s, **(error or {}),
        "T_cam_target": estimate.T_cam_obj, "prompt_px": prompt_px,
        "tcp_pose_at_capture": tcp_at_capture,
    })
    return start.T_base_opening, error


@dataclass(frozen=True)
class StartPlan:
    task_frame: TaskFrame  # theta = 0 at the start pose, +y along the insertion
    standoff_m: float  # how far the start tip is out of the (estimated) mouth, along the axis
    vision_error: dict[str, float] | None  # te_mm, re_deg where ground truth exists
    feel_for_contact: bool = False  # the approach's last millimetres feel for the target
    depth_uncertainty_m: float = 0.0  # full depth may lie this much either side of the count


def plan_start(
    devices: Devices, obj: InsertionObject, spec: TrialSpec, rng: np.random.Generator,
    progress: Progress, camera_stage: CameraStage | None,
) -> StartPlan:
    """Where the insertion starts: on the opening that ``camera_stage`` estimates (vision) or
    perturbed from the true one (simulation), backed off along the axis by the stand-off."""
    if spec.init.mode == "vision":
        if camera_stage is None:
            raise ValueError("a vision start needs its camera stage (CameraStage.of(spec))")
        T_base_opening, error = _estimate_opening(devices, obj, camera_stage, progress)
        at_mouth = TaskFrame.from_opening(T_base_opening, matrix_to_ur_pose(T_base_opening))
        theta = np.array([0.0, -spec.standoff_m, 0.0, 0.0, 0.0, 0.0])
        frame = TaskFrame.from_opening(T_base_opening, at_mouth.tcp_pose(theta))
        return StartPlan(frame, spec.standoff_m, error, feel_for_contact=True,
                         depth_uncertainty_m=VISION_DEPTH_UNCERTAINTY_M)
    T_base_opening = devices.ground_truth_T_base_opening()
    if T_base_opening is None:
        raise ValueError(f"--init {spec.init.mode} needs ground truth: simulation only")
    at_mouth = TaskFrame.from_opening(T_base_opening, matrix_to_ur_pose(T_base_opening))
    theta = spec.init.start_theta(rng)
    standoff_m = start_standoff_m(devices, at_mouth, theta, spec.standoff_m)
    theta[1] -= standoff_m
    frame = TaskFrame.from_opening(T_base_opening, at_mouth.tcp_pose(theta))
    return StartPlan(frame, -theta[1], None)  # a perturbation in y moves the start too


def start_standoff_m(
    devices: Devices, at_mouth: TaskFrame, theta: NDArray, minimum_m: float
) -> float:
    """How far back along the axis a perturbed start must be for the held part to rest at
    least ``START_CLEARANCE_M`` clear of the target (ground truth: simulation only).

    A part shifted sideways onto a face that slopes up, or turned about its tip on the mouth,
    would otherwise start pressed into the target; the paper's perturbed starts sat in front
    of the opening.
    """
    back_m = minimum_m
    while back_m <= MAX_STANDOFF_M:
        probe = theta.copy()
        probe[1] -= back_m - START_CLEARANCE_M
        penetration_m = devices.ground_truth_penetration_m(at_mouth.tcp_pose(probe))
        if penetration_m is None:
            raise ValueError("perturbed starts need ground truth: simulation only")
        if penetration_m <= PENETRATION_TOLERANCE_M:
            return back_m
        back_m += STANDOFF_STEP_M
    raise ValueError(f"no start within {MAX_STANDOFF_M * 1e3:.0f} mm of the mouth is clear")


def approach(devices: Devices, plan: StartPlan, spec: TrialSpec, progress: Progress) -> StartPlan:
    """Guarded moves to the start: first ``PRE_APPROACH_M`` back along the axis, then in.

    A vision start's last ``CONTACT_GUARD.guard_m`` is felt for (``estac.control.approach``):
    where the gel touches the target first, the start moves back to the step before, and the
    opening is taken where it was touched (the stand-off is then that one step). Perturbed
    starts are clear of the target by construction and go straight in."""
    progress("approach", {})
    guarded = GuardedArm(devices.arm, SafetyEnvelope(), plan.task_frame)
    guard_m = CONTACT_GUARD.guard_m if plan.feel_for_contact else 0.0
    moves = ((PRE_APPROACH_M, APPROACH_SPEED_M_S), (guard_m, FINAL_APPROACH_SPEED_M_S))
    for back_m, speed_m_s in moves:
        verdict = guarded.approach(np.array([0.0, -back_m, 0.0, 0.0, 0.0, 0.0]), speed_m_s)
        if not verdict.allowed:
            assert verdict.reason is not None
            raise RuntimeError(f"approach refused by the safety envelope: {verdict.reason.value}")
    if not plan.feel_for_contact:
        return plan
    tracker = insertion_config(1.0, spec)  # the insertion's tracker settings
    source = StrainSource(devices.tactile, tracker.strain_factory(), tracker.read_timeout_s)
    try:
        felt = feel_to_start(guarded, source, CONTACT_GUARD)
    finally:
        devices.arm.stop()
    progress("approached", {
        "tactile_frames": felt.frames, "strain_px": felt.strain_px,
        "felt_mm": None if felt.felt_y_m is None else felt.felt_y_m * 1e3,
    })
    if felt.felt_y_m is None:
        return plan
    log.info("approach felt the target %.1f mm before the vision start", -felt.felt_y_m * 1e3)
    frame = plan.task_frame
    T_base_start = frame.T_base_task @ theta_to_matrix(np.array([0, felt.start_y_m, 0, 0, 0, 0]))
    return dataclasses.replace(plan, task_frame=TaskFrame(T_base_start, frame.T_task_tcp0),
                               standoff_m=felt.felt_y_m - felt.start_y_m)


def _insert(
    devices: Devices, plan: StartPlan, obj: InsertionObject, spec: TrialSpec,
    callback: Callable[[IterationSample], bool | None],
) -> tuple[StopReason, dict[str, NDArray]]:
    # d of the objective: the travel from the start to the depth that counts as in
    depth_m = spec.required_depth_m(obj) + plan.standoff_m
    config = dataclasses.replace(insertion_config(depth_m, spec),
                                 depth_uncertainty_m=plan.depth_uncertainty_m)
    controller = CONTROLLERS[spec.controller]
    run = controller(devices.arm, devices.tactile, config, plan.task_frame, callback)
    return run.reason, run.series


def insertion_config(depth_m: float, spec: TrialSpec) -> InsertionConfig:
    """The controller's settings for a travel of ``depth_m`` (the tracker's among them)."""
    return InsertionConfig(depth_m, safety=SafetyConfig.for_depth(depth_m),
                           timeout_s=spec.max_time_s)


OffsetAdmitted = Callable[[float, float, float], bool | None]  # Devices.true_offset_admitted


def judge(
    obj: InsertionObject,
    truth: tuple[float, float] | None,
    required_depth_m: float | None = None,
    offset_admitted: OffsetAdmitted | None = None,
) -> str | None:
    """Ground truth's verdict on the held tip, whatever the controller claims: INSERTED at
    full depth (or ``required_depth_m``, ``TrialSpec.depth_m``) on a hole's axis
    (``Devices.true_insertion_m``: depth, distance from the axis), or off it where
    ``offset_admitted`` (``Devices.true_offset_admitted``) finds the offset to be the fit's
    play; NOT_INSERTED otherwise, None without ground truth (hardware)."""
    if truth is None:
        return None
    depth_m, lateral_m = truth
    full_m = obj.depth_m if required_depth_m is None else required_depth_m
    if depth_m < full_m - JUDGE_DEPTH_TOLERANCE_M:
        return NOT_INSERTED
    if lateral_m <= JUDGE_LATERAL_TOLERANCE_M:
        return INSERTED
    in_play = offset_admitted is not None and offset_admitted(
        full_m, JUDGE_SLIDE_STEP_M, JUDGE_SLIDE_TOLERANCE_M)
    return INSERTED if in_play else NOT_INSERTED


def run_trial(
    devices: Devices,
    obj: InsertionObject,
    spec: TrialSpec,
    progress: Progress | None = None,
    on_sample: Callable[[IterationSample], None] | None = None,
) -> TrialResult:
    """Run one trial on ``devices`` (connected by the caller) and judge it."""
    wall_start = time.monotonic()
    report: Progress = progress or (lambda phase, figures: None)
    rng = np.random.default_rng(spec.seed)
    camera_stage = CameraStage.of(spec) if spec.init.mode == "vision" else None
    plan = plan_start(devices, obj, spec, rng, report, camera_stage)
    report("start", {
        "standoff_mm": plan.standoff_m * 1e3,
        "T_base_task": plan.task_frame.T_base_task,
        "T_task_tcp0": plan.task_frame.T_task_tcp0,
    })
    plan = approach(devices, plan, spec, report)
    t_start_s = devices.tactile.clock_s()
    true_depth_m: list[float] = []  # ground truth per sample, for the figure (twin only)

    def callback(sample: IterationSample) -> None:
        depth_mm = (float(sample.theta_measured[1]) - plan.standoff_m) * 1e3
        report("insert", {"t_s": sample.t_s, "depth_mm": depth_mm, "strain_px": sample.strain_px})
        truth_now = devices.true_insertion_m()
        if truth_now is not None:
            true_depth_m.append(truth_now[0])
        if on_sample is not None:
            on_sample(sample)

    reason, series = _insert(devices, plan, obj, spec, callback)
    if true_depth_m:  # beside the controller's signals, never given to it
        series = {**series, "true_depth_m": np.asarray(true_depth_m)}
    final_theta = plan.task_frame.theta(devices.arm.tcp_pose())
    truth = devices.true_insertion_m()
    verdict = judge(obj, truth, spec.required_depth_m(obj), devices.true_offset_admitted)
    success = reason.is_success and verdict != NOT_INSERTED
    result = TrialResult(
        object_id=obj.object_id,
        geometry_source=obj.geometry_source,
        stop_reason=reason.value,
        controller_success=reason.is_success,
        judge=verdict,
        success=success,
        insertion_time_s=devices.tactile.clock_s() - t_start_s,
        wall_time_s=time.monotonic() - wall_start,
        final_depth_mm=(float(final_theta[1]) - plan.standoff_m) * 1e3,
        true_depth_mm=None if truth is None else truth[0] * 1e3,
        true_lateral_mm=None if truth is None else truth[1] * 1e3,
        max_strain_px=float(np.nanmax(series["strain_px"], initial=0.0)),
        pose_error=plan.vision_error,
        series=series,
    )
    report("done", {"success": float(success)})
    return result

