"""Convex collision pieces for MuJoCo, and a check that they keep the real clearance.

MuJoCo collides each mesh geom as its convex hull, so a socket needs a convex decomposition.
Parametric objects and locks carry their pieces by construction. AutoMate and user meshes are
decomposed by CoACD, plugs too (none is convex; docs/simulation.md: threshold 0.02, preprocessing
off; 24-35 s per assembly), cached on disk in the user cache dir keyed by mesh hash and CoACD
parameters. The pieces of the part with the opening are then split back to its wall where they
bridge it (``estac.models.fitted_pieces``: CoACD alone kept 2-88% of the paper's five fits'
play), and the chamfer is cut into the pieces (models.chamfer); that result is cached as well,
keyed by the fitting, the chamfer and the catalogue's opening frame, depth and inverse flag
(the fitting's axis and the chamfer's edges).

``check_clearance`` judges pieces with numpy alone: the assembled held part must not penetrate
the target, nor a lock's pins lifted as its bitting holds them, beyond a tolerance; the held
part shifted sideways at the mouth must; and the axis line through the bore must be free.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from estac.core.isolated import ChildProcessCrashed, call_isolated
from estac.models.assets import user_cache_dir
from estac.models.catalogue import InsertionObject
from estac.models.fitted_pieces import FitConfig, fit_pieces, halfspaces_of, is_sheet

log = logging.getLogger(__name__)

CACHE_VERSION = "1"  # bump when the decomposition changes its output
GEOMETRY_VERSION = "10"  # bump when the fitting, chamfer or repair code changes its output


@dataclass(frozen=True)
class CoacdParams:
    threshold: float = 0.02  # concavity; 0.05 closes 00346's hole (docs/simulation.md)
    preprocess_mode: str = "off"  # "on" inflates volume and closes clearances
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.threshold < 1:
            raise ValueError(f"CoacdParams.threshold must be in (0, 1), got {self.threshold}")
        if self.preprocess_mode not in ("off", "on", "auto"):
            raise ValueError("CoacdParams.preprocess_mode must be 'off', 'on' or 'auto'")


@dataclass(frozen=True)
class CollisionGeometry:
    """Convex pieces of both parts, assembled frame, metres."""

    held: list[trimesh.Trimesh]
    target: list[trimesh.Trimesh]
    source: str  # "construction" or "coacd ... (cached|computed)"


def collision_geometry(
    obj: InsertionObject,
    *,
    params: CoacdParams | None = None,
    cache_dir: Path | None = None,
    fitted: bool = True,
) -> CollisionGeometry:
    """The object's convex pieces: its construction, or CoACD, fitted to the opening (unless
    ``fitted`` is False: the baseline ``estac-bench sim`` compares with), chamfered (cached).
    A fit tighter than the twin's contacts resolve is a ``ValueError`` (``check_resolved_fit``)."""
    if obj.held_pieces and obj.target_pieces:
        return CollisionGeometry(list(obj.held_pieces), list(obj.target_pieces), "construction")
    from estac.models.fit_play import check_resolved_fit

    check_resolved_fit(obj)  # a fit tighter than the contacts resolve is refused
    params = params or CoacdParams()
    cache = (cache_dir or user_cache_dir()) / "collision"
    key = _key(
        GEOMETRY_VERSION,
        mesh_hash(obj.held_mesh),
        mesh_hash(obj.target_mesh),
        asdict(params),
        asdict(FitConfig()) if fitted else "unfitted",
        obj.chamfer_mm,
        # the fitting's axis and the chamfer's edges come from these (the catalogue's code)
        np.round(obj.T_target_opening, 9).tolist(), round(obj.depth_m, 9), obj.inverse,
    )
    hit = (cache / f"{key}.npz").is_file()

    def compute() -> list[trimesh.Trimesh]:
        from estac.models.chamfer import chamfer_pieces, mesh_edges

        if obj.chamfer_mm > 0:  # cut into the pieces as released, cached under their own key
            released = collision_geometry(replace(obj, chamfer_mm=0.0), params=params,
                                          cache_dir=cache_dir, fitted=fitted)
            target_edge, held_edge = mesh_edges(obj)
            held = chamfer_pieces(released.held, held_edge, obj.chamfer_mm * 1e-3)
            target = chamfer_pieces(released.target, target_edge, obj.chamfer_mm * 1e-3)
            return [*held, _SEPARATOR, *target]
        held = decompose(obj.held_mesh, params, cache, f"{obj.object_id}'s held part")
        target = decompose(obj.target_mesh, params, cache, f"{obj.object_id}'s target")
        if fitted:
            held, target = _fitted_to_the_opening(obj, held, target)
        target = trim_overlaps(held, target, obj.target_mesh)
        held = trim_overlaps(target, held, obj.held_mesh)  # a bore's hulls around a post
        return [*held, _SEPARATOR, *target]

    pieces = _cached(cache / f"{key}.npz", compute)
    split = next(i for i, p in enumerate(pieces) if len(p.faces) == 0)
    source = (f"coacd threshold={params.threshold} {'fitted' if fitted else 'unfitted'} "
              f"chamfer_mm={obj.chamfer_mm} ")
    source += "(cached)" if hit else "(computed)"
    return CollisionGeometry(pieces[:split], pieces[split + 1 :], source)


