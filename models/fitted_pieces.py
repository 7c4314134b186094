"""Convex pieces that keep a fit's play: hulls split back to the real wall where they bridge it.

A convex decomposition (CoACD) covers each part with hulls, and a hull spanning a concave
stretch of a hole's wall stands out of the real surface into the clearance (00320's socket by
up to 0.4 mm of its 0.41 mm play). ``fit_pieces`` splits such pieces until none stands out by
more than its allowance (``FitConfig``: 30 um, or a tenth of the gap to the other part) where
the other part can reach (within ``reach_m`` of it, assembled):

- each split cuts a piece in two by a plane through the opening's axis (halving its angular
  extent, so a round wall is followed by chords) or across the axis (halving its extent along
  it, for a step in depth), whichever leaves the halves' hulls the smaller volume (the one
  across by ``AXIAL_CUT_GAIN`` at least): they hold the same material, so the smaller
  bridges less of the space beside it;
- each half is the hull of the part's material inside that half of the piece (the solid
  clipped to it: the mesh's vertices and edge crossings, the half's edges piercing the mesh,
  its corners inside the solid), not the half of the hull, so that it stops at the wall;
- how far a piece stands out is the largest signed distance, outside the part's closed mesh
  (Open3D), of its vertices and surface samples near the other part.

Pieces far from the other part keep their hulls: there they change no contact the insertion
can make. The part's mesh must be closed (its signed distance needs an inside).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

SignedDistance = Callable[[NDArray], NDArray]  # (N, 3) points -> (N,) m, > 0 outside
# A cut across the axis is taken over the cut through it only when its halves' hulls are this
# much smaller: a straight wall gains nothing from one, and a tie decided by rounding would
# spend the piece's splits in depth while its hull still spans the hole.
AXIAL_CUT_GAIN = 0.01


@dataclass(frozen=True)
class FitConfig:
    """How closely the pieces follow the part (values and reasons: docs/simulation.md)."""

    tolerance_m: float = 3e-5  # how far a piece may stand out of the real surface anywhere
    gap_fraction: float = 0.1  # ... or this share of its gap to the other part, assembled
    reach_m: float = 1.5e-3  # where the other part can reach: the play and a margin
    max_splits: int = 8  # halvings of one CoACD piece at most (2**8 pieces of it)
    sample_spacing_m: float = 3e-4  # between a piece's surface samples (its protrusion) ...
    max_samples: int = 20_000  # ... but no more than this many a piece

    def __post_init__(self) -> None:
        for name in ("tolerance_m", "reach_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FitConfig.{name} must be > 0")
        if not 0 <= self.gap_fraction < 1:
            raise ValueError("FitConfig.gap_fraction must be in [0, 1)")
        if self.max_splits < 0 or self.max_samples < 1 or not self.sample_spacing_m > 0:
            raise ValueError("FitConfig.max_splits must be >= 0, max_samples >= 1 and "
                             "sample_spacing_m > 0")


def signed_distance_of(mesh: trimesh.Trimesh) -> SignedDistance:
    """Open3D's signed distance to the closed ``mesh`` (positive outside)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))

    def distance(points: NDArray) -> NDArray:
        query = o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return scene.compute_signed_distance(query, nsamples=3).numpy().astype(float)

    return distance


def halfspaces_of(convex: trimesh.Trimesh) -> NDArray:
    """(F, 4) outward planes ``n . x + d <= 0`` of a convex mesh's faces. From the faces, not
    Qhull: slivers made Qhull fail its precision check (00083's cells, 00143's pieces)."""
    normals = np.asarray(convex.face_normals)
    planes = np.column_stack([normals, -np.einsum("fk,fk->f", normals, convex.triangles[:, 0])])
    return planes[np.linalg.norm(normals, axis=1) > 0.5]  # a degenerate face has no normal


def _inside(points: NDArray, planes: NDArray, tol_m: float = 1e-9) -> NDArray:
    return (points @ planes[:, :3].T + planes[:, 3] <= tol_m).all(axis=1)


