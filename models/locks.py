"""Locks L1-L4: our own parametric designs after the paper's four lock types.

All four share one frame: the lock's front face at ``FACE_Z``, the keyway's mouth centred on
the z axis, the key inserted along -z; the key's flat head (the sensor's view) spans the x = 0
plane and the pads grip it across x. Sizes follow common hardware (mm): 2.0 mm blades in
2.3 mm keyways, 4 mm pin spacing, a 9.5 mm tubular key. Everything is built from convex
pieces; pins that a key must lift are ``SpringPin``s (slide joints in the scene).

- L1 pin-tumbler: a warded keyway (three bands offset sideways, so only the right profile
  enters), five spring-loaded pins from above that the bitting lifts to different heights,
  the face rising away from the keyway (it slopes toward the opening).
- L2 dimpled: a raised keyhole (a boss whose face falls away from the keyway), a flat key
  with dimples on both sides, three spring-loaded side pins per side.
- L3 tubular: an annular opening between a housing bore and a core post, a flat face, a nub
  on the key that fits one slot (orientation about the axis matters), seven axial pins that
  the cut end of the tube pushes in; a mounting lug on the slot's side, below the face, as
  cam locks carry (the slot alone is too small a cue for a camera at 20-40 cm). Its round
  walls have 16 sides (see ``_l3_tubular``).
- L4 disc-detainer: a half-round key in a D-shaped keyway, the face sloping toward the
  opening. Simplified: the rotating detainer discs are not modelled (static keyway).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np
import trimesh

from estac.models.automate import grasp_frame
from estac.models.catalogue import InsertionObject, SpringPin, Symmetry
from estac.models.chamfer import RoundEdge, chamfer_pieces, clip_convex
from estac.models.parametric import (
    MM,
    Pieces,
    bore,
    box,
    hull,
    parametric_object,
    peg,
    polygon_outline,
    square_outline,
)

FACE_Z = 30.0 * MM  # the lock's front face (keyway mouth) above its base
# bevels on key tips and keyway mouths: 0.3 mm as first designed, 0.6 mm as identified on the
# paper's one-axis protocol and held out on the random one (docs/decisions.md, "The locks'
# bevel identified")
DEFAULT_CHAMFER_MM = 0.6
GEOMETRY_SOURCE = "parametric (estac lock design)"  # every lock's InsertionObject.geometry_source
CLEARANCE = 0.15 * MM  # key to keyway, per side
SHANK = 3.0 * MM  # blade length between the face and the head
# Light pin springs (0.02 N preload, 0.02 N per mm), calibrated: the ESC pushes with little
# more than the strain deadband's force (~0.5 N on the 5 N/mm gel, GraspCompliance), and the
# paper's ESC did insert real keys, so their pins resisted less than that, all five at once
# (L1's last 4 mm lift every pin over a ridge). With 0.15 N and 0.1 N/mm, or 0.05 N and
# 0.03 N/mm, the ESC stalled L1 aligned at 16-20 mm of 24 in 600-900 s; with these it inserts.
PIN_STIFFNESS_N_PER_M = 20.0
PIN_PRELOAD_N = 0.02
X, Y = np.eye(3)[0], np.eye(3)[1]


def _walled(
    lo: Sequence[float], hi: Sequence[float], side: Sequence[float], c: float
) -> trimesh.Trimesh:
    """A wall box beside the keyway, ``side`` the unit direction (+-x or +-y) from the keyway
    to the wall; the wall's top edge at the keyway is chamfered by c (45 degrees)."""
    piece = box(lo, hi)
    if c <= 0:
        return piece
    d = np.asarray(side, dtype=float)
    axis = int(np.argmax(np.abs(d)))
    sign = d[axis]
    point = np.zeros(3)
    point[axis] = (lo[axis] if sign > 0 else hi[axis]) + sign * c
    point[2] = hi[2]
    clipped = clip_convex(piece, point, (-d + [0.0, 0.0, 1.0]) / np.sqrt(2.0))
    return clipped if clipped is not None else piece


