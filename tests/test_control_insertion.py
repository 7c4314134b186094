"""The insertion loop: success through the real strain estimator (rendered gel images in a
fake chamfered-hole world, and the MuJoCo twin), every stop path and the final stop in the fake
world with a decoding strain double."""

from __future__ import annotations

import math

import numpy as np
import pytest
from contracts import ArmContract, TactileSensorContract
from control_fakes import (
    BesideTheHoleArm,
    DecodingStrain,
    FakeArm,
    FakeTactile,
    HoleWorld,
    RenderedTactile,
    task_frame,
)

from estac.control.insertion import InsertionConfig, InsertionResult, run_insertion
from estac.control.safety import SafetyConfig, StopReason

pytest.importorskip("estac.tactile.tracker")  # the loop recognises tracking loss by its exception


class TestFakeArmContract(ArmContract):
    @pytest.fixture
    def arm(self):
        return FakeArm(HoleWorld())


class TestFakeTactileContract(TactileSensorContract):
    @pytest.fixture
    def sensor(self):
        return FakeTactile(HoleWorld())


def run(
    world: HoleWorld,
    tactile: FakeTactile | None = None,
    arm: FakeArm | None = None,
    **config,
) -> tuple[InsertionResult, FakeArm]:
    arm = arm or FakeArm(world)
    tactile = tactile or FakeTactile(world)
    config.setdefault("timeout_s", 120.0)
    with arm, tactile:
        result = run_insertion(
            arm,
            tactile,
            InsertionConfig(depth_m=world.depth_m, **config),
            task_frame(),
            strain_factory=DecodingStrain,
        )
    return result, arm


@pytest.mark.parametrize(("x_hole_m", "seed"), [(0.001, 3), (-0.0015, 1)])
def test_wiggles_into_an_offset_chamfered_hole(x_hole_m, seed):
    """Through the real ``StrainEstimator`` on rendered gel images (the default strain
    factory), not the decoding double: the loop sees only the tracked strain and the pose."""
    pytest.importorskip("estac.tactile.strain")
    world = HoleWorld(x_hole_m=x_hole_m, seed=seed)
    arm, tactile = FakeArm(world), RenderedTactile(world)
    with arm, tactile:
        result = run_insertion(
            arm, tactile, InsertionConfig(depth_m=world.depth_m, timeout_s=120.0), task_frame()
        )
    assert result.reason is StopReason.SUCCESS and result.success
    assert abs(world.theta_tip[0] - world.x_hole_m) <= world.clearance_m
    assert abs(result.y_measured_m[-1] - world.depth_m) < 0.0005
    # it found the hole by pressing on the chamfer, and the tracker's strain follows the
    # world's press (deadband aside) within a pixel
    truth_px = np.array(tactile.strain_px_sent)
    pressed = truth_px > 3.5
    assert pressed.sum() >= 3 and result.strain_px.max() > 3.0
    np.testing.assert_allclose(result.strain_px[pressed], truth_px[pressed], atol=1.0)
    assert np.all(np.diff(result.t_s) > 0.0) and result.t_s[0] == 0.0
    n = len(result.t_s)
    for name in ("theta_hat", "theta_command", "theta_measured", "lowpass"):
        assert getattr(result, name).shape == (n, 6)
    assert np.isnan(result.theta_command[-1]).all()  # the success frame commanded nothing
    assert result.clamped.dtype == bool and not result.clamped.all()
    assert arm.calls[-1] == "stop"


def test_strain_above_the_limit_aborts_and_backs_off():
    world = HoleWorld(x_hole_m=0.008, chamfer_m=0.0, gel_px_per_m=60_000.0)
    result, arm = run(world)
    assert result.reason is StopReason.STRAIN_LIMIT
    assert result.strain_px[-1] > 15.0
    assert result.backed_off and "move_to" in arm.calls
    assert world.theta_tip[1] < result.y_measured_m[-1] - 0.002  # retreated along -y
    assert arm.calls[-1] == "stop"


def test_sensor_that_stops_sending_frames_stops_the_arm():
    world = HoleWorld()
    result, arm = run(world, tactile=FakeTactile(world, frames_before_silence=20))
    assert result.reason is StopReason.SENSOR_TIMEOUT
    assert len(result.t_s) == 20
    assert arm.calls[-1] == "stop" and "move_to" not in arm.calls


def test_stale_frames_stop_the_arm():
    world = HoleWorld()
    result, arm = run(world, tactile=FakeTactile(world, frame_age_s=0.6))
    assert result.reason is StopReason.STALE_SENSOR
    assert "servo" not in arm.calls and arm.calls[-1] == "stop"


def test_tracking_loss_stops_and_backs_off():
    world = HoleWorld()
    result, arm = run(world, tactile=FakeTactile(world, lose_tracking_at=30))
    assert result.reason is StopReason.TRACKING_LOST
    assert len(result.t_s) == 30 and result.backed_off and "move_to" in arm.calls