_SEPARATOR = trimesh.Trimesh()  # marks the held/target boundary in one cache file


def _fitted_to_the_opening(
    obj: InsertionObject, held: list[trimesh.Trimesh], target: list[trimesh.Trimesh]
) -> tuple[list[trimesh.Trimesh], list[trimesh.Trimesh]]:
    """Both parts' pieces split back to their walls near the other part. Each part may stand
    out by a tenth of the gap, so together they keep at least 80% of it. The inserted part's
    hulls mostly cover convex shafts and are left whole (00021's plug is the exception: one
    hull bulged 0.21 mm and took a third of the play). The catalogue's meshes are closed
    (``load_mesh_m``), as the signed distance needs."""
    return (fit_pieces(held, obj.held_mesh, obj.target_mesh, obj.T_target_opening),
            fit_pieces(target, obj.target_mesh, obj.held_mesh, obj.T_target_opening))


def decompose(
    mesh: trimesh.Trimesh, params: CoacdParams, cache: Path, part: str
) -> list[trimesh.Trimesh]:
    """CoACD convex pieces of ``mesh``, cached by mesh hash and parameters. CoACD runs in a
    child process (``estac.core.isolated``): a crash in it raises ``ChildProcessCrashed``
    naming ``part`` ("00015's target") instead of killing this process.

    CoACD segfaults on some closed meshes without its manifold preprocessing (00426's
    socket, at any seed or threshold). Such a part is decomposed again with the
    preprocessing CoACD chooses ("auto"), which inflates the pieces; the fitting cuts them
    back to the wall, and the play survey measures what is kept.

    CoACD leaves flat hulls on some parts' planar faces (01092's socket: 292 of 1513); they
    are dropped (``is_sheet``): they hold no material, and MuJoCo refuses to compile them.

    CoACD's tree search without preprocessing does not end on a mesh with pinched vertices
    (00480's socket: not done after 33 min, the one such part of the 200 AutoMate parts; with
    "auto", 81 s). Such a mesh goes to "auto" at once."""
    path = cache / f"coacd-{_key(mesh_hash(mesh), asdict(params))}.npz"

    def run(run_params: CoacdParams) -> list[NDArray]:
        return call_isolated(_coacd_hull_points, np.asarray(mesh.vertices),
                             np.asarray(mesh.faces), run_params,
                             what=f"CoACD decomposing {part}")

    def compute() -> list[trimesh.Trimesh]:
        log.info("CoACD decomposition of %s, %d faces (tens of seconds)", part, len(mesh.faces))
        pinched = pinched_vertices(mesh) if params.preprocess_mode == "off" else 0
        if pinched:
            log.warning("%s has %d pinched vertices: CoACD with its manifold preprocessing",
                        part, pinched)
            hulls = run(replace(params, preprocess_mode="auto"))
        else:
            try:
                hulls = run(params)
            except ChildProcessCrashed as exc:
                if params.preprocess_mode != "off":
                    raise
                log.warning("%s; again with CoACD's manifold preprocessing", exc)
                hulls = run(replace(params, preprocess_mode="auto"))
        return [trimesh.convex.convex_hull(points) for points in hulls]

    return [p for p in _cached(path, compute) if not is_sheet(p.volume, p.area)]


