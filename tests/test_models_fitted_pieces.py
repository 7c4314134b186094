"""Pieces split back to the real wall: a tube's hull (its hole filled) becomes pieces that keep
the hole, to the tolerance, where a peg in it can reach."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from estac.models.fitted_pieces import (
    FitConfig,
    fit_pieces,
    material_points,
    signed_distance_of,
)

HOLE_RADIUS_M = 0.005
PEG_RADIUS_M = 0.0045  # 0.5 mm of radial play
HEIGHT_M = 0.015


def tube(inner_m: float, outer_m: float, height_m: float, sides: int = 48) -> trimesh.Trimesh:
    """A closed tube (a socket with a through hole) along z, base at z = 0."""
    angle = np.arange(sides) * 2 * np.pi / sides
    ring = np.c_[np.cos(angle), np.sin(angle)]
    rings = [(outer_m, 0.0), (outer_m, height_m), (inner_m, height_m), (inner_m, 0.0)]
    vertices = np.vstack([np.c_[ring * r, np.full(sides, z)] for r, z in rings])
    faces = []
    for k in range(4):  # outer wall, top, inner wall, bottom: quads between successive rings
        p, q = k * sides, ((k + 1) % 4) * sides
        for i in range(sides):
            j = (i + 1) % sides
            faces += [[p + i, p + j, q + j], [p + i, q + j, q + i]]
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    trimesh.repair.fix_normals(mesh)
    assert mesh.is_watertight
    return mesh


def _inside(piece: trimesh.Trimesh, points: NDArray) -> NDArray:
    planes = ConvexHull(piece.vertices).equations
    return (points @ planes[:, :3].T + planes[:, 3] <= 1e-9).all(axis=1)


def test_a_filled_hole_is_split_back_to_its_wall() -> None:
    socket = tube(HOLE_RADIUS_M, 0.012, HEIGHT_M)
    peg = trimesh.creation.cylinder(radius=PEG_RADIUS_M, height=HEIGHT_M, sections=64)
    peg.apply_translation([0.0, 0.0, HEIGHT_M / 2])
    config = FitConfig()
    pieces = fit_pieces([socket.convex_hull], socket, peg, np.eye(4), config)

    assert 8 <= len(pieces) <= 2**config.max_splits
    distance = signed_distance_of(socket)
    points = np.vstack([p.sample(2000, seed=i) for i, p in enumerate(pieces)])
    near_wall = np.hypot(points[:, 0], points[:, 1]) < HOLE_RADIUS_M + 1e-3
    gap_m = np.hypot(points[:, 0], points[:, 1]) - PEG_RADIUS_M
    allowed_m = np.maximum(config.tolerance_m, config.gap_fraction * gap_m)
    # the sampled excess may exceed what the splitting saw by its samples' spacing
    assert (distance(points[near_wall]) <= allowed_m[near_wall] + 2e-5).all()
    # the hole is open again: the peg's axis line is outside every piece
    axis = np.c_[np.zeros(50), np.zeros(50), np.linspace(0.0, HEIGHT_M, 50)]
    assert not any(_inside(p, axis).any() for p in pieces)
    # and the material is still covered: points inside the tube's wall lie in a piece
    rng = np.random.default_rng(0)
    radius = rng.uniform(HOLE_RADIUS_M + 2e-4, 0.0118, 300)
    angle = rng.uniform(0, 2 * np.pi, 300)
    wall = np.c_[radius * np.cos(angle), radius * np.sin(angle), rng.uniform(1e-4, 0.0149, 300)]
    covered = np.zeros(len(wall), dtype=bool)
    for piece in pieces:
        covered |= _inside(piece, wall)
    assert covered.all()


def test_pieces_far_from_the_other_part_keep_their_hulls() -> None:
    socket = tube(HOLE_RADIUS_M, 0.012, HEIGHT_M)
    far_peg = trimesh.creation.box([0.002] * 3)
    far_peg.apply_translation([0.05, 0.0, 0.0])
    hull = socket.convex_hull
    assert fit_pieces([hull], socket, far_peg, np.eye(4)) == [hull]


def test_material_points_are_the_solid_clipped_to_the_cell() -> None:
    cube = trimesh.creation.box([0.01] * 3)
    cell = trimesh.creation.box([0.01] * 3)
    cell.apply_translation([0.005, 0.002, 0.0])  # overlaps the cube's +x half, shifted in y
    points = material_points(np.asarray(cube.triangles), cell, signed_distance_of(cube))
    hull = trimesh.convex.convex_hull(points)
    assert hull.volume == pytest.approx(0.005 * 0.008 * 0.01, rel=1e-6)


@pytest.mark.parametrize(("field", "value"), [("tolerance_m", 0.0), ("reach_m", -1.0),
                                               ("gap_fraction", 1.0), ("max_splits", -1)])
def test_fit_config_is_checked(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field.split("_")[0]):
        FitConfig(**{field: value})


def test_half_spaces_come_from_the_faces_and_skip_degenerate_ones() -> None:
    from estac.models.fitted_pieces import halfspaces_of

    box = trimesh.creation.box(extents=(0.002, 0.002, 0.002))
    sliver = trimesh.Trimesh(np.vstack([box.vertices, [[0.001, 0.001, 0.001]]]),
                             np.vstack([box.faces, [[0, 0, 8]]]), process=False)  # no area
    planes = halfspaces_of(sliver)
    assert len(planes) == 12 and np.allclose(np.linalg.norm(planes[:, :3], axis=1), 1.0)
    inside = np.array([[0.0, 0.0, 0.0], [0.0009, -0.0009, 0.0]])
    outside = np.array([[0.0011, 0.0, 0.0], [0.0, 0.0, -0.0015]])
    assert (inside @ planes[:, :3].T + planes[:, 3] <= 0).all()
    assert ((outside @ planes[:, :3].T + planes[:, 3]).max(axis=1) > 0).all()
