"""The tool a UR controller twin moves: the ``ToolMotion`` protocol it calls once per clock
period, and ``KinematicTool``, a pure-Python tool for tests (servo targets reached in one
period, linear moves at their speed). The MuJoCo world is the other ``ToolMotion``
(``estac.models.world_tool.WorldTool``).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from estac.core.frames import (
    invert,
    matrix_to_rotvec,
    matrix_to_ur_pose,
    rotvec_to_matrix,
    transform,
    ur_pose_to_matrix,
)
from estac.models.sim_arm import ANGULAR_SPEED_PER_LINEAR


class ToolMotion(Protocol):
    """What the twin moves: the tool of a simulation (MuJoCo) or ``KinematicTool``.

    Poses are UR poses ``[x, y, z, rx, ry, rz]`` of the active TCP in the base frame. The twin
    calls these from its clock thread only, under its lock; ``step`` once per period.
    """

    def tcp_pose(self) -> NDArray:
        """The measured TCP pose (6,)."""

    def servo(self, pose: NDArray) -> None:
        """Servo target for the coming period (servoL), replacing any move."""

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        """Start a linear move (moveL); ``step`` carries it out, ``is_moving`` tells the end."""

    def is_moving(self) -> bool:
        """Whether a ``move_to`` is still under way."""

    def stop(self) -> None:
        """Drop any servo target or move and hold where the tool is."""

    def set_tcp(self, offset: NDArray) -> None:
        """The flange -> TCP offset (6,), a UR pose; ``tcp_pose`` then reports that TCP."""

    def step(self, dt_s: float) -> None:
        """Advance the tool by one clock period."""


@dataclass
class LinearMove:
    """A moveL under way: position linear, rotation about a fixed axis, no acceleration
    phase, at ``speed_m_s`` (the rotation at ``ANGULAR_SPEED_PER_LINEAR`` times it)."""

    T_start: NDArray
    T_goal: NDArray
    duration_s: float
    elapsed_s: float = 0.0

    @classmethod
    def at_speed(cls, T_start: NDArray, T_goal: NDArray, speed_m_s: float) -> LinearMove:
        if not (np.isfinite(speed_m_s) and speed_m_s > 0.0):
            raise ValueError(f"speed_m_s must be finite and > 0, got {speed_m_s}")
        distance_m = float(np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]))
        angle_rad = float(np.linalg.norm(matrix_to_rotvec(T_start[:3, :3].T @ T_goal[:3, :3])))
        duration_s = max(distance_m / speed_m_s, angle_rad / (ANGULAR_SPEED_PER_LINEAR * speed_m_s))
        return cls(T_start, T_goal, duration_s)

    def advance(self, dt_s: float) -> NDArray:
        """The pose ``dt_s`` further on (the goal once the move is over: see ``done``)."""
        self.elapsed_s += dt_s
        if self.done:
            return self.T_goal
        return self.at(self.elapsed_s / self.duration_s)

    @property
    def done(self) -> bool:
        return self.elapsed_s >= self.duration_s - 1e-9  # rounding must not add a period

    def at(self, fraction: float) -> NDArray:
        R0, R1 = self.T_start[:3, :3], self.T_goal[:3, :3]
        R = R0 @ rotvec_to_matrix(fraction * matrix_to_rotvec(R0.T @ R1))
        p = self.T_start[:3, 3] + fraction * (self.T_goal[:3, 3] - self.T_start[:3, 3])
        return transform(R, p)


class KinematicTool:
    """A ``ToolMotion`` without dynamics, for tests: the tool is where it is told to be.

    A servo target is reached in one step; a move interpolates position linearly and the
    rotation about a fixed axis at ``speed_m_s`` (no acceleration phase). Thread-safe, so a
    test may read ``tcp_pose`` while the twin's clock moves the tool.
    """

    def __init__(self, pose: NDArray, tcp_offset: NDArray | None = None) -> None:
        self._lock = threading.Lock()
        self._T_base_tcp = ur_pose_to_matrix(finite_pose("pose", pose))
        offset = np.zeros(6) if tcp_offset is None else tcp_offset
        self._T_flange_tcp = ur_pose_to_matrix(finite_pose("tcp_offset", offset))
        self._T_target: NDArray | None = None
        self._move: LinearMove | None = None

    def tcp_pose(self) -> NDArray:
        with self._lock:
            return matrix_to_ur_pose(self._T_base_tcp)

    def tcp_offset(self) -> NDArray:
        with self._lock:
            return matrix_to_ur_pose(self._T_flange_tcp)

    def servo(self, pose: NDArray) -> None:
        T = ur_pose_to_matrix(finite_pose("pose", pose))
        with self._lock:
            self._move = None
            self._T_target = T

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        T_goal = ur_pose_to_matrix(finite_pose("pose", pose))
        with self._lock:
            move = LinearMove.at_speed(self._T_base_tcp, T_goal, speed_m_s)
            self._T_target = None
            self._move = move

    def is_moving(self) -> bool:
        with self._lock:
            return self._move is not None

    def stop(self) -> None:
        with self._lock:
            self._T_target = None
            self._move = None

    def set_tcp(self, offset: NDArray) -> None:
        T_flange_tcp = ur_pose_to_matrix(finite_pose("offset", offset))
        with self._lock:
            T_base_flange = self._T_base_tcp @ invert(self._T_flange_tcp)
            self._T_flange_tcp = T_flange_tcp
            self._T_base_tcp = T_base_flange @ T_flange_tcp
            self._T_target = None
            self._move = None

    def step(self, dt_s: float) -> None:
        with self._lock:
            if self._T_target is not None:
                self._T_base_tcp = self._T_target
            elif self._move is not None:
                self._T_base_tcp = self._move.advance(dt_s)
                if self._move.done:
                    self._move = None


def finite_pose(name: str, pose: Any) -> NDArray:
    array = np.asarray(pose, dtype=float)
    if array.shape != (6,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 6 finite numbers [x, y, z, rx, ry, rz], got {pose!r}")
    return array
