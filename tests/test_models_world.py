"""The MuJoCo insertion world on a parametric square peg in a square hole (0.2 mm gaps)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from estac.core.device import DeviceNotConnectedError
from estac.core.frames import matrix_to_ur_pose
from estac.models.automate import grasp_frame
from estac.models.catalogue import InsertionObject, Symmetry
from estac.models.scene import ContactConfig, GraspCompliance
from estac.models.sim_arm import SimArm
from estac.models.sim_gelsight import SimGelSight, SimGelSightConfig, gel_homography
from estac.models.world import ServoConfig, SimWorld, servo_step
from estac.tactile.sensor import SensorTimeout
from estac.tactile.strain import StrainEstimator
from estac.tactile.tracker import apply_homography

HOLE_M, PEG_M, DEPTH_M, BLOCK_M, PEG_LENGTH_M = 0.0104, 0.010, 0.015, 0.04, 0.04


def _box(extents: list[float], centre: list[float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents, trimesh.transformations.translation_matrix(centre))


def peg_in_hole() -> tuple[InsertionObject, SimpleNamespace]:
    """A 10 mm square peg, a 10.4 mm square hole 15 mm deep in a 40 mm block, convex pieces."""
    wall = (BLOCK_M - HOLE_M) / 2
    top_z = 0.03
    floor_z = top_z - DEPTH_M
    target_pieces = [_box([BLOCK_M, BLOCK_M, floor_z], [0, 0, floor_z / 2])]
    offset, mid_z = HOLE_M / 2 + wall / 2, floor_z + DEPTH_M / 2
    for side in (-1, 1):
        target_pieces.append(_box([wall, BLOCK_M, DEPTH_M], [side * offset, 0, mid_z]))
        target_pieces.append(_box([HOLE_M, wall, DEPTH_M], [0, side * offset, mid_z]))
    held = _box([PEG_M, PEG_M, PEG_LENGTH_M], [0, 0, floor_z + PEG_LENGTH_M / 2])
    T_target_opening = np.eye(4)
    T_target_opening[2, 3] = top_z
    # pads across x, centred 8 mm below the peg's top
    grasp = grasp_frame(np.array([0.0, 0.0, floor_z + PEG_LENGTH_M - 0.008]), 0, PEG_M)
    obj = InsertionObject(
        "peg", "square peg (test)", held, trimesh.util.concatenate(target_pieces),
        T_target_opening, DEPTH_M, "parametric (test)", kind="parametric", grasp=grasp,
    )
    return obj, SimpleNamespace(held=[held], target=target_pieces)


@pytest.fixture
def world() -> SimWorld:
    obj, pieces = peg_in_hole()
    return SimWorld(obj, pieces)


def _above_opening(world: SimWorld, lateral_m: float = 0.0, height_m: float = 0.002) -> np.ndarray:
    T = world.T_world_opening.copy()
    T[:3, 3] += lateral_m * T[:3, 0] + height_m * T[:3, 2]
    return T


def _push(world: SimWorld, arm: SimArm, lateral_m: float) -> None:
    """From 2 mm above the mouth, straight down the axis to full depth, no wiggle."""
    arm.move_to(matrix_to_ur_pose(_above_opening(world, lateral_m)), 0.05)
    arm.move_to(matrix_to_ur_pose(_above_opening(world, lateral_m, -world.obj.depth_m)), 0.01)
    world.advance(0.3)


def check_steps_and_renders(world: SimWorld) -> None:
    """Stepping keeps the state finite; a small render of the opening is not blank."""
    world.advance(0.1)
    assert np.isfinite(world.data.qpos).all() and np.isfinite(world.data.qvel).all()
    with mujoco.Renderer(world.model, 48, 64) as renderer:
        camera = mujoco.MjvCamera()
        camera.lookat[:] = world.T_world_opening[:3, 3]
        camera.distance, camera.elevation = 0.3, -35.0
        renderer.update_scene(world.data, camera)
        image = renderer.render()
    assert image.shape == (48, 64, 3) and image.std() > 5


def test_scene_builds_steps_and_renders(world: SimWorld) -> None:
    check_steps_and_renders(world)


def test_held_object_hangs_on_the_gel_in_free_air(world: SimWorld) -> None:
    world.advance(0.5)
    truth = world.ground_truth()
    # about m g / k: a few hundredths of a millimetre of slip in the gel, no contact; the
    # softer finger in series adds about a tenth of a millimetre of sag the gel does not see
    assert truth.contact_force_n == 0.0
    assert 0 < np.linalg.norm(truth.T_pad_head[:3, 3]) < 5e-5
    assert truth.insertion_depth_m == pytest.approx(-0.02, abs=2.5e-4)


def test_aligned_push_inserts_to_depth(world: SimWorld) -> None:
    arm = SimArm(world)
    arm.connect()
    _push(world, arm, 0.0)
    truth = world.ground_truth()
    assert truth.insertion_depth_m == pytest.approx(DEPTH_M, abs=5e-4)
    assert truth.lateral_error_m < 2e-4
    # at rest on the hole's floor under gravity: the contact barely penetrates
    assert truth.max_penetration_m < 5e-5


def test_push_two_mm_off_is_blocked_at_the_rim(world: SimWorld) -> None:
    arm = SimArm(world)
    arm.connect()
    _push(world, arm, 0.002)
    truth = world.ground_truth()
    assert truth.insertion_depth_m < 1e-3
    assert truth.contact_force_n > 10.0  # the gel is loaded by the blocked push
    # the TCP (the tool) went down to full depth; the object slipped up the gel instead
    assert arm.tcp_pose()[2] == pytest.approx(world.T_world_opening[2, 3] - DEPTH_M, abs=1e-5)
    assert truth.T_world_tip[2, 3] - arm.tcp_pose()[2] > 0.01


def test_servo_returns_at_once_and_the_tool_lags(world: SimWorld) -> None:
    arm = SimArm(world)
    arm.connect()
    start = arm.tcp_pose()
    goal = start.copy()
    goal[0] += 0.005
    t0 = world.time_s
    arm.servo(goal)
    assert world.time_s == t0 and np.array_equal(arm.tcp_pose(), start)
    world.advance(0.02)
    moved = arm.tcp_pose()[0] - start[0]
    assert 0 < moved < 0.005  # lag: on its way, not there
    world.advance(0.5)
    np.testing.assert_allclose(arm.tcp_pose(), goal, atol=1e-6)


def test_servo_step_respects_speed_and_acceleration_limits() -> None:
    config = ServoConfig(max_speed_m_s=0.1, max_acceleration_m_s2=1.0)
    pos, quat, vel = np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(6)
    target = np.array([0.05, 0.0, 0.0])
    dt = config.control_period_s
    speeds = []
    for _ in range(400):
        new_pos, quat, new_vel = servo_step(pos, quat, vel, target, quat, dt, config)
        assert np.linalg.norm(new_vel[:3] - vel[:3]) <= 1.0 * dt + 1e-12
        speeds.append(np.linalg.norm(new_vel[:3]))
        pos, vel = new_pos, new_vel
    assert max(speeds) <= 0.1 + 1e-12
    assert max(speeds) > 0.09  # it does reach the speed limit on a 50 mm move
    np.testing.assert_allclose(pos, target, atol=1e-5)
    assert pos[0] <= target[0] + 1e-4  # no overshoot to speak of


def test_arm_rejects_bad_input_without_moving(world: SimWorld) -> None:
    arm = SimArm(world)
    with pytest.raises(DeviceNotConnectedError):
        arm.tcp_pose()
    arm.connect()
    start = arm.tcp_pose()
    for bad in (np.zeros(5), np.array([0, 0, np.nan, 0, 0, 0])):
        with pytest.raises(ValueError, match="6 finite numbers"):
            arm.servo(bad)
    with pytest.raises(ValueError, match="speed_m_s"):
        arm.move_to(start, 0.0)
    world.advance(0.1)
    np.testing.assert_array_equal(arm.tcp_pose(), start)


def test_gel_frames_keep_time_and_never_repeat(world: SimWorld) -> None:
    config = SimGelSightConfig(frame_rate_hz=15.0, latency_s=0.03, jpeg_quality=None)
    gel = SimGelSight(world, config)
    with pytest.raises(DeviceNotConnectedError):
        gel.read()
    gel.connect()
    stamps = [gel.read().t_s for _ in range(6)]
    intervals = np.diff(stamps)
    assert np.all(np.abs(intervals - 1 / 15) <= config.frame_jitter_s + 1e-9)
    assert gel.clock_s() - stamps[-1] >= config.latency_s - world.model.opt.timestep
    world.advance(1.0)  # frames queued up meanwhile: only the newest is returned
    newest = gel.read()
    assert gel.clock_s() - newest.t_s < config.latency_s + 1 / 15
    with pytest.raises(SensorTimeout):
        gel.read(timeout_s=0.01)
    assert newest.image.shape == (240, 320) and newest.image.dtype == np.uint8


def test_gel_strain_grows_when_pressed_and_stays_zero_in_free_air(world: SimWorld) -> None:
    arm, gel = SimArm(world), SimGelSight(world)
    arm.connect()
    gel.connect()
    lateral_m = 0.003  # the peg lands on the rim
    arm.move_to(matrix_to_ur_pose(_above_opening(world, lateral_m, 0.001)), 0.05)
    estimator = StrainEstimator(gel.read().image)

    def strain_px() -> float:
        return estimator.update(gel.read().image).raw_strain_px

    free_air = [strain_px() for _ in range(5)]
    pressed = []
    for step in range(1, 7):  # down 1 mm to touch, then 0.2 mm per frame into the rim
        height_m = 0.0002 - 0.0002 * step
        arm.servo(matrix_to_ur_pose(_above_opening(world, lateral_m, height_m)))
        pressed.append(strain_px())
    assert max(free_air) < 1.0
    assert pressed[-1] > 5.0 and pressed[-1] > pressed[1]
    assert world.ground_truth().contact_force_n > 0.5


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="tangential_stiffness_n_m"):
        GraspCompliance(tangential_stiffness_n_m=0.0)
    with pytest.raises(ValueError, match="solref_timeconst_s"):
        ContactConfig(solref_timeconst_s=0.001)
    with pytest.raises(ValueError, match="frame_rate_hz"):
        SimGelSightConfig(frame_rate_hz=-1.0)
    with pytest.raises(ValueError, match="control_period_s"):
        ServoConfig(control_period_s=0.0)


def _pad_offset(translation_m: tuple[float, ...], rotvec: tuple[float, ...]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation_m
    return T


def test_gel_homography_at_rest_is_identity() -> None:
    H = gel_homography(np.eye(4), 0.01)
    np.testing.assert_allclose(H, np.eye(3), atol=1e-12)


def test_gel_homography_maps_slip_to_pixels_at_the_sensor_scale() -> None:
    H = gel_homography(_pad_offset((0.001, -0.0005, 0.0), (0, 0, 0)), 0.01)
    shift = apply_homography(H, np.array([[10.0, 20.0], [300.0, 200.0]])) - [[10, 20], [300, 200]]
    np.testing.assert_allclose(shift, [[1 / 0.0634, -0.5 / 0.0634]] * 2, rtol=1e-9)


def test_gel_homography_turns_twist_into_an_in_plane_rotation() -> None:
    angle = 0.05
    H = gel_homography(_pad_offset((0, 0, 0), (0, 0, angle)), 0.01)
    centre = np.array([[159.5, 119.5]])
    np.testing.assert_allclose(apply_homography(H, centre), centre, atol=1e-9)
    np.testing.assert_allclose(H[:2, :2], Rotation.from_rotvec([0, 0, angle]).as_matrix()[:2, :2])
    np.testing.assert_allclose(H[2, :2], 0.0, atol=1e-15)


def test_gel_homography_turns_tilt_into_perspective() -> None:
    H = gel_homography(_pad_offset((0, 0, 0), (0.02, 0, 0)), 0.01)
    assert abs(H[2, 1]) > 1e-5  # tilt about pad x foreshortens along v
    assert abs(H[2, 0]) < 1e-12


def test_tilted_and_turned_target_still_takes_the_peg() -> None:
    obj, pieces = peg_in_hole()
    T_world_target = np.eye(4)
    T_world_target[:3, :3] = Rotation.from_euler("zx", [40, 25], degrees=True).as_matrix()
    T_world_target[:3, 3] = [0.3, -0.2, 0.1]
    world = SimWorld(obj, pieces, T_world_target=T_world_target)
    arm = SimArm(world)
    arm.connect()
    _push(world, arm, 0.0)
    truth = world.ground_truth()
    assert truth.insertion_depth_m == pytest.approx(DEPTH_M, abs=5e-4)
    assert truth.lateral_error_m < 3e-4  # gravity now pulls sideways on the gel


def test_ground_truth_measures_from_the_nearest_twin_opening() -> None:
    """A target declared with a twin opening 12 mm along x: ground truth measures the tip
    from whichever of the two it is nearer (judging accepts either), never from between."""
    obj, pieces = peg_in_hole()
    twin = np.eye(4)
    twin[0, 3] = 0.012
    world = SimWorld(replace(obj, symmetry=Symmetry(1, (twin,))), pieces)
    arm = SimArm(world)
    arm.connect()
    for lateral_m, expected_m in ((0.0, 0.0), (0.012, 0.0), (0.005, 0.005), (0.008, 0.004)):
        arm.move_to(matrix_to_ur_pose(_above_opening(world, lateral_m, 0.01)), 0.05)
        truth = world.ground_truth()
        assert truth.lateral_error_m == pytest.approx(expected_m, abs=2e-4), lateral_m
        assert truth.insertion_depth_m == pytest.approx(-0.01, abs=5e-4)


def pockets(
    width_m: float, beside_m: float | None = None
) -> tuple[InsertionObject, SimpleNamespace]:
    """The square peg in a square pocket ``width_m`` wide (its opening), and, with
    ``beside_m``, a second pocket as wide that far along x behind a wall (no twin)."""
    obj, peg = peg_in_hole()
    floor_z = 0.03 - DEPTH_M
    centres = [0.0] if beside_m is None else [0.0, beside_m]
    lo, hi = -BLOCK_M / 2, BLOCK_M / 2 + (beside_m or 0.0)
    edges = [lo] + [e for c in centres for e in (c - width_m / 2, c + width_m / 2)] + [hi]
    mid_z = floor_z + DEPTH_M / 2
    target = [_box([hi - lo, BLOCK_M, floor_z], [(lo + hi) / 2, 0, floor_z / 2])]
    for a, b in zip(edges[::2], edges[1::2], strict=True):  # walls across x
        target.append(_box([b - a, BLOCK_M, DEPTH_M], [(a + b) / 2, 0, mid_z]))
    side = (BLOCK_M - width_m) / 2
    for c in centres:  # the pockets' walls across y
        for sign in (-1, 1):
            target.append(_box([width_m, side, DEPTH_M], [c, sign * (width_m + side) / 2, mid_z]))
    obj = replace(obj, target_mesh=trimesh.util.concatenate(target))
    return obj, SimpleNamespace(held=peg.held, target=target)


def _offset_admitted(world: SimWorld) -> bool:
    return world.offset_admitted(DEPTH_M, step_m=5e-5, tolerance_m=1e-4)


def test_an_offset_is_admitted_where_the_fit_has_that_play() -> None:
    """A peg at the bottom of a pocket 4 mm wider than itself, 1.8 mm off the axis, could
    slide back to it: that offset is play of the fit."""
    world = SimWorld(*pockets(PEG_M + 0.004))
    arm = SimArm(world)
    arm.connect()
    _push(world, arm, 0.0018)
    truth = world.ground_truth()
    assert truth.insertion_depth_m == pytest.approx(DEPTH_M, abs=5e-4)
    assert truth.lateral_error_m == pytest.approx(0.0018, abs=3e-4)
    assert _offset_admitted(world)


def test_a_pocket_beside_the_hole_is_not_its_play() -> None:
    """The peg at full depth in a second pocket 11.4 mm along x, behind a 1 mm wall: it got
    there from above, never by the fit's play, and the slide back to the axis crosses the
    wall."""
    world = SimWorld(*pockets(HOLE_M, beside_m=HOLE_M + 0.001))
    arm = SimArm(world)
    arm.connect()
    _push(world, arm, HOLE_M + 0.001)
    truth = world.ground_truth()
    assert truth.insertion_depth_m == pytest.approx(DEPTH_M, abs=5e-4)
    assert truth.lateral_error_m == pytest.approx(HOLE_M + 0.001, abs=3e-4)
    assert not _offset_admitted(world)
    _push(world, arm, 0.0)
    assert world.ground_truth().lateral_error_m < 3e-4 and _offset_admitted(world)