def pinched_vertices(mesh: trimesh.Trimesh) -> int:
    """How many vertices of ``mesh`` join faces that share no edge around them (Open3D's
    non-manifold vertices): two solids touching at a point, or a surface folded onto itself."""
    import open3d as o3d

    legacy = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices)),
                                       o3d.utility.Vector3iVector(np.asarray(mesh.faces)))
    return len(legacy.get_non_manifold_vertices())


def _coacd_hull_points(vertices: NDArray, faces: NDArray, params: CoacdParams) -> list[NDArray]:
    """The vertices of each CoACD piece (run in the child process)."""
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), threshold=params.threshold,
                            preprocess_mode=params.preprocess_mode, seed=params.seed)
    return [np.asarray(points) for points, _ in parts]


def trim_overlaps(
    held: list[trimesh.Trimesh],
    target: list[trimesh.Trimesh],
    target_mesh: trimesh.Trimesh,
    margin_m: float = 2e-5,
) -> list[trimesh.Trimesh]:
    """Clip ``target`` pieces (of ``target_mesh``) whose hulls bulge into the ``held`` pieces.

    A hull can cover a concave stretch of the real surface (a hole's wall) and so overlap the
    plug although the meshes do not. Each such piece is cut by a plane just clear of the held
    piece it overlaps: horizontal-radial (a wall) or vertical (a floor), whichever keeps the
    most of the real target surface inside the piece; a piece spanning too wide an arc for one
    plane is first split into angular sectors. A cut that would remove more than 5 % of the
    real surface is not made (``check_clearance`` then reports the overlap). The roles swap
    for a bore in the held part around a post.
    """
    from estac.models.automate import surface_points
    from estac.models.chamfer import sectors

    real = surface_points(target_mesh)
    held_convex = [_Convex(p) for p in held]  # once: 00444's 1100 held pieces x its target's
    out: list[trimesh.Trimesh] = []
    for piece in target:
        todo = [piece]
        for h in held_convex:
            kept: list[trimesh.Trimesh] = []
            for part in todo:
                trimmed = _trim(part, h, real, margin_m)
                if trimmed is _UNTRIMMED:
                    sector_parts = sectors(part, h.points[:, :2].mean(axis=0))
                    results = [_trim(s, h, real, margin_m) for _, s in sector_parts]
                    if any(r is _UNTRIMMED for r in results):
                        log.warning("a target piece overlaps the held part, cannot trim it")
                        kept.append(part)
                    else:
                        kept += [r for r in results if r is not None]
                elif trimmed is not None:
                    kept.append(trimmed)
            todo = kept
        out += todo
    return out


_UNTRIMMED = trimesh.Trimesh()  # _trim's answer when no plane keeps the real surface


def _trim(
    piece: trimesh.Trimesh, held: _Convex, real: NDArray, margin_m: float
) -> trimesh.Trimesh | None:
    """``piece`` cut clear of ``held`` (None: nothing left), itself if they do not overlap,
    or ``_UNTRIMMED``."""
    from estac.models.chamfer import clip_convex

    lo, hi = piece.bounds
    if (hi < held.lo).any() or (lo > held.hi).any():
        return piece
    t = _Convex(piece)
    if not _overlap(t, held) > margin_m:
        return piece
    inside = real[t.depth(real) > -1e-5]
    cut = _best_cut(inside, held, margin_m) if len(inside) else None
    return _UNTRIMMED if cut is None else clip_convex(piece, *cut)


