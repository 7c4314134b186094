"""The simulated UR10: an ``Arm`` that drives the tool of a ``SimWorld``.

The base frame is the world frame. ``servo`` only sets the target (like servoL, it returns at
once; time advances when a sensor reads or ``move_to`` runs); ``tcp_pose`` is the MEASURED tool
pose: where the object's tip would be with a rigid grasp, not the object itself, which the
gel lets lag and slip. ``move_to`` is a linear move at ``speed_m_s`` that steps the world until
the tool arrives.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from estac.control.arm import Arm
from estac.core.device import DeviceNotConnectedError
from estac.core.frames import matrix_to_ur_pose, transform, ur_pose_to_matrix

ARRIVED_M = 1e-5  # move_to is done when the tool is this close to the goal ...
ARRIVED_RAD = 1e-4  # ... and this well aligned
MAX_MOVE_SPEED_M_S = 0.25
ANGULAR_SPEED_PER_LINEAR = 10.0  # rad/s of rotation per m/s of move speed (0.1 m lever)
SETTLE_TIMEOUT_S = 2.0  # simulated time allowed after the interpolation ends


def _checked_pose(pose: NDArray) -> NDArray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"a pose must be 6 finite numbers [x, y, z, rx, ry, rz], got {pose}")
    return pose


def arrived(T: NDArray, T_goal: NDArray) -> bool:
    """Whether a tool at ``T`` has reached ``T_goal`` (``ARRIVED_M``, ``ARRIVED_RAD``)."""
    position_error_m = float(np.linalg.norm(T[:3, 3] - T_goal[:3, 3]))
    cos_angle = (np.trace(T[:3, :3].T @ T_goal[:3, :3]) - 1) / 2
    angle_rad = float(np.arccos(np.clip(cos_angle, -1.0, 1.0)))
    return position_error_m < ARRIVED_M and angle_rad < ARRIVED_RAD


class ServoedTool(Protocol):
    """What the simulated arm may reach of the world (a ``SimWorld``): its tool and the clock.

    Nothing here tells where the target is: whoever holds the arm holds no ground truth.
    """

    @property
    def time_s(self) -> float: ...

    @property
    def control_period_s(self) -> float: ...

    def tcp_matrix(self) -> NDArray: ...

    def set_tool_target(self, T_world_tcp: NDArray) -> None: ...

    def stop_tool(self) -> None: ...

    def advance(self, dt_s: float) -> None: ...


class SimArm(Arm):
    """An ``Arm`` whose TCP is the tool of a simulated world."""

    def __init__(self, world: ServoedTool) -> None:
        self._tool = world
        self._connected = False

    def connect(self) -> None:
        self._connected = True

    @property
    def is_connected(self) -> bool:
        return self._connected

    def _require_connection(self, what: str) -> None:
        if not self._connected:
            raise DeviceNotConnectedError(f"SimArm.{what}() before connect()")

    def tcp_pose(self) -> NDArray:
        self._require_connection("tcp_pose")
        return matrix_to_ur_pose(self._tool.tcp_matrix())

    def servo(self, pose: NDArray) -> None:
        self._require_connection("servo")
        self._tool.set_tool_target(ur_pose_to_matrix(_checked_pose(pose)))

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        self._require_connection("move_to")
        T_goal = ur_pose_to_matrix(_checked_pose(pose))
        if not 0 < speed_m_s <= MAX_MOVE_SPEED_M_S:
            raise ValueError(f"speed_m_s must be in (0, {MAX_MOVE_SPEED_M_S}], got {speed_m_s}")
        T_start = self._tool.tcp_matrix()
        distance_m = float(np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]))
        rotations = Rotation.from_matrix(np.stack([T_start[:3, :3], T_goal[:3, :3]]))
        angle_rad = float((rotations[0].inv() * rotations[1]).magnitude())
        duration_s = max(distance_m / speed_m_s, angle_rad / (ANGULAR_SPEED_PER_LINEAR * speed_m_s))
        slerp = Slerp([0.0, 1.0], rotations)
        period_s = self._tool.control_period_s
        n_ticks = max(1, int(np.ceil(duration_s / period_s)))
        fractions = np.arange(1, n_ticks + 1) / n_ticks
        positions = T_start[:3, 3] + fractions[:, None] * (T_goal[:3, 3] - T_start[:3, 3])
        orientations = slerp(fractions).as_matrix()  # all at once: a call per tick costs more
        try:
            for position, R in zip(positions, orientations, strict=True):
                self._tool.set_tool_target(transform(R, position))
                self._tool.advance(period_s)
            self._tool.set_tool_target(T_goal)
            deadline_s = self._tool.time_s + SETTLE_TIMEOUT_S
            while not self._arrived(T_goal):
                if self._tool.time_s > deadline_s:
                    raise TimeoutError(f"SimArm.move_to: goal not reached in {SETTLE_TIMEOUT_S} s")
                self._tool.advance(period_s)
        except BaseException:
            self._tool.stop_tool()
            raise

    def _arrived(self, T_goal: NDArray) -> bool:
        return arrived(self._tool.tcp_matrix(), T_goal)

    def stop(self) -> None:
        self._tool.stop_tool()

    def disconnect(self) -> None:
        if self._connected:
            self.stop()
        self._connected = False


class TcpOffsetArm(Arm):
    """An arm whose configured TCP offset is wrong: it reports and moves the configured TCP
    while the object's tip sits at ``T_tcp_tip`` from it (the vision error budget's TCP
    offset error). Wraps the twin's arm, whose tool is the true tip."""

    def __init__(self, tip_arm: Arm, T_tcp_tip: NDArray) -> None:
        self._tip_arm = tip_arm
        self._T_tcp_tip = np.asarray(T_tcp_tip, dtype=float)
        self._T_tip_tcp = np.linalg.inv(self._T_tcp_tip)

    def connect(self) -> None:
        self._tip_arm.connect()

    @property
    def is_connected(self) -> bool:
        return self._tip_arm.is_connected

    def _tip(self, pose: NDArray) -> NDArray:
        return matrix_to_ur_pose(ur_pose_to_matrix(_checked_pose(pose)) @ self._T_tcp_tip)

    def tcp_pose(self) -> NDArray:
        return matrix_to_ur_pose(ur_pose_to_matrix(self._tip_arm.tcp_pose()) @ self._T_tip_tcp)

    def servo(self, pose: NDArray) -> None:
        self._tip_arm.servo(self._tip(pose))

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        self._tip_arm.move_to(self._tip(pose), speed_m_s)

    def stop(self) -> None:
        self._tip_arm.stop()

    def disconnect(self) -> None:
        self._tip_arm.disconnect()
