"""Closing a released mesh that is not closed, with standard repairs, or saying why not.

Some AutoMate meshes are open as released: vertices duplicated along seams, faces repeated,
small holes. A closed mesh is needed for a signed distance (the fitting of collision pieces,
the play survey), so ``close_mesh`` tries, in order, the repairs trimesh and Open3D provide:

1. weld vertices equal to ``WELD_DIGITS`` decimals (of a metre), drop repeated and
   degenerate faces (trimesh);
2. fill the holes left, as loops of open edges (Open3D's hole filling);
3. orient the faces consistently and outward (trimesh).

A repair is kept only where no point of the repaired surface lies farther than
``MAX_DEVIATION_M`` from the released one: it cannot change the fit by more. A filled hole is
therefore kept only where it is a crack (under about 0.1 mm across): the real surface of a
wider hole is not known, and a flat patch over it may sit anywhere. Edges shared by
more than two faces (two solids touching along a line, or a face inside another) are not
something these repairs undo; such a mesh is refused with its edge counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

WELD_DIGITS = 5  # vertices equal to 5 decimals of a metre (10 um) are one: below any clearance
MAX_DEVIATION_M = 5e-5  # a repair may move the surface this far at most (issue 25: 0.05 mm)
DEVIATION_SAMPLES = 20_000


@dataclass(frozen=True)
class OpenEdges:
    """Why a mesh is not closed: edges of one face only, and edges of more than two."""

    boundary: int
    non_manifold: int

    def __str__(self) -> str:
        return (f"{self.boundary} edges of one face, {self.non_manifold} edges shared by more "
                "than two faces")


def open_edges(mesh: trimesh.Trimesh) -> OpenEdges:
    _, count = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    return OpenEdges(int(np.sum(count == 1)), int(np.sum(count > 2)))


def is_closed(mesh: trimesh.Trimesh) -> bool:
    return bool(mesh.is_watertight and mesh.is_winding_consistent)


def surface_deviation_m(repaired: trimesh.Trimesh, released: trimesh.Trimesh) -> float:
    """The largest distance of the repaired surface (its vertices and samples) from the
    released one: what the repair added or moved."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(released.vertices, np.float32),
                        np.asarray(released.faces, np.uint32))
    samples, _ = trimesh.sample.sample_surface(repaired, DEVIATION_SAMPLES, seed=0)
    points = np.vstack([repaired.vertices, samples]).astype(np.float32)
    return float(scene.compute_distance(points).numpy().max())


def _welded(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    welded = mesh.copy()
    welded.merge_vertices(digits_vertex=WELD_DIGITS)
    welded.update_faces(welded.unique_faces())
    welded.update_faces(welded.nondegenerate_faces())
    welded.remove_unreferenced_vertices()
    return welded


def _holes_filled(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    import open3d as o3d

    tensor_mesh = o3d.t.geometry.TriangleMesh(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float64)),
        o3d.core.Tensor(np.asarray(mesh.faces, np.int64)))
    filled = tensor_mesh.fill_holes(hole_size=float(np.max(mesh.extents)))
    return _welded(trimesh.Trimesh(filled.vertex.positions.numpy(),
                                   filled.triangle.indices.numpy(), process=True))


def close_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, str]:
    """``mesh`` closed and the repairs that closed it (``""``: it was closed), or a
    ``ValueError`` saying what is left open or how far a repair moved the surface."""
    if is_closed(mesh):
        return mesh, ""
    candidate, steps = _welded(mesh), ["welding"]
    if not candidate.is_watertight and open_edges(candidate).non_manifold == 0:
        candidate, steps = _holes_filled(candidate), [*steps, "hole filling"]
    if candidate.is_watertight:
        trimesh.repair.fix_normals(candidate)  # consistent, and outward: a signed distance's
    if not is_closed(candidate):
        raise ValueError(f"still open after {' and '.join(steps)}: {open_edges(candidate)}")
    deviation_m = surface_deviation_m(candidate, mesh)
    if deviation_m > MAX_DEVIATION_M:
        raise ValueError(f"{' and '.join(steps)} close it but move the surface "
                         f"{deviation_m * 1e3:.3f} mm (> {MAX_DEVIATION_M * 1e3:.2f} mm)")
    return candidate, f"{', '.join(steps)} (surface moved {deviation_m * 1e3:.4f} mm at most)"
