"""The object catalogue: insertion objects by id (AutoMate assemblies, locks, user files).

Frames: every object has one "assembled" frame (the AutoMate convention: metres, z up, the
target's base at z = 0, the held part inserted along -z). Both meshes are given in it, in the
assembled pose. ``T_target_opening`` places the opening frame in that frame: origin at the
centre of the opening's mouth, +z pointing out of the hole (so insertion moves along -z of
the opening frame), x and y in the face plane.

The held part's tip is its leading point on the insertion axis (for a plug its end face, for
the "inverse" assemblies 00340 and 00296, whose held part carries the bore, the bore's rim).
``depth_m`` is how far the tip travels from the mouth to the assembled pose, so the tip frame in
the assembled pose is the opening frame moved by ``depth_m`` along its -z (``T_target_tip``).
For an inverse assembly the mouth is the top of the post the bore slides over.

Ids: the paper's five AutoMate assemblies (``PAPER_IDS``), every other AutoMate id whose meshes
are found (``find_assets_dir``), and the locks ``L1``-``L4``. Without the AutoMate meshes the
paper ids are parametric stand-ins built from the published dimensions; their ``name`` and
``geometry_source`` say so.

Chamfers (``chamfer_mm``: 0 = as released, the paper used ``PAPER_CHAMFER_MM``) go on the
opening's edge and the held part's tip. Parametric objects and locks are built with them; for
mesh objects ``estac.models.collision`` cuts them into the convex collision pieces, and the visual
meshes stay as released (a 0.7 mm bevel is below what the camera resolves).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
import yaml
from numpy.typing import NDArray

from estac.models.assets import AUTOMATE_PLUG, AUTOMATE_SOCKET, user_cache_dir

log = logging.getLogger(__name__)

PAPER_IDS = ("00015", "00320", "00340", "00346", "00296")
LOCK_IDS = ("L1", "L2", "L3", "L4")
PAPER_CHAMFER_MM = 0.707  # the paper's chamfer on the contacting edges ("Ours")
STAND_IN = "stand-in"  # marker in geometry_source and name of parametric stand-ins
ASSETS_ENV = "ESTAC_ASSETS"
GEL_HALF_SIZE_M = (0.009, 0.0075)  # GelSight Mini gel patch half extents (pad x, y)
TIP_SLACK_M = 1e-6  # the held mesh's tip vertices sit on the tip plane up to rounding


class Refused(ValueError):
    """An object the twin cannot model faithfully, turned down with the reason: a mesh that
    cannot be read or closed, geometry the catalogue cannot interpret, a socket that does not
    admit its plug, a fit tighter than the contacts resolve. A ``ValueError``, so every command
    prints it in one line; the play survey counts it apart from other errors, which are
    faults."""


class ChamferError(ValueError):
    """A chamfer an object cannot take; ``str()`` names ``chamfer_mm``, ``detail`` is the rest,
    for callers that name it otherwise (``--chamfer-mm``)."""

    def __init__(self, detail: str) -> None:
        super().__init__(f"chamfer_mm {detail}")
        self.detail = detail


def check_chamfer_finite(chamfer_mm: float) -> None:
    """Refuse NaN, infinite and negative chamfers (before anything is built with them)."""
    if not (math.isfinite(chamfer_mm) and chamfer_mm >= 0):
        raise ChamferError(f"must be finite and >= 0, got {chamfer_mm:g}")


@dataclass(frozen=True)
class Symmetry:
    """The target's symmetries, for pose metrics and for judging an insertion.

    ``order``: rotational symmetry about the opening's z axis; 1 = none, n >= 2 = n-fold,
    0 = continuous (any angle).
    ``twins``: rigid motions (4x4, target frame) that map the target onto itself and its
    opening onto another, identical one, such as the half turn of a plate with two identical
    holes. No sensor can tell such openings apart, and a part in any of them makes the same
    assembly: an estimate of the twin pose is a right estimate, an insertion there a success.
    """

    order: int = 1
    twins: tuple[NDArray, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        if self.order < 0:
            raise ValueError(f"Symmetry.order must be >= 0 (0 = continuous), got {self.order}")
        for T in self.twins:
            if np.shape(T) != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError("Symmetry.twins must be finite 4x4 transforms")

    def openings(self, T_target_opening: NDArray) -> list[NDArray]:
        """The opening and its twins, target frame: ``T_target_opening`` first."""
        T = np.asarray(T_target_opening, dtype=float)
        return [T, *(np.asarray(S) @ T for S in self.twins)]


@dataclass(frozen=True)
class Grasp:
    """Where the two gel pads hold the held part, in the assembled frame.

    ``T_held_pad``: origin midway between the two pad surfaces; z = the pad normal, pointing from
    the sensing (lit) pad into the part; y up the part, away from the tip; x completes the frame.
    The sensing pad touches the flat face at ``sensing_contact_m``; the other pad (off, a soft
    barrier) the opposite face, ``grip_width_m`` away. ``half_size_m``: the gel patch's half
    extents along the pad's x and y.
    """

    T_held_pad: NDArray  # (4, 4)
    grip_width_m: float  # distance between the two pad surfaces (the head's thickness)
    half_size_m: tuple[float, float] = GEL_HALF_SIZE_M

    def __post_init__(self) -> None:
        if np.shape(self.T_held_pad) != (4, 4):
            raise ValueError(f"Grasp.T_held_pad must be (4, 4), got {np.shape(self.T_held_pad)}")
        if not self.grip_width_m > 0:
            raise ValueError(f"Grasp.grip_width_m must be > 0, got {self.grip_width_m}")
        if min(self.half_size_m) <= 0:
            raise ValueError(f"Grasp.half_size_m must be > 0, got {self.half_size_m}")

    @property
    def normal(self) -> NDArray:
        """Unit pad normal (from the sensing pad into the part), assembled frame."""
        return np.asarray(self.T_held_pad)[:3, 2]

    @property
    def sensing_contact_m(self) -> NDArray:
        """Centre of the flat face that the sensing pad sees, assembled frame."""
        T = np.asarray(self.T_held_pad)
        return T[:3, 3] - 0.5 * self.grip_width_m * T[:3, 2]


@dataclass(frozen=True)
class SpringPin:
    """A spring-loaded pin of a lock (a slide joint in the scene), assembled frame, no key in.

    The pin is a capsule of ``radius_m`` and total ``length_m`` whose key-side end point is
    ``tip_m`` at rest; the key pushes it along the unit ``axis`` (away from the keyway) by at
    most ``travel_m`` against a spring of ``stiffness_n_per_m`` preloaded with ``preload_n``.
    ``lift_assembled_m``: how far the fully inserted key's bitting holds it lifted.
    """

    tip_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    travel_m: float
    stiffness_n_per_m: float
    radius_m: float
    length_m: float
    preload_n: float = 0.5
    lift_assembled_m: float = 0.0

    def __post_init__(self) -> None:
        if not np.isclose(np.linalg.norm(self.axis), 1.0):
            raise ValueError(f"SpringPin.axis must be a unit vector, got {self.axis}")
        for name in ("travel_m", "stiffness_n_per_m", "radius_m", "length_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SpringPin.{name} must be > 0, got {getattr(self, name)}")
        if self.length_m < 2 * self.radius_m:
            raise ValueError("SpringPin.length_m must be >= 2 * radius_m (a capsule)")
        if not 0 <= self.lift_assembled_m <= self.travel_m:
            raise ValueError(
                f"SpringPin.lift_assembled_m must be in [0, travel_m={self.travel_m}], "
                f"got {self.lift_assembled_m}"
            )


@dataclass(frozen=True)
class InsertionObject:
    object_id: str
    name: str
    held_mesh: trimesh.Trimesh  # plug / key, assembled frame, metres
    target_mesh: trimesh.Trimesh  # socket / lock, assembled frame, metres
    T_target_opening: NDArray  # (4, 4), see module docstring
    depth_m: float  # how far the held part travels from the mouth to fully inserted
    geometry_source: str  # e.g. "automate:/path/00015", "stand-in (parametric)", "parametric"
    chamfer_mm: float = 0.0  # on the opening's edge and the tip (collision pieces)
    symmetry: Symmetry = field(default_factory=Symmetry)
    kind: str = "automate"  # "automate", "lock", "user", "parametric"
    grasp: Grasp | None = None  # where the pads hold the held part
    inverse: bool = False  # the held part carries the bore and slides over a post
    spring_pins: tuple[SpringPin, ...] = ()  # moving parts of the target (locks)
    # Convex collision pieces built by construction (parametric objects, locks), assembled
    # frame; empty: models.collision decomposes the meshes.
    held_pieces: tuple[trimesh.Trimesh, ...] = ()
    target_pieces: tuple[trimesh.Trimesh, ...] = ()

    def __post_init__(self) -> None:
        if np.shape(self.T_target_opening) != (4, 4):
            raise ValueError(f"{self.object_id}: T_target_opening must be (4, 4)")
        if not self.depth_m > 0:
            raise ValueError(f"{self.object_id}: depth_m must be > 0, got {self.depth_m}")
        self.check_chamfer_mm(self.chamfer_mm)

    @property
    def T_target_tip(self) -> NDArray:
        """The held part's tip frame in the assembled pose: the opening moved by -depth_m on z."""
        T = np.array(self.T_target_opening, dtype=float)
        T[:3, 3] -= self.depth_m * T[:3, 2]
        return T

    @property
    def tip_width_m(self) -> float:
        """The held part's thinnest width across the axis over the length that goes in: the
        smaller extent, along the opening frame's x and y, of ``held_mesh``'s vertices from
        the tip to ``depth_m`` above it (inf when none lie there)."""
        T_tip_target = np.linalg.inv(self.T_target_tip)
        z = trimesh.transform_points(self.held_mesh.vertices, T_tip_target)
        inserted = z[(z[:, 2] >= -TIP_SLACK_M) & (z[:, 2] <= self.depth_m + TIP_SLACK_M)]
        return float(np.min(np.ptp(inserted[:, :2], axis=0))) if len(inserted) else math.inf

    @property
    def chamfer_limit_mm(self) -> float:
        """A chamfer must be below this: half the smaller of ``depth_m`` and ``tip_width_m``.

        A 45-degree chamfer of c on both the mouth and the tip leaves ``depth_m`` - 2c of
        straight fit between them, and at half the tip's width the bevels from either side
        meet: no tip is left. Measured on ``held_mesh``: as released for mesh objects (the
        chamfer is cut into the collision pieces only); for built ones (locks, stand-ins) a
        chamfer below the limit bevels only the tip, and the rest of the inserted length keeps
        the width as designed. A bound on the part as a whole, not on each wall: for the
        inverse assemblies (00340, 00296) it is the bore part's outer width, not the post's.
        """
        return 0.5 * min(self.depth_m, self.tip_width_m) * 1e3

    def check_chamfer_mm(self, chamfer_mm: float) -> None:
        """Refuse a chamfer this object cannot take (``ChamferError``)."""
        check_chamfer_finite(chamfer_mm)
        if chamfer_mm > 0 and chamfer_mm >= self.chamfer_limit_mm:
            depth_mm, width_mm = self.depth_m * 1e3, self.tip_width_m * 1e3
            raise ChamferError(
                f"{chamfer_mm:g} is too large for {self.object_id}: it must be below "
                f"{self.chamfer_limit_mm:.3g} mm, half the smaller of its depth ({depth_mm:.3g} "
                f"mm) and its held part's thinnest width ({width_mm:.3g} mm)"
            )

    @property
    def is_stand_in(self) -> bool:
        return STAND_IN in self.geometry_source