def _bevel_tip(pieces: Pieces, z_tip: float, c: float) -> Pieces:
    """Chamfer every blade piece's edges at the key tip by c (45 degrees, four sides)."""
    if c <= 0:
        return pieces
    out = []
    for piece in pieces:
        clipped: trimesh.Trimesh | None = piece
        for d in (X, -X, Y, -Y):
            extreme = piece.vertices @ d
            point = d * extreme.max() - d * c + [0.0, 0.0, z_tip]
            clipped = clip_convex(clipped, point, (d - [0.0, 0.0, 1.0]) / np.sqrt(2.0))
            if clipped is None:
                break
        out.append(clipped if clipped is not None else piece)
    return out


def _bezel(
    inner: tuple[float, float, float, float],
    outer: tuple[float, float, float, float],
    z_base: float,
    z_inner: float,
    z_outer: float,
) -> Pieces:
    """A frame around a rectangular opening (x0, y0, x1, y1) out to ``outer``, its top ramping
    from ``z_inner`` at the opening to ``z_outer`` at the rim: four convex trapezoids."""
    ix0, iy0, ix1, iy1 = inner
    ox0, oy0, ox1, oy1 = outer
    sides = (
        ((ix0, iy0), (ix1, iy0), (ox1, oy0), (ox0, oy0)),
        ((ix1, iy0), (ix1, iy1), (ox1, oy1), (ox1, oy0)),
        ((ix1, iy1), (ix0, iy1), (ox0, oy1), (ox1, oy1)),
        ((ix0, iy1), (ix0, iy0), (ox0, oy0), (ox0, oy1)),
    )
    pieces = []
    for a, b, c, d in sides:
        top = [(*a, z_inner), (*b, z_inner), (*c, z_outer), (*d, z_outer)]
        bottom = [(*p, z_base) for p in (a, b, c, d)]
        pieces.append(hull(top + bottom))
    return pieces


def _key_head(z0: float, thickness: float, width: float = 20 * MM, height: float = 22 * MM):
    """The key's flat head (bow), thickness across x, and the grasp on it."""
    head = box((-thickness / 2, -width / 2, z0), (thickness / 2, width / 2, z0 + height))
    centre = np.array([0.0, 0.0, z0 + height / 2])
    return head, grasp_frame(centre, 0, thickness)


def _pin(
    tip: Sequence[float],
    axis: Sequence[float],
    travel: float,
    lift: float,
    radius: float,
    length: float,
) -> SpringPin:
    return SpringPin(
        tip_m=(float(tip[0]), float(tip[1]), float(tip[2])),
        axis=(float(axis[0]), float(axis[1]), float(axis[2])),
        travel_m=travel,
        stiffness_n_per_m=PIN_STIFFNESS_N_PER_M,
        radius_m=radius,
        length_m=length,
        preload_n=PIN_PRELOAD_N,
        lift_assembled_m=lift,
    )


def _profile_prisms(
    breakpoints: Sequence[tuple[float, float]],
    cross: Callable[[float], list[tuple[float, float]]],
) -> Pieces:
    """Convex prisms between consecutive (z, h) breakpoints of a piecewise-linear profile;
    ``cross(h)`` gives the cross-section corners (x, y) at profile height h."""
    pieces = []
    for (za, ha), (zb, hb) in itertools.pairwise(breakpoints):
        pieces.append(hull([(*p, za) for p in cross(ha)] + [(*p, zb) for p in cross(hb)]))
    return pieces


