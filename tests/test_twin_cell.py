"""The hardware code path against ``estac-twin``: ``estac-pipeline --robot ur10`` drives the
unmodified ur_rtde client, the GelSight driver reads the twin's MJPEG stream, the RealSense
driver plays back the twin's recording; the twin's ground truth judges the result.

Each scenario runs the twin and the pipeline as two processes on their own loopback address,
bounded in time, and checks that both are gone and nothing listens afterwards.
"""

from __future__ import annotations

import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from estac.core.frames import invert, ur_pose_to_matrix
from estac.core.recording import read_recording
from estac.models.catalogue import find_assets_dir, get_object
from estac.models.collision import collision_geometry
from estac.pipeline.twin import TWIN_FLANGE_TO_TIP, Fault, TwinCell

pytest.importorskip("pyrealsense2", reason="the twin's camera is a librealsense recording")
pytest.importorskip("rtde_control", reason="the pipeline drives the twin through ur_rtde")

TWIN_READY_S = 60.0  # world, camera recording and servers up
TWIN_STOP_S = 15.0
FAULT_AT_S = 1.0  # after the first servoL
FAULT_RUN_S = 120.0  # the pipeline's bound in a fault scenario (approach ~13 s real time)
INSERT_RUN_S = 400.0  # L4 goes in after ~125 s of real time; a loaded machine runs slower
VANISHED_STOP_S = 20.0  # from the controller's death to the pipeline's exit
MOTION = ("servoL", "moveL")
_ENV = {**os.environ, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}


@dataclass
class Scenario:
    pipeline: subprocess.CompletedProcess[str]
    twin_stderr: str
    ground_truth: dict[str, Any]
    command_log: dict[str, Any]
    recording: Path

    def commands(self, *names: str) -> list[dict[str, Any]]:
        return [c for c in self.command_log["commands"] if not names or c["name"] in names]


def _listening(host: str, port: int) -> bool:
    with socket.socket() as probe:
        probe.settimeout(0.5)
        return probe.connect_ex((host, port)) == 0


def _read_ready_line(twin: subprocess.Popen[str]) -> dict[str, Any]:
    assert twin.stdout is not None
    ready, _, _ = select.select([twin.stdout], [], [], TWIN_READY_S)
    line = twin.stdout.readline() if ready else ""
    if not line:
        twin.kill()
        raise AssertionError(f"estac-twin printed no ready line: {twin.communicate()[1][-2000:]}")
    return json.loads(line)


def _verdict_line(stderr: str) -> str:
    """The pipeline's own last line: ur_rtde's threads may still print after it."""
    ours = [line for line in stderr.splitlines() if line.startswith("estac-pipeline: ")]
    assert ours, stderr[-3000:]
    return ours[-1]


def _start_twin(host: str, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "estac.pipeline.twin", "--host", host, *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_ENV,
    )


def _stop(process: subprocess.Popen[str]) -> None:
    if process.poll() is None:
        process.kill()
        process.wait(TWIN_STOP_S)


def run_scenario(tmp_path: Path, host: str, faults: list[str], run_s: float,
                 *pipeline_extra: str, object_id: str = "L4") -> Scenario:
    truth_path, log_path = tmp_path / "truth.json", tmp_path / "commands.json"
    # the chain's mechanics, so the session's vision error draw does not decide them
    twin = _start_twin(host, "--object", object_id, "--ideal-sensors",
                       "--ground-truth", str(truth_path), "--command-log", str(log_path),
                       *[arg for fault in faults for arg in ("--fault", fault)])
    try:
        ready = _read_ready_line(twin)
        recording = tmp_path / "trial.mcap"
        pipeline = subprocess.run(
            [sys.executable, "-m", "estac.pipeline.run", "--object", object_id,
             *ready["pipeline_args"], "--record", str(recording), *pipeline_extra],
            capture_output=True, text=True, timeout=run_s, env=_ENV,
        )
        twin.send_signal(signal.SIGINT)
        _, twin_stderr = twin.communicate(timeout=TWIN_STOP_S)
    finally:
        _stop(twin)
    assert twin.returncode == 0, twin_stderr[-2000:]
    for port in (29999, 30001, 30002, 30003, 30004):
        assert not _listening(host, port)
    return Scenario(pipeline, twin_stderr, json.loads(truth_path.read_text()),
                    json.loads(log_path.read_text()), recording)


