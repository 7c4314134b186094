"""estac-pipeline: start specs, the device factory's errors, and seeded simulated trials."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from estac.control.safety import StopReason
from estac.core.frames import TaskFrame, invert, matrix_to_ur_pose
from estac.core.recording import read_recording
from estac.core.strain_limits import PAPER_STRAIN_LIMITS
from estac.perception.pose import PoseEstimate
from estac.pipeline import trial
from estac.pipeline.devices import load_hand_eye
from estac.pipeline.run import main
from estac.pipeline.trial import (
    INSERTED,
    JUDGE_DEPTH_TOLERANCE_M,
    JUDGE_LATERAL_TOLERANCE_M,
    NOT_INSERTED,
    STANDOFF_STEP_M,
    START_CLEARANCE_M,
    InitSpec,
    StartPlan,
    TrialSpec,
    judge,
    run_trial,
    start_standoff_m,
)

JSON_KEYS = {
    "object", "success", "stop_reason", "controller_success", "insertion_time_s",
    "wall_time_s", "final_depth_mm", "true_depth_mm", "true_lateral_mm", "max_strain_px",
    "pose_error", "geometry_source", "judge", "failure_mode",
}
DEPTH_00346_MM = 4.52  # the AutoMate mesh's, with the paper's chamfer


def test_init_spec_parses_modes_and_perturbations_in_mm_and_deg():
    assert InitSpec.parse(["vision"]).mode == "vision"
    spec = InitSpec.parse(["perturb", "x=2.5", "rz=-5"])
    assert spec.mode == "perturb"
    np.testing.assert_allclose(spec.theta_m_rad, [0.0025, 0, 0, 0, 0, math.radians(-5)])
    assert InitSpec.parse(["perturb:ry=10"]).theta_m_rad[4] == pytest.approx(math.radians(10))
    theta = InitSpec.parse(["random6dof"]).start_theta(np.random.default_rng(0))
    assert theta[1] == 0.0 and np.all(np.abs(theta[[0, 2]]) <= 0.0025)
    assert np.all(np.abs(theta[3:]) <= math.radians(10)) and np.any(theta != 0)


@pytest.mark.parametrize(
    ("words", "message"),
    [
        (["perturb"], "needs AXIS=VALUE"),
        (["aligned", "x=1"], "takes no AXIS=VALUE"),
        (["perturb", "q=1"], "bad perturbation"),
        (["sideways"], "init mode must be one of"),
    ],
)
def test_init_spec_errors_name_the_problem(words, message):
    with pytest.raises(ValueError, match=message):
        InitSpec.parse(words)


@pytest.mark.parametrize(
    ("theta", "needle"),
    [
        ((0.0101, 0, 0, 0, 0, 0), "x=10.1 mm"),
        ((0, 0, -0.0101, 0, 0, 0), "z=-10.1 mm"),
        ((0, -0.026, 0, 0, 0, 0), "y=-26 mm"),  # the mouth beyond the arena's 25 mm forward
        ((0, 0, 0, 0, math.radians(-30), 0), "ry=-30 deg"),
    ],
)
def test_a_start_outside_the_safety_arena_is_refused(theta, needle):
    """Every trial (estac-pipeline, estac-experiment) builds an InitSpec: no trial can start
    where the opening lies outside the arena the envelope confines its commands to."""
    with pytest.raises(ValueError, match="outside the safety arena") as info:
        InitSpec("perturb", theta)
    assert needle in str(info.value)


def test_starts_on_the_arenas_edge_are_allowed():
    edge = (0.01, -0.025, -0.01, 0.5, -0.5, 0.5)
    assert InitSpec("perturb", edge).theta_m_rad == edge
    assert InitSpec.parse(["perturb", "x=2.5", "rz=-10"]).mode == "perturb"  # the paper's


@pytest.fixture
def no_devices(monkeypatch):
    """Building the twin fails the test (an AssertionError is no user error, run_tool lets it
    through): a refusal must come before any device exists, let alone moves."""
    def refuse(*args, **kwargs):
        raise AssertionError("the devices were built for a run that should have been refused")

    monkeypatch.setattr("estac.pipeline.devices.build_sim_devices", refuse)


def test_a_start_outside_the_arena_exits_2_before_any_device_exists(capsys, no_devices):
    argv = ["--object", "L4", "--init", "perturb", "x=50"]
    _one_line_error(capsys, argv, "start perturbation x=50 mm is outside the safety arena")
    _one_line_error(capsys, [*argv[:-1], "rz=30"], "allowed: rz from -28.6 to 28.6 deg")


@pytest.mark.parametrize(
    ("chamfer", "needle"),
    [
        ("nan", "--chamfer-mm must be finite and >= 0, got nan"),
        ("inf", "--chamfer-mm must be finite and >= 0, got inf"),
        ("-0.5", "--chamfer-mm must be finite and >= 0, got -0.5"),
    ],
)
def test_a_chamfer_that_is_no_number_exits_2(capsys, no_devices, chamfer, needle):
    _one_line_error(capsys, ["--object", "L4", "--chamfer-mm", chamfer], needle)


@pytest.mark.parametrize(("object_id", "limit"), [("L4", "1.52 mm"), ("00015", "3.1")])
def test_a_chamfer_larger_than_the_part_exits_2(capsys, no_devices, object_id, limit):
    _one_line_error(capsys, ["--object", object_id, "--chamfer-mm", "50"],
                    f"--chamfer-mm 50 is too large for {object_id}: it must be below {limit}")


def test_unwritable_outputs_exit_2_before_any_device_exists(capsys, no_devices, tmp_path):
    """Without the check each of these failed after the trial, the arm having moved."""
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for argv, needle in [
        (["--plot", str(a_file / "signals.png")], f"--plot {a_file / 'signals.png'} cannot"),
        (["--plot", str(tmp_path)], f"--plot {tmp_path} is a directory"),
        (["--plot", str(tmp_path / "signals")], "must end in .png"),  # matplotlib: signals.png
        (["--plot", str(tmp_path / "signals.pdf")], "must end in .png"),
        (["--record", str(a_file / "sub" / "t.mcap")], f"{a_file} is a file, not a folder"),
        (["--record", str(tmp_path)], f"--record {tmp_path} is a directory"),
    ]:
        _one_line_error(capsys, ["--object", "L4", *argv], needle)
    assert not list(tmp_path.glob("signals*"))


@pytest.mark.parametrize("seed", ["-1", str(2**32)])
def test_a_seed_out_of_range_names_the_option(capsys, no_devices, seed):
    _one_line_error(capsys, ["--object", "L4", "--seed", seed], f"--seed must be in 0..{2**32 - 1}")


def test_the_judge_sees_ground_truth_whatever_the_controller_claims():
    obj = SimpleNamespace(depth_m=0.02)
    assert judge(obj, (0.02, 0.0)) == INSERTED
    assert judge(obj, (0.02 - JUDGE_DEPTH_TOLERANCE_M, JUDGE_LATERAL_TOLERANCE_M)) == INSERTED
    assert judge(obj, (0.02, 0.0498)) == NOT_INSERTED  # full depth, beside the lock
    assert judge(obj, (0.01, 0.0)) == NOT_INSERTED  # on the axis, halfway in
    assert judge(obj, None) is None  # hardware: no ground truth
    assert judge(obj, (0.006, 0.0), required_depth_m=0.006) == INSERTED  # --lock-depth-mm
    assert judge(obj, (0.006, 0.0)) == NOT_INSERTED


def test_the_judge_asks_ground_truth_about_an_offset_only_at_full_depth():
    """Off the axis by more than the tolerance, the tip is in where the fit's play admits the
    offset (``Devices.true_offset_admitted``), asked at the required depth; short of that
    depth, or on the axis, it is never asked."""
    obj = SimpleNamespace(depth_m=0.02)
    asked = []

    def admitted(answer):
        def offset_admitted(depth_m, step_m, tolerance_m):
            asked.append(depth_m)
            return answer
        return offset_admitted

    assert judge(obj, (0.02, 0.0016), offset_admitted=admitted(True)) == INSERTED
    assert judge(obj, (0.02, 0.0016), offset_admitted=admitted(False)) == NOT_INSERTED
    assert judge(obj, (0.02, 0.0016), offset_admitted=admitted(None)) == NOT_INSERTED
    assert judge(obj, (0.006, 0.0016), 0.006, admitted(True)) == INSERTED
    assert asked == [0.02, 0.02, 0.02, 0.006]
    assert judge(obj, (0.01, 0.0016), offset_admitted=admitted(True)) == NOT_INSERTED
    assert judge(obj, (0.02, 0.0005), offset_admitted=admitted(False)) == INSERTED
    assert len(asked) == 4


def test_a_required_depth_must_be_positive_and_within_the_object():
    with pytest.raises(ValueError, match="depth_m must be > 0"):
        TrialSpec(depth_m=-0.001)
    with pytest.raises(ValueError, match="deeper than L4 goes"):
        TrialSpec(depth_m=0.03).required_depth_m(SimpleNamespace(depth_m=0.02, object_id="L4"))


def test_a_required_depth_ends_the_trial_there_and_the_judge_agrees():
    """TrialSpec.depth_m is d of the objective and the judge's full depth alike: L4 aligned,
    4 of its 20 mm required, is in within a minute and stops there."""
    from estac.models.catalogue import get_object
    from estac.pipeline.devices import build_sim_devices

    obj = get_object("L4")
    spec = TrialSpec(init=InitSpec.parse(["aligned"]), max_time_s=60.0, depth_m=0.004)
    with build_sim_devices(obj, seed=0) as devices:
        result = run_trial(devices, obj, spec)
    assert result.stop_reason == "success" and result.judge == INSERTED
    assert 4.0 - 1.5 <= result.true_depth_mm < 6.0


@pytest.mark.parametrize(
    ("truth", "verdict", "success"),
    [((0.02, 0.0498), NOT_INSERTED, False), ((0.02, 0.0), INSERTED, True), (None, None, True)],
)
def test_the_json_keeps_the_controllers_claim_and_the_judges_verdict_apart(
    monkeypatch, truth, verdict, success
):
    """The controller claims success each time; the judge confirms it, refutes it (the tip
    49.8 mm beside the lock) or has no ground truth (hardware: the claim stands)."""
    start = np.array([0.5, 0.1, 0.25, 0.0, math.pi, 0.0])
    frame = TaskFrame.from_start_pose(start, np.array([0.0, 0.0, -1.0]))
    monkeypatch.setattr(trial, "plan_start", lambda *args: StartPlan(frame, 0.0, None))
    monkeypatch.setattr(trial, "approach", lambda devices, plan, *args: plan)
    claim = (StopReason.SUCCESS, {"strain_px": np.zeros(1)})
    monkeypatch.setattr(trial, "_insert", lambda *args: claim)
    devices = SimpleNamespace(
        arm=SimpleNamespace(tcp_pose=lambda: start), tactile=SimpleNamespace(clock_s=lambda: 0.0),
        true_insertion_m=lambda: truth, true_offset_admitted=lambda *args: False,
    )
    obj = SimpleNamespace(object_id="L4", geometry_source="parametric", depth_m=0.02)
    result = run_trial(devices, obj, TrialSpec(init=InitSpec("aligned"))).to_json()
    assert set(result) == JSON_KEYS
    assert result["stop_reason"] == "success" and result["controller_success"] is True
    assert result["judge"] == verdict and result["success"] is success


def test_perturbed_starts_rest_clear_of_the_target():
    """L4's face slopes up away from the keyway: a start 2.5 mm aside must back off."""
    from estac.models.catalogue import get_object
    from estac.pipeline.devices import build_sim_devices

    devices = build_sim_devices(get_object("L4"), seed=0)
    T_base_opening = devices.ground_truth_T_base_opening()
    at_mouth = TaskFrame.from_opening(T_base_opening, matrix_to_ur_pose(T_base_opening))
    assert start_standoff_m(devices, at_mouth, np.zeros(6), 0.0) == 0.0  # aligned: the mouth
    theta = np.array([-0.0025, 0.0, 0.0, 0.0, 0.0, 0.0])
    back_m = start_standoff_m(devices, at_mouth, theta, 0.0)
    assert back_m > START_CLEARANCE_M
    start = theta.copy()
    start[1] -= back_m
    assert devices.ground_truth_penetration_m(at_mouth.tcp_pose(start)) == 0.0
    start[1] += START_CLEARANCE_M + STANDOFF_STEP_M  # any closer and it cuts into the face
    assert devices.ground_truth_penetration_m(at_mouth.tcp_pose(start)) > 0.0
    assert start_standoff_m(devices, at_mouth, theta, 0.005) == 0.005  # the user's stand-off