def test_timeout_on_the_sensor_clock():
    world = HoleWorld(x_hole_m=0.008, chamfer_m=0.0)  # unreachable: never succeeds
    result, _ = run(world, timeout_s=3.0)
    assert result.reason is StopReason.TIMEOUT
    assert 3.0 < result.duration_s < 3.2


def test_a_bumped_arm_is_a_following_error():
    world = HoleWorld()
    arm = FakeArm(world)
    seen = []

    def bump(sample):
        seen.append(sample)
        if len(seen) == 25:
            arm.pose_offset[0] = 0.006

    with arm, FakeTactile(world) as tactile:
        result = run_insertion(
            arm, tactile, InsertionConfig(depth_m=world.depth_m), task_frame(),
            strain_factory=DecodingStrain, callback=bump,
        )  # fmt: skip
    assert result.reason is StopReason.FOLLOWING_ERROR
    assert len(result.t_s) == 26


@pytest.mark.parametrize("aside_m", [0.0498, 0.0105])
def test_full_depth_beside_the_start_is_no_success(aside_m):
    """Depth along the axis alone passed the paper's test: a tip 49.8 mm beside the lock
    claimed success. Outside the arena's lateral bound (10 mm) it does not; the envelope then
    stops on the jump (a following error) and backs off."""
    world = HoleWorld()
    arm = BesideTheHoleArm(world, aside_m, after=20)
    result, _ = run(world, arm=arm)
    assert result.reason is StopReason.FOLLOWING_ERROR and not result.success
    assert result.insertion_error_m[-1] < 1e-9  # at full depth, as the paper's test measures
    assert result.theta_measured[-1, 0] == pytest.approx(aside_m)
    assert len(result.t_s) == 21 and result.backed_off


def test_full_depth_within_the_arenas_lateral_bound_is_a_success():
    world = HoleWorld()
    result, _ = run(world, arm=BesideTheHoleArm(world, 0.0095, after=20))
    assert result.reason is StopReason.SUCCESS and len(result.t_s) == 21


def test_a_non_finite_pose_stops_without_backing_off():
    world = HoleWorld()
    arm = FakeArm(world)
    arm.pose_offset[:] = math.nan
    result, _ = run(world, arm=arm)
    assert result.reason is StopReason.NON_FINITE
    assert "servo" not in arm.calls and "move_to" not in arm.calls and not result.backed_off


def test_callback_sees_every_iteration_and_can_stop():
    world = HoleWorld()
    seen = []
    arm = FakeArm(world)
    with arm, FakeTactile(world) as tactile:
        result = run_insertion(
            arm, tactile, InsertionConfig(depth_m=world.depth_m), task_frame(),
            strain_factory=DecodingStrain, callback=lambda s: seen.append(s) or len(seen) < 10,
        )  # fmt: skip
    assert result.reason is StopReason.CALLBACK
    assert len(seen) == len(result.t_s) == 10
    np.testing.assert_allclose([s.objective for s in seen], result.objective)
    assert arm.calls[-1] == "stop"


def test_an_error_inside_the_loop_still_stops_the_arm():
    world = HoleWorld()

    class FailingArm(FakeArm):
        def servo(self, pose):
            if self.calls.count("servo") == 5:
                raise RuntimeError("controller fault")
            super().servo(pose)

    arm = FailingArm(world)
    with pytest.raises(RuntimeError, match="controller fault"), FakeTactile(world) as tactile:
        arm.connect()
        run_insertion(
            arm, tactile, InsertionConfig(depth_m=world.depth_m), task_frame(),
            strain_factory=DecodingStrain,
        )  # fmt: skip
    assert arm.calls[-1] == "stop"


def test_commands_limited_by_the_envelope_are_flagged_and_respected():
    world = HoleWorld()
    safety = SafetyConfig(max_step_m=0.00005)  # slower than the y dither moves
    result, _ = run(world, safety=safety, timeout_s=5.0)
    steps = np.abs(np.diff(result.theta_command[:-1, :3], axis=0))
    assert not result.clamped[0] and result.clamped[1:-1].mean() > 0.5  # the first is the start
    assert np.all(steps <= safety.max_step_m + 1e-12)


def test_a_part_deeper_than_the_authors_arena_inserts_within_the_arena_for_its_depth():
    world = HoleWorld(x_hole_m=0.001, depth_m=0.027, seed=3)
    with pytest.raises(ValueError, match="before full depth"):  # the authors' arena: 25 mm
        InsertionConfig(depth_m=world.depth_m)
    safety = SafetyConfig.for_depth(world.depth_m)
    result, arm = run(world, safety=safety, timeout_s=300.0)
    assert result.reason is StopReason.SUCCESS
    assert result.y_measured_m.max() > SafetyConfig().insertion_max_m
    assert np.nanmax(result.theta_command[:, 1]) <= safety.insertion_max_m
    assert arm.calls[-1] == "stop"


@pytest.mark.parametrize(("field", "value"), [("depth_m", 0.0), ("timeout_s", math.inf)])
def test_config_validation_names_the_field(field, value):
    kwargs = {"depth_m": 0.01, field: value}
    with pytest.raises(ValueError, match=field):
        InsertionConfig(**kwargs)