@pytest.mark.parametrize("object_id", ["L4", "00340"])
def test_the_pipeline_inserts_through_the_twins_and_the_twin_agrees(tmp_path, object_id) -> None:
    if object_id != "L4" and find_assets_dir() is None:
        pytest.skip("00340 needs the AutoMate meshes")
    # a first decomposition and fitting (about a minute for 00340) is not the twin's start
    collision_geometry(get_object(object_id))
    host = f"127.0.0.{61 + (object_id != 'L4')}"
    run = run_scenario(tmp_path, host, [], INSERT_RUN_S, "--json", "--max-time-s", "300",
                       object_id=object_id)
    assert run.pipeline.returncode == 0, run.pipeline.stderr[-3000:]
    result = json.loads(run.pipeline.stdout.splitlines()[-1])
    assert result["stop_reason"] == "success" and result["judge"] is None  # hardware: no judge
    truth = run.ground_truth
    assert truth["inserted"] is True
    assert result["final_depth_mm"] == pytest.approx(1e3 * truth["true_depth_m"], abs=1.0)
    assert truth["lateral_offset_m"] < 1e-3
    names = [c["name"] for c in run.commands()]
    assert names[0] == "setTcp" and "moveL" in names and names.count("servoL") > 100
    assert names[-2:] == ["servoStop", "stopScript"]
    assert "/result" in read_recording(run.recording).messages


# fault -> what the pipeline's one line says, how long detection may take after it, and
# whether the controller still takes commands (then the pipeline must send it a servoStop)
FAULTS = {
    "protective-stop": ("protective stop", 0.1, False),
    "disconnect": ("connection lost", 0.1, False),
    "program-stop": (r"the control script stopped \(program stop\)", 0.1, False),
    "latency:300": (r"robot state \d+ ms late \(limit 100 ms\): network latency", 0.2, True),
    "frozen-tcp": ("frozen TCP reading", 0.35, True),
    "gel-stall": (r"tactile sensor sent no frame in time \(sensor_timeout\)", 0.6, True),
}


@pytest.mark.parametrize("kind", list(FAULTS))
def test_each_fault_stops_the_arm_names_itself_and_finalises_the_recording(
    tmp_path, kind: str
) -> None:
    host = f"127.0.0.{70 + list(FAULTS).index(kind)}"
    message, detection_s, takes_commands = FAULTS[kind]
    run = run_scenario(tmp_path, host, [f"{kind}@{FAULT_AT_S}"], FAULT_RUN_S)

    (applied,) = run.command_log["faults"]
    assert applied["fault"] == Fault.parse(f"{kind}@{FAULT_AT_S}").kind
    assert applied["after_first_servo_s"] == pytest.approx(FAULT_AT_S, abs=0.05)
    assert run.ground_truth["faults"] == run.command_log["faults"]
    fault_s = applied["t_s"]
    servos = [c["t_s"] for c in run.commands("servoL")]
    period_s = float(np.median(np.diff(servos)))  # the pipeline's control period, as sent
    stops = [c["t_s"] for c in run.commands("servoStop") if c["t_s"] >= fault_s]
    # a controller that still takes commands gets a servoStop within detection and a control
    # period of the last motion, and nothing after it; one that refuses them (the stops, a
    # lost link) gets none past the time to detect the fault
    moved_after = [c["t_s"] for c in run.commands(*MOTION) if c["t_s"] >= fault_s]
    allowance_s = detection_s + 2 * period_s  # 2 periods: a loaded machine
    if takes_commands:
        (stop_s, *_) = stops
        last_motion_s = max([fault_s, *(t for t in moved_after if t < stop_s)])
        assert stop_s - last_motion_s <= allowance_s
        assert [t for t in moved_after if t > stop_s] == []
    else:
        late = [t for t in moved_after if t > fault_s + allowance_s]
        assert late == [], (f"motion {[round(t - fault_s, 3) for t in late]} s after the fault; "
                            f"{run.pipeline.stderr[-2000:]}")

    assert run.pipeline.returncode == 2, run.pipeline.stderr[-3000:]
    assert "Traceback" not in run.pipeline.stderr
    last_line = _verdict_line(run.pipeline.stderr)
    assert re.search(message, last_line), last_line
    recording = read_recording(run.recording)
    assert not recording.truncated
    if kind == "gel-stall":  # the trial ends as a sensor fault, its result recorded
        assert recording.messages["/result"][-1][1]["stop_reason"] == "sensor_timeout"
    else:
        (fault_event,) = [m for _, m in recording.messages["/events"] if m["phase"] == "fault"]
        assert re.search(message, fault_event["reason"])


