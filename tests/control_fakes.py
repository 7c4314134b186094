"""A small fake world for the control loops: a chamfered hole with a lateral offset.

Task frame coordinates (``estac.core.frames``): +y is the insertion. The surface the tip can
reach along y depends on the lateral misalignment e = x - x_hole: full depth inside the
clearance, a linear chamfer beyond it, the flat face (y = 0) further out. The tip follows the
commanded x and angles exactly and the commanded y down to the surface; pressing beyond the
surface compresses the gel, which is the strain (so strain grows with lateral misalignment
while pressing). Rotations are free here (the analytic ESC tests cover them).

The tactile fake encodes the world's strain into a small uint8 image, and ``DecodingStrain``
(a test double of ``estac.tactile.strain.StrainEstimator``) reads it back with the paper's 3 px
deadband, so the loop under test gets its strain through the same image -> estimator path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from estac.control.arm import Arm
from estac.core.device import DeviceNotConnectedError
from estac.core.frames import TaskFrame
from estac.core.strain_limits import PAPER_STRAIN_LIMITS
from estac.tactile.sensor import SensorTimeout, TactileFrame, TactileSensor

START_POSE = np.array([0.5, 0.1, 0.25, 0.0, math.pi, 0.0])  # tip pointing down
INSERTION_AXIS_BASE = np.array([0.0, 0.0, -1.0])  # insert downwards


def task_frame() -> TaskFrame:
    return TaskFrame.from_start_pose(START_POSE, INSERTION_AXIS_BASE)


@dataclass
class HoleWorld:
    """The world's state; arms and sensors below read and change it."""

    x_hole_m: float = 0.001
    clearance_m: float = 0.0003
    chamfer_m: float = 0.0015  # lateral width of a 45-degree chamfer around the clearance
    depth_m: float = 0.005
    gel_px_per_m: float = 6000.0  # strain per metre of commanded press beyond the surface
    frame_interval_s: tuple[float, float] = (1 / 16, 1 / 9)  # tactile frames, uniform in range
    seed: int = 0
    t_s: float = 100.0
    theta_command: NDArray = field(default_factory=lambda: np.zeros(6))
    theta_tip: NDArray = field(default_factory=lambda: np.zeros(6))
    frame: TaskFrame = field(default_factory=task_frame)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def surface_y_m(self, x_m: float) -> float:
        error_m = abs(x_m - self.x_hole_m)
        if error_m <= self.clearance_m:
            return self.depth_m
        return max(0.0, min(self.depth_m, self.clearance_m + self.chamfer_m - error_m))

    def strain_px(self) -> float:
        press_m = self.theta_command[1] - self.surface_y_m(self.theta_command[0])
        return self.gel_px_per_m * max(0.0, press_m)

    def advance(self) -> float:
        """One tactile frame later: the tip settles on the commanded pose or the surface."""
        self.t_s += self._rng.uniform(*self.frame_interval_s)
        self.theta_tip = self.theta_command.copy()
        self.theta_tip[1] = min(self.theta_command[1], self.surface_y_m(self.theta_command[0]))
        return self.t_s


class _Connection:
    """The connected flag both fakes keep."""

    _connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._connected = True


class FakeArm(_Connection, Arm):
    """Tracks ``servo`` targets by the next tactile frame; logs every call."""

    max_speed_m_s = 0.05

    def __init__(self, world: HoleWorld) -> None:
        self.world = world
        self.calls: list[str] = []
        self.pose_offset = np.zeros(6)  # added to the measured pose (a bump, a bad reading)

    def disconnect(self) -> None:
        self.stop()
        self._connected = False

    def _require(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError("FakeArm is not connected")

    def _theta(self, pose: NDArray) -> NDArray:
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose must be 6 finite numbers, got {pose!r}")
        return self.world.frame.theta(pose)

    def tcp_pose(self) -> NDArray:
        self._require()
        return self.world.frame.tcp_pose(self.world.theta_tip) + self.pose_offset

    def servo(self, pose: NDArray) -> None:
        self._require()
        self.world.theta_command = self._theta(pose)
        self.calls.append("servo")

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        self._require()
        theta = self._theta(pose)
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= self.max_speed_m_s):
            raise ValueError(f"speed_m_s must be in (0, {self.max_speed_m_s}], got {speed_m_s}")
        self.world.theta_command = theta
        self.world.theta_tip = theta.copy()
        self.calls.append("move_to")

    def stop(self) -> None:
        if self._connected:
            self.calls.append("stop")