def material_points(triangles: NDArray, cell: trimesh.Trimesh, distance: SignedDistance) -> NDArray:
    """The vertices of the solid bounded by ``triangles`` (T, 3, 3) clipped to the convex
    ``cell``: whose hull is the material's hull in the cell."""
    planes = halfspaces_of(cell)
    points = [triangles.reshape(-1, 3)[_inside(triangles.reshape(-1, 3), planes)]]
    # the triangles' edges crossing the cell's planes
    starts = triangles.reshape(-1, 3)
    ends = np.roll(triangles, -1, axis=1).reshape(-1, 3)
    s0 = starts @ planes[:, :3].T + planes[:, 3]  # (E, P)
    s1 = ends @ planes[:, :3].T + planes[:, 3]
    edge, plane = np.nonzero((s0 < 0) != (s1 < 0))
    if len(edge):
        t = s0[edge, plane] / (s0[edge, plane] - s1[edge, plane])
        crossing = starts[edge] + t[:, None] * (ends[edge] - starts[edge])
        points.append(crossing[_inside(crossing, planes, 1e-8)])
    # the cell's edges piercing the triangles (Moller-Trumbore, every pair at once)
    segments = cell.vertices[cell.edges_unique]  # (S, 2, 3)
    origin, direction = segments[:, 0], segments[:, 1] - segments[:, 0]
    v0 = triangles[:, 0]
    e1, e2 = triangles[:, 1] - v0, triangles[:, 2] - v0
    h = np.cross(direction[:, None, :], e2[None, :, :])  # (S, T, 3)
    det = np.einsum("tk,stk->st", e1, h)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = 1.0 / det
        offset = origin[:, None, :] - v0[None, :, :]
        u = np.einsum("stk,stk->st", offset, h) * inverse
        q = np.cross(offset, e1[None, :, :])
        v = np.einsum("sk,stk->st", direction, q) * inverse
        t = np.einsum("tk,stk->st", e2, q) * inverse
        hit = (np.abs(det) > 1e-20) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)
    s, _ = np.nonzero(hit)
    points.append(origin[s] + t[hit][:, None] * direction[s])
    # the cell's corners inside the solid
    corners = cell.vertices
    points.append(corners[distance(corners) < 0])
    return np.vstack(points)


def _hull(points: NDArray) -> trimesh.Trimesh | None:
    """The convex hull of ``points``; None when they span no volume."""
    if len(points) < 4:
        return None
    try:
        hull = ConvexHull(points)
    except QhullError:
        return None
    if hull.volume < 1e-15:  # 1 mm^3 is 1e-9 m^3: under a thousandth of that is nothing
        return None
    return trimesh.Trimesh(points[hull.vertices], process=False).convex_hull


@dataclass
class _Part:
    """What the splitting of one part's pieces needs."""

    triangles: NDArray  # (T, 3, 3) of the part's mesh
    distance: SignedDistance  # to the part's mesh
    gap_to_other: Callable[[NDArray], NDArray]  # (N, 3) -> (N,) m, inf beyond reach_m
    config: FitConfig

    def excess_m(self, piece: trimesh.Trimesh) -> float:
        """How much further than allowed ``piece`` stands out of the part, where the other
        part can reach (<= 0: it keeps the fit)."""
        c = self.config
        count = int(np.clip(piece.area / c.sample_spacing_m**2, 100, c.max_samples))
        samples, _ = trimesh.sample.sample_surface(piece, count, seed=0)
        points = np.vstack([piece.vertices, samples])
        gap_m = self.gap_to_other(points)
        reached = np.isfinite(gap_m)
        if not reached.any():
            return 0.0
        allowed_m = np.maximum(c.tolerance_m, c.gap_fraction * gap_m[reached])
        return float((self.distance(points[reached]) - allowed_m).max())

    def clipped(self, piece: trimesh.Trimesh, point: NDArray,
                normal: NDArray) -> trimesh.Trimesh | None:
        """The hull of the part's material in ``piece`` on the side ``normal . (x - point) <=
        0`` of a plane."""
        from estac.models.chamfer import clip_convex

        cell = clip_convex(piece, point, normal)
        if cell is None:
            return None
        lo, hi = cell.bounds
        t_lo, t_hi = self.triangles.min(axis=1), self.triangles.max(axis=1)
        near = ((t_hi >= lo - 1e-9) & (t_lo <= hi + 1e-9)).all(axis=1)
        return _hull(material_points(self.triangles[near], cell, self.distance))


