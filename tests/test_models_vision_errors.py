"""The vision error budget: seeded draws of the stated size, the sensors that carry them, and
the start-pose error they make (the twin's physical path against the analytic one)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estac.core.frames import ur_pose_to_matrix
from estac.models.catalogue import get_object
from estac.models.hand_eye_calibration import small_transform
from estac.models.sim_arm import TcpOffsetArm
from estac.models.sim_camera import D435_K_848x480, SimCameraConfig, noisy_depth
from estac.models.vision_errors import VisionErrorBudget, session_errors
from estac.perception.metrics import pose_error
from estac.perception.start_pose import start_pose
from estac.pipeline.devices import build_sim_devices, twin_sensors


def test_the_ideal_budget_is_all_zero_and_checked() -> None:
    assert VisionErrorBudget.ideal().is_ideal and not VisionErrorBudget().is_ideal
    with pytest.raises(ValueError, match="corner_sigma_px"):
        VisionErrorBudget(corner_sigma_px=-1.0)
    with pytest.raises(ValueError, match="flying_pixel_prob"):
        VisionErrorBudget(flying_pixel_prob=2.0)


def test_draws_are_seeded_and_of_the_stated_spread() -> None:
    budget = VisionErrorBudget()
    first, again = (session_errors(budget, 7, D435_K_848x480) for _ in range(2))
    assert session_errors(VisionErrorBudget.ideal(), 7, D435_K_848x480) is None
    np.testing.assert_array_equal(first.T_cam_believed, again.T_cam_believed)
    rng = np.random.default_rng(0)
    draws = [small_transform(rng, 1e-3, np.radians(0.2)) for _ in range(3000)]
    translations_mm = np.array([T[:3, 3] for T in draws]) * 1e3
    angles_deg = np.degrees([Rotation.from_matrix(T[:3, :3]).as_rotvec() for T in draws])
    assert np.std(translations_mm, axis=0) == pytest.approx([1.0] * 3, rel=0.08)
    assert np.std(angles_deg, axis=0) == pytest.approx([0.2] * 3, rel=0.08)


def test_a_wrong_tcp_offset_moves_the_tip_off_the_commanded_pose() -> None:
    class TipArm:  # the twin's arm: its tool is the true tip
        pose = np.zeros(6)

        def tcp_pose(self):
            return self.pose

        def servo(self, pose):
            self.pose = np.asarray(pose)

    T_tcp_tip = small_transform(np.random.default_rng(1), 5e-4, 0.0)
    tip = TipArm()
    arm = TcpOffsetArm(tip, T_tcp_tip)
    command = np.array([0.4, -0.1, 0.3, 0.0, 3.1, 0.1])
    arm.servo(command)
    np.testing.assert_allclose(ur_pose_to_matrix(tip.pose), ur_pose_to_matrix(command) @ T_tcp_tip,
                               atol=1e-12)
    np.testing.assert_allclose(arm.tcp_pose(), command, atol=1e-12)  # it reports the command


def test_depth_bias_and_flying_pixels() -> None:
    depth_m = np.full((20, 20), 0.5, dtype=np.float32)
    depth_m[:, 10:] = 0.3  # an edge between x = 9 and 10
    plain = dict(depth_noise_coeff_per_m=0.0, edge_hole_prob=0.0, depth_quantum_m=0.0)
    scaled = noisy_depth(depth_m, SimCameraConfig(**plain, depth_scale=1.01),
                         np.random.default_rng(0))
    np.testing.assert_allclose(scaled, depth_m * 1.01, rtol=1e-6)
    flying = noisy_depth(depth_m, SimCameraConfig(**plain, flying_pixel_prob=1.0),
                         np.random.default_rng(0))
    edge = flying[:, 10]  # the near side of the edge: depths between 0.3 and 0.5
    assert np.all((edge >= 0.3) & (edge <= 0.5)) and np.ptp(edge) > 0.05
    np.testing.assert_array_equal(flying[:, :9], depth_m[:, :9])  # away from the edge: kept


def test_the_twins_frames_report_the_nominal_lens_and_render_the_true_one() -> None:
    devices = build_sim_devices(get_object("L4"), 3, VisionErrorBudget())
    with devices:
        frame = devices.camera.read()
    assert not np.allclose(frame.K, devices.camera.K)
    np.testing.assert_array_equal(frame.K, devices.camera.K_reported)


def test_the_twins_start_error_is_the_budgets() -> None:
    """A perfect estimate, sent through the believed hand-eye by the start-pose code, lands
    where ``VisionErrors.believed_start`` says: the twin's physical path (reported TCP, the
    calibrated T_tcp_cam, the tip's offset) agrees with the analytic one."""
    obj = get_object("L4")
    devices = build_sim_devices(obj, 5, VisionErrorBudget())
    errors = devices.errors
    assert errors is not None
    with devices:
        tcp_at_capture = devices.arm.tcp_pose()
        T_cam_target = devices.ground_truth_T_cam_target(tcp_at_capture)
        start = start_pose(T_cam_target, obj.T_target_opening, devices.T_tcp_cam, tcp_at_capture)
        te_m, re_deg = devices.ground_truth_start_error(start.T_base_opening, obj)
    T_opening = np.asarray(obj.T_target_opening)
    T_sent = errors.believed_start(T_cam_target @ T_opening) @ np.linalg.inv(T_opening)
    analytic = pose_error(T_sent, T_cam_target, T_opening, obj.symmetry)
    assert te_m == pytest.approx(analytic.te_m, abs=1e-9) and te_m > 2e-4
    assert re_deg == pytest.approx(analytic.re_deg, abs=1e-6)
    ideal = build_sim_devices(obj, 5)
    with ideal:
        tcp = ideal.arm.tcp_pose()
        truth = ideal.ground_truth_T_cam_target(tcp)
        exact = start_pose(truth, obj.T_target_opening, ideal.T_tcp_cam, tcp)
        assert ideal.ground_truth_start_error(exact.T_base_opening, obj)[0] < 1e-9


def test_the_budget_is_for_vision_starts_only() -> None:
    assert twin_sensors("vision", sensor_errors=True) == VisionErrorBudget()
    assert twin_sensors("vision", sensor_errors=False) is None
    assert twin_sensors("perturb", sensor_errors=True) is None