def test_a_controller_that_vanishes_mid_insertion_ends_the_run_at_once() -> None:
    """The twin killed outright (its listeners gone too): ur_rtde's reconnect must not hold the
    pipeline, which names the lost link and exits 2."""
    twin = _start_twin("127.0.0.80", "--object", "L4")
    pipeline = None
    try:
        ready = _read_ready_line(twin)
        pipeline = subprocess.Popen(
            [sys.executable, "-m", "estac.pipeline.run", "--object", "L4",
             *ready["pipeline_args"]],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_ENV,
        )
        inserting = threading.Event()
        lines: list[str] = []

        def read_stderr() -> None:
            assert pipeline is not None and pipeline.stderr is not None
            for line in pipeline.stderr:
                lines.append(line)
                if line.startswith("[insert]"):
                    inserting.set()

        reader = threading.Thread(target=read_stderr, daemon=True)
        reader.start()
        assert inserting.wait(FAULT_RUN_S), "".join(lines)[-3000:]
        twin.kill()
        returncode = pipeline.wait(VANISHED_STOP_S)
        reader.join(TWIN_STOP_S)
        assert returncode == 2, "".join(lines)[-3000:]
    finally:
        _stop(twin)
        if pipeline is not None:
            _stop(pipeline)
    last_line = _verdict_line("".join(lines))
    assert last_line.startswith("estac-pipeline: error: UR controller at 127.0.0.80: "
                                "connection lost"), last_line


@pytest.mark.parametrize(("spec", "problem"), [
    ("melt@1", "kinds: protective-stop"), ("latency@1", "only latency takes a value"),
    ("gel-stall:5@1", "only latency takes a value"), ("disconnect", "kinds:"),
    ("disconnect@-1", "seconds >= 0"), ("latency:x@1", "milliseconds >= 0"),
])
def test_fault_specs_are_refused_in_one_line(spec: str, problem: str) -> None:
    with pytest.raises(ValueError, match=f"--fault '{spec}': .*{problem}"):
        Fault.parse(spec)


def test_the_twin_refuses_bad_input_before_serving(tmp_path) -> None:
    for args, message in [
        (["--host", "10.0.0.1"], "--host '10.0.0.1': the twin binds only a 127.x.y.z address"),
        (["--fault", "melt@1"], "--fault 'melt@1'"),
        (["--ground-truth", str(tmp_path)], "is a directory"),
        (["--object", "nope"], "nope"),
    ]:
        done = subprocess.run([sys.executable, "-m", "estac.pipeline.twin", *args],
                              capture_output=True, text=True, timeout=60, env=_ENV)
        assert done.returncode == 2 and "Traceback" not in done.stderr
        (line,) = done.stderr.strip().splitlines()
        assert line.startswith("estac-twin: error:") and message in line, line


def test_the_cell_has_a_real_ones_vision_errors_unless_told_otherwise(tmp_path) -> None:
    from estac.models.world_tool import WorldTool

    obj = get_object("L4")
    ideal = TwinCell.build(obj, 3, tmp_path / "ideal", sensor_errors=False)
    real = TwinCell.build(obj, 3, tmp_path / "real")
    np.testing.assert_allclose(real.world.T_world_target, ideal.world.T_world_target)
    T_flange_tcp = ur_pose_to_matrix(np.array(TWIN_FLANGE_TO_TIP))
    np.testing.assert_allclose(ideal.T_flange_tip, T_flange_tcp)

    def hand_eye(cell: TwinCell) -> np.ndarray:
        return np.array(json.loads(cell.hand_eye.read_text())["T_tcp_cam"])

    # the file of the ideal cell is the true mount; the real one's a calibration off it
    T_world_cam = ideal.devices.camera.T_world_cam
    np.testing.assert_allclose(hand_eye(ideal), invert(ideal.world.tcp_matrix()) @ T_world_cam,
                               atol=1e-9)
    hand_eye_off_mm = 1e3 * np.linalg.norm(hand_eye(real)[:3, 3] - hand_eye(ideal)[:3, 3])
    assert 0.05 < hand_eye_off_mm < 20.0
    click_off_px = np.hypot(*np.subtract(real.prompt_px, ideal.prompt_px))
    assert 0.0 < click_off_px < 30.0
    # the tip sits off the offset the pipeline sets, so the controller reports another TCP
    tip_off_mm = 1e3 * np.linalg.norm(np.linalg.inv(T_flange_tcp)[:3, :3]
                                      @ (real.T_flange_tip[:3, 3] - T_flange_tcp[:3, 3]))
    assert 0.01 < tip_off_mm < 5.0
    tool = WorldTool(real.world, real.T_flange_tip)
    tool.set_tcp(np.array(TWIN_FLANGE_TO_TIP))
    T_tcp_tip = real.devices.errors.T_tcp_tip
    np.testing.assert_allclose(ur_pose_to_matrix(tool.tcp_pose()),
                               real.world.tcp_matrix() @ invert(T_tcp_tip), atol=1e-9)
