"""AutoMate assemblies (and user mesh pairs in the same convention) as catalogue objects.

The meshes give no opening frame, depth or grasp, so they are measured from the geometry:
- axis: the centroid (x, y) of the held part's surface lying within ``INTERFACE_M`` of the
  target's, i.e. of the fitting walls (a shaft in its hole, a bore around its post);
- tip: the held part's lowest point; inverse (the held part carries the bore) when the axis
  line above the tip runs mostly outside the held part and its fitting walls lie mostly
  outside the target's (a hollow plug, 00175's tube, leaves the axis empty too);
- mouth: the highest target surface within the held part's footprint (plus 1 mm) of the
  axis: the socket's face around the hole, or the top of the post for an inverse assembly.
For the paper's five ids this gives depths 1.2-1.9 mm below AutoMate's disassembly distances,
which are measured to where the plug is clear with a margin. Where the two disagree by more
than ``DEPTH_DISAGREEMENT_M`` (11 of the 100 released ids: parts whose first contact is not
near the axis), the published distance less ``DISASSEMBLY_MARGIN_M`` is used. Meshes must be
closed: 14 AutoMate meshes are not as processed, 4 of them close by standard repairs and 6 as
released (``load_mesh_m``); the assemblies of the other 8 are refused with the reason.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from estac.models.assets import AUTOMATE_PLUG, AUTOMATE_SOCKET
from estac.models.catalogue import (
    GEL_HALF_SIZE_M,
    Grasp,
    InsertionObject,
    Refused,
    Symmetry,
    load_mesh_m,
    opening_frame,
)
from estac.models.symmetry import detect_symmetry, detect_twins

log = logging.getLogger(__name__)

DISASSEMBLY_FILE = "disassembly_dist.json"
# AutoMate's disassembly distance runs past the point where the plug is free: 1.2-1.9 mm
# beyond the measured depth for the paper's five ids.
DISASSEMBLY_MARGIN_M = 1.5e-3
DEPTH_DISAGREEMENT_M = 2e-3  # beyond this the published distance wins (11 of ~100 ids)
SAMPLES = 40_000  # surface samples per part for the measurements
INTERFACE_M = 1.2e-3  # held surface this close to the target counts as a fitting wall
FOOTPRINT_MARGIN_M = 1e-3


def load_assembly(root: Path, object_id: str, *, chamfer_mm: float = 0.0) -> InsertionObject:
    """AutoMate assembly ``object_id`` from ``root``; the measured depth is checked against
    AutoMate's disassembly distance (``disassembly_dist.json``) when present."""
    folder = Path(root) / object_id
    held = load_mesh_m(folder / AUTOMATE_PLUG, "AutoMate plug")
    target = load_mesh_m(folder / AUTOMATE_SOCKET, "AutoMate socket")
    return object_from_meshes(
        object_id=object_id,
        name=f"AutoMate {object_id}",
        held=held,
        target=target,
        chamfer_mm=chamfer_mm,
        geometry_source=f"automate:{folder}",
        kind="automate",
        published_depth_m=published_depth_m(Path(root), object_id),
    )


def published_depth_m(root: Path, object_id: str) -> float | None:
    """AutoMate's disassembly distance less ``DISASSEMBLY_MARGIN_M``, or None if unknown."""
    try:
        table = json.loads((root / DISASSEMBLY_FILE).read_text())
        return float(table[f"asset_{object_id}"]) - DISASSEMBLY_MARGIN_M
    except (OSError, ValueError, KeyError, TypeError):
        return None


