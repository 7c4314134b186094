"""``estac-twin``: the MuJoCo world served as the cell's three devices, for the hardware path.

The twin stands where the cell would: a UR controller (RTDE, dashboard and script ports,
``estac.models.ur_controller_twin``) whose tool is the simulated world stepped in real time
(``estac.models.world_tool``), the GelSight Mini as its 3280x2464 Motion-JPEG stream over
HTTP (``estac.models.gelsight_stream``), and the RealSense as a recording of the home view
written by librealsense's own recorder (``estac.models.realsense_bag``). Everything binds to
one loopback address (``--host``), so twins run side by side.

The cell has a real one's vision errors unless ``--ideal-sensors`` is given, drawn once from
the world's seed as for a simulated vision start (``estac.models.vision_errors``): the
recording is rendered through the unit's true lens and depth model and reports the factory
intrinsics, the hand-eye file holds a simulated checkerboard calibration, the operator's
click has pixel noise, and the object's tip sits off the TCP offset the pipeline is given.

Once serving it prints one JSON line: ``pipeline_args``, the ``estac-pipeline`` arguments
that drive these devices with the hardware code (``--robot ur10`` ...), and where each device
is. It serves until SIGINT or SIGTERM, then writes the world's ground truth to
``--ground-truth`` (``inserted``, ``true_depth_m``, ``lateral_offset_m`` ...) and the commands
the controller received to ``--command-log``.

Faults (``--fault``, repeatable), seconds after the first servoL: ``protective-stop@T``,
``disconnect@T`` (the network is lost for good), ``program-stop@T``, ``latency:MS@T`` (robot
state delivered MS ms late), ``frozen-tcp@T`` (the reported TCP stops updating),
``gel-stall@T`` (the gel stream sends no more frames).

Example::

    estac-twin --object L4 --ground-truth truth.json &      # prints {"pipeline_args": [...]}
    estac-pipeline $(pipeline_args from that line)          # the hardware path, on the twin
    kill -INT %1                                            # truth.json: the world's verdict
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estac.core.frames import ur_pose_to_matrix
from estac.models.catalogue import InsertionObject
from estac.pipeline.cli import (
    add_object_arguments,
    check_output_path,
    check_seed,
    object_from_args,
    run_tool,
    tool_parser,
)
from estac.pipeline.devices import (
    SimDevices,
    add_sensor_arguments,
    build_sim_devices,
    twin_sensors,
)
from estac.pipeline.trial import INSERTED, judge

log = logging.getLogger(__name__)

# The twin's gripper: the tip 21 cm ahead of the flange, along the flange's z, which points
# into the hole (the tip frame's z points out of it).
TWIN_FLANGE_TO_TIP = (0.0, 0.0, 0.21, math.pi, 0.0, 0.0)
FAULT_KINDS = ("protective-stop", "disconnect", "program-stop", "latency", "frozen-tcp",
               "gel-stall")
FAULT_POLL_S = 0.002  # how often the schedule looks for due faults (a quarter period)


@dataclass(frozen=True)
class Fault:
    """A fault to inject ``at_s`` seconds after the first servoL (``latency_ms``: latency's)."""

    kind: str
    at_s: float
    latency_ms: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Fault:
        """``KIND@T`` or ``latency:MS@T``; ValueError names ``--fault`` and the valid kinds."""
        head, at, when = text.partition("@")
        kind, _, value = head.partition(":")
        problem = None
        if not at or kind not in FAULT_KINDS:
            problem = f"kinds: {', '.join(FAULT_KINDS)}, as KIND@SECONDS or latency:MS@SECONDS"
        elif bool(value) != (kind == "latency"):
            problem = "only latency takes a value (latency:MS@SECONDS)"
        at_s, latency_ms = _number(when), _number(value or "0")
        if problem is None and not (math.isfinite(at_s) and at_s >= 0.0):
            problem = "the time after @ must be seconds >= 0"
        if problem is None and not (math.isfinite(latency_ms) and latency_ms >= 0.0):
            problem = "the latency must be milliseconds >= 0"
        if problem is not None:
            raise ValueError(f"--fault {text!r}: {problem}")
        return cls(kind, at_s, latency_ms)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


@dataclass
class TwinCell:
    """The simulated cell before it serves: the world, the devices' files, the operator."""

    obj: InsertionObject
    devices: SimDevices
    camera_recording: Path
    hand_eye: Path
    prompt_px: tuple[float, float]

    @classmethod
    def build(cls, obj: InsertionObject, seed: int, folder: Path,
              sensor_errors: bool = True) -> TwinCell:
        """The seeded world of ``build_sim_devices``, its RGB-D frame from the home pose
        recorded as the RealSense would deliver it, the hand-eye file, the operator's click;
        with the vision error budget unless ``sensor_errors`` is False."""
        from estac.models.realsense_bag import recording_suffix, write_twin_bag

        devices = build_sim_devices(obj, seed, twin_sensors("vision", sensor_errors))
        with devices.camera as camera:
            frame = camera.read()
        recording = write_twin_bag(folder / f"camera{recording_suffix()}", frame.rgb,
                                   frame.depth_m, frame.K)
        hand_eye = folder / "hand_eye.json"
        hand_eye.write_text(json.dumps({"T_tcp_cam": devices.T_tcp_cam.tolist()}))
        prompt = devices.operator_click(frame)
        assert prompt is not None  # the twin's operator always clicks
        return cls(obj, devices, recording, hand_eye, prompt)

    @property
    def world(self) -> Any:
        return self.devices.world

    @property
    def T_flange_tip(self) -> NDArray:
        """Where the tip truly sits on the flange: the configured offset the pipeline is
        given (``TWIN_FLANGE_TO_TIP``), then off by the session's TCP offset error."""
        T_flange_tcp = ur_pose_to_matrix(np.array(TWIN_FLANGE_TO_TIP))
        errors = self.devices.errors
        return T_flange_tcp if errors is None else T_flange_tcp @ errors.T_tcp_tip

    def ground_truth(self) -> dict[str, Any]:
        truth = self.world.ground_truth()
        verdict = judge(self.obj, (truth.insertion_depth_m, truth.lateral_error_m),
                        offset_admitted=self.devices.true_offset_admitted)
        return {
            "object": self.obj.object_id, "inserted": verdict == INSERTED,
            "true_depth_m": truth.insertion_depth_m, "lateral_offset_m": truth.lateral_error_m,
            "full_depth_m": self.obj.depth_m, "sim_time_s": truth.t_s,
        }


class ServingTwin:
    """The cell's servers, running: the UR controller, the gel stream; faults on schedule."""

    def __init__(self, cell: TwinCell, host: str) -> None:
        from estac.models.gelsight_stream import MjpegStreamServer, encode_device_frame
        from estac.models.ur_controller_twin import URControllerTwin
        from estac.models.world_tool import WorldTool

        self.cell = cell
        self.tool = WorldTool(cell.world, cell.T_flange_tip)
        self.controller = URControllerTwin(self.tool, host)
        gel = cell.devices.tactile

        def gel_frame() -> bytes:
            with self.tool.lock:
                image = gel.render(cell.world.time_s)
            return encode_device_frame(image)  # outside the lock: the clock keeps running

        self.gel_stream = MjpegStreamServer(gel_frame, host=host)
        self.faults_applied: list[dict[str, Any]] = []

    @contextmanager
    def running(self) -> Iterator[ServingTwin]:
        with ExitStack() as stack:
            stack.enter_context(self.controller)
            stack.enter_context(self.gel_stream)
            yield self

    def pipeline_args(self) -> list[str]:
        cell = self.cell
        offset = [repr(float(v)) for v in TWIN_FLANGE_TO_TIP]
        return [
            "--robot", "ur10", "--robot-host", self.controller.host, "--tcp-offset", *offset,
            "--gelsight", self.gel_stream.url,
            "--camera", "realsense", "--camera-recording", str(cell.camera_recording),
            "--hand-eye", str(cell.hand_eye),
            "--prompt", f"{cell.prompt_px[0]:.3f}", f"{cell.prompt_px[1]:.3f}",
        ]

    def _actions(self) -> dict[str, Callable[[Fault], None]]:
        c = self.controller
        return {
            "protective-stop": lambda f: c.protective_stop(),
            "disconnect": lambda f: c.disconnect_clients(outage_s=math.inf),
            "program-stop": lambda f: c.program_stop(),
            "latency": lambda f: c.set_state_latency(1e-3 * f.latency_ms),
            "frozen-tcp": lambda f: c.freeze_tcp(),
            "gel-stall": lambda f: self.gel_stream.stall(),
        }

    def serve(self, faults: Sequence[Fault], stop: threading.Event) -> None:
        """Until ``stop``: inject each fault when due (``at_s`` after the first servoL)."""
        pending = sorted(faults, key=lambda f: f.at_s)
        actions = self._actions()
        while not stop.wait(FAULT_POLL_S if pending else 0.1):
            first_s = self.controller.first_command_s("servoL")
            while pending and first_s is not None:
                now_s = self.controller.time_s()
                if now_s - first_s < pending[0].at_s:
                    break
                fault = pending.pop(0)
                actions[fault.kind](fault)
                # t_s: when the fault is in effect (closing the links waits on the twin's I/O
                # thread, which may first log commands already received); the schedule is
                # judged by when it was injected
                record = {"fault": fault.kind, "t_s": self.controller.time_s(),
                          "after_first_servo_s": now_s - first_s}
                if fault.kind == "latency":
                    record["latency_ms"] = fault.latency_ms
                self.faults_applied.append(record)
                print(f"estac-twin: fault {fault.kind} at t={now_s:.3f} s", file=sys.stderr,
                      flush=True)

    def command_log(self) -> dict[str, Any]:
        return {
            "commands": [{"t_s": c.t_s, "name": c.name, "args": list(c.args)}
                         for c in self.controller.commands],
            "faults": self.faults_applied,
        }


def build_parser() -> argparse.ArgumentParser:
    parser = tool_parser("estac-twin", __doc__)
    add_object_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="the world's seed (target pose ...)")
    add_sensor_arguments(parser, "serve the cell")
    parser.add_argument("--host", default="127.0.0.1",
                        help="the loopback address every device binds to (127.x.y.z)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help=f"inject a fault: {', '.join(FAULT_KINDS)} (KIND@S, latency:MS@S)")
    parser.add_argument("--ground-truth", type=Path, metavar="FILE",
                        help="write the world's ground truth (JSON) here when stopped")
    parser.add_argument("--command-log", type=Path, metavar="FILE",
                        help="write every command the controller received (JSON) when stopped")
    parser.add_argument("--work-dir", type=Path, metavar="DIR",
                        help="keep the camera recording and hand-eye file here (default: a "
                        "temporary folder, removed on exit)")
    return parser


def _check_host(host: str) -> None:
    from estac.models.gelsight_stream import loopback_host

    try:
        loopback_host(host)
    except ValueError:
        raise ValueError(f"--host {host!r}: the twin binds only a 127.x.y.z address") from None


def _write_json(path: Path | None, payload: dict[str, Any]) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=1) + "\n")


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


