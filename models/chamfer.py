"""Chamfers cut into convex collision pieces of mesh objects (no boolean operations needed).

A 45-degree chamfer of size c on a round edge of radius r at height z is a cone. Two cases:
- material inside the cone is kept (a plug's tip, the top of a post): the cone's outside is
  convex, so each piece is clipped by ``SIDES`` planes tangent to the cone and stays one
  convex piece;
- material inside the cone is removed (a hole's mouth, a bore's rim): the kept region is not
  convex, so each affected piece is split into angular sectors about the axis, and each sector
  is clipped by the plane tangent to the cone at its middle azimuth.
Polygonal tangent planes cut at most (1/cos(pi/SIDES) - 1) * r more or less than the exact
cone (2 % of r for 16 sides). The edges are measured from the meshes (``mesh_edges``); the
visual meshes stay as released.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from estac.models.automate import INTERFACE_M, surface_points
from estac.models.catalogue import InsertionObject

SIDES = 16
SLICE_M = 1e-3  # height of the slices in which edge radii are measured
EPS_M = 1e-7


@dataclass(frozen=True)
class RoundEdge:
    """A round edge about the vertical axis through ``axis_xy`` at ``z_m`` of ``radius_m``.

    ``hole``: True when the material lies outside the radius (a hole's mouth, a bore's rim),
    False when inside (a plug's tip, a post's top). ``up``: True when the material lies below
    ``z_m`` (the edge is a top edge).
    """

    axis_xy: tuple[float, float]
    z_m: float
    radius_m: float
    hole: bool
    up: bool

    def removed(self, points: NDArray, chamfer_m: float) -> NDArray:
        """Mask of ``points`` (n, 3) that the chamfer removes (beyond EPS_M)."""
        r = np.linalg.norm(points[:, :2] - self.axis_xy, axis=1)
        below_face = (self.z_m - points[:, 2]) if self.up else (points[:, 2] - self.z_m)
        # signed distance beyond the chamfer line r = radius -/+ (c - below_face)
        if self.hole:
            beyond = (self.radius_m + chamfer_m - below_face) - r
        else:
            beyond = r - (self.radius_m - chamfer_m + below_face)
        return beyond > EPS_M * 10

    def plane(self, phi: float, chamfer_m: float) -> tuple[NDArray, NDArray]:
        """(point, normal) of the plane tangent to the chamfer cone at azimuth ``phi``; the
        normal points into the removed side."""
        u = np.array([np.cos(phi), np.sin(phi), 0.0])
        centre = np.array([*self.axis_xy, self.z_m])
        vertical = np.array([0.0, 0.0, 1.0 if self.up else -1.0])  # out of the material
        outward = u if not self.hole else -u  # from the material across the edge
        point = centre + u * self.radius_m
        normal = (outward + vertical) / np.sqrt(2.0)
        return point - outward * chamfer_m, normal


def clip_convex(piece: trimesh.Trimesh, point: NDArray, normal: NDArray) -> trimesh.Trimesh | None:
    """The part of a convex piece where (x - point) . normal <= 0, or None if (nearly) empty."""
    v = piece.vertices
    s = (v - point) @ normal
    if (s <= EPS_M).all():
        return piece
    keep = v[s <= EPS_M]
    edges = piece.edges_unique
    sa, sb = s[edges[:, 0]], s[edges[:, 1]]
    crossing = (sa > EPS_M) != (sb > EPS_M)
    t = sa[crossing] / (sa[crossing] - sb[crossing])
    a, b = v[edges[crossing, 0]], v[edges[crossing, 1]]
    points = np.vstack([keep, a + t[:, None] * (b - a)])
    if len(points) < 4 or np.linalg.matrix_rank(points - points[0], tol=1e-9) < 3:
        return None
    result = trimesh.convex.convex_hull(points)
    return result if result.volume > 1e-15 else None


def chamfer_pieces(
    pieces: list[trimesh.Trimesh], edge: RoundEdge, chamfer_m: float
) -> list[trimesh.Trimesh]:
    """Cut a chamfer of ``chamfer_m`` on ``edge`` into the convex ``pieces``."""
    if chamfer_m <= 0:
        return list(pieces)
    out: list[trimesh.Trimesh] = []
    azimuths = (np.arange(SIDES) + 0.5) * 2 * np.pi / SIDES
    for piece in pieces:
        probe = np.vstack([piece.vertices, piece.sample(200, seed=0)])
        if not edge.removed(probe, chamfer_m).any():
            out.append(piece)
        elif not edge.hole:
            clipped: trimesh.Trimesh | None = piece
            for phi in azimuths:
                clipped = clip_convex(clipped, *edge.plane(phi, chamfer_m))
                if clipped is None:
                    break
            if clipped is not None:
                out.append(clipped)
        else:
            out += _sectors_clipped(piece, edge, chamfer_m)
    return out


def _sectors_clipped(
    piece: trimesh.Trimesh, edge: RoundEdge, chamfer_m: float
) -> list[trimesh.Trimesh]:
    out = []
    for phi, sector in sectors(piece, edge.axis_xy):
        clipped = clip_convex(sector, *edge.plane(phi, chamfer_m))
        if clipped is not None:
            out.append(clipped)
    return out


def sectors(
    piece: trimesh.Trimesh, axis_xy: tuple[float, float] | NDArray, sides: int = SIDES
) -> list[tuple[float, trimesh.Trimesh]]:
    """The convex piece split into angular sectors about the vertical axis through
    ``axis_xy``: (middle azimuth, sector) for each non-empty one."""
    centre = np.array([axis_xy[0], axis_xy[1], 0.0])
    step = 2 * np.pi / sides
    out = []
    for k in range(sides):
        lo, hi = k * step, (k + 1) * step
        sector: trimesh.Trimesh | None = piece
        for phi, sign in ((lo, -1.0), (hi, 1.0)):  # keep lo <= azimuth <= hi (step < pi)
            normal = sign * np.array([-np.sin(phi), np.cos(phi), 0.0])
            sector = clip_convex(sector, centre, normal) if sector is not None else None
        if sector is not None:
            out.append((0.5 * (lo + hi), sector))
    return out


def mesh_edges(obj: InsertionObject) -> tuple[RoundEdge, RoundEdge]:
    """(target edge, held edge) that the chamfer goes on, measured from the meshes.

    Plug into hole: the top of the hole's fitting wall (the target surface within
    INTERFACE_M of the plug, below the mouth, no wider than the tip; or at any radius where
    none is, for a tip narrower than the fit), and the plug's tip. Inverse: the top of the post
    (the mouth; or the top of the walls the bore touches, where the mouth lies outside the
    bore), and the rim of the bore at the held part's bottom.
    """
    axis = np.asarray(obj.T_target_opening)[:2, 3]
    tip_z = float(obj.T_target_tip[2, 3])
    held_pts, target_pts = surface_points(obj.held_mesh), surface_points(obj.target_mesh)
    r_held = np.linalg.norm(held_pts[:, :2] - axis, axis=1)
    r_target = np.linalg.norm(target_pts[:, :2] - axis, axis=1)
    tip_slice = (held_pts[:, 2] > tip_z + SLICE_M / 4) & (held_pts[:, 2] < tip_z + SLICE_M * 2)
    axis_xy = (float(axis[0]), float(axis[1]))
    distance, _ = cKDTree(held_pts).query(target_pts, distance_upper_bound=INTERFACE_M)
    if obj.inverse:
        mouth_z = float(obj.T_target_opening[2, 3])
        bore_r = float(r_held[tip_slice].min())
        top = (target_pts[:, 2] > mouth_z - SLICE_M) & (r_target < bore_r)
        if not top.any():  # the mouth is a surface outside the bore (00703): the post's top
            # is the highest of the walls the bore touches
            post = np.isfinite(distance) & (r_target < bore_r)
            if not post.any():
                raise ValueError(f"{obj.object_id}: cannot find the post's top for the chamfer")
            mouth_z = float(target_pts[post, 2].max())
            top = post & (target_pts[:, 2] > mouth_z - SLICE_M)
        post_r = float(r_target[top].max())
        return (
            RoundEdge(axis_xy, mouth_z, post_r, hole=False, up=True),
            RoundEdge(axis_xy, tip_z, bore_r, hole=True, up=False),
        )
    tip_r = float(r_held[tip_slice].max())
    near = np.isfinite(distance) & (target_pts[:, 2] > tip_z)
    wall = near & (r_target < tip_r + INTERFACE_M)
    if not wall.any():  # a tip narrower than the fit (00345's and 00700's pins): the walls
        # the plug touches up to the mouth
        wall = near & (target_pts[:, 2] <= tip_z + obj.depth_m)
    if not wall.any():
        raise ValueError(f"{obj.object_id}: cannot find the hole's wall for the chamfer")
    wall_top = float(target_pts[wall, 2].max())
    in_slice = wall & (target_pts[:, 2] > wall_top - SLICE_M)
    hole_r = float(r_target[in_slice].min())
    return (
        RoundEdge(axis_xy, wall_top, hole_r, hole=True, up=True),
        RoundEdge(axis_xy, tip_z, tip_r, hole=False, up=False),
    )