def object_from_meshes(
    *,
    object_id: str,
    name: str,
    held: trimesh.Trimesh,
    target: trimesh.Trimesh,
    geometry_source: str,
    kind: str,
    chamfer_mm: float = 0.0,
    depth_m: float | None = None,
    published_depth_m: float | None = None,
) -> InsertionObject:
    """Measure axis, mouth, depth and grasp of an assembled mesh pair (module docstring).

    ``depth_m`` given (a user file): the mouth is put that far above the tip instead.
    ``published_depth_m``: replaces a measured depth that disagrees with it by more than
    ``DEPTH_DISAGREEMENT_M``.
    """
    held_pts = surface_points(held)
    target_pts = surface_points(target)
    axis_xy = interface_axis_xy(held_pts, target_pts)
    tip_z = float(held.bounds[0, 2])
    if depth_m is None:
        depth_m = mouth_z(held_pts, target_pts, axis_xy) - tip_z
        if published_depth_m is not None and abs(depth_m - published_depth_m) > (
            DEPTH_DISAGREEMENT_M
        ):
            log.warning(
                "%s: measured depth %.1f mm, published %.1f mm (less its margin): using that",
                object_id,
                depth_m * 1e3,
                published_depth_m * 1e3,
            )
            depth_m = published_depth_m
        if depth_m <= 0:
            raise Refused(f"{object_id}: no target material above the held part's tip")
    inverse = (material_fraction(held, axis_xy, tip_z, tip_z + depth_m) < 0.5
               and walls_outside_fraction(held_pts, target_pts, axis_xy, tip_z, depth_m) >= 0.5)
    log.debug("%s: axis %s, depth %.2f mm, inverse %s", object_id, axis_xy, depth_m * 1e3, inverse)
    return InsertionObject(
        object_id=object_id,
        name=name,
        held_mesh=held,
        target_mesh=target,
        T_target_opening=opening_frame([axis_xy[0], axis_xy[1], tip_z + depth_m]),
        depth_m=float(depth_m),
        geometry_source=geometry_source,
        chamfer_mm=chamfer_mm,
        symmetry=target_symmetry(target_pts, axis_xy),
        kind=kind,
        grasp=grasp_near_top(held_pts, axis_xy),
        inverse=inverse,
    )


def surface_points(mesh: trimesh.Trimesh, count: int = SAMPLES) -> NDArray:
    """Area-uniform surface samples plus the vertices (seeded: the measurements repeat)."""
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
    return np.vstack([points, mesh.vertices])


def interface_axis_xy(held_pts: NDArray, target_pts: NDArray) -> NDArray:
    """(x, y) of the insertion axis: centroid of the held surface near the target's."""
    for radius in (INTERFACE_M, 3 * INTERFACE_M):
        distance, _ = cKDTree(target_pts).query(held_pts, distance_upper_bound=radius)
        near = held_pts[np.isfinite(distance)]
        if len(near) >= 50:
            return near[:, :2].mean(axis=0)
    raise Refused("the held part does not touch the target in the assembled pose")


def mouth_z(held_pts: NDArray, target_pts: NDArray, axis_xy: NDArray) -> float:
    """Highest target surface within the held part's footprint radius (+1 mm) of the axis."""
    footprint = np.linalg.norm(held_pts[:, :2] - axis_xy, axis=1).max() + FOOTPRINT_MARGIN_M
    near_axis = np.linalg.norm(target_pts[:, :2] - axis_xy, axis=1) < footprint
    return float(target_pts[near_axis, 2].max())


SYMMETRY_TOLERANCE_M = 0.5e-3  # 95th percentile of the rotated surface's distance to itself


def target_symmetry(target_pts: NDArray, axis_xy: NDArray) -> Symmetry:
    """The target's symmetry about the vertical axis through ``axis_xy``, and its twins."""
    T_axis = opening_frame([axis_xy[0], axis_xy[1], 0.0])
    about_axis = detect_symmetry(
        target_pts, T_axis, SYMMETRY_TOLERANCE_M, orders=(6, 4, 3, 2), percentile=95.0
    )
    twins = detect_twins(target_pts, T_axis, SYMMETRY_TOLERANCE_M, percentile=95.0)
    return Symmetry(about_axis.order, twins)


def vertical_crossings(mesh: trimesh.Trimesh, xy: NDArray) -> NDArray:
    """Sorted heights where the vertical line through ``xy`` crosses the mesh's surface."""
    tri = mesh.triangles
    a, b, c = (tri[:, i, :2] - xy for i in range(3))
    cross = lambda u, v: u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]  # noqa: E731
    w_a, w_b, w_c = cross(b, c), cross(c, a), cross(a, b)
    area = w_a + w_b + w_c
    inside = (np.abs(area) > 1e-18) & (
        ((w_a >= 0) & (w_b >= 0) & (w_c >= 0)) | ((w_a <= 0) & (w_b <= 0) & (w_c <= 0))
    )
    weights = np.stack([w_a, w_b, w_c], axis=1)[inside] / area[inside, None]
    return np.sort(np.einsum("ij,ij->i", weights, tri[inside][:, :, 2]))