def _overlap(a: _Convex, b: _Convex) -> float:
    if (a.hi < b.lo).any() or (a.lo > b.hi).any():
        return 0.0
    return max(float(a.depth(b.points).max()), float(b.depth(a.points).max()))


def _best_cut(inside: NDArray, held: _Convex, margin_m: float) -> tuple[NDArray, NDArray] | None:
    """(point, normal) of the plane clear of ``held`` keeping most of ``inside``."""
    radial = inside.mean(axis=0) - held.points.mean(axis=0)
    radial[2] = 0.0
    candidates = [np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])]
    if np.linalg.norm(radial) > 1e-9:
        candidates.insert(0, radial / np.linalg.norm(radial))
    best: tuple[float, NDArray, NDArray] | None = None
    for n in candidates:
        offset = float((held.points @ n).max()) + margin_m
        kept = float(np.mean(inside @ n >= offset - 1e-5))
        if best is None or kept > best[0]:
            best = (kept, n * offset, -n)
    if best is None or best[0] < 0.95:
        return None
    return best[1], best[2]


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    digest = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


def _key(*parts: object) -> str:
    return hashlib.sha256(repr((CACHE_VERSION, *parts)).encode()).hexdigest()[:24]


def _cached(path: Path, compute: Callable[[], list[trimesh.Trimesh]]) -> list[trimesh.Trimesh]:
    """Pieces from ``path`` (npz of v0, f0, v1, f1, ...), else computed and stored there."""
    if path.is_file():
        try:
            with np.load(path) as data:
                count = len(data.files) // 2
                return [
                    trimesh.Trimesh(data[f"v{i}"], data[f"f{i}"], process=False)
                    for i in range(count)
                ]
        except (OSError, ValueError, KeyError) as exc:
            log.warning("ignoring unreadable cache file %s: %s", path, exc)
    pieces = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for i, p in enumerate(pieces):
        arrays[f"v{i}"] = np.asarray(p.vertices, dtype=np.float64).reshape(-1, 3)
        arrays[f"f{i}"] = np.asarray(p.faces, dtype=np.int64).reshape(-1, 3)
    partial = path.with_suffix(".tmp.npz")
    np.savez(partial, **arrays)
    partial.replace(path)  # atomic: parallel runs never read a half-written file
    return pieces


@dataclass(frozen=True)
class ClearanceReport:
    assembled_penetration_m: float  # deepest overlap, held part assembled (want <= tol)
    offset_penetration_m: float  # shifted sideways and pushed straight in (want > tol)
    axis_blocked_m: float  # length of the opening's line inside material (want ~0)
    tolerance_m: float

    @property
    def ok(self) -> bool:
        return (
            self.assembled_penetration_m <= self.tolerance_m
            and self.offset_penetration_m > self.tolerance_m
            and self.axis_blocked_m <= self.tolerance_m
        )


