"""Convex pieces that keep a fit's play: hulls split back to the real wall where they bridge it.

A convex decomposition (CoACD) covers each part with hulls, and a hull spanning a concave
stretch of a hole's wall stands out of the real surface into the clearance (00320's socket by
up to 0.4 mm of its 0.41 mm play). ``fit_pieces`` splits such pieces until none stands out by
more than its allowance (``FitConfig``: 10 um, or a tenth of the gap to the other part) where
the other part can reach (within ``reach_m`` of it, assembled):

- each split cuts a piece in two by one of four planes: through the opening's axis (halving
  its angular extent, so a round wall is followed by chords), across the axis at the part's
  step nearest the piece's middle (a bore's ceiling, a floor: a concave corner parted in one
  cut), across the axis at that middle, or along the axis halving the piece's distance from
  it (a hole beside the axis, 00143's second pin: the cuts through the axis keep its near and
  far walls in one piece, whose hull fills it). The cut taken is the one whose halves stand out
  least (by ``EXCESS_GAIN``); where they stand out about as much, the one whose halves' hulls
  are smaller (by ``AXIAL_CUT_GAIN``): they hold the same material, so the smaller bridges
  less of the space beside it;
- each half is the hull of the part's material inside that half of the piece (the solid
  clipped to it: the mesh's vertices and edge crossings, the half's edges piercing the mesh,
  its corners inside the solid), not the half of the hull, so that it stops at the wall. A
  half with no material, or only a sheet (the faces lying in the cut's plane), is none, and a
  piece with no material at all is dropped;
- how far a piece stands out is the largest signed distance, outside the part's closed mesh
  (Open3D), of its vertices and surface samples (every 0.1 mm) near the other part.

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
# A cut is taken over an earlier candidate when its halves stand out less by this share (a
# bore's ceiling, 00083: the cut at its step parts the corner's bridge, the cuts through the
# axis shave nothing off it) ...
EXCESS_GAIN = 0.1
# ... or, standing out about as much, when their hulls are this much smaller. The cut through
# the axis comes first: a straight wall gains nothing from a cut across it, and a tie decided
# by rounding would spend the piece's splits in depth while its hull still spans the hole.
AXIAL_CUT_GAIN = 0.01
MIN_THICKNESS_M = 1e-6  # a hull thinner than this (twice its volume over its area) is a sheet
STEP_COSINE = 0.999  # a face whose normal is this close to the axis is a step across it
STEP_OFFSET_M = 2e-6  # a cut at a step lies this far off its face (step_heights_m)
STEP_DIGITS = 7  # step heights to 0.1 um: a flat face's triangles agree on one
STEP_MARGIN = 0.02  # of a piece's extent: a step this close to an end of it parts nothing


@dataclass(frozen=True)
class FitConfig:
    """How closely the pieces follow the part (values and reasons: docs/simulation.md)."""

    tolerance_m: float = 1e-5  # how far a piece may stand out of the real surface anywhere
    gap_fraction: float = 0.1  # ... or this share of its gap to the other part, assembled
    reach_m: float = 1.5e-3  # where the other part can reach: the play and a margin
    max_splits: int = 8  # halvings of one CoACD piece at most (2**8 pieces of it)
    sample_spacing_m: float = 1e-4  # between a piece's surface samples (its protrusion) ...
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


def is_sheet(volume_m3: float, area_m2: float) -> bool:
    """Whether a convex piece of this volume and area is a sheet: no volume, or thinner than
    ``MIN_THICKNESS_M`` (twice its volume over its area). It holds no material to collide,
    and MuJoCo refuses a flat one as a mesh geom."""
    return volume_m3 < 1e-15 or 2.0 * volume_m3 / area_m2 < MIN_THICKNESS_M


def _hull(points: NDArray) -> trimesh.Trimesh | None:
    """The convex hull of ``points``; None when they span no volume, or a sheet thinner than
    ``MIN_THICKNESS_M``: the material's faces lying in a cut's plane, which belong to the
    cell on either side of it (00083's bore left sheets 0.03 um thick that blocked its pin)."""
    if len(points) < 4:
        return None
    try:
        hull = ConvexHull(points)
    except QhullError:
        return None
    if is_sheet(hull.volume, hull.area):
        return None
    return trimesh.Trimesh(points[hull.vertices], process=False).convex_hull


@dataclass
class _Part:
    """What the splitting of one part's pieces needs."""

    triangles: NDArray  # (T, 3, 3) of the part's mesh
    distance: SignedDistance  # to the part's mesh
    gap_to_other: Callable[[NDArray], NDArray]  # (N, 3) -> (N,) m, inf beyond reach_m
    steps_m: NDArray  # heights along the axis of the part's faces across it
    config: FitConfig

    def __post_init__(self) -> None:
        self.triangles_lo = self.triangles.min(axis=1)  # each triangle's box, once
        self.triangles_hi = self.triangles.max(axis=1)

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
        near = ((self.triangles_hi >= lo - 1e-9) & (self.triangles_lo <= hi + 1e-9)).all(axis=1)
        return _hull(material_points(self.triangles[near], cell, self.distance))


def _cuts(piece: trimesh.Trimesh, origin: NDArray, axis: NDArray,
          steps_m: NDArray) -> list[tuple[NDArray, NDArray]]:
    """(point, normal) of the candidate planes for ``piece``: through the axis at the middle of
    its azimuths; across the axis at the middle of its extent along it; across the axis at
    the part's step (``steps_m``, heights along the axis of its faces across it) nearest that
    middle, if one lies inside the piece; and along the axis, square to the middle azimuth, at
    the middle of the piece's distance from the axis that way (last: it must do better than
    the others by the gains to be taken). A step (a bore's ceiling, a shoulder) is where the
    wall turns a concave corner: a cut there parts the hull that bridges the corner in one
    split, where halving the extent would spend every split closing in on it (00083)."""
    relative = piece.vertices - origin
    along = relative @ axis
    low_m, high_m = along.min(), along.max()
    middle_m = 0.5 * (low_m + high_m)
    cuts = [(origin + middle_m * axis, axis)]
    margin_m = STEP_MARGIN * (high_m - low_m)
    inside = steps_m[(steps_m > low_m + margin_m) & (steps_m < high_m - margin_m)]
    if len(inside):  # before the middle, which must then be smaller by the gain to be taken
        step_m = inside[np.argmin(np.abs(inside - middle_m))]
        cuts.insert(0, (origin + step_m * axis, axis))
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
        out_m = radial @ direction  # the near and far walls of a hole beside the axis
        cuts.append((origin + 0.5 * (out_m.min() + out_m.max()) * direction, direction))
    return cuts


def step_heights_m(mesh: trimesh.Trimesh, origin: NDArray, axis: NDArray) -> NDArray:
    """Heights along ``axis`` (from ``origin``) of ``mesh``'s faces across it, its steps, each
    ``STEP_OFFSET_M`` off the face on its empty side: a cut in the face's own plane would
    leave the face with the cell beyond it, and its hull would bridge the corner again."""
    cosine = np.asarray(mesh.face_normals) @ axis
    across = np.abs(cosine) > STEP_COSINE
    heights_m = (np.asarray(mesh.triangles_center)[across] - origin) @ axis
    return np.unique(np.round(heights_m + np.sign(cosine[across]) * STEP_OFFSET_M, STEP_DIGITS))


@dataclass(frozen=True)
class _Split:
    halves: list[trimesh.Trimesh]
    excess_m: list[float]  # of each half (_Part.excess_m)
    bridged_m3: float  # the halves' hulls: the material is the same for every cut

    @property
    def worst_m(self) -> float:
        return max(self.excess_m)

    def beats(self, other: _Split | None) -> bool:
        """Whose halves stand out less, by ``EXCESS_GAIN``; otherwise whose hulls bridge less,
        by ``AXIAL_CUT_GAIN`` (the earlier candidate keeps a tie)."""
        if other is None:
            return True
        if abs(self.worst_m - other.worst_m) > EXCESS_GAIN * max(other.worst_m, 0.0):
            return self.worst_m < other.worst_m
        return self.bridged_m3 < (1.0 - AXIAL_CUT_GAIN) * other.bridged_m3


def _fit_piece(part: _Part, piece: trimesh.Trimesh, origin: NDArray, axis: NDArray,
               splits_left: int, excess_m: float | None = None) -> list[trimesh.Trimesh]:
    excess_m = part.excess_m(piece) if excess_m is None else excess_m
    if splits_left == 0 or excess_m <= 0.0:
        return [piece]
    uncut = _Split([piece], [excess_m], piece.volume)
    best: _Split | None = None
    for point, normal in _cuts(piece, origin, axis, part.steps_m):
        halves = [h for h in (part.clipped(piece, point, normal),
                              part.clipped(piece, point, -normal)) if h is not None]
        if not halves:  # no material in the piece: a hull CoACD left beside the part (00360)
            return []
        split = _Split(halves, [part.excess_m(h) for h in halves], sum(h.volume for h in halves))
        if len(halves) == 1 and not split.beats(uncut):
            continue  # all the material on one side, and its hull no tighter than the piece
        if split.beats(best):
            best = split
    if best is None:
        return [piece]
    return [p for half, half_excess_m in zip(best.halves, best.excess_m, strict=True)
            for p in _fit_piece(part, half, origin, axis, splits_left - 1, half_excess_m)]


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

    T = np.asarray(T_opening, dtype=float)
    origin, axis = T[:3, 3], T[:3, 2]
    part = _Part(np.asarray(mesh.triangles), signed_distance_of(mesh), gap_to_other,
                 step_heights_m(mesh, origin, axis), config)
    return [p for piece in pieces for p in _fit_piece(part, piece, origin, axis,
                                                       config.max_splits)]
