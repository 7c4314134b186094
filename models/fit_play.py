"""The lateral play of an assembled fit, on the real meshes and on the collision pieces.

``check_clearance`` says whether the convex pieces keep the hole at all; this says how much of
its clearance they keep. The held part is pulled back out of the assembled pose by a few
lifts along the opening's axis and, at each, slid sideways in a fan of directions (opening
frame) until it touches: the play is that slide. Measured on the meshes (Open3D signed
distances of surface samples, both ways) and on the pieces as MuJoCo collides them (its own
signed distances between convex geoms), the difference is what the decomposition costs the
fit: a hull that covers a concave stretch of a hole's wall narrows it, and a coarser
decomposition (fewer pieces, a faster step) narrows it more.

The meshes must be closed (a signed distance needs an inside); parts as released (no chamfer),
since a chamfer cut into the pieces only is not in the meshes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray

from estac.models.catalogue import InsertionObject, Refused
from estac.models.collision import CollisionGeometry, collision_geometry

Penetration = Callable[[NDArray], float]  # T_moved (4, 4) of the held part -> deepest overlap, m
Progress = Callable[[int, int, str], None]  # steps done, steps in all, what the last one was

LIFT_FRACTIONS = (0.0, 0.2, 0.4, 0.6, 0.8)  # of the depth: assembled, then pulled back out
DIRECTIONS = 8
MAX_PLAY_M = 2e-3  # the search range: a play this large means free
TOUCH_M = 1e-5  # overlap that counts as touching
INTERFERENCE_M = 1e-4  # an unslid overlap deeper than this is no graze: the parts interfere
RESOLUTION_M = 2e-6


@dataclass(frozen=True)
class FitPlay:
    """Play (m) of the held part at each lift (rows) and direction (columns)."""

    lifts_m: NDArray  # (L,) pulled back out from the assembled pose along the opening's axis
    directions_rad: NDArray  # (D,) azimuth of the slide about the opening's z, from its x
    mesh_m: NDArray  # (L, D) on the meshes (NaN where they interfere unslid: lateral_play_m)
    pieces_m: NDArray  # (L, D) on the collision pieces

    @property
    def narrowing_m(self) -> float:
        """The most play the pieces take away anywhere (0 when they keep it all)."""
        return max(0.0, float(np.nanmax(self.mesh_m - self.pieces_m)))

    @property
    def widening_m(self) -> float:
        """The most play the pieces add anywhere (0 when they add none)."""
        return max(0.0, float(np.nanmax(self.pieces_m - self.mesh_m)))


def lateral_play_m(
    penetration: Penetration,
    T_target_opening: NDArray,
    lifts_m: NDArray,
    directions_rad: NDArray,
    *,
    max_m: float = MAX_PLAY_M,
    touch_m: float = TOUCH_M,
    resolution_m: float = RESOLUTION_M,
    progress: Progress | None = None,
) -> NDArray:
    """(L, D) play: the longest slide (to ``resolution_m``, at most ``max_m``) in each
    direction at each lift before ``penetration`` grows by ``touch_m``; NaN at a lift where
    the unslid part already overlaps by more than ``INTERFERENCE_M``.

    Grows: the unslid part may overlap already (a hull that grazes it along a wall, a seat),
    and sliding along such a contact is play; sliding into it is not."""
    T = np.asarray(T_target_opening, dtype=float)
    x, y, z = T[:3, 0], T[:3, 1], T[:3, 2]
    iterations = int(np.ceil(np.log2(max_m / resolution_m)))

    def overlap_m(shift: NDArray) -> float:
        T_moved = np.eye(4)
        T_moved[:3, 3] = shift
        return penetration(T_moved)

    def slide_m(centre: NDArray, u: NDArray, limit_m: float) -> float:
        free, blocked = 0.0, max_m
        if not overlap_m(centre + max_m * u) > limit_m:
            return max_m
        for _ in range(iterations):
            mid = 0.5 * (free + blocked)
            touching = overlap_m(centre + mid * u) > limit_m
            free, blocked = (free, mid) if touching else (mid, blocked)
        return free

    play = np.full((len(lifts_m), len(directions_rad)), np.nan)
    for i, lift in enumerate(lifts_m):
        centre = lift * z
        base_m = overlap_m(centre)
        for j, phi in enumerate(directions_rad):
            if base_m <= INTERFERENCE_M:
                play[i, j] = slide_m(centre, np.cos(phi) * x + np.sin(phi) * y, base_m + touch_m)
            if progress is not None:
                progress(i * len(directions_rad) + j + 1, play.size,
                         f"lift {lift * 1e3:.1f} mm, {np.degrees(phi):.0f} deg")
    return play


def check_closed(held: trimesh.Trimesh, target: trimesh.Trimesh) -> None:
    """Refuse meshes a signed distance cannot be taken of (``ValueError`` naming the part)."""
    for name, mesh in (("held", held), ("target", target)):
        if not mesh.is_watertight:
            raise Refused(f"the {name} mesh is not closed: its play cannot be measured")


BOX_MARGIN_M = 1e-6  # around a mesh's box: beyond float32's rounding of the points


def mesh_penetration_of(
    held: trimesh.Trimesh, target: trimesh.Trimesh, samples: int = 20000, seed: int = 0
) -> Penetration:
    """Deepest overlap of the closed meshes with ``held`` moved: surface samples (and
    vertices) of each part against the other's signed distance."""
    import open3d as o3d

    check_closed(held, target)

    def scene(mesh: trimesh.Trimesh):
        s = o3d.t.geometry.RaycastingScene()
        s.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
        )
        return s

    def points(mesh: trimesh.Trimesh, seed: int) -> NDArray:
        return np.vstack([mesh.vertices, mesh.sample(samples, seed=seed)])

    held_scene, target_scene = scene(held), scene(target)
    held_points, target_points = points(held, seed), points(target, seed + 1)

    def depth(s, bounds: NDArray, p: NDArray) -> float:
        """Deepest point of ``p`` inside the scene's mesh. A point outside the mesh's box
        is outside the mesh: only those in the box are cast (the part's far side, the shaft
        above the socket), which is where the time goes."""
        in_box = ((p >= bounds[0] - BOX_MARGIN_M) & (p <= bounds[1] + BOX_MARGIN_M)).all(axis=1)
        if not in_box.any():
            return 0.0
        query = o3d.core.Tensor(p[in_box].astype(np.float32))
        return max(0.0, -float(s.compute_signed_distance(query).numpy().min()))

    def penetration(T_moved: NDArray) -> float:
        R, t = T_moved[:3, :3], T_moved[:3, 3]
        return max(depth(target_scene, target.bounds, held_points @ R.T + t),
                   depth(held_scene, held.bounds, (target_points - t) @ R))

    return penetration


