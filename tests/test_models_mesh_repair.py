"""Standard repairs close what they can without moving the surface, and say why not otherwise."""

import numpy as np
import pytest
import trimesh

from estac.models.mesh_repair import MAX_DEVIATION_M, close_mesh, is_closed, open_edges


def _box(size_m: float = 0.01) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(2 * size_m, size_m, size_m))


def _without_cap(mesh: trimesh.Trimesh, z_m: float) -> trimesh.Trimesh:
    keep = mesh.triangles_center[:, 2] < z_m
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def test_a_closed_mesh_is_kept_as_it_is() -> None:
    box = _box()
    closed, repairs = close_mesh(box)
    assert closed is box and repairs == ""


def test_a_seam_of_duplicate_vertices_is_welded() -> None:
    box = _box()
    split = trimesh.Trimesh(box.triangles.reshape(-1, 3), np.arange(36).reshape(-1, 3),
                            process=False)  # every face its own vertices: all edges open
    assert not split.is_watertight and open_edges(split).boundary == 36
    closed, repairs = close_mesh(split)
    assert is_closed(closed) and repairs.startswith("welding (")
    assert closed.volume == pytest.approx(box.volume)


def test_a_crack_is_filled() -> None:
    box = _box(4e-5)  # every point of the missing triangle within 0.045 mm of the rest
    cracked = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    closed, repairs = close_mesh(cracked)
    assert is_closed(closed) and "hole filling" in repairs
    assert closed.volume == pytest.approx(box.volume, rel=1e-6)


def test_a_hole_whose_wall_is_not_known_is_refused() -> None:
    box = _box()  # a missing face 10 mm across: the filled patch's middle is 3.5 mm from the rest
    with pytest.raises(ValueError, match=r"move the surface \d\.\d+ mm \(> 0\.05 mm\)"):
        close_mesh(trimesh.Trimesh(box.vertices, box.faces[:-1], process=False))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.01)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[sphere.triangles_center[:, 2] < 0.008])
    with pytest.raises(ValueError, match="move the surface"):
        close_mesh(holed)
    assert MAX_DEVIATION_M == pytest.approx(5e-5)


def test_edges_of_more_than_two_faces_are_refused_with_their_count() -> None:
    a = _box()
    b = _box().apply_translation((0.02, 0.01, 0.0))  # touching a along one edge
    touching = trimesh.util.concatenate([a, b])
    touching.merge_vertices()
    assert open_edges(touching).non_manifold == 1
    with pytest.raises(ValueError, match="still open after welding: 0 edges of one face, "
                                         "1 edges shared by more than two faces"):
        close_mesh(touching)