def _l1_pin_tumbler(c: float) -> dict:
    """L1: Kwikset-like 5-pin cylinder, warded keyway 2.3 x 9 mm, 24 mm deep."""
    depth = 24.0 * MM
    z_tip, z_back = FACE_Z - depth, FACE_Z - depth - 0.5 * MM
    wx, y_lo, y_hi = 8.0 * MM, -8.0 * MM, 15.0 * MM  # body half width, bottom, top
    # keyway bands (y0, y1, x0, x1); the blade is each band shrunk by the clearance
    bands = [(-4.5, -1.5, -1.15, 0.35), (-1.5, 1.5, -0.35, 1.15), (1.5, 4.5, -1.15, 1.15)]
    bands = [tuple(v * MM for v in b) for b in bands]
    target: Pieces = [box((-wx, y_lo, 0.0), (wx, y_hi, z_back))]  # behind the keyway
    target.append(_walled((-wx, y_lo, z_back), (wx, bands[0][0], FACE_Z), -Y, c))
    for y0, y1, x0, x1 in bands:
        target.append(_walled((-wx, y0, z_back), (x0, y1, FACE_Z), -X, c))
        target.append(_walled((x1, y0, z_back), (wx, y1, FACE_Z), X, c))
    # above the keyway: pin chambers 3 x 3 mm at 4 mm spacing from 4 mm below the face
    pin_z = [FACE_Z - (4.0 + 4.0 * i) * MM for i in range(5)]
    ch, y_top = 1.5 * MM, bands[2][1]
    target.append(_walled((-wx, y_top, z_back), (-ch, y_hi, FACE_Z), Y, c))
    target.append(_walled((ch, y_top, z_back), (wx, y_hi, FACE_Z), Y, c))
    edges = [z_back, *[z for p in reversed(pin_z) for z in (p - ch, p + ch)], FACE_Z]
    for z0, z1 in zip(edges[0::2], edges[1::2], strict=True):
        target.append(_walled((-ch, y_top, z0), (ch, y_hi, z1), Y, c if z1 == FACE_Z else 0.0))
    # the face rises 2 mm towards the rim: it slopes toward the opening
    target += _bezel(
        (-1.15 * MM, -4.5 * MM, 1.15 * MM, 4.5 * MM),
        (-wx, y_lo, wx, y_hi),
        FACE_Z,
        FACE_Z,
        FACE_Z + 2.0 * MM,
    )
    # key: blade bands, then the bitting on the top band
    cl = CLEARANCE
    blade_top, y_rest = 4.3 * MM, 1.8 * MM
    cuts = [2.3 * MM, 3.4 * MM, 2.8 * MM, 3.9 * MM, 2.6 * MM]
    z_shank = FACE_Z + SHANK
    (a0, a1, ax0, ax1), (b0, b1, bx0, bx1), (c0, _, cx0, cx1) = bands
    blade = [
        box((ax0 + cl, a0 + 0.2 * MM, z_tip), (ax1 - cl, a1 - cl, z_shank)),
        box((-0.2 * MM, a1 - 2 * cl, z_tip), (0.2 * MM, a1 + 2 * cl, z_shank)),
        box((bx0 + cl, b0 + cl, z_tip), (bx1 - cl, b1 - cl, z_shank)),
        box((-0.2 * MM, b1 - 2 * cl, z_tip), (0.2 * MM, b1 + 2 * cl, z_shank)),
    ]
    profile = [(z_tip, 1.75 * MM)]
    for z_pin, cut in zip(reversed(pin_z), reversed(cuts), strict=True):
        half = 0.5 * MM
        peak = min(blade_top, cut + 1.5 * MM)
        profile += [
            (z_pin - half - (peak - cut), peak),
            (z_pin - half, cut),
            (z_pin + half, cut),
            (z_pin + half + (peak - cut), peak),
        ]
    profile += [(z_shank, blade_top)]
    profile = _monotone(profile)
    blade += _profile_prisms(
        profile, lambda h: [(cx0 + cl, c0 + cl), (cx1 - cl, c0 + cl), (cx0 + cl, h), (cx1 - cl, h)]
    )
    head, grasp = _key_head(z_shank, 2.0 * MM)
    pins = tuple(
        _pin((0.0, y_rest, z), Y, 3.5 * MM, cut - y_rest, 1.0 * MM, 8.0 * MM)
        for z, cut in zip(pin_z, cuts, strict=True)
    )
    return dict(
        held=[*_bevel_tip(blade, z_tip, c), head],
        target=target,
        depth=depth,
        grasp=grasp,
        pins=pins,
    )