def opening_frame(origin_m: Sequence[float]) -> NDArray:
    """``T_target_opening`` for an opening at ``origin_m`` facing +z of the assembled frame."""
    T = np.eye(4)
    T[:3, 3] = origin_m
    return T


class UnknownObjectError(KeyError):
    """An object id the catalogue does not know; the message lists the valid ids."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else "unknown object"


def find_assets_dir(explicit: str | Path | None = None) -> Path | None:
    """Where the AutoMate meshes are: ``explicit`` (--assets), $ESTAC_ASSETS, ``shared/automate``
    beside the checkout, then the user cache (where ``estac-assets fetch`` puts them).

    An explicit directory or $ESTAC_ASSETS that does not exist is an error; an existing one is
    used even if it holds no assemblies (so an empty one selects the stand-ins).
    """
    for source, value in (("--assets", explicit), (f"${ASSETS_ENV}", os.environ.get(ASSETS_ENV))):
        if value:
            path = Path(value).expanduser()
            if not path.is_dir():
                raise FileNotFoundError(f"AutoMate assets from {source} not found: {path}")
            return path
    for path in (
        Path(__file__).resolve().parents[2] / "shared" / "automate",
        user_cache_dir() / "automate",
    ):
        if path.is_dir():
            return path
    return None


def automate_ids_present(assets_dir: Path | None) -> list[str]:
    """AutoMate ids whose plug and socket meshes are both in ``assets_dir``."""
    if assets_dir is None:
        return []
    return sorted(
        p.name
        for p in assets_dir.iterdir()
        if (p / AUTOMATE_PLUG).is_file() and (p / AUTOMATE_SOCKET).is_file()
    )


def list_objects(assets_dir: str | Path | None = None) -> list[str]:
    """Every id ``get_object`` accepts: the paper ids, other AutoMate ids present, the locks."""
    others = [i for i in automate_ids_present(find_assets_dir(assets_dir)) if i not in PAPER_IDS]
    return [*PAPER_IDS, *others, *LOCK_IDS]


def get_object(
    object_id: str,
    *,
    assets_dir: str | Path | None = None,
    chamfer_mm: float | None = None,
) -> InsertionObject:
    """The catalogue object ``object_id``; ``chamfer_mm`` None: as designed / as released.

    A chamfer must be finite and below the object's ``chamfer_limit_mm`` (``ChamferError``).
    """
    if chamfer_mm is not None:
        check_chamfer_finite(chamfer_mm)
    if object_id in LOCK_IDS:
        from estac.models import locks

        return _built(lambda c: locks.build_lock(object_id, chamfer_mm=c), chamfer_mm)
    root = find_assets_dir(assets_dir)
    if object_id in automate_ids_present(root):
        from estac.models import automate

        assert root is not None
        return automate.load_assembly(root, object_id, chamfer_mm=chamfer_mm or 0.0)
    if object_id in PAPER_IDS:
        from estac.models import parametric

        log.warning("%s: AutoMate meshes not found, using a parametric stand-in", object_id)
        return _built(lambda c: parametric.stand_in(object_id, chamfer_mm=c or 0.0), chamfer_mm)
    valid = ", ".join(list_objects(assets_dir))
    raise UnknownObjectError(f"unknown object id {object_id!r}; valid ids: {valid}")


def _built(
    build: Callable[[float | None], InsertionObject], chamfer_mm: float | None
) -> InsertionObject:
    """An object whose geometry is built with the chamfer (a lock, a stand-in), the chamfer
    judged on the design first: one too large for the part breaks the geometry it would
    otherwise be measured on."""
    if chamfer_mm:
        build(0.0).check_chamfer_mm(chamfer_mm)
    return build(chamfer_mm)


MESH_FIELDS = ("plug_mesh", "socket_mesh")
PEG_FIELDS = ("peg_diameter_mm", "hole_diameter_mm")


def load_object_file(path: str | Path) -> InsertionObject:
    """A user-defined object from YAML, ``depth_mm`` and either a mesh pair, ``plug_mesh`` and
    ``socket_mesh`` (paths relative to the file; metres, assembled pose, z up, plug inserted
    along -z), or a parametric round peg in a block, ``peg_diameter_mm`` and
    ``hole_diameter_mm``; optional ``chamfer_mm`` (finite, below the object's
    ``chamfer_limit_mm``) and ``name``. Problems raise one ValueError naming them."""
    from estac.models import automate, parametric

    path = Path(path)
    try:
        spec = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:  # missing, binary, not YAML
        raise ValueError(f"{path}: cannot read object file: {exc}") from exc
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: expected a mapping with plug_mesh, socket_mesh, depth_mm")
    shape = PEG_FIELDS if any(k in spec for k in PEG_FIELDS) else MESH_FIELDS
    missing = [k for k in (*shape, "depth_mm") if k not in spec]
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(missing)}")
    unknown = set(spec) - {*shape, "depth_mm", "chamfer_mm", "name"}
    if unknown:
        raise ValueError(f"{path}: unknown field(s) {', '.join(sorted(unknown))}")
    numeric = [k for k in (*shape, "depth_mm", "chamfer_mm") if k in spec and k not in MESH_FIELDS]
    try:
        mm = {k: float(spec[k]) for k in numeric}
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {', '.join(numeric)} must be numbers") from exc
    if not all(math.isfinite(value) for value in mm.values()):
        raise ValueError(f"{path}: {', '.join(numeric)} must be finite numbers")
    if not mm["depth_mm"] > 0 or mm.get("chamfer_mm", 0.0) < 0:
        raise ValueError(f"{path}: need depth_mm > 0 and chamfer_mm >= 0")
    name = str(spec.get("name", path.stem))
    try:
        if shape == PEG_FIELDS:
            return parametric.peg_in_hole(
                object_id=path.stem,
                name=name,
                peg_diameter_m=mm["peg_diameter_mm"] * 1e-3,
                hole_diameter_m=mm["hole_diameter_mm"] * 1e-3,
                depth_m=mm["depth_mm"] * 1e-3,
                chamfer_mm=mm.get("chamfer_mm", 0.0),
                geometry_source=f"user:{path} (parametric)",
            )
        obj = automate.object_from_meshes(
            object_id=path.stem,
            name=name,
            held=load_mesh_m(path.parent / str(spec["plug_mesh"]), "plug_mesh"),
            target=load_mesh_m(path.parent / str(spec["socket_mesh"]), "socket_mesh"),
            depth_m=mm["depth_mm"] * 1e-3,
            chamfer_mm=mm.get("chamfer_mm", 0.0),
            geometry_source=f"user:{path}",
            kind="user",
        )
    except ChamferError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    _check_admits(obj, path)
    return obj


def _check_admits(obj: InsertionObject, path: Path) -> None:
    """A socket that does not admit its plug (no hole, a hole too small, meshes not in the
    assembled pose) is refused here, before a scene is built or anything moves."""
    from estac.models.fit_play import first_interference

    found = first_interference(obj)
    if found is not None:
        lift_m, overlap_m = found
        raise Refused(
            f"{path}: the socket does not admit the plug: {lift_m * 1e3:.1f} mm out of the "
            f"assembled pose the plug is still {overlap_m * 1e3:.2f} mm inside the socket "
            "(is there a hole, and are both meshes in the assembled pose?)")


MAX_EXTENT_M = 1.0  # a part larger than this is taken to be in millimetres


def load_mesh_m(path: Path, what: str) -> trimesh.Trimesh:
    """A closed triangle mesh in metres, or a ValueError that names the problem.

    trimesh's processing merges duplicate vertices, which closes a mesh's seams but can pinch
    walls that touch into edges of more than two faces (6 AutoMate meshes); such a mesh is
    taken as released, and a mesh open either way gets ``close_mesh``'s standard repairs."""
    from estac.models.mesh_repair import close_mesh, is_closed

    mesh = _read_mesh(path, what, process=True)
    if not is_closed(mesh):
        try:
            mesh, repairs = close_mesh(_read_mesh(path, what, process=False))
        except ValueError as exc:
            raise Refused(f"{what} {path}: mesh is not watertight (closed); standard repairs: "
                             f"{exc}") from exc
        if repairs:
            log.info("%s %s: closed by standard repairs: %s", what, path, repairs)
    if float(np.max(mesh.extents)) > MAX_EXTENT_M:
        raise Refused(
            f"{what} {path}: extent {np.max(mesh.extents):.1f} > {MAX_EXTENT_M} m, "
            "the mesh appears to be in millimetres (scale it by 0.001)"
        )
    return mesh


def _read_mesh(path: Path, what: str, *, process: bool) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh", process=process)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise Refused(f"{what} {path}: cannot read mesh: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise Refused(f"{what} {path}: no triangles in the file")
    return mesh
