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


def test_a_hole_beside_the_axis_is_split_back_to_its_wall() -> None:
    """A pin 10 mm off the opening's axis (00143, 01053: two pins, the axis between them):
    cuts through the axis keep the hole's near and far walls in one hull, which fills it;
    the cut along the axis parts them."""
    offset_m = 0.010
    socket = tube(0.002, 0.004, 0.010)
    socket.apply_translation([offset_m, 0.0, 0.0])
    pin = trimesh.creation.cylinder(radius=0.0017, height=0.010, sections=64)
    pin.apply_translation([offset_m, 0.0, 0.005])
    config = FitConfig()
    pieces = fit_pieces([socket.convex_hull], socket, pin, np.eye(4), config)

    pin_axis = np.c_[np.full(50, offset_m), np.zeros(50), np.linspace(0.0, 0.010, 50)]
    assert not any(_inside(p, pin_axis).any() for p in pieces)
    points = np.vstack([p.sample(2000, seed=i) for i, p in enumerate(pieces)])
    gap_m = np.hypot(points[:, 0] - offset_m, points[:, 1]) - 0.0017
    near = gap_m < config.reach_m
    allowed_m = np.maximum(config.tolerance_m, config.gap_fraction * gap_m)
    assert (signed_distance_of(socket)(points[near]) <= allowed_m[near] + 2e-5).all()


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


def cup(inner_m: float, outer_m: float, ceiling_m: float, height_m: float) -> trimesh.Trimesh:
    """A closed cup upside down (an inverse assembly's bore) along z: a blind hole from
    z = 0 up to a flat ceiling."""
    profile = [[0.0, ceiling_m], [inner_m, ceiling_m], [inner_m, 0.0], [outer_m, 0.0],
               [outer_m, height_m], [0.0, height_m]]
    mesh = trimesh.creation.revolve(np.array(profile), sections=32)
    assert mesh.is_watertight and mesh.volume > 0
    return mesh


def test_steps_lie_off_their_faces_on_the_empty_side() -> None:
    from estac.models.fitted_pieces import STEP_OFFSET_M, step_heights_m

    steps = step_heights_m(cup(0.005, 0.008, 0.010, 0.013), np.zeros(3), np.array([0, 0, 1.0]))
    assert steps == pytest.approx([-STEP_OFFSET_M, 0.010 - STEP_OFFSET_M,
                                   0.013 + STEP_OFFSET_M], abs=1e-7)


def test_a_bore_ceiling_is_parted_at_its_step() -> None:
    """A pin under a bore's flat ceiling: halving the pieces in depth would close in on the
    ceiling's corner only by the splits (00083: 0.1 mm still out after 8); a cut at the step
    parts it at once, and the fit is kept everywhere the pin can reach."""
    bore = cup(HOLE_RADIUS_M, 0.008, 0.010, 0.013)
    pin = trimesh.creation.cylinder(radius=PEG_RADIUS_M, height=0.010, sections=64)
    pin.apply_translation([0.0, 0.0, 0.005 - 1e-4])  # its end 0.1 mm under the ceiling
    config = FitConfig()
    pieces = fit_pieces([bore.convex_hull], bore, pin, np.eye(4), config)

    assert len(pieces) <= 2**config.max_splits
    distance = signed_distance_of(bore)
    points = np.vstack([p.sample(2000, seed=i) for i, p in enumerate(pieces)])
    gap_m = np.array([np.hypot(points[:, 0], points[:, 1]) - PEG_RADIUS_M,
                      points[:, 2] - (0.010 - 1e-4)]).max(axis=0)
    near = gap_m < config.reach_m
    allowed_m = np.maximum(config.tolerance_m, config.gap_fraction * np.maximum(gap_m, 0.0))
    assert (distance(points[near]) <= allowed_m[near] + 2e-5).all()


def test_a_piece_holding_no_material_is_dropped() -> None:
    """A hull CoACD left beside the part, in the hole (00360's floor), covers nothing real."""
    socket = tube(HOLE_RADIUS_M, 0.012, HEIGHT_M)
    peg = trimesh.creation.cylinder(radius=PEG_RADIUS_M, height=HEIGHT_M, sections=64)
    peg.apply_translation([0.0, 0.0, HEIGHT_M / 2])
    stray = trimesh.creation.box([0.0003, 0.0003, 0.002])
    stray.apply_translation([HOLE_RADIUS_M - 0.0003, 0.0, 0.005])  # in the gap, off the wall
    assert fit_pieces([stray], socket, peg, np.eye(4)) == []


def test_a_sheet_thinner_than_a_micrometre_is_no_piece() -> None:
    from estac.models.fitted_pieces import MIN_THICKNESS_M, _hull

    square = np.array([[0, 0], [1e-3, 0], [0, 1e-3], [1e-3, 1e-3]], dtype=float)
    for thickness_m, kept in ((0.1 * MIN_THICKNESS_M, False), (10 * MIN_THICKNESS_M, True)):
        points = np.vstack([np.c_[square, np.zeros(4)], np.c_[square, np.full(4, thickness_m)]])
        assert (_hull(points) is not None) == kept
