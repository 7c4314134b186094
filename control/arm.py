"""The arm interface shared by the UR10 driver and the simulated arm.

Poses are UR poses in the robot base frame: ``[x, y, z, rx, ry, rz]``, metres and a rotation
vector (axis * angle, rad) of the TCP, which is the held object's tip once ``setTcp`` has
been given the tool offset.
"""

from __future__ import annotations

import abc

from numpy.typing import NDArray

from estac.core.device import Device


class Arm(Device):
    """A position-servoed arm. Everything that moves it goes through ``estac.control.safety``."""

    @abc.abstractmethod
    def tcp_pose(self) -> NDArray:
        """The measured TCP pose (6,), base frame."""

    @abc.abstractmethod
    def servo(self, pose: NDArray) -> None:
        """Track ``pose`` (6,) with one servo step (UR servoL); returns without waiting."""

    @abc.abstractmethod
    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        """Move linearly to ``pose`` (6,) and wait until it is reached."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop all motion now (servoStop); safe to call at any time, also twice."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Stop, then release the connection; safe to call twice."""