def _monotone(profile: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Drop breakpoints that would step back in z (overlapping flanks of close cuts)."""
    out = [profile[0]]
    for z, h in profile[1:]:
        if z > out[-1][0] + 1e-9:
            out.append((z, h))
    return out


def _l2_dimpled(c: float) -> dict:
    """L2: a dimple-key cam lock: 2.4 x 7.5 mm flat key, dimples on both sides, raised keyhole."""
    depth = 18.0 * MM
    z_tip, z_back = FACE_Z - depth, FACE_Z - depth - 0.5 * MM
    kx, ky = 1.35 * MM, 3.9 * MM  # keyway half sizes
    wx, wy = 8.0 * MM, 8.0 * MM
    z_body = FACE_Z - 2.5 * MM  # the boss rises 2.5 mm above the rest of the face
    pin_z = [FACE_Z - (5.0 + 5.0 * i) * MM for i in range(3)]
    ch = 1.5 * MM  # side pin chambers 3 x 3 mm
    target: Pieces = [
        box((-wx, -wy, 0.0), (wx, wy, z_back)),
        _walled((-wx, -wy, z_back), (wx, -ky, z_body), -Y, 0.0),
        _walled((-wx, ky, z_back), (wx, wy, z_body), Y, 0.0),
    ]
    for s in (1.0, -1.0):  # side walls with chambers, each side
        xs = sorted((s * kx, s * wx))
        target.append(box((xs[0], -ky, z_back), (xs[1], -ch, z_body)))
        target.append(box((xs[0], ch, z_back), (xs[1], ky, z_body)))
        edges = [z_back, *[z for p in reversed(pin_z) for z in (p - ch, p + ch)], z_body]
        for z0, z1 in zip(edges[0::2], edges[1::2], strict=True):
            target.append(box((xs[0], -ch, z0), (xs[1], ch, z1)))
    # the raised keyhole: a boss whose top falls away from the keyway
    rim = 2.5 * MM
    for s in (1.0, -1.0):
        xs = sorted((s * kx, s * (kx + 1.0 * MM)))
        target.append(
            _walled((xs[0], -ky - 1.0 * MM, z_body), (xs[1], ky + 1.0 * MM, FACE_Z), s * X, c)
        )
        ys = sorted((s * ky, s * (ky + 1.0 * MM)))
        target.append(_walled((-kx, ys[0], z_body), (kx, ys[1], FACE_Z), s * Y, c))
    target += _bezel(
        (-kx - 1.0 * MM, -ky - 1.0 * MM, kx + 1.0 * MM, ky + 1.0 * MM),
        (-kx - 1.0 * MM - rim, -ky - 1.0 * MM - rim, kx + 1.0 * MM + rim, ky + 1.0 * MM + rim),
        z_body,
        FACE_Z,
        z_body,
    )
    # key: core slab, full skins above/below the pin band, dimpled skins in the pin band
    t, h = kx - CLEARANCE, ky - CLEARANCE
    core, band = 0.45 * MM, 1.2 * MM
    z_shank = FACE_Z + SHANK
    blade = [
        box((-t, -h, z_tip), (t, -band, z_shank)),
        box((-t, band, z_tip), (t, h, z_shank)),
        box((-core, -band, z_tip), (core, band, z_shank)),
    ]
    dimple_depth = [0.35 * MM, 0.6 * MM, 0.45 * MM]  # per pin, tip first
    x_rest = 0.4 * MM
    pins = []
    nose = 0.5 * MM  # the blade tapers to this half thickness at the tip, so the pins ride up
    for s in (1.0, -1.0):
        profile = [(z_tip, nose), (z_tip + 1.5 * MM, t)]
        for z_pin, dd in zip(reversed(pin_z), reversed(dimple_depth), strict=True):
            profile += [
                (z_pin - 0.8 * MM - dd, t),
                (z_pin - 0.8 * MM, t - dd),
                (z_pin + 0.8 * MM, t - dd),
                (z_pin + 0.8 * MM + dd, t),
            ]
        profile.append((z_shank, t))
        blade += _profile_prisms(
            _monotone(profile),
            lambda w, s=s: [(s * core, -band), (s * core, band), (s * w, -band), (s * w, band)],
        )
        for z_pin, dd in zip(reversed(pin_z), reversed(dimple_depth), strict=True):
            pins.append(
                _pin((s * x_rest, 0.0, z_pin), s * X, 1.5 * MM, t - dd - x_rest, 1.0 * MM, 4.0 * MM)
            )
    head, grasp = _key_head(z_shank, 2.4 * MM)
    return dict(
        held=[*_bevel_tip(blade, z_tip, c), head],
        target=target,
        depth=depth,
        grasp=grasp,
        pins=tuple(pins),
    )


def _l3_tubular(c: float) -> dict:
    """L3: a 7-pin tubular lock: 9.5 mm tube key (0.85 mm wall), nub at +x, flat face, a
    mounting lug at +x.

    Round walls have 16 sides here, not 32: the tube's end pressed on the face touches it in
    every sector, and at 32 sectors that made 60 contact points and a physics step 3x slower.
    Key and bore are polygons in phase, so the clearance stays even (0.15 mm).
    """
    depth = 10.0 * MM
    sides = 16
    step = 2 * np.pi / sides
    phase = -step / 2  # sector k centred on angle k * step; the nub's slot is sector 0
    r_key_out, r_key_in = 4.75 * MM, 3.9 * MM
    r_house, r_core = r_key_out + CLEARANCE, r_key_in - CLEARANCE
    z_annulus = FACE_Z - 18.0 * MM  # the annulus holds the pins behind the key's travel
    target: Pieces = [
        box((-12 * MM, -12 * MM, 0.0), (12 * MM, 12 * MM, z_annulus)),
        box((12 * MM, -6 * MM, 0.0), (20 * MM, 6 * MM, FACE_Z - 6.0 * MM)),  # the lug, at +x
        *bore(
            r_house,
            square_outline(12 * MM, 12 * MM),
            z_annulus,
            FACE_Z,
            chamfer_top_m=c,
            sides=sides,
            phase_rad=phase,
            pockets={0: r_house + 0.8 * MM},
        ),
        # corners on r_core / cos: flats at r_core, facing the tube's inner flats
        peg(r_core / np.cos(np.pi / sides), FACE_Z, z_annulus - 0.1 * MM, tip_chamfer_m=c,
            sides=sides),
    ]  # fmt: skip
    pin_sectors = [2, 4, 6, 8, 10, 12, 14]  # every 45 deg but the nub's
    cuts = [0.5 * MM, 1.3 * MM, 0.8 * MM, 1.6 * MM, 0.3 * MM, 1.0 * MM, 1.4 * MM]
    z_tip = FACE_Z - depth
    z_end = np.full(sides, z_tip)
    z_end[pin_sectors] += cuts
    z_shank = FACE_Z + SHANK
    outline = polygon_outline(r_key_out, sides, phase)
    tube = bore(r_key_in, outline, z_end, z_shank, sides=sides, phase_rad=phase)
    tube = chamfer_pieces(tube, RoundEdge((0.0, 0.0), z_tip, r_key_out, hole=False, up=False), c)
    tube = chamfer_pieces(tube, RoundEdge((0.0, 0.0), z_tip, r_key_in, hole=True, up=False), c)
    nub = box(  # fills its slot (a sector, 22.5 deg) but for about 1 deg of play each way
        (r_key_out - 0.1 * MM, -0.85 * MM, z_tip + c),
        (r_key_out + 0.6 * MM, 0.85 * MM, z_tip + 2.0 * MM),
    )
    head, grasp = _key_head(z_shank, 3.0 * MM)
    r_pin, z_rest = 0.5 * (r_key_in + r_key_out), FACE_Z - 8.0 * MM
    pins = tuple(
        _pin(
            (r_pin * np.cos(k * step), r_pin * np.sin(k * step), z_rest),
            (0.0, 0.0, -1.0),
            3.0 * MM,
            z_rest - (z_tip + cut),
            0.4 * MM,
            5.0 * MM,
        )
        for k, cut in zip(pin_sectors, cuts, strict=True)
    )
    return dict(held=[*tube, nub, head], target=target, depth=depth, grasp=grasp, pins=pins)


def _l4_disc_detainer(c: float) -> dict:
    """L4: a disc-detainer padlock's D-shaped keyway (5.8 mm) for a half-round key; the face
    rises 2 mm from the keyway to the rim."""
    depth = 20.0 * MM
    z_back = FACE_Z - depth - 0.5 * MM
    r_hole, flat_x, w = 2.9 * MM, 0.45 * MM, 9.0 * MM
    target: Pieces = [
        box((-w, -w, 0.0), (w, w, z_back)),
        *bore(r_hole, square_outline(w, w), z_back, FACE_Z, chamfer_top_m=c, rise_m=2.0 * MM),
        _walled(
            (flat_x, -r_hole - 0.1 * MM, z_back),
            (r_hole + 0.1 * MM, r_hole + 0.1 * MM, FACE_Z),
            X,
            c,
        ),
    ]
    z_tip, z_shank = FACE_Z - depth, FACE_Z + SHANK
    blade = peg(r_hole - CLEARANCE, z_tip, z_shank, tip_chamfer_m=c, clip_x_m=flat_x - CLEARANCE)
    head, grasp = _key_head(z_shank, 2.5 * MM)
    return dict(held=[blade, head], target=target, depth=depth, grasp=grasp, pins=())


# name, builder, the keyway's symmetry about the axis (by design: L2's dimple key is
# reversible, a half turn maps its keyway, pins and key onto themselves; the others fit one way)
_LOCKS: dict[str, tuple[str, Callable[[float], dict], Symmetry]] = {
    "L1": ("pin-tumbler lock", _l1_pin_tumbler, Symmetry(1)),
    "L2": ("dimpled-key cam lock", _l2_dimpled, Symmetry(2)),
    "L3": ("tubular cam lock", _l3_tubular, Symmetry(1)),
    "L4": ("disc-detainer padlock", _l4_disc_detainer, Symmetry(1)),
}


def build_lock(lock_id: str, *, chamfer_mm: float | None = None) -> InsertionObject:
    """Lock ``L1``-``L4``; ``chamfer_mm`` None: ``DEFAULT_CHAMFER_MM`` on key tip and mouth."""
    if lock_id not in _LOCKS:
        raise KeyError(f"unknown lock {lock_id!r}; locks: {', '.join(_LOCKS)}")
    title, build, symmetry = _LOCKS[lock_id]
    chamfer = DEFAULT_CHAMFER_MM if chamfer_mm is None else chamfer_mm
    parts = build(chamfer * MM)
    return parametric_object(
        object_id=lock_id,
        name=f"{lock_id} {title}",
        held=parts["held"],
        target=parts["target"],
        opening_m=(0.0, 0.0, FACE_Z),
        depth_m=parts["depth"],
        geometry_source=GEOMETRY_SOURCE,
        chamfer_mm=chamfer,
        symmetry=symmetry,
        kind="lock",
        grasp=parts["grasp"],
        spring_pins=parts["pins"],
    )
