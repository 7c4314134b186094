"""Contract suites every implementation of a device interface passes (real driver with its SDK
patched, simulated twin, test fakes).

Use: subclass and provide a fixture that returns a fresh, NOT yet connected device::

    class TestSimArm(ArmContract):
        @pytest.fixture
        def arm(self):
            return SimArm(...)

The base classes are not named ``Test*``, so pytest collects them only through subclasses.
Import them with ``from contracts import ArmContract`` (tests/ is on the path).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from estac.control.arm import Arm
from estac.core.device import DeviceNotConnectedError
from estac.core.frames import matrix_to_ur_pose, ur_pose_to_matrix
from estac.tactile.sensor import TactileFrame, TactileSensor

_MOVE_SPEED_M_S = 0.01
_MOVE_TOLERANCE_M = 0.0005


def _offset(pose: np.ndarray, dx_m: float) -> np.ndarray:
    """``pose`` moved ``dx_m`` along its own x axis (stays reachable whatever the base frame)."""
    T = ur_pose_to_matrix(pose)
    T[:3, 3] += dx_m * T[:3, 0]
    return matrix_to_ur_pose(T)


class ArmContract:
    """What ``estac.control.arm.Arm`` promises. Needs a fixture ``arm``: a fresh unconnected arm."""

    @pytest.fixture
    def connected(self, arm: Arm):
        arm.connect()
        yield arm
        arm.disconnect()

    def test_starts_disconnected_and_refuses_to_read(self, arm: Arm):
        assert not arm.is_connected
        with pytest.raises(DeviceNotConnectedError):
            arm.tcp_pose()
        with pytest.raises(DeviceNotConnectedError):
            arm.servo(np.zeros(6))

    def test_stop_and_disconnect_are_safe_before_connect(self, arm: Arm):
        arm.stop()
        arm.disconnect()
        assert not arm.is_connected

    def test_connect_then_read_a_finite_pose(self, connected: Arm):
        assert connected.is_connected
        pose = connected.tcp_pose()
        assert pose.shape == (6,)
        assert np.all(np.isfinite(pose))

    def test_move_to_reaches_the_pose(self, connected: Arm):
        target = _offset(connected.tcp_pose(), 0.002)
        connected.move_to(target, _MOVE_SPEED_M_S)
        np.testing.assert_allclose(connected.tcp_pose()[:3], target[:3], atol=_MOVE_TOLERANCE_M)

    def test_servo_accepts_a_nearby_pose(self, connected: Arm):
        connected.servo(_offset(connected.tcp_pose(), 0.0002))
        connected.stop()
        assert np.all(np.isfinite(connected.tcp_pose()))

    @pytest.mark.parametrize(
        "bad", [np.full(6, np.nan), np.zeros(5), np.array([0, 0, 0, 0, np.inf, 0])]
    )
    def test_bad_pose_is_refused_without_motion(self, connected: Arm, bad: np.ndarray):
        before = connected.tcp_pose()
        with pytest.raises(ValueError):
            connected.servo(bad)
        with pytest.raises(ValueError):
            connected.move_to(bad, _MOVE_SPEED_M_S)
        np.testing.assert_allclose(connected.tcp_pose(), before, atol=1e-9)

    @pytest.mark.parametrize("speed_m_s", [0.0, -0.01, np.nan, 10.0])
    def test_bad_speed_is_refused_without_motion(self, connected: Arm, speed_m_s: float):
        before = connected.tcp_pose()
        with pytest.raises(ValueError, match="speed"):
            connected.move_to(_offset(before, 0.002), speed_m_s)
        np.testing.assert_allclose(connected.tcp_pose(), before, atol=1e-9)

    def test_stop_and_disconnect_twice(self, arm: Arm):
        arm.connect()
        arm.stop()
        arm.stop()
        arm.disconnect()
        arm.disconnect()
        assert not arm.is_connected

    def test_context_manager(self, arm: Arm):
        with arm as entered:
            assert entered is arm and arm.is_connected
        assert not arm.is_connected


class TactileSensorContract:
    """What ``TactileSensor`` (``estac.tactile.sensor``) promises. Needs a fixture ``sensor``
    (unconnected)."""

    n_reads = 3

    def test_starts_disconnected_and_refuses_to_read(self, sensor: TactileSensor):
        assert not sensor.is_connected
        with pytest.raises(DeviceNotConnectedError):
            sensor.read(0.1)

    def test_reads_new_frames_in_time_order(self, sensor: TactileSensor):
        with sensor:
            frames = [sensor.read(1.0) for _ in range(self.n_reads)]
            now_s = sensor.clock_s()
        for frame in frames:
            assert isinstance(frame, TactileFrame)
            assert frame.image.ndim == 2 and frame.image.dtype == np.uint8
        times_s = [frame.t_s for frame in frames]
        assert all(later > earlier for earlier, later in itertools.pairwise(times_s))
        assert now_s >= times_s[-1]

    def test_disconnect_twice(self, sensor: TactileSensor):
        sensor.connect()
        assert sensor.is_connected
        sensor.disconnect()
        sensor.disconnect()
        assert not sensor.is_connected