ADMIT_LIFT_FRACTIONS = (0.2, 0.5, 0.8)  # of the depth; the seat itself may be a press fit
ADMIT_SAMPLES = 5000  # surface points a part: enough to find a missing hole, about a second


# The twin's contacts sink about 0.04 mm into a wall while wiggling (docs/simulation.md): a fit
# with less play than this is not resolved, however its pieces follow the meshes (00014: 0.01).
MIN_RESOLVED_PLAY_M = 5e-5
# At every lift the play is measured at (00062: 0.037 mm in its seat, 0.064 mm and more out of
# it); a lift where the meshes interfere unslid (a press-fit seat) is first_interference's.
RESOLVED_PLAY_LIFT_FRACTIONS = LIFT_FRACTIONS


def check_resolved_fit(obj: InsertionObject) -> None:
    """Refuse (``ValueError``) a fit with less play, at some lift from the seat out, than the
    twin's contacts resolve, and one whose meshes overlap at a lift out of the seat. The play
    (a few seconds to measure) is cached by the meshes' hashes and the lifts."""
    import json

    from estac.models.assets import user_cache_dir
    from estac.models.collision import mesh_hash

    lifts_m = np.array(RESOLVED_PLAY_LIFT_FRACTIONS) * obj.depth_m
    lifts_key = "-".join(f"{lift * 1e6:.0f}" for lift in lifts_m)
    key = f"{mesh_hash(obj.held_mesh)}-{mesh_hash(obj.target_mesh)}-{lifts_key}"
    path = user_cache_dir() / "fit" / f"{key}.json"
    try:
        cached = json.loads(path.read_text())
        play_m, lift_m = float(cached["least_play_m"]), float(cached["at_lift_m"])
        stuck_m = cached["interfering_lift_m"]
    except (OSError, ValueError, KeyError):
        penetration = mesh_penetration_of(obj.held_mesh, obj.target_mesh, ADMIT_SAMPLES)
        directions_rad = np.arange(DIRECTIONS) * 2 * np.pi / DIRECTIONS
        play = lateral_play_m(penetration, obj.T_target_opening, lifts_m, directions_rad)
        # a lift where the parts interfere unslid is all NaN: the seat may be a press fit,
        # a lift out of it may not (00726's meshes overlap by 7 mm at every lift)
        stuck = [float(lift) for lift, row in zip(lifts_m, play, strict=True)
                 if lift > 0 and np.isnan(row).all()]
        stuck_m = stuck[0] if stuck else None
        least_m = np.where(np.isnan(play), np.inf, play).min(axis=1)
        play_m, lift_m = float(least_m.min()), float(lifts_m[np.argmin(least_m)])
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(".tmp")
        partial.write_text(json.dumps({"least_play_m": play_m, "at_lift_m": lift_m,
                                       "interfering_lift_m": stuck_m}))
        partial.replace(path)
    if stuck_m is not None:
        raise Refused(
            f"{obj.object_id}: the socket does not admit the plug: {stuck_m * 1e3:.1f} mm out "
            f"of its seat the meshes still overlap by more than {INTERFERENCE_M * 1e3:.1f} mm")
    if play_m < MIN_RESOLVED_PLAY_M:
        where = f"{lift_m * 1e3:.1f} mm out of its seat" if lift_m > 0 else "in its seat"
        raise Refused(
            f"{obj.object_id}: a {play_m * 1e3:.3f} mm fit {where}, tighter than the twin's "
            f"contacts resolve ({MIN_RESOLVED_PLAY_M * 1e3:.2f} mm: they sink about 0.04 mm "
            "into a wall; docs/simulation.md)")


