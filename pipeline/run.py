"""``estac-pipeline``: vision-initialised tactile insertion, in simulation by default.

Examples::

    estac-pipeline --object 00015                       # MuJoCo twin, vision start, ESC
    estac-pipeline --object L4 --init random6dof --seed 3 --json
    estac-pipeline --object 00340 --init perturb rz=5 --plot out/00340.png --record out/t.mcap
    estac-pipeline --object 00015 --robot ur10 --robot-host HOST --gelsight /dev/video0 \\
        --camera realsense --hand-eye hand_eye.json   # the real UR10, GelSight Mini, RealSense

Exit status: 0 when the object went in (confirmed by ground truth in simulation), 1 when the
trial stopped otherwise (the reason is printed), 2 for bad input or a device fault (a
protective stop, a lost connection, late or frozen robot state, a tactile sensor that sends
no frames: the arm is stopped, the recording closed, the fault named). Bad
input is refused before any device connects: a start outside the safety arena, a chamfer
the part cannot take, an output path that cannot be written, a seed outside 0..2**32-1.

``--json`` keeps the controller's claim and the verdict apart: ``stop_reason`` is why the
controller stopped ("success" and esc-adaptive's "seated" are its claims, from the measured
TCP; ``controller_success`` the same as a flag); ``judge`` is ground truth's verdict on the
tip, "inserted" or "not inserted" (null on hardware, which has none); ``success`` is the
verdict of the trial, the controller's claim confirmed by the judge where there is one (the
exit status follows it).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from estac.control.controllers import CONTROLLERS
from estac.control.insertion import IterationSample
from estac.control.safety import StopReason
from estac.core.device import DeviceFault
from estac.core.recording import Recorder
from estac.models.provenance import describe_object
from estac.pipeline.cli import (
    EXIT_USER_ERROR,
    add_object_arguments,
    add_perception_arguments,
    check_output_path,
    check_seed,
    object_from_args,
    package_versions,
    run_tool,
    segmenter_options,
    tool_parser,
)
from estac.pipeline.devices import Devices, add_device_arguments, build_devices
from estac.pipeline.recorded_devices import RecordedArm, RecordedCamera, RecordedTactile
from estac.pipeline.trial import InitSpec, TrialResult, TrialSpec, insertion_config, run_trial

log = logging.getLogger(__name__)

PROGRESS_EVERY_S = 5.0  # insertion progress lines, sensor clock
_FAULTS = {
    StopReason.SENSOR_TIMEOUT.value: "the tactile sensor sent no frame in time (sensor_timeout)",
    StopReason.STALE_SENSOR.value: "the tactile sensor's frames are too old (stale_sensor)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = tool_parser("estac-pipeline", __doc__)
    add_object_arguments(parser)
    parser.add_argument("--seed", type=int, default=0)
    add_perception_arguments(parser)
    parser.add_argument("--controller", default="esc", metavar="NAME",
                        help=f"{', '.join(CONTROLLERS)} (default: esc)")
    parser.add_argument(
        "--init", nargs="+", default=["vision"], metavar="MODE",
        help="vision | aligned | random6dof | perturb AXIS=VALUE... (x, y, z mm; rx, ry, rz deg)",
    )
    parser.add_argument("--max-time-s", type=float, default=900.0,
                        help="insertion time budget, simulated seconds in simulation")
    parser.add_argument("--standoff-mm", type=float, default=0.0,
                        help="start this far out of the hole (the paper: 0)")
    parser.add_argument("--record", type=Path, help="write every stream to this MCAP file")
    parser.add_argument("--plot", type=Path, help="write the control-signals figure (PNG)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_device_arguments(parser)
    return parser


def _check_outputs(args: argparse.Namespace) -> None:
    if args.plot is not None:
        check_output_path("--plot", args.plot, ".png")
    if args.record is not None:
        check_output_path("--record", args.record)


def _spec(args: argparse.Namespace) -> TrialSpec:
    check_seed(args.seed)
    if not math.isfinite(args.standoff_mm) or args.standoff_mm < 0:
        raise ValueError(f"--standoff-mm must be >= 0, got {args.standoff_mm}")
    return TrialSpec(
        seed=args.seed, init=InitSpec.parse(args.init), controller=args.controller,
        estimator=args.estimator, segmenter=args.segmenter,
        segmenter_options=segmenter_options(args), max_time_s=args.max_time_s,
        standoff_m=args.standoff_mm * 1e-3,
    )


class ProgressPrinter:
    """Phase changes and, while inserting, a line every ``PROGRESS_EVERY_S`` (stderr)."""

    def __init__(self) -> None:
        self._phase = ""
        self._next_t_s = 0.0

    def __call__(self, phase: str, figures: dict[str, object]) -> None:
        if phase == "insert":
            if phase != self._phase:
                self._next_t_s = 0.0
            self._phase = phase
            if figures["t_s"] < self._next_t_s:
                return
            self._next_t_s = figures["t_s"] + PROGRESS_EVERY_S
            print(f"[insert]   t={figures['t_s']:6.1f} s  depth={figures['depth_mm']:6.2f} mm  "
                  f"strain={figures['strain_px']:5.1f} px", file=sys.stderr)
            return
        self._phase = phase
        text = "  ".join(f"{k}={v:.3g}" for k, v in figures.items() if isinstance(v, float))
        print(f"[{phase}] {text}".rstrip(), file=sys.stderr)


def _metadata(args: argparse.Namespace, obj, spec: TrialSpec) -> dict[str, object]:
    """What a replay needs: the object's definition (files and hashes), the camera stage's and
    the tracker's settings, the trial's spec and the versions that computed it."""
    options = spec.segmenter_options
    tracker = insertion_config(obj.depth_m + spec.standoff_m, spec)
    return {
        "object": obj.object_id, "geometry_source": obj.geometry_source, "seed": spec.seed,
        "chamfer_mm": obj.chamfer_mm,
        "object_definition": describe_object(obj, args.object_file),
        "spec": {
            "init": spec.init.mode, "init_theta": list(spec.init.theta_m_rad),
            "controller": spec.controller, "estimator": spec.estimator,
            "segmenter": spec.segmenter,
            "sam2_checkpoint": None if options.sam2_checkpoint is None
            else str(options.sam2_checkpoint),
            "sam2_config": options.sam2_config,
            "max_time_s": spec.max_time_s, "standoff_m": spec.standoff_m,
            "sensor_errors": args.sensor_errors,  # the twin's vision error budget
        },
        "tracker": {"margin": tracker.strain_margin, "deadband_px": tracker.strain_deadband_px,
                    "abort_px": tracker.safety.strain_limit_px},
        "argv": sys.argv[1:], "versions": package_versions(),
    }


def _record(recorder: Recorder, clock) -> callable:
    def on_sample(sample: IterationSample) -> None:
        recorder.write("/insertion", clock(), {
            "t_s": sample.t_s, "strain_px": sample.strain_px, "objective": sample.objective,
            "theta_measured": sample.theta_measured, "theta_hat": sample.theta_hat,
            "theta_command": sample.theta_command, "clamped": sample.clamped,
            "insertion_error_m": sample.insertion_error_m, "highpass": sample.highpass,
            "lowpass": sample.lowpass, "searching": sample.searching,
        })
    return on_sample


def _run(args: argparse.Namespace, devices: Devices, obj, spec: TrialSpec) -> TrialResult:
    progress = ProgressPrinter()
    if args.record is None:
        with devices:
            return run_trial(devices, obj, spec, progress)
    with Recorder(args.record, _metadata(args, obj, spec)) as recorder:
        clock = devices.tactile.clock_s
        devices.arm = RecordedArm(devices.arm, recorder, clock)
        devices.tactile = RecordedTactile(devices.tactile, recorder)
        devices.camera = RecordedCamera(devices.camera, recorder)

        def progress_and_events(phase: str, figures: dict[str, object]) -> None:
            progress(phase, figures)
            if phase != "insert":  # insertion samples have their own topic
                recorder.write("/events", clock(), {"phase": phase, **figures})

        try:
            with devices:
                result = run_trial(
                    devices, obj, spec, progress_and_events, _record(recorder, clock)
                )
        except DeviceFault as fault:
            recorder.write("/events", clock(), {"phase": "fault", "reason": str(fault)})
            raise
        recorder.write("/result", clock(), result.to_json())
        return result


def _body(args: argparse.Namespace) -> int:
    _check_outputs(args)
    spec = _spec(args)
    obj = object_from_args(args)
    devices = build_devices(args, obj, spec.seed, spec.init.mode)
    result = _run(args, devices, obj, spec)
    if args.plot is not None and spec.controller != "cma":  # the ESC's signals
        from estac.pipeline.plots import TrialOutcome, control_signals_figure, save_png

        save_png(control_signals_figure(
            result.series, label=f"{obj.object_id} seed {spec.seed}",
            outcome=TrialOutcome.from_json(result.to_json()), standoff_m=spec.standoff_m,
            full_depth_m=obj.depth_m, true_depth_m=result.series.get("true_depth_m"),
        ), args.plot)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        truth = ""
        if result.true_depth_mm is not None:
            truth = f", true depth {result.true_depth_mm:.2f} mm"
        print(f"{obj.object_id} ({obj.geometry_source}): "
              f"{'inserted' if result.success else 'NOT inserted'} ({result.stop_reason}) after "
              f"{result.insertion_time_s:.1f} s; depth {result.final_depth_mm:.2f} mm{truth}; "
              f"max strain {result.max_strain_px:.1f} px; wall {result.wall_time_s:.1f} s")
    if StopReason(result.stop_reason).is_device_fault:
        print(f"estac-pipeline: device fault: {_FAULTS[result.stop_reason]}", file=sys.stderr)
        return EXIT_USER_ERROR
    if not result.success:
        reason = result.stop_reason
        if result.controller_success:  # the arm says in, ground truth says otherwise
            reason = (f"the controller reported success, but the tip is "
                      f"{result.true_lateral_mm:.1f} mm off the hole's axis at "
                      f"{result.true_depth_mm:.1f} mm depth")
        print(f"estac-pipeline: not inserted: {reason}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-pipeline", build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
