"""A render-only MuJoCo scene for pose evaluation: a table and the target's visual mesh.

No physics: the target is a static, non-colliding mesh geom posed at ``T_world_target`` (the
catalogue's assembled frame of the target placed in the world), on a table whose top is the
world's z = 0 plane. Shadows are off (they cost 10x on the software renderer).
"""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from estac.core.camera import backproject
from estac.models.catalogue import InsertionObject
from estac.models.sim_camera import SimRgbdCamera

TABLE_HALF_SIZE_M = (0.5, 0.5, 0.02)
OFFSCREEN_SIZE_PX = (1280, 960)  # framebuffer big enough for 848x480 D435 frames


def _quat_wxyz(R: NDArray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return [float(w), float(x), float(y), float(z)]


def add_visual_mesh(
    body: mujoco.MjsBody, spec: mujoco.MjSpec, name: str, mesh: trimesh.Trimesh, rgba: list[float]
) -> None:
    """A non-colliding mesh geom whose vertices keep the mesh's own coordinates in ``body``."""
    spec_mesh = spec.add_mesh()
    spec_mesh.name = name
    spec_mesh.uservert = np.asarray(mesh.vertices, dtype=float).ravel().tolist()
    spec_mesh.userface = np.asarray(mesh.faces, dtype=int).ravel().tolist()
    geom = body.add_geom()
    geom.type = mujoco.mjtGeom.mjGEOM_MESH
    geom.meshname = name
    geom.contype = 0
    geom.conaffinity = 0
    geom.rgba = rgba


def build_viewing_scene(
    obj: InsertionObject, T_world_target: NDArray
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A compiled scene: a table (top at z = 0), ``obj.target_mesh`` at ``T_world_target``."""
    if np.shape(T_world_target) != (4, 4):
        raise ValueError("T_world_target must be a 4x4 transform")
    spec = mujoco.MjSpec()
    spec.modelname = f"viewing_{obj.object_id}"
    spec.visual.global_.offwidth, spec.visual.global_.offheight = OFFSCREEN_SIZE_PX
    # Fix the clip planes (znear, zfar are fractions of the extent) so depth resolution does
    # not depend on the object's size: near 2 cm, far 5 m.
    spec.stat.extent = 1.0
    spec.visual.map.znear = 0.02
    spec.visual.map.zfar = 5.0
    light = spec.worldbody.add_light()
    light.pos = [0.3, -0.3, 1.5]
    light.dir = [-0.2, 0.2, -1.0]
    light.castshadow = False
    table = spec.worldbody.add_geom()
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = list(TABLE_HALF_SIZE_M)
    table.pos = [0.0, 0.0, -TABLE_HALF_SIZE_M[2]]
    table.rgba = [0.55, 0.45, 0.35, 1.0]
    table.contype = 0
    table.conaffinity = 0
    body = spec.worldbody.add_body()
    body.name = "target"
    body.pos = np.asarray(T_world_target, dtype=float)[:3, 3].tolist()
    body.quat = _quat_wxyz(np.asarray(T_world_target, dtype=float)[:3, :3])
    add_visual_mesh(body, spec, "target_mesh", obj.target_mesh, [0.7, 0.72, 0.75, 1.0])
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def look_at(eye_world: NDArray, target_world: NDArray) -> NDArray:
    """T_world_cam (OpenCV convention) at ``eye_world`` looking at ``target_world``; image x
    stays horizontal (perpendicular to the world z axis) unless the view is vertical."""
    z = np.asarray(target_world, dtype=float) - np.asarray(eye_world, dtype=float)
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye_world
    return T


def visible_surface_points(
    obj: InsertionObject,
    elevations_deg: tuple[float, ...] = (55.0, 70.0, 85.0),
    azimuth_step_deg: float = 30.0,
    distance_m: float = 0.25,
    voxel_m: float = 0.0005,
) -> NDArray:
    """Points (N, 3) of the target's surface that cameras around it can see, target frame.

    The target stands on the table (``build_viewing_scene`` with the identity pose); ideal
    (noise-free) depth is rendered from every elevation x azimuth around the opening, at
    ``distance_m``, and the pixels above the table are kept, thinned to one per voxel. The
    viewpoints are spread evenly in azimuth, so the set is fair to every rotation about the
    vertical: what a symmetry test on it finds is the symmetry those cameras observe.
    """
    model, data = build_viewing_scene(obj, np.eye(4))
    centre = np.asarray(obj.T_target_opening, dtype=float)[:3, 3]
    clouds = []
    with SimRgbdCamera(model, data, np.eye(4)) as camera:
        K = camera.K
        for elevation in np.radians(elevations_deg):
            for azimuth in np.radians(np.arange(0.0, 360.0, azimuth_step_deg)):
                direction = [np.cos(elevation) * np.cos(azimuth),
                             np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
                camera.T_world_cam = look_at(centre + distance_m * np.asarray(direction), centre)
                _, depth_m = camera.render_ideal()
                points_cam = backproject(depth_m, K, depth_m > 0)
                T = camera.T_world_cam
                points = points_cam @ T[:3, :3].T + T[:3, 3]
                clouds.append(points[points[:, 2] > 3e-4])  # above the table top
    points = np.vstack(clouds)
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]