def first_interference(obj: InsertionObject) -> tuple[float, float] | None:
    """``(lift_m, overlap_m)`` at the first lift out of the assembled pose (along the
    opening's axis, ``ADMIT_LIFT_FRACTIONS`` of the depth) where the held part still overlaps
    the target by more than ``INTERFERENCE_M``, on the meshes; None when the socket admits
    the plug all the way."""
    penetration = mesh_penetration_of(obj.held_mesh, obj.target_mesh, ADMIT_SAMPLES)
    axis = np.asarray(obj.T_target_opening, dtype=float)[:3, 2]
    for fraction in ADMIT_LIFT_FRACTIONS:
        T_moved = np.eye(4)
        T_moved[:3, 3] = fraction * obj.depth_m * axis
        overlap_m = penetration(T_moved)
        if overlap_m > INTERFERENCE_M:
            return fraction * obj.depth_m, overlap_m
    return None


def pieces_penetration_of(geometry: CollisionGeometry) -> Penetration:
    """Deepest overlap of the convex pieces with the held ones moved, as MuJoCo collides
    them: its signed distance (GJK, EPA when they overlap) for every pair within reach."""
    import mujoco

    spec = mujoco.MjSpec()
    held_body = spec.worldbody.add_body()
    held_body.mocap = True
    for body, part, pieces in (
        (spec.worldbody, "target", geometry.target),
        (held_body, "held", geometry.held),
    ):
        for i, piece in enumerate(pieces):
            mesh = spec.add_mesh()
            mesh.name = f"{part}_{i}"
            mesh.uservert = np.asarray(piece.vertices, dtype=float).ravel().tolist()
            mesh.userface = np.asarray(piece.faces, dtype=int).ravel().tolist()
            geom = body.add_geom()
            geom.type = mujoco.mjtGeom.mjGEOM_MESH
            geom.meshname = mesh.name
    model = spec.compile()
    data = mujoco.MjData(model)
    n_target = len(geometry.target)
    held_ids, target_ids = (ids.ravel() for ids in np.meshgrid(
        np.arange(n_target, model.ngeom), np.arange(n_target), indexing="ij"))
    reach_m = 1e-3  # pairs farther apart than this cannot overlap at the slides asked for
    bound_m = model.geom_rbound[held_ids] + model.geom_rbound[target_ids] + reach_m

    def penetration(T_moved: NDArray) -> float:
        data.mocap_pos[0] = T_moved[:3, 3]
        mujoco.mju_mat2Quat(data.mocap_quat[0], np.ascontiguousarray(T_moved[:3, :3]).ravel())
        mujoco.mj_kinematics(model, data)
        # the pairs whose bounding spheres are within reach, all at once (00444: a million)
        gap_m = np.linalg.norm(data.geom_xpos[held_ids] - data.geom_xpos[target_ids], axis=1)
        near = np.flatnonzero(gap_m <= bound_m)
        deepest = 0.0
        for h, t in zip(held_ids[near], target_ids[near], strict=True):
            distance = mujoco.mj_geomDistance(model, data, int(h), int(t), reach_m, None)
            deepest = max(deepest, -distance)
        return deepest

    return penetration


def measure_fit_play(
    obj: InsertionObject,
    geometry: CollisionGeometry | None = None,
    *,
    lift_fractions: tuple[float, ...] = LIFT_FRACTIONS,
    directions: int = DIRECTIONS,
    samples: int = 20000,
    progress: Progress | None = None,
) -> FitPlay:
    """The play of ``obj`` (as released) on its meshes and on ``geometry`` (default: its
    collision pieces). ``progress`` counts the slides measured, meshes then pieces."""
    if obj.held_pieces and obj.target_pieces:
        raise ValueError(
            f"{obj.object_id}: its collision pieces are its construction, no decomposition"
        )
    if obj.chamfer_mm > 0:
        raise ValueError("measure the play as released (chamfer_mm 0): the meshes have none")
    geometry = geometry or collision_geometry(obj)
    lifts_m = np.asarray(lift_fractions, dtype=float) * obj.depth_m
    directions_rad = np.arange(directions) * 2 * np.pi / directions
    steps = len(lifts_m) * directions

    def stage(name: str, first: int) -> Progress | None:
        if progress is None:
            return None
        return lambda done, _total, detail: progress(first + done, 2 * steps, f"{name}: {detail}")

    mesh = mesh_penetration_of(obj.held_mesh, obj.target_mesh, samples)
    mesh_m = lateral_play_m(
        mesh, obj.T_target_opening, lifts_m, directions_rad, progress=stage("meshes", 0)
    )
    pieces_m = lateral_play_m(
        pieces_penetration_of(geometry), obj.T_target_opening, lifts_m, directions_rad,
        progress=stage("pieces", steps),
    )
    return FitPlay(lifts_m, directions_rad, mesh_m, pieces_m)