def _body(args: argparse.Namespace) -> int:
    faults = [Fault.parse(text) for text in args.fault]
    check_seed(args.seed)
    _check_host(args.host)
    for option, path in (("--ground-truth", args.ground_truth),
                         ("--command-log", args.command_log)):
        if path is not None:
            check_output_path(option, path, ".json")
    obj = object_from_args(args)
    stop = _stop_on_signals()
    with ExitStack() as stack:
        if args.work_dir is None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="estac-twin-")))
        else:
            folder = args.work_dir
            folder.mkdir(parents=True, exist_ok=True)
        cell = TwinCell.build(obj, args.seed, folder, args.sensor_errors)
        twin = ServingTwin(cell, args.host)
        with twin.running():
            print(json.dumps({
                "pipeline_args": twin.pipeline_args(), "object": obj.object_id,
                "robot_host": args.host, "gelsight": twin.gel_stream.url,
                "camera_recording": str(cell.camera_recording),
                "hand_eye": str(cell.hand_eye), "tcp_offset": list(TWIN_FLANGE_TO_TIP),
                "sensor_errors": cell.devices.errors is not None,
            }), flush=True)
            twin.serve(faults, stop)
            with twin.tool.lock:
                truth = {**cell.ground_truth(), "faults": twin.faults_applied}
        _write_json(args.ground_truth, truth)
        _write_json(args.command_log, twin.command_log())
    print(f"estac-twin: stopped; {obj.object_id} "
          f"{'inserted' if truth['inserted'] else 'not inserted'}, true depth "
          f"{1e3 * truth['true_depth_m']:.2f} mm", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-twin", build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