def check_clearance(
    obj: InsertionObject,
    geometry: CollisionGeometry,
    *,
    tolerance_m: float = 1e-4,
    offset_m: float = 2e-3,
    path_steps: int = 12,
) -> ClearanceReport:
    """Does ``geometry`` keep the real hole? (module docstring).

    The shifted test moves the held part ``offset_m`` along +-x and +-y of the opening and
    pushes it straight in from the mouth to full depth in ``path_steps`` steps; the report
    keeps, for the least blocked direction, the deepest overlap met on the way.
    """
    T = np.asarray(obj.T_target_opening)
    x, y, z = T[:3, 0], T[:3, 1], T[:3, 2]
    held = [_Convex(p) for p in geometry.held]
    target = [_Convex(p) for p in geometry.target]
    assembled = _penetration(held, [*target, *_assembled_pins(obj)], np.eye(4))
    lifts = np.linspace(obj.depth_m, 0.0, path_steps)
    offset = min(
        max(_penetration(held, target, _translation(z * lift + d * offset_m)) for lift in lifts)
        for d in (x, -x, y, -y)
    )
    # The opening's line: parallel to the axis through the inserted part's material nearest
    # the axis (the plug's core, a tube key's wall, an inverse assembly's post); the part
    # with the opening must leave it free over the depth.
    filler, bored = (target, held) if obj.inverse else (held, target)
    tip = obj.T_target_tip[:3, 3]
    points = np.vstack([f.points for f in filler])
    along = (points - tip) @ z
    radial = np.linalg.norm((points - tip) - np.outer(along, z), axis=1)
    engaged = (along > 0) & (along < obj.depth_m)
    start = points[engaged][np.argmin(radial[engaged])] if engaged.any() else tip
    start = start - ((start - tip) @ z) * z
    s = np.linspace(0.2e-3, obj.depth_m - 0.2e-3, 200)
    line = start + np.outer(s, z)
    inside = np.zeros(len(s), dtype=bool)
    for piece in bored:
        inside |= piece.depth(line) > 0
    blocked = float(inside.mean() * (s[-1] - s[0]))
    return ClearanceReport(assembled, offset, blocked, tolerance_m)


def _assembled_pins(obj: InsertionObject) -> list[_Convex]:
    """Each spring pin's capsule, lifted by ``lift_assembled_m`` as the inserted key holds it."""
    pins = []
    for pin in obj.spring_pins:
        axis = np.asarray(pin.axis, dtype=float)
        capsule = trimesh.creation.capsule(
            height=pin.length_m - 2 * pin.radius_m, radius=pin.radius_m, count=[12, 12]
        )  # along z, centred on the origin
        T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis)
        T[:3, 3] = np.asarray(pin.tip_m) + (pin.lift_assembled_m + 0.5 * pin.length_m) * axis
        pins.append(_Convex(capsule.apply_transform(T)))
    return pins


class _Convex:
    """A convex piece as half-spaces, with surface samples for overlap tests."""

    def __init__(self, piece: trimesh.Trimesh, samples: int = 300) -> None:
        self.equations = halfspaces_of(piece)  # n . x + d <= 0 inside
        self.lo, self.hi = piece.bounds
        self.points = np.vstack([piece.vertices, piece.sample(samples, seed=0)])

    def depth(self, points: NDArray) -> NDArray:
        """How deep each point lies inside (<= 0: outside)."""
        out = np.full(len(points), -np.inf)
        near = ((points >= self.lo - 1e-9) & (points <= self.hi + 1e-9)).all(axis=1)
        if near.any():
            out[near] = -(points[near] @ self.equations[:, :3].T + self.equations[:, 3]).max(axis=1)
        return out


def penetration_m(geometry: CollisionGeometry, T_moved: NDArray) -> float:
    """Deepest overlap of the held pieces, moved by the rigid ``T_moved`` (4, 4) in the
    assembled frame, with the target pieces."""
    held = [_Convex(p) for p in geometry.held]
    target = [_Convex(p) for p in geometry.target]
    return _penetration(held, target, T_moved)


def _translation(shift: NDArray) -> NDArray:
    T = np.eye(4)
    T[:3, 3] = shift
    return T


def _penetration(held: Sequence[_Convex], target: Sequence[_Convex], T_moved: NDArray) -> float:
    """Deepest point of either part inside the other with the held part moved by ``T_moved``."""
    R, t = T_moved[:3, :3], T_moved[:3, 3]
    deepest = 0.0
    for h in held:
        moved = h.points @ R.T + t
        lo, hi = moved.min(axis=0), moved.max(axis=0)
        for g in target:
            if (hi < g.lo).any() or (lo > g.hi).any():
                continue
            deepest = max(deepest, float(g.depth(moved).max()))
            deepest = max(deepest, float(h.depth((g.points - t) @ R).max()))
    return deepest