def walls_outside_fraction(held_pts: NDArray, target_pts: NDArray, axis_xy: NDArray,
                           tip_z: float, depth_m: float) -> float:
    """Share of the held part's fitting walls (its surface within ``INTERFACE_M`` of the
    target's, over the depth) farther from the axis than the target surface nearest them:
    about 1 for a bore around a post, 0 for a plug in a hole, hollow or not. 1 where no wall
    is found (the axis line alone decides)."""
    inserted = held_pts[(held_pts[:, 2] > tip_z) & (held_pts[:, 2] < tip_z + depth_m)]
    distance, nearest = cKDTree(target_pts).query(inserted, distance_upper_bound=INTERFACE_M)
    wall = np.isfinite(distance)
    if not wall.any():
        return 1.0
    r_held = np.linalg.norm(inserted[wall, :2] - axis_xy, axis=1)
    r_target = np.linalg.norm(target_pts[nearest[wall], :2] - axis_xy, axis=1)
    return float(np.mean(r_held > r_target))


def material_fraction(mesh: trimesh.Trimesh, xy: NDArray, z0: float, z1: float) -> float:
    """Fraction of the vertical segment (xy, z0..z1) inside the closed mesh."""
    z = vertical_crossings(mesh, np.asarray(xy, dtype=float))
    z = np.unique(np.round(z, 9))  # a line through a shared edge crosses two triangles
    if len(z) % 2:
        z = z[:-1]
    enter, leave = z[0::2], z[1::2]
    covered = np.clip(np.minimum(leave, z1) - np.maximum(enter, z0), 0.0, None).sum()
    return float(covered / (z1 - z0))


def grasp_near_top(held_pts: NDArray, axis_xy: NDArray) -> Grasp:
    """Pads across the held part's thinner horizontal direction, covering its top.

    The gel patch (``GEL_HALF_SIZE_M``, its y up the part) is centred on the axis with its top
    edge at the part's top (or on the middle of a short part); the pads close along x or y,
    whichever is narrower within the patch, until they touch the part.
    """
    half_x, half_y = GEL_HALF_SIZE_M
    z_low, z_top = held_pts[:, 2].min(), held_pts[:, 2].max()
    z_pad = max(0.5 * (z_low + z_top), z_top - half_y)
    rows = held_pts[np.abs(held_pts[:, 2] - z_pad) < half_y]
    best: tuple[float, int, NDArray] | None = None
    for normal_axis in (0, 1):
        other = 1 - normal_axis
        patch = rows[np.abs(rows[:, other] - axis_xy[other]) < half_x]
        if len(patch) and (best is None or np.ptp(patch[:, normal_axis]) < best[0]):
            best = (float(np.ptp(patch[:, normal_axis])), normal_axis, patch)
    if best is None:
        raise Refused("no held part surface where the pads would grip")
    width, normal_axis, patch = best
    centre = np.array([axis_xy[0], axis_xy[1], z_pad])
    centre[normal_axis] = 0.5 * (patch[:, normal_axis].min() + patch[:, normal_axis].max())
    return grasp_frame(centre, normal_axis, width)


def grasp_frame(centre_m: NDArray, normal_axis: int, grip_width_m: float) -> Grasp:
    """A Grasp at ``centre_m`` with the pad normal along +x (0) or +y (1), pad y up (+z)."""
    z_pad = np.eye(3)[normal_axis]
    y_pad = np.array([0.0, 0.0, 1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(y_pad, z_pad), y_pad, z_pad])
    T[:3, 3] = centre_m
    return Grasp(T_held_pad=T, grip_width_m=max(grip_width_m, 1e-3), half_size_m=GEL_HALF_SIZE_M)