class BesideTheHoleArm(FakeArm):
    """From reading ``after`` + 1 on, the measured tip is at the hole's full depth but
    ``aside_m`` beside the start along x: deep enough, in the wrong place."""

    def __init__(self, world: HoleWorld, aside_m: float, after: int) -> None:
        super().__init__(world)
        self.aside_m = aside_m
        self.after = after
        self.readings = 0

    def tcp_pose(self) -> NDArray:
        pose = super().tcp_pose()
        self.readings += 1
        if self.readings <= self.after:
            return pose
        return self.world.frame.tcp_pose(np.array([self.aside_m, self.world.depth_m, 0, 0, 0, 0]))


_LOST = 255  # marker byte: the tracker loses the patch on this frame


class FakeTactile(_Connection, TactileSensor):
    """Reads advance the world one frame; the image carries the strain (centi-px, 2 bytes)."""

    def __init__(
        self,
        world: HoleWorld,
        *,
        frames_before_silence: int | None = None,  # then every read times out
        lose_tracking_at: int | None = None,  # the tracker fails on this frame
        frame_age_s: float = 0.002,  # how old a frame is when it is returned
    ) -> None:
        self.world = world
        self.frames_before_silence = frames_before_silence
        self.lose_tracking_at = lose_tracking_at
        self.frame_age_s = frame_age_s
        self.n_frames = 0
        self.strain_px_sent: list[float] = []  # the true strain behind each frame

    def disconnect(self) -> None:
        self._connected = False

    def clock_s(self) -> float:
        return self.world.t_s + self.frame_age_s

    def read(self, timeout_s: float = 1.0) -> TactileFrame:
        if not self._connected:
            raise DeviceNotConnectedError("FakeTactile is not connected")
        if self.frames_before_silence is not None and self.n_frames >= self.frames_before_silence:
            raise SensorTimeout(f"no tactile frame within {timeout_s} s")
        t_s = self.world.advance()
        self.strain_px_sent.append(self.world.strain_px())
        image = self.image(self.strain_px_sent[-1])
        self.n_frames += 1
        return TactileFrame(t_s, image)

    def image(self, strain_px: float) -> NDArray:
        """The strain written into pixels for ``DecodingStrain``."""
        centi_px = min(round(strain_px * 100), 65535)
        image = np.zeros((4, 4), dtype=np.uint8)
        image[0, 0], image[0, 1] = divmod(centi_px, 256)
        image[1, 0] = _LOST if self.n_frames == self.lose_tracking_at else 0
        return image


class RenderedTactile(FakeTactile):
    """Renders a synthetic gel image shifted by strain / 2 px (a pure shift s reads 2|s|), for
    the real ``estac.tactile.strain.StrainEstimator``. Small frames keep the tests fast."""

    shape = (120, 160)

    def __init__(self, world: HoleWorld, **kwargs) -> None:
        super().__init__(world, **kwargs)
        from estac.tactile.synthetic import make_gel_texture

        self._texture = make_gel_texture(world.seed, self.shape)
        self._rng = np.random.default_rng(world.seed)

    def image(self, strain_px: float) -> NDArray:
        from estac.tactile.synthetic import render_gel_frame

        H = np.array([[1.0, 0.0, strain_px / 2.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        return render_gel_frame(self._texture, H, noise_sigma=1.0, jpeg_quality=None, rng=self._rng)


@dataclass
class Reading:
    strain_px: float


class DecodingStrain:
    """Test double of ``estac.tactile.strain.StrainEstimator``: decodes ``FakeTactile``'s code."""

    deadband_px = PAPER_STRAIN_LIMITS.deadband_px

    def __init__(self, template: NDArray) -> None:
        self.template = template

    def update(self, image: NDArray) -> Reading:
        from estac.tactile.tracker import TrackingLost

        if image[1, 0] == _LOST:
            raise TrackingLost("patch lost")
        strain_px = (int(image[0, 0]) * 256 + int(image[0, 1])) / 100.0
        return Reading(strain_px if strain_px >= self.deadband_px else 0.0)
