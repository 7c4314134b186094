"""The task frame of an insertion and every pose conversion the controller needs.

Conventions (the only place they are defined):

- UR pose: ``[x, y, z, rx, ry, rz]`` of the TCP in the robot base frame, metres and a
  rotation vector (axis * angle, rad). The TCP is the held object's tip (``setTcp``).
- ``T_a_b``: a (4, 4) homogeneous transform giving frame b in frame a.
- theta = ``[x, y, z, alpha, beta, gamma]``: the tip pose in the TASK frame, metres and
  x-y-z intrinsic Euler angles (scipy ``"XYZ"``), rad. The task frame is anchored at the start
  tip pose, its +y is the insertion direction (as in the paper, whose Y axis was the
  insertion axis). Rotations act about the tip:

      T_base_tcp(theta) = T_base_task @ T(theta) @ T_task_tcp0,
      T_task_tcp0 = inv(T_base_task) @ T_base_tcp0,

  with ``T(theta) = [R_xyz(alpha, beta, gamma), (x, y, z)]``. theta = 0 is the start TCP pose,
  and as long as the task frame's origin is the start tip position, changing the angles turns
  the object about its tip without moving the tip.
- Opening frame (``models.catalogue``): +z points out of the hole, so the insertion direction
  is -z_opening. ``task_pose_from_opening`` maps it to a task frame with
  x_task = x_opening, y_task = -z_opening, z_task = y_opening.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

EULER_SEQUENCE = "XYZ"  # intrinsic x-y-z

# Rotation of the task frame in the opening frame: columns are x_task, y_task, z_task.
R_OPENING_TASK = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _check_shape(name: str, value: NDArray, shape: tuple[int, ...]) -> NDArray:
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    return array


def transform(R: NDArray, p: NDArray) -> NDArray:
    """The (4, 4) transform with rotation ``R`` (3, 3) and translation ``p`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def invert(T: NDArray) -> NDArray:
    """Inverse of a rigid (4, 4) transform."""
    R = T[:3, :3]
    return transform(R.T, -R.T @ T[:3, 3])


def ur_pose_to_matrix(pose: NDArray) -> NDArray:
    """UR pose ``[x, y, z, rx, ry, rz]`` -> (4, 4) transform."""
    pose = _check_shape("pose", pose, (6,))
    return transform(Rotation.from_rotvec(pose[3:]).as_matrix(), pose[:3])


def matrix_to_ur_pose(T: NDArray) -> NDArray:
    """(4, 4) transform -> UR pose ``[x, y, z, rx, ry, rz]`` (rotation vector angle <= pi)."""
    T = _check_shape("T", T, (4, 4))
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_rotvec()])


def euler_to_rotvec(angles_rad: NDArray) -> NDArray:
    """x-y-z intrinsic Euler angles (3,) -> rotation vector (3,)."""
    angles_rad = _check_shape("angles_rad", angles_rad, (3,))
    return Rotation.from_euler(EULER_SEQUENCE, angles_rad).as_rotvec()


def rotvec_to_euler(rotvec: NDArray) -> NDArray:
    """Rotation vector (3,) -> x-y-z intrinsic Euler angles (3,)."""
    rotvec = _check_shape("rotvec", rotvec, (3,))
    return Rotation.from_rotvec(rotvec).as_euler(EULER_SEQUENCE)


def theta_to_matrix(theta: NDArray) -> NDArray:
    """theta (6,) -> T(theta), the tip displacement in the task frame."""
    theta = _check_shape("theta", theta, (6,))
    return transform(Rotation.from_euler(EULER_SEQUENCE, theta[3:]).as_matrix(), theta[:3])


def matrix_to_theta(T: NDArray) -> NDArray:
    """T(theta) (4, 4) -> theta (6,)."""
    T = _check_shape("T", T, (4, 4))
    angles = Rotation.from_matrix(T[:3, :3]).as_euler(EULER_SEQUENCE)
    return np.concatenate([T[:3, 3], angles])


def task_pose_from_opening(
    T_base_opening: NDArray, p_base_origin: NDArray | None = None
) -> NDArray:
    """``T_base_task`` of an insertion into the opening ``T_base_opening`` (4, 4).

    Its +y is the insertion direction (-z of the opening). The origin is ``p_base_origin``
    (3,), which should be the start tip position, or the opening's centre when None (the
    paper starts with the tip at the estimated opening pose).
    """
    T_base_opening = _check_shape("T_base_opening", T_base_opening, (4, 4))
    origin = T_base_opening[:3, 3] if p_base_origin is None else p_base_origin
    origin = _check_shape("p_base_origin", origin, (3,))
    return transform(T_base_opening[:3, :3] @ R_OPENING_TASK, origin)


@dataclass(frozen=True)
class TaskFrame:
    """Maps theta (task frame) <-> UR TCP poses (base frame) for one insertion."""

    T_base_task: NDArray  # (4, 4)
    T_task_tcp0: NDArray  # (4, 4), the start TCP in the task frame

    @classmethod
    def at_start(cls, T_base_task: NDArray, tcp0_pose: NDArray) -> TaskFrame:
        """The task frame with theta = 0 at the UR pose ``tcp0_pose`` (the measured start)."""
        T_base_task = _check_shape("T_base_task", T_base_task, (4, 4))
        return cls(T_base_task, invert(T_base_task) @ ur_pose_to_matrix(tcp0_pose))

    @classmethod
    def from_start_pose(cls, tcp0_pose: NDArray, insertion_axis_base: NDArray) -> TaskFrame:
        """A task frame at the start TCP, +y along ``insertion_axis_base`` (3,), base frame.

        For set-ups without an opening estimate: x_task is the base x axis made orthogonal to
        the insertion axis (the base y axis when the insertion runs along x).
        """
        y_axis = _check_shape("insertion_axis_base", insertion_axis_base, (3,))
        norm = np.linalg.norm(y_axis)
        if not np.isfinite(norm) or norm == 0.0:
            raise ValueError("insertion_axis_base must be a finite non-zero vector")
        y_axis = y_axis / norm
        seed = np.array([1.0, 0.0, 0.0]) if abs(y_axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x_axis = seed - (seed @ y_axis) * y_axis
        x_axis /= np.linalg.norm(x_axis)
        R_base_task = np.column_stack([x_axis, y_axis, np.cross(x_axis, y_axis)])
        tcp0_pose = _check_shape("tcp0_pose", tcp0_pose, (6,))
        return cls.at_start(transform(R_base_task, tcp0_pose[:3]), tcp0_pose)

    def tcp_pose(self, theta: NDArray) -> NDArray:
        """UR TCP pose (6,) that puts the tip at ``theta``."""
        return matrix_to_ur_pose(self.T_base_task @ theta_to_matrix(theta) @ self.T_task_tcp0)

    def theta(self, tcp_pose: NDArray) -> NDArray:
        """theta (6,) of the UR TCP pose ``tcp_pose``."""
        T_task_tcp = invert(self.T_base_task) @ ur_pose_to_matrix(tcp_pose)
        return matrix_to_theta(T_task_tcp @ invert(self.T_task_tcp0))