def _cuts(piece: trimesh.Trimesh, origin: NDArray, axis: NDArray) -> list[tuple[NDArray, NDArray]]:
    """(point, normal) of the two candidate planes for ``piece``: through the axis at the
    middle of its azimuths, and across the axis at the middle of its extent along it."""
    relative = piece.vertices - origin
    along = relative @ axis
    cuts = [(origin + 0.5 * (along.min() + along.max()) * axis, axis)]
    radial = relative - np.outer(along, axis)
    # azimuths from the piece's own direction, so that they do not wrap at +-pi (a ring
    # around the axis, whose centroid lies on it, from its farthest vertex)
    reference = radial.mean(axis=0)
    if np.linalg.norm(reference) < 1e-4 * np.linalg.norm(radial, axis=1).max():
        reference = radial[np.argmax(np.linalg.norm(radial, axis=1))]
    if np.linalg.norm(reference) > 1e-9:
        e1 = reference / np.linalg.norm(reference)
        e2 = np.cross(axis, e1)
        azimuth = np.arctan2(radial @ e2, radial @ e1)
        middle = 0.5 * (azimuth.min() + azimuth.max())
        direction = np.cos(middle) * e1 + np.sin(middle) * e2
        cuts.insert(0, (origin, np.cross(axis, direction)))  # a plane holding axis, direction
    return cuts


def _fit_piece(part: _Part, piece: trimesh.Trimesh, origin: NDArray, axis: NDArray,
               splits_left: int) -> list[trimesh.Trimesh]:
    if splits_left == 0 or part.excess_m(piece) <= 0.0:
        return [piece]
    best: tuple[float, list[trimesh.Trimesh]] | None = None
    for point, normal in _cuts(piece, origin, axis):
        halves = [h for h in (part.clipped(piece, point, normal),
                              part.clipped(piece, point, -normal)) if h is not None]
        bridged_m3 = sum(h.volume for h in halves)  # the material is the same for every cut
        if best is None or bridged_m3 < (1.0 - AXIAL_CUT_GAIN) * best[0]:
            best = (bridged_m3, halves)
    assert best is not None
    return [p for half in best[1] for p in _fit_piece(part, half, origin, axis, splits_left - 1)]


def fit_pieces(pieces: list[trimesh.Trimesh], mesh: trimesh.Trimesh, other: trimesh.Trimesh,
               T_opening: NDArray, config: FitConfig | None = None) -> list[trimesh.Trimesh]:
    """``pieces`` of the closed ``mesh``, split where they stand out of it near ``other`` (the
    other part, assembled); ``T_opening`` (4, 4) the opening frame (its z: the axis)."""
    from scipy.spatial import cKDTree

    config = config or FitConfig()
    other_points = np.vstack([other.vertices, other.sample(40_000, seed=1)])
    tree = cKDTree(other_points)

    def gap_to_other(points: NDArray) -> NDArray:
        gap_m, _ = tree.query(points, distance_upper_bound=config.reach_m)
        return gap_m

    part = _Part(np.asarray(mesh.triangles), signed_distance_of(mesh), gap_to_other, config)
    T = np.asarray(T_opening, dtype=float)
    origin, axis = T[:3, 3], T[:3, 2]
    return [p for piece in pieces for p in _fit_piece(part, piece, origin, axis,
                                                       config.max_splits)]
