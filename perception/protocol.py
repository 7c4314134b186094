"""The paper's camera-pose sampling for the vision-accuracy evaluation (seeded, pure).

Positions are uniform in a cube of side ``cube_size_m`` whose face nearest the opening is
``near_face_m`` from it along the opening's +z axis (the cube spans opening-frame
x, y in +-cube/2 and z in [near, near + cube]). Orientations are uniform on SO(3), rejected
until the target's points all project inside the image (in front of the camera, with a
margin) and the roll is at most ``max_roll_deg``.

Roll, yaw, pitch of a camera are the Euler angles (the convention of ``estac.perception.metrics``:
``R = Rz(roll) Ry(yaw) Rx(pitch)``) of its rotation relative to the reference camera that looks
straight down the opening axis with its x along the opening's x: ``R_opening_ref =
diag(1, -1, -1)``. Roll is the rotation about the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from estac.core.frames import roll_yaw_pitch_deg

R_OPENING_REFCAM = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class ProtocolConfig:
    cube_size_m: float = 0.2
    near_face_m: float = 0.2
    max_roll_deg: float = 45.0
    image_margin_px: float = 10.0  # target points must be this far inside the image border
    max_draws: int = 1_000_000  # orientation draws before giving up

    def __post_init__(self) -> None:
        for name in ("cube_size_m", "near_face_m", "max_roll_deg"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.image_margin_px < 0:
            raise ValueError("image_margin_px must be >= 0")
        if self.max_draws < 1:
            raise ValueError("max_draws must be >= 1")


def camera_angles_deg(R_opening_cam: NDArray) -> tuple[float, float, float]:
    """(pitch, roll, yaw) of a camera relative to the reference camera (module docstring)."""
    roll, yaw, pitch = roll_yaw_pitch_deg(R_OPENING_REFCAM.T @ R_opening_cam)
    return pitch, roll, yaw


def projects_inside(
    points_cam: NDArray, K: NDArray, width_px: int, height_px: int, margin_px: float
) -> bool:
    """Whether all points are in front of the camera and inside the image (with a margin)."""
    z = points_cam[:, 2]
    if np.any(z <= 0):
        return False
    u = K[0, 0] * points_cam[:, 0] / z + K[0, 2]
    v = K[1, 1] * points_cam[:, 1] / z + K[1, 2]
    return bool(
        np.all((u >= margin_px) & (u <= width_px - 1 - margin_px))
        and np.all((v >= margin_px) & (v <= height_px - 1 - margin_px))
    )


def sample_camera_poses(
    T_world_opening: NDArray,
    target_points_world: NDArray,
    K: NDArray,
    image_size_px: tuple[int, int],
    count: int,
    rng: np.random.Generator,
    config: ProtocolConfig | None = None,
) -> list[NDArray]:
    """``count`` camera poses ``T_world_cam`` (OpenCV convention) by the protocol above.

    ``target_points_world`` (N, 3) must all be visible, e.g. the target's bounding-box corners.
    ``image_size_px`` is (width, height).
    """
    config = config or ProtocolConfig()
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    width_px, height_px = image_size_px
    half = config.cube_size_m / 2.0
    poses: list[NDArray] = []
    draws = 0
    while len(poses) < count:
        offset = rng.uniform([-half, -half, config.near_face_m],
                             [half, half, config.near_face_m + config.cube_size_m])
        position_world = T_world_opening[:3, :3] @ offset + T_world_opening[:3, 3]
        while True:
            draws += 1
            if draws > config.max_draws:
                raise RuntimeError(
                    f"camera sampling found {len(poses)} of {count} poses in {config.max_draws} "
                    "draws: is the target larger than the field of view?"
                )
            R_world_cam = Rotation.random(random_state=rng).as_matrix()
            _, roll, _ = camera_angles_deg(T_world_opening[:3, :3].T @ R_world_cam)
            if abs(roll) > config.max_roll_deg:
                continue
            points_cam = (target_points_world - position_world) @ R_world_cam
            if projects_inside(points_cam, K, width_px, height_px, config.image_margin_px):
                break
        T_world_cam = np.eye(4)
        T_world_cam[:3, :3] = R_world_cam
        T_world_cam[:3, 3] = position_world
        poses.append(T_world_cam)
    return poses