def test_a_start_perturbed_along_the_axis_counts_in_the_travel():
    """perturb y=-3: the start is 3 mm further out, so the controller's travel to full depth
    (and the reported depth) includes those 3 mm, not only the stand-off."""
    from estac.models.catalogue import get_object
    from estac.pipeline.devices import build_sim_devices
    from estac.pipeline.trial import plan_start

    devices = build_sim_devices(get_object("L4"), seed=0)
    spec = TrialSpec(init=InitSpec.parse(["perturb", "y=-3"]))
    plan = plan_start(devices, get_object("L4"), spec, np.random.default_rng(0),
                      lambda phase, figures: None, None)
    assert plan.standoff_m == pytest.approx(0.003)
    T_base_opening = devices.ground_truth_T_base_opening()
    start_tip_m = plan.task_frame.T_base_task[:3, 3]
    axis = T_base_opening[:3, 2]  # +z out of the hole
    assert float((start_tip_m - T_base_opening[:3, 3]) @ axis) == pytest.approx(0.003)


def test_the_twins_series_carries_the_true_depth_beside_the_measured():
    """For the figure: ground truth per sample, collected by the trial, not the controller."""
    from estac.models.catalogue import get_object
    from estac.pipeline.devices import build_sim_devices

    obj = get_object("L4")
    spec = TrialSpec(init=InitSpec.parse(["aligned"]), max_time_s=3.0)
    with build_sim_devices(obj, seed=0) as devices:
        result = run_trial(devices, obj, spec)
    series = result.series
    assert len(series["true_depth_m"]) == len(series["t_s"]) > 10
    assert series["true_depth_m"][-1] * 1e3 == pytest.approx(result.true_depth_mm, abs=0.05)


