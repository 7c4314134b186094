"""Parametric parts built from convex pieces, and the paper's five AutoMate ids as stand-ins.

Every part is a list of convex, closed trimesh pieces in the assembled frame (metres), so
MuJoCo collides them exactly as built and no decomposition is needed; chamfers are part of the
construction. Round walls are polygons whose flats lie on the nominal circle (holes never get
smaller than nominal, pegs never larger), so the nominal clearance is a lower bound.

The stand-ins follow the bounding boxes, diameters and depths published for the five
assemblies (``shared/automate/README.md`` beside the checkout); lobes, the flats' exact size and
other details the README does not give are simplified. They are labelled "stand-in" in name
and source.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from estac.models.automate import grasp_near_top, surface_points
from estac.models.catalogue import (
    STAND_IN,
    ChamferError,
    Grasp,
    InsertionObject,
    SpringPin,
    Symmetry,
    opening_frame,
)

SIDES = 32  # polygon sides of round walls (0.5 % radius error between flats and corners)

Pieces = list[trimesh.Trimesh]


def hull(points: ArrayLike) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, dtype=float))


def box(lo: Sequence[float], hi: Sequence[float]) -> trimesh.Trimesh:
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    corners = np.array(np.meshgrid(*zip(lo_a, hi_a, strict=True), indexing="ij")).reshape(3, -1)
    return hull(corners.T)


def inscribed_circle(radius_m: float, sides: int = SIDES) -> NDArray:
    """Polygon (sides, 2) inside the circle (its corners on it)."""
    phi = (np.arange(sides) + 0.5) * 2 * np.pi / sides
    return np.c_[np.cos(phi), np.sin(phi)] * radius_m


def peg(
    radius_m: float,
    z0: float,
    z1: float,
    *,
    tip_chamfer_m: float = 0.0,
    clip_x_m: float | None = None,
    sides: int = SIDES,
) -> trimesh.Trimesh:
    """A round peg from z0 (its tip) to z1 (above or below), the tip's edge chamfered at 45
    degrees. ``clip_x_m``: a flat on the +x side at that x (a D-shaped pin).
    """
    step = float(np.sign(z1 - z0)) * tip_chamfer_m

    def ring(r: float, z: float) -> NDArray:
        xy = inscribed_circle(r, sides)
        if clip_x_m is not None:
            xy[:, 0] = np.minimum(xy[:, 0], clip_x_m - (radius_m - r))
        return np.c_[xy, np.full(sides, z)]

    rings = [ring(radius_m, z1), ring(radius_m, z0 + step)]
    if tip_chamfer_m > 0:
        rings.append(ring(radius_m - tip_chamfer_m, z0))
    return hull(np.vstack(rings))


def bore(
    radius_m: float,
    outline: Callable[[float], float],
    z0: float | Sequence[float],
    z1: float,
    *,
    chamfer_top_m: float = 0.0,
    chamfer_bottom_m: float = 0.0,
    sides: int = SIDES,
    phase_rad: float = 0.0,
    pockets: dict[int, float] | None = None,
    rise_m: float = 0.0,
) -> Pieces:
    """A round hole of ``radius_m`` through material from z0 to z1, as ``sides`` convex sectors.

    ``outline(phi)`` is the distance from the axis to the outer boundary at angle ``phi`` (see
    ``square_outline``, ``round_outline``, ``polygon_outline``); the hole's top/bottom edges
    get 45-degree chamfers.
    Sector k spans ``phase_rad + [k, k + 1] * 2 pi / sides``; ``z0`` may be one value per sector
    (a tube key's cut end) and ``pockets`` maps sector indices to a larger inner radius (a slot).
    ``rise_m``: the top rises by that much from the hole to the outline (a face sloping toward
    the hole).
    """
    z0s = np.broadcast_to(np.asarray(z0, dtype=float), (sides,))
    pieces: Pieces = []
    for k in range(sides):
        r_in = (pockets or {}).get(k, radius_m) / np.cos(np.pi / sides)
        phis = phase_rad + np.array([k, k + 1]) * 2 * np.pi / sides
        points = []
        for phi in np.linspace(phis[0], phis[1], 5):
            u = np.array([np.cos(phi), np.sin(phi)])
            r_out = outline(phi)
            points += [(*(u * r_out), z0s[k]), (*(u * r_out), z1 + rise_m)]
        for phi in phis:
            u = np.array([np.cos(phi), np.sin(phi)])
            for r, z in (
                (r_in, z0s[k] + chamfer_bottom_m),
                (r_in + chamfer_bottom_m, z0s[k]),
                (r_in, z1 - chamfer_top_m),
                (r_in + chamfer_top_m, z1),
            ):
                points.append((*(u * r), z))
        pieces.append(hull(points))
    return pieces


def square_outline(half_x_m: float, half_y_m: float) -> Callable[[float], float]:
    """Outline of the rectangle |x| <= half_x, |y| <= half_y seen from its centre (sector
    pieces sample it at 5 angles, so a corner inside a sector is cut by at most its chord)."""
    return lambda phi: min(
        half_x_m / max(abs(np.cos(phi)), 1e-9), half_y_m / max(abs(np.sin(phi)), 1e-9)
    )


def round_outline(radius_m: float, sides: int = SIDES) -> Callable[[float], float]:
    return lambda phi: radius_m / np.cos(np.pi / sides)


def polygon_outline(
    flat_m: float, sides: int = SIDES, phase_rad: float = 0.0
) -> Callable[[float], float]:
    """Outline of the regular polygon with flats at ``flat_m`` and corners where ``bore``'s
    sectors meet (``phase_rad + k 2 pi / sides``): a tube wall of even thickness."""
    step = 2 * np.pi / sides
    return lambda phi: flat_m / np.cos((phi - phase_rad) % step - step / 2)


def assemble(pieces: Pieces) -> trimesh.Trimesh:
    """One mesh (disjoint closed shells) for rendering and pose estimation."""
    return trimesh.util.concatenate(pieces)


def parametric_object(
    *,
    object_id: str,
    name: str,
    held: Pieces,
    target: Pieces,
    opening_m: Sequence[float],
    depth_m: float,
    geometry_source: str,
    chamfer_mm: float,
    symmetry: Symmetry,
    kind: str = "parametric",
    inverse: bool = False,
    grasp: Grasp | None = None,
    spring_pins: tuple[SpringPin, ...] = (),
) -> InsertionObject:
    """An InsertionObject whose convex pieces are the construction; grasp near the held top."""
    held_mesh = assemble(held)
    if grasp is None:
        grasp = grasp_near_top(surface_points(held_mesh), np.asarray(opening_m[:2]))
    return InsertionObject(
        object_id=object_id,
        name=name,
        held_mesh=held_mesh,
        target_mesh=assemble(target),
        T_target_opening=opening_frame(opening_m),
        depth_m=depth_m,
        geometry_source=geometry_source,
        chamfer_mm=chamfer_mm,
        symmetry=symmetry,
        kind=kind,
        grasp=grasp,
        inverse=inverse,
        held_pieces=tuple(held),
        target_pieces=tuple(target),
        spring_pins=spring_pins,
    )


MM = 1e-3
HEAD_HEIGHT_M = 15 * MM  # the flat head the pads hold


def peg_in_hole(
    *,
    object_id: str,
    name: str,
    peg_diameter_m: float,
    hole_diameter_m: float,
    depth_m: float,
    chamfer_mm: float,
    geometry_source: str,
) -> InsertionObject:
    """A round peg with a flat head in a through hole of a square block ``depth_m`` tall."""
    if not 0 < peg_diameter_m < hole_diameter_m:
        raise ValueError(
            f"need 0 < peg diameter < hole diameter, got {peg_diameter_m * 1e3:g} mm and "
            f"{hole_diameter_m * 1e3:g} mm"
        )
    c = chamfer_mm * MM
    if c >= 0.5 * peg_diameter_m or c >= depth_m:
        raise ChamferError(f"{chamfer_mm:g} is too large for the peg (its radius or depth)")
    half_block = 0.5 * hole_diameter_m + max(5 * MM, hole_diameter_m)
    shaft_top = depth_m + 10 * MM
    half_head = (0.5 * peg_diameter_m, max(peg_diameter_m, 7.5 * MM))
    held = [
        peg(0.5 * peg_diameter_m, 0.0, shaft_top, tip_chamfer_m=c),
        box((-half_head[0], -half_head[1], shaft_top), (*half_head, shaft_top + HEAD_HEIGHT_M)),
    ]
    target = bore(
        0.5 * hole_diameter_m,
        square_outline(half_block, half_block),
        0.0,
        depth_m,
        chamfer_top_m=c,
    )
    return parametric_object(
        object_id=object_id,
        name=name,
        held=held,
        target=target,
        opening_m=(0.0, 0.0, depth_m),
        depth_m=depth_m,
        geometry_source=geometry_source,
        chamfer_mm=chamfer_mm,
        symmetry=Symmetry(4),
        kind="user",
    )


STAND_IN_SOURCE = f"{STAND_IN} (parametric, from the published AutoMate dimensions)"


def _pin_in_block(c: float) -> tuple[Pieces, Pieces, float, Symmetry]:
    """00015: a 6.3 mm pin with an 11.8 x 10.2 mm head into a 7.2 mm hole in a 25.2 mm cube."""
    held = [
        peg(3.15 * MM, 0.0, 35.0 * MM, tip_chamfer_m=c),
        box((-5.9 * MM, -5.1 * MM, 35.0 * MM), (5.9 * MM, 5.1 * MM, 43.1 * MM)),
    ]
    target = bore(3.6 * MM, square_outline(12.6 * MM, 12.6 * MM), 0.0, 25.4 * MM, chamfer_top_m=c)
    return held, target, 25.4 * MM, Symmetry(4)


def _long_pin_in_plate(c: float) -> tuple[Pieces, Pieces, float, Symmetry]:
    """00320: an 8.3 mm pin, 76 mm long, into a 9.2 mm hole in an 89.4 x 37.8 x 13.8 plate."""
    held = [peg(4.15 * MM, 0.0, 76.0 * MM, tip_chamfer_m=c)]
    target = _hole_in_offset_plate(4.6 * MM, (-61.9, -7.6), (27.5, 30.2), 13.8 * MM, c)
    return held, target, 13.8 * MM, Symmetry(1)


def _flatted_pin_in_plate(c: float) -> tuple[Pieces, Pieces, float, Symmetry]:
    """00346: a 7.4 mm pin with a flat (8.6 mm head) into an 8.5 mm hole in a 4.3 mm plate."""
    held = [
        peg(3.7 * MM, 0.0, 41.0 * MM, tip_chamfer_m=c, clip_x_m=3.1 * MM),
        peg(4.3 * MM, 41.0 * MM, 49.4 * MM, clip_x_m=3.1 * MM),
    ]
    target = _hole_in_offset_plate(4.25 * MM, (-35.0, -10.8), (23.2, 10.8), 4.3 * MM, c)
    return held, target, 4.3 * MM, Symmetry(1)


def _hole_in_offset_plate(
    radius_m: float,
    lo_mm: tuple[float, float],
    hi_mm: tuple[float, float],
    height_m: float,
    c: float,
) -> Pieces:
    """A plate spanning lo..hi (mm, x and y) with a round hole at the origin: a square block
    around the hole (sectors) and boxes for the rest of the plate."""
    lo, hi = np.asarray(lo_mm) * MM, np.asarray(hi_mm) * MM
    half = min(2.0 * radius_m, *-lo, *hi)
    if half < radius_m + 0.5 * MM:
        raise ValueError("the plate's edge is too close to the hole")
    pieces = bore(radius_m, square_outline(half, half), 0.0, height_m, chamfer_top_m=c)
    boxes = [((x0, lo[1]), (x1, hi[1])) for x0, x1 in ((lo[0], -half), (half, hi[0]))]
    boxes += [((-half, y0), (half, y1)) for y0, y1 in ((lo[1], -half), (half, hi[1]))]
    for (x0, y0), (x1, y1) in boxes:
        if x1 - x0 > 1e-6 and y1 - y0 > 1e-6:
            pieces.append(box((x0, y0, 0.0), (x1, y1, height_m)))
    return pieces


def _knob_on_post(c: float) -> tuple[Pieces, Pieces, float, Symmetry]:
    """00340 (inverse): a 29.6 mm knob with a 9.7 mm bore over an 8.4 mm post on a 73.7 mm base;
    the knob's lobes are simplified to a cylinder."""
    held = bore(4.85 * MM, round_outline(14.6 * MM), 14.7 * MM, 31.6 * MM, chamfer_bottom_m=c)
    target = [
        box((-36.85 * MM, -36.9 * MM, 0.0), (36.85 * MM, 36.9 * MM, 14.0 * MM)),
        peg(4.2 * MM, 37.8 * MM, 13.0 * MM, tip_chamfer_m=c),
    ]
    return held, target, (37.8 - 14.7) * MM, Symmetry(4)


def _part_on_boss(c: float) -> tuple[Pieces, Pieces, float, Symmetry]:
    """00296 (inverse): a 47.5 x 35.8 x 39.7 mm part with a 15.8 mm bore, 8.5 mm deep, over a
    14.9 mm tube boss on a 54.6 x 24.7 mm block."""
    z_bottom, z_bore_top, z_top = 18.7 * MM, 27.2 * MM, 58.4 * MM
    held = [
        *bore(
            7.9 * MM,
            square_outline(23.75 * MM, 17.9 * MM),
            z_bottom,
            z_bore_top,
            chamfer_bottom_m=c,
        ),
        box((-23.75 * MM, -17.9 * MM, z_bore_top), (23.75 * MM, 17.9 * MM, z_top)),
    ]
    boss_top = 26.0 * MM  # the boss is a tube; its inside never touches the blind bore
    target = [
        box((-27.3 * MM, -12.35 * MM, 0.0), (27.3 * MM, 12.35 * MM, 18.0 * MM)),
        peg(7.45 * MM, boss_top, 17.0 * MM, tip_chamfer_m=c),
    ]
    return held, target, boss_top - z_bottom, Symmetry(2)


_STAND_INS = {
    "00015": _pin_in_block,
    "00320": _long_pin_in_plate,
    "00340": _knob_on_post,
    "00346": _flatted_pin_in_plate,
    "00296": _part_on_boss,
}


def stand_in(object_id: str, *, chamfer_mm: float = 0.0) -> InsertionObject:
    """The parametric stand-in for one of the paper's five AutoMate ids."""
    build = _STAND_INS.get(object_id)
    if build is None:
        raise KeyError(f"no stand-in for {object_id!r}; stand-ins: {', '.join(_STAND_INS)}")
    held, target, depth_m, symmetry = build(chamfer_mm * MM)
    z_mouth = min(float(p.bounds[0, 2]) for p in held) + depth_m
    return parametric_object(
        object_id=object_id,
        name=f"AutoMate {object_id} ({STAND_IN})",
        held=held,
        target=target,
        opening_m=(0.0, 0.0, z_mouth),
        depth_m=depth_m,
        geometry_source=STAND_IN_SOURCE,
        chamfer_mm=chamfer_mm,
        symmetry=symmetry,
        inverse=object_id in ("00340", "00296"),
    )
