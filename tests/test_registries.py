"""Every registry refuses an unknown name with the valid ones, and every entry works.

Registries: controllers (``--controller``), segmenters (``--segmenter``), pose estimators
(``--estimator``) and device sets (``--robot``).
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from estac.control.controllers import CONTROLLERS, ControllerRun
from estac.control.insertion import InsertionConfig
from estac.control.safety import SafetyConfig, StopReason
from estac.core.frames import TaskFrame, matrix_to_ur_pose
from estac.core.registry import Registry
from estac.models.catalogue import get_object
from estac.perception.optional import MissingDependencyError
from estac.perception.pose import ESTIMATORS, IcpPoseEstimator, make_estimator
from estac.perception.segmentation import (
    SEGMENTERS,
    DepthSegmenter,
    SegmenterOptions,
    make_segmenter,
)
from estac.pipeline.devices import DEVICE_KINDS, SimDevices, add_device_arguments, build_devices

REGISTRIES = {"controller": CONTROLLERS, "segmenter": SEGMENTERS, "pose estimator": ESTIMATORS,
              "device set": DEVICE_KINDS}


@pytest.mark.parametrize("kind", REGISTRIES)
def test_an_unknown_name_lists_the_valid_ones(kind: str) -> None:
    registry = REGISTRIES[kind]
    assert registry.kind == kind and len(registry.names()) >= 2
    with pytest.raises(LookupError) as caught:
        registry["nonesuch"]
    message = str(caught.value)
    assert message.startswith(f"unknown {kind} 'nonesuch'; choose one of: ")
    assert all(name in message for name in registry.names())


def test_a_name_cannot_be_registered_twice() -> None:
    registry: Registry[int] = Registry("thing")
    registry.register("one")(1)
    with pytest.raises(ValueError, match="thing 'one' is registered twice"):
        registry.register("one")(2)
    assert registry["one"] == 1 and list(registry) == ["one"]


def _sim_devices(object_id: str, seed: int = 0) -> SimDevices:
    args = argparse.ArgumentParser()
    add_device_arguments(args)
    devices = build_devices(args.parse_args([]), get_object(object_id), seed, "aligned")
    assert isinstance(devices, SimDevices)
    return devices


@pytest.mark.parametrize("name", CONTROLLERS.names())
def test_each_controller_runs_on_the_twin_and_stops_the_arm(name: str) -> None:
    """A few simulated seconds from the aligned mouth of L4: the controller moves the arm by
    the tracked strain, logs its signals and stops for a stated reason."""
    obj = get_object("L4")
    devices = _sim_devices("L4")
    T_base_opening = devices.ground_truth_T_base_opening()
    frame = TaskFrame.from_opening(T_base_opening, matrix_to_ur_pose(T_base_opening))
    config = InsertionConfig(obj.depth_m, safety=SafetyConfig.for_depth(obj.depth_m),
                             timeout_s=8.0)
    with devices:
        devices.arm.move_to(frame.tcp_pose(np.zeros(6)), 0.01)
        start_depth_m = devices.true_insertion_m()[0]
        run = CONTROLLERS[name](devices.arm, devices.tactile, config, frame, lambda s: None)
        assert isinstance(run, ControllerRun) and isinstance(run.reason, StopReason)
        assert run.reason in (StopReason.TIMEOUT, StopReason.SUCCESS)
        assert len(run.series["strain_px"]) > 3 and np.all(np.isfinite(run.series["objective"]))
        pushed_m = devices.true_insertion_m()[0] - start_depth_m
        assert pushed_m > 0.0001, f"{name} moved the tip {pushed_m * 1e3:.3f} mm into the lock"


def test_each_segmenter_by_name() -> None:
    assert isinstance(make_segmenter("depth"), DepthSegmenter)
    with pytest.raises(ValueError, match="--sam2-checkpoint PATH and --sam2-config NAME"):
        make_segmenter("sam2")
    with pytest.raises(FileNotFoundError, match="SAM2 checkpoint not found"):
        make_segmenter("sam2", SegmenterOptions("/nonexistent/sam2.pt", "configs/sam2.yaml"))


def test_sam2_is_reached_with_its_files(tmp_path) -> None:
    checkpoint = tmp_path / "sam2.pt"
    checkpoint.write_bytes(b"not a real checkpoint")
    with pytest.raises(MissingDependencyError, match="sam2"):  # not installed here
        make_segmenter("sam2", SegmenterOptions(checkpoint, "configs/sam2.1/sam2.1_hiera_s.yaml"))


def test_each_pose_estimator_by_name() -> None:
    assert isinstance(make_estimator("icp"), IcpPoseEstimator)
    with pytest.raises(MissingDependencyError, match="FoundationPose"):
        make_estimator("foundationpose")


def test_each_device_set_by_name() -> None:
    devices = _sim_devices("L4")
    with devices:
        frame = devices.camera.read()
        assert frame.depth_m.shape == frame.rgb.shape[:2] and devices.tactile.read().image.ndim == 2
    parser = argparse.ArgumentParser()
    add_device_arguments(parser)
    with pytest.raises(ValueError, match="--robot-host"):
        build_devices(parser.parse_args(["--robot", "ur10"]), get_object("L4"), 0, "vision")
    with pytest.raises(ValueError, match="needs ground truth"):
        build_devices(parser.parse_args(["--robot", "ur10"]), get_object("L4"), 0, "aligned")


@pytest.mark.parametrize("tool", ["estac-pipeline", "estac-pose-eval"])
def test_sam2_is_reachable_by_name_from_the_commands(tool: str, tmp_path, capsys) -> None:
    """``--segmenter sam2`` gets to the SAM2 adapter: without its files it names the flags;
    with them it reaches the package import (SAM2 is not installed here)."""
    from estac.pipeline import pose_eval, run

    main = run.main if tool == "estac-pipeline" else pose_eval.main
    base = ["--object", "L4", "--segmenter", "sam2"]
    if tool == "estac-pose-eval":
        base += ["--samples", "1", "--out", str(tmp_path / "out")]
    assert main(base) == 2
    err = capsys.readouterr().err.strip()
    needs = "--segmenter sam2 needs --sam2-checkpoint PATH and --sam2-config NAME"
    assert err == f"{tool}: error: {needs}"
    checkpoint = tmp_path / "sam2.1_hiera_small.pt"
    checkpoint.write_bytes(b"weights")
    argv = [*base, "--sam2-checkpoint", str(checkpoint), "--sam2-config", "configs/s.yaml"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"{tool}: error: the optional package 'sam2")


@pytest.mark.parametrize(("argv", "kind"), [
    (["--controller", "pid"], "controller"),
    (["--estimator", "magic"], "pose estimator"),
    (["--segmenter", "grabcut"], "segmenter"),
    (["--robot", "ur5"], "device set"),
])
def test_the_pipeline_refuses_an_unknown_name_in_one_line(argv, kind, capsys) -> None:
    from estac.pipeline.run import main

    assert main(["--object", "L4", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"unknown {kind} '{argv[1]}'; choose one of:" in err