def _one_line_error(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("estac-pipeline: error:")
    assert needle in err


def test_bad_input_gives_one_line_and_exit_2(capsys, tmp_path):
    _one_line_error(capsys, ["--object", "99999"], "valid ids")
    _one_line_error(capsys, ["--init", "perturb", "w=3"], "bad perturbation")
    _one_line_error(capsys, ["--robot", "ur10"], "--robot-host")
    _one_line_error(capsys, ["--robot", "ur10", "--robot-host", "127.0.0.1"], "--gelsight")
    _one_line_error(capsys, ["--camera", "realsense"], "need --robot ur10")
    _one_line_error(capsys, ["--standoff-mm", "-1"], "--standoff-mm")
    _one_line_error(capsys, ["--object-file", str(tmp_path / "none.yaml")], "none.yaml")
    _one_line_error(capsys, ["--object-file", str(tmp_path / "none.yaml"), "--chamfer-mm", "1"],
                    "--chamfer-mm does not apply to --object-file")


def test_hand_eye_file_must_be_a_rigid_transform_in_metres(tmp_path):
    good = tmp_path / "hand_eye.json"
    T = np.eye(4)
    T[:3, 3] = [0.05, 0.0, 0.1]
    good.write_text(json.dumps({"T_tcp_cam": T.tolist()}))
    np.testing.assert_allclose(load_hand_eye(good), T)
    T[:3, 3] = [50.0, 0.0, 100.0]
    (tmp_path / "mm.json").write_text(json.dumps({"T_tcp_cam": T.tolist()}))
    with pytest.raises(ValueError, match="millimetres"):
        load_hand_eye(tmp_path / "mm.json")
    (tmp_path / "bad.json").write_text('{"T": 1}')
    with pytest.raises(ValueError, match="not a hand-eye file"):
        load_hand_eye(tmp_path / "bad.json")


def test_unreachable_robot_is_one_line_and_no_motion(capfd, tmp_path):
    """The real ur_rtde, nothing listening: its own C++ "connect: Connection refused" (written
    to the process's stderr, hence capfd) goes to the debug log, not the terminal."""
    hand_eye = tmp_path / "hand_eye.json"
    hand_eye.write_text(json.dumps({"T_tcp_cam": np.eye(4).tolist()}))
    argv = ["--robot", "ur10", "--robot-host", "127.0.0.1", "--gelsight", "/dev/nonexistent",
            "--camera", "realsense", "--hand-eye", str(hand_eye)]
    assert main(argv) == 2
    err = capfd.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("estac-pipeline: error:"), err


def test_vision_initialised_insertion_of_an_automate_part_records_everything(capsys, tmp_path):
    """00346 (chamfered, 4.5 mm deep): camera -> ICP -> start pose -> ESC on tracked strain
    (exact sensors: the chain's mechanics; the error budget's effect is docs/results.md's)."""
    record = tmp_path / "trial.mcap"
    argv = ["--object", "00346", "--seed", "0", "--max-time-s", "120", "--json", "--ideal-sensors",
            "--record", str(record), "--plot", str(tmp_path / "signals.png")]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == JSON_KEYS
    assert result["success"] and result["stop_reason"] == "success"
    assert result["judge"] == INSERTED
    assert result["true_depth_mm"] > 4.52 - 1.5  # ground truth agrees with the controller
    assert result["pose_error"]["te_mm"] < 2.5
    assert (tmp_path / "signals.png").stat().st_size > 10_000
    recording = read_recording(record)
    assert not recording.truncated and recording.metadata["object"] == "00346"
    assert recording.metadata["spec"]["sensor_errors"] is False  # which twin sensors ran
    frames = recording.topic("/tactile/image")
    samples = recording.topic("/insertion")
    assert len(frames) >= len(samples) > 100
    assert recording.images("/camera/depth_mm")[0][1].dtype == np.uint16
    assert recording.topic("/result")[0][1]["success"] is True
    # the recording replays: the tracker and the estimator give what the run logged
    from estac.pipeline.replay import main as replay_main

    assert replay_main([str(record), "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    (approached,) = [m for _, m in recording.messages["/events"] if m["phase"] == "approached"]
    insertion_frames = len(frames) - approached["tactile_frames"]  # after the felt approach's
    assert replay["tactile_frames"] == insertion_frames and replay["strain_px_abs_diff_max"] < 0.5
    assert replay["vision"]["te_mm_vs_logged"] < 0.5
    assert replay["result"]["success"] is True


def test_cma_baseline_runs_the_same_trial_from_a_perturbed_start(capsys):
    """The paper's CMA-ES baseline on a 2 deg twist: same devices, envelope and judge. The twin
    is deterministic for a seed and a start: this one goes in, in about 40 s simulated."""
    argv = ["--object", "00346", "--init", "perturb", "rz=2", "--controller", "cma",
            "--max-time-s", "120", "--json"]
    assert main(argv) == 0  # inserted, confirmed by ground truth
    result = json.loads(capsys.readouterr().out)
    assert JSON_KEYS <= set(result)
    assert result["stop_reason"] == "success"
    assert result["controller_success"] and result["success"]  # the judge agrees
    assert result["judge"] == INSERTED
    assert result["pose_error"] is None  # no vision in a perturbed start
    assert result["insertion_time_s"] < 120.0  # within the budget (the sensor clock)
    # ground truth: at full depth on the hole's axis, where the measured TCP says it is
    assert result["true_depth_mm"] > DEPTH_00346_MM - JUDGE_DEPTH_TOLERANCE_M * 1e3
    assert result["true_lateral_mm"] < JUDGE_LATERAL_TOLERANCE_M * 1e3
    assert abs(result["final_depth_mm"] - result["true_depth_mm"]) < 0.5
    # tracked strain reached the baseline's objective (the twist pressed the gel), and the
    # envelope never had to abort on it
    limits = PAPER_STRAIN_LIMITS
    assert limits.deadband_px < result["max_strain_px"] < limits.abort_px


def test_vision_initialised_insertion_of_a_lock(capsys):
    """L4 (disc-detainer face sloping to the keyway): camera start, then the ESC pushes in
    (exact sensors, as above)."""
    assert main(["--object", "L4", "--seed", "0", "--max-time-s", "200", "--json",
                 "--ideal-sensors"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["success"] and result["geometry_source"].startswith("parametric")
    assert result["true_depth_mm"] > 20.0 - 1.5
    assert result["max_strain_px"] > 3.0  # it touched the keyway on the way in


def _has_meshes(object_id: str) -> bool:
    from estac.models.catalogue import automate_ids_present, find_assets_dir

    return object_id in automate_ids_present(find_assets_dir(None))


@pytest.mark.skipif(not _has_meshes("00346"), reason="the AutoMate meshes of 00346 (its twin hole)")
def test_a_twin_hole_is_the_same_assembly():
    """00346's plate maps onto itself under a half turn about its middle, which carries the
    hole onto its twin 11.9 mm away: this seed's estimate picks the twin and the ESC inserts
    there. That is the same assembly, judged a success, and the estimate a right one."""
    from estac.models.catalogue import PAPER_CHAMFER_MM, get_object
    from estac.pipeline.devices import build_sim_devices

    seed = 1  # its estimate lands on the twin (as 1641098860's did before Open3D was seeded)
    obj = get_object("00346", chamfer_mm=PAPER_CHAMFER_MM)  # as estac-pipeline --object 00346
    devices = build_sim_devices(obj, seed)
    starts = []

    def progress(phase, figures):
        if phase == "start":
            starts.append(figures["T_base_task"])  # origin: the start tip, on the estimate

    with devices:
        result = run_trial(devices, obj, TrialSpec(seed=seed, max_time_s=60.0), progress)
    world = devices.world
    T_world_hole, T_world_twin = (  # the base frame is the world's in the twin
        world.T_world_target @ T for T in obj.symmetry.openings(obj.T_target_opening)
    )
    np.testing.assert_allclose(T_world_hole, world.T_world_opening)
    twin_apart_m = np.linalg.norm(T_world_twin[:3, 3] - T_world_hole[:3, 3])
    assert twin_apart_m == pytest.approx(0.0119, abs=3e-4)

    def lateral_depth_mm(T_world_opening, p_world):
        p = invert(T_world_opening) @ np.append(p_world, 1.0)
        return float(np.hypot(p[0], p[1])) * 1e3, float(-p[2]) * 1e3

    (T_base_task,) = starts
    assert lateral_depth_mm(T_world_twin, T_base_task[:3, 3])[0] < 1.0  # the estimate: the twin
    assert lateral_depth_mm(T_world_hole, T_base_task[:3, 3])[0] > 10.0
    tip = world.ground_truth().T_world_tip[:3, 3]
    lateral_twin_mm, depth_twin_mm = lateral_depth_mm(T_world_twin, tip)
    assert lateral_depth_mm(T_world_hole, tip)[0] == pytest.approx(11.9, abs=1.0)  # not this hole
    assert lateral_twin_mm < JUDGE_LATERAL_TOLERANCE_M * 1e3  # ... but on its twin's axis,
    assert depth_twin_mm > DEPTH_00346_MM - JUDGE_DEPTH_TOLERANCE_M * 1e3  # at full depth
    assert result.stop_reason == "success" and result.controller_success and result.success
    assert result.true_lateral_mm == pytest.approx(lateral_twin_mm, abs=1e-6)  # judged there
    assert result.pose_error is not None and result.pose_error["te_mm"] < 2.5  # symmetry-aware


def test_the_spiral_search_finds_the_tubular_lock_off_its_flat_face(capsys):
    """L3 1.9 mm off: the paper's ESC hovers on the flat face until it times out (the one-axis
    protocol's z=+1.9 cell, 0 of 3); with the search it was in after 249 s here."""
    argv = ["--object", "L3", "--init", "perturb", "z=1.9", "--controller", "esc-search",
            "--max-time-s", "450", "--json"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["success"] and result["true_lateral_mm"] < 1.0  # judged by ground truth


class _EstimatorOf:
    """A pose estimator that returns the pose and score it was given."""

    name = "fixed"

    def __init__(self, T_cam_obj: np.ndarray, score: float) -> None:
        self._estimate = PoseEstimate(T_cam_obj, score, 0.0)

    def estimate(self, frame, mask, model) -> PoseEstimate:
        return self._estimate


def _away_from_the_target() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.15, 0.1, 0.5]  # in view, well off the target
    return T


@pytest.mark.parametrize(
    ("score", "needle"),
    [(0.11, "pose estimate refused: fit score 0.11 is below 0.50"),
     (0.95, "from the operator's click, more than the target's size")],
)
def test_an_implausible_pose_estimate_is_refused_before_any_motion(
    capsys, tmp_path, monkeypatch, score, needle
):
    monkeypatch.setattr(trial, "make_estimator",
                        lambda name: _EstimatorOf(_away_from_the_target(), score))
    record = tmp_path / "refused.mcap"
    assert main(["--object", "L4", "--init", "vision", "--record", str(record)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error[-1].startswith("estac-pipeline: error: ") and needle in error[-1]
    commands = [m["kind"] for _, m in read_recording(record).messages.get("/arm/command", [])]
    assert not {"move_to", "servo"} & set(commands)


def test_a_vision_start_estimated_into_the_face_is_felt_and_starts_clear(capsys, tmp_path):
    """A real cell's errors put this L1 start (seed 1916648695, the vision preset's L1 trial
    9) about 2 mm into the lock's face. Blind approaches to such starts left the tip pressed
    there and ended in strain aborts within 3.3 s (docs/decisions.md); the felt approach stops
    at the touch and starts one step back, and the recording still replays (the approach's
    frames are not the insertion's)."""
    record = tmp_path / "felt.mcap"
    main(["--object", "L1", "--init", "vision", "--seed", "1916648695", "--sensor-errors",
          "--controller", "esc-adaptive", "--max-time-s", "3", "--record", str(record),
          "--json"])
    result = json.loads(capsys.readouterr().out)
    recording = read_recording(record)
    (felt,) = [m for _, m in recording.messages["/events"] if m["phase"] == "approached"]
    assert felt["felt_mm"] < -1.0 and felt["strain_px"] > 0.0
    assert result["stop_reason"] == "timeout"
    assert result["max_strain_px"] < PAPER_STRAIN_LIMITS.abort_px
    assert recording.messages["/insertion"][0][1]["strain_px"] == 0.0  # started clear
    from estac.pipeline.replay import main as replay_main

    assert replay_main([str(record), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["strain_px_abs_diff_max"] <= 0.01


def test_sensor_errors_put_the_vision_start_millimetres_off(capsys):
    """The default budget: the JSON's start error (base frame, where the tip is sent) holds
    the hand-eye and TCP errors beside the estimate's own camera-frame error;
    --ideal-sensors leaves only the estimate's; --sensor-errors is the default spelled out."""
    argv = ["--object", "L4", "--init", "vision", "--max-time-s", "1", "--json"]
    main(argv)
    with_errors = json.loads(capsys.readouterr().out)["pose_error"]
    main([*argv, "--sensor-errors"])
    assert json.loads(capsys.readouterr().out)["pose_error"] == with_errors
    main([*argv, "--ideal-sensors"])
    ideal = json.loads(capsys.readouterr().out)["pose_error"]
    assert ideal["start_te_mm"] == pytest.approx(ideal["te_mm"], abs=1e-6)
    assert ideal["te_mm"] < 0.5
    assert with_errors["start_te_mm"] > 1.0 and with_errors["te_mm"] > ideal["te_mm"]
