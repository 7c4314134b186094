"""The object catalogue: registry, AutoMate meshes and stand-ins, locks, user object files."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from estac.models import catalogue, collision, locks
from estac.models.automate import surface_points, vertical_crossings
from estac.models.catalogue import (
    PAPER_IDS,
    ChamferError,
    Refused,
    UnknownObjectError,
    get_object,
    list_objects,
)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "automate"
needs_meshes = pytest.mark.skipif(
    not (SHARED / "00015").is_dir(), reason="AutoMate meshes not in ../shared/automate"
)
INVERSE = {"00340", "00296"}
# the targets' symmetry about the axis as measured: a square block, a lobed base, a bar
SYMMETRY = {"00015": 4, "00320": 1, "00340": 1, "00346": 1, "00296": 2}


@pytest.fixture
def no_meshes(tmp_path, monkeypatch):
    """ESTAC_ASSETS pointing to an empty directory: the paper ids become stand-ins."""
    empty = tmp_path / "empty_assets"
    empty.mkdir()
    monkeypatch.setenv(catalogue.ASSETS_ENV, str(empty))
    return empty


def test_unknown_id_lists_valid_ids(no_meshes):
    with pytest.raises(UnknownObjectError) as info:
        get_object("00999")
    assert isinstance(info.value, KeyError)
    message = str(info.value)
    assert "00999" in message and "00015" in message and "L4" in message
    assert not message.startswith("'")  # not KeyError's quoted repr


def test_negative_chamfer_is_rejected():
    with pytest.raises(ValueError, match="chamfer_mm"):
        get_object("L1", chamfer_mm=-1.0)


@pytest.mark.parametrize("chamfer_mm", [math.nan, math.inf])
def test_a_chamfer_must_be_a_finite_number(chamfer_mm):
    with pytest.raises(ChamferError, match="chamfer_mm must be finite and >= 0"):
        get_object("L4", chamfer_mm=chamfer_mm)


@pytest.mark.parametrize(
    ("object_id", "limit_mm"),
    [("L1", 1.0), ("L4", 1.52), ("00015", 3.1), ("00346", 2.2)],  # blade 2 mm; 00346 4.5 deep
)
def test_a_chamfer_must_be_smaller_than_the_part(no_meshes, object_id, limit_mm):
    """Below half the smaller of the depth and the tip's thinnest width: judged on the design,
    so a chamfer that would break the built geometry is refused with the design's limit."""
    design = get_object(object_id, chamfer_mm=0.0)
    assert design.chamfer_limit_mm == pytest.approx(limit_mm, abs=0.06)
    for chamfer_mm in (design.chamfer_limit_mm, 50.0):
        with pytest.raises(ChamferError, match=f"{chamfer_mm:g} is too large for {object_id}"):
            get_object(object_id, chamfer_mm=chamfer_mm)
    below = 0.99 * design.chamfer_limit_mm
    assert get_object(object_id, chamfer_mm=below).chamfer_limit_mm == design.chamfer_limit_mm


@pytest.mark.parametrize("object_id", [*PAPER_IDS, *catalogue.LOCK_IDS])
def test_the_protocols_chamfers_fit_every_part(object_id):
    """The paper's 0.707 mm on the assemblies (meshes or stand-ins), the default on the locks."""
    chamfer_mm = locks.DEFAULT_CHAMFER_MM if object_id in catalogue.LOCK_IDS else None
    obj = get_object(object_id, chamfer_mm=chamfer_mm or catalogue.PAPER_CHAMFER_MM)
    assert obj.chamfer_mm < obj.chamfer_limit_mm


@needs_meshes
def test_registry_has_paper_ids_every_automate_id_and_locks():
    ids = list_objects(SHARED)
    present = sorted(p.name for p in SHARED.iterdir() if (p / "asset_plug.obj").is_file())
    assert ids[:5] == list(PAPER_IDS) and ids[-4:] == list(catalogue.LOCK_IDS)
    assert sorted(ids[:-4]) == present and len(present) >= 90


def test_registry_without_meshes_is_paper_ids_and_locks(no_meshes):
    assert list_objects() == [*PAPER_IDS, *catalogue.LOCK_IDS]


def test_find_assets_dir_order(tmp_path, monkeypatch):
    explicit, env = tmp_path / "explicit", tmp_path / "env"
    explicit.mkdir()
    env.mkdir()
    monkeypatch.setenv(catalogue.ASSETS_ENV, str(env))
    assert catalogue.find_assets_dir(explicit) == explicit
    assert catalogue.find_assets_dir() == env
    with pytest.raises(FileNotFoundError, match="--assets"):
        catalogue.find_assets_dir(tmp_path / "missing")
    monkeypatch.setenv(catalogue.ASSETS_ENV, str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError, match="ESTAC_ASSETS"):
        catalogue.find_assets_dir()
    monkeypatch.delenv(catalogue.ASSETS_ENV)
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    found = catalogue.find_assets_dir()
    assert found == (SHARED if SHARED.is_dir() else None)


@needs_meshes
@pytest.mark.parametrize("object_id", PAPER_IDS)
def test_paper_ids_load_real_meshes(object_id):
    obj = get_object(object_id, assets_dir=SHARED)
    assert obj.geometry_source.startswith("automate:") and not obj.is_stand_in
    assert obj.inverse == (object_id in INVERSE)
    # AutoMate's disassembly distance is measured to where the plug is clear, with a margin
    published = json.loads((SHARED / "disassembly_dist.json").read_text())[f"asset_{object_id}"]
    assert published - 2.5e-3 < obj.depth_m < published
    # the opening is on the axis both parts share (the meshes are centred on it)
    assert np.linalg.norm(obj.T_target_opening[:2, 3]) < 0.5e-3
    assert obj.T_target_tip[2, 3] == pytest.approx(obj.held_mesh.bounds[0, 2])
    assert obj.symmetry.order == SYMMETRY[object_id]
    _assert_grasp_on_surface(obj)


@pytest.mark.parametrize("object_id", PAPER_IDS)
def test_stand_ins_without_meshes(no_meshes, object_id):
    obj = get_object(object_id)
    assert obj.is_stand_in and "stand-in" in obj.name and obj.kind == "parametric"
    assert obj.inverse == (object_id in INVERSE)
    geometry = collision.collision_geometry(obj)
    assert geometry.source == "construction"
    report = collision.check_clearance(obj, geometry)
    assert report.ok, report
    _assert_grasp_on_surface(obj)


def _inside_mesh(mesh, point) -> bool:
    """Point in a closed mesh: an odd number of surface crossings above it."""
    z = np.unique(np.round(vertical_crossings(mesh, point[:2]), 9))
    return bool((z > point[2]).sum() % 2)


def _assert_grasp_on_surface(obj):
    """The sensing pad's plane touches the held part inside the gel patch; neither pad is
    inside the target in the assembled pose."""
    grasp = obj.grasp
    assert grasp is not None
    T = grasp.T_held_pad
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3))
    local = (surface_points(obj.held_mesh, 20_000) - T[:3, 3]) @ T[:3, :3]
    in_patch = (np.abs(local[:, 0]) < grasp.half_size_m[0]) & (
        np.abs(local[:, 1]) < grasp.half_size_m[1]
    )
    assert local[in_patch, 2].min() == pytest.approx(-0.5 * grasp.grip_width_m, abs=2e-4)
    for sign in (-1.0, 1.0):
        pad = T[:3, 3] + sign * 0.5 * grasp.grip_width_m * grasp.normal
        assert not _inside_mesh(obj.target_mesh, pad), "a pad is inside the target"


@pytest.mark.parametrize("lock_id", catalogue.LOCK_IDS)
def test_locks_build_and_keep_their_clearance(lock_id):
    obj = get_object(lock_id)
    assert obj.kind == "lock" and obj.chamfer_mm == locks.DEFAULT_CHAMFER_MM
    assert obj.held_mesh.is_watertight and obj.target_mesh.is_watertight
    report = collision.check_clearance(obj, collision.collision_geometry(obj))
    assert report.ok, report
    # the flat head: both pads touch it, the sensing one across the head's thickness
    head = obj.held_pieces[-1]
    grasp = obj.grasp
    assert grasp is not None
    for sign in (-1.0, 1.0):
        contact = grasp.T_held_pad[:3, 3] + sign * 0.5 * grasp.grip_width_m * grasp.normal
        assert np.all(contact >= head.bounds[0] - 1e-9) and np.all(contact <= head.bounds[1] + 1e-9)


@pytest.mark.parametrize("lock_id", ["L1", "L2", "L3"])
def test_key_bitting_lifts_each_pin_to_its_assembled_height(lock_id):
    obj = get_object(lock_id)
    assert obj.spring_pins
    key = [collision._Convex(p) for p in obj.held_pieces]
    for pin in obj.spring_pins:
        tip, axis = np.asarray(pin.tip_m), np.asarray(pin.axis)
        assert 0 < pin.lift_assembled_m < pin.travel_m
        # the pin's tip as a small disc about its axis: a point on its axis can lie on the
        # face two of the key's convex pieces share, where neither holds it strictly
        side = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        side = 5e-5 * side / np.linalg.norm(side)
        disc = tip + np.array([side, -side, np.cross(axis, side), -np.cross(axis, side)])
        below = disc + (pin.lift_assembled_m - 5e-5) * axis
        above = disc + (pin.lift_assembled_m + 5e-5) * axis
        assert max(k.depth(below).max() for k in key) > 0, "no key material under the pin"
        assert max(k.depth(above).max() for k in key) <= 0, "key pushes the pin further"


def _top_z(obj, x_m: float) -> float:
    return float(vertical_crossings(obj.target_mesh, np.array([x_m, 0.0])).max())


@pytest.mark.parametrize(
    ("lock_id", "slope", "near_m", "far_m"),
    [
        ("L1", "toward", 3.5e-3, 7.5e-3),
        ("L2", "away", 3.5e-3, 7.5e-3),
        ("L3", "flat", 7e-3, 10e-3),  # beyond the annulus, its pocket and their bevel
        ("L4", "toward", 3.5e-3, 7.5e-3),
    ],
)
def test_lock_faces_slope_as_the_paper_describes(lock_id, slope, near_m, far_m):
    obj = get_object(lock_id)
    near, far = _top_z(obj, near_m), _top_z(obj, far_m)
    if slope == "toward":  # the face rises away from the keyway
        assert far > near + 0.5e-3
    elif slope == "away":
        assert far < near - 0.5e-3
    else:
        assert far == pytest.approx(near, abs=1e-6)


def test_tubular_key_enters_only_at_the_right_angle():
    obj = get_object("L3")
    geometry = collision.collision_geometry(obj)
    depth = obj.depth_m
    for angle_deg, blocked in ((0.0, False), (25.0, True)):
        T = trimesh.transformations.rotation_matrix(np.radians(angle_deg), [0, 0, 1])
        T[2, 3] = depth - 2e-3  # two millimetres into the annulus
        penetration = collision.penetration_m(geometry, T)
        assert (penetration > 1e-4) == blocked, (angle_deg, penetration)


def test_chamfer_is_built_into_stand_in_edges(no_meshes):
    sharp, chamfered = get_object("00015"), get_object("00015", chamfer_mm=0.707)
    assert chamfered.chamfer_mm == 0.707
    mouth_z = sharp.T_target_opening[2, 3]
    hole_r, peg_r = 3.6e-3, 3.15e-3
    u = np.array([np.cos(0.1), np.sin(0.1)])  # off the sectors' boundaries
    mouth_corner = np.array([[*(u * (hole_r + 0.25e-3)), mouth_z - 0.1e-3]])
    deep_wall = np.array([[*(u * (hole_r + 1.5e-3)), mouth_z - 1.5e-3]])
    tip_corner = np.array([[*(u * (peg_r - 0.2e-3)), 0.1e-3]])
    tip_core = np.array([[0.0, 0.0, 0.1e-3]])

    def inside(obj, part, point):
        pieces = obj.target_pieces if part == "target" else obj.held_pieces
        return max(collision._Convex(p).depth(point)[0] for p in pieces) > 0

    assert inside(sharp, "target", mouth_corner) and not inside(chamfered, "target", mouth_corner)
    assert inside(sharp, "target", deep_wall) and inside(chamfered, "target", deep_wall)
    assert inside(sharp, "held", tip_corner) and not inside(chamfered, "held", tip_corner)
    assert inside(chamfered, "held", tip_core)


@needs_meshes
def test_released_meshes_are_closed_as_released_repaired_or_refused():
    with pytest.raises(Refused, match=r"00074/asset_plug.obj: mesh is not watertight "
                       r"\(closed\); standard repairs: still open after welding: 0 edges of "
                       "one face, 22 edges shared by more than two faces"):
        get_object("00074", assets_dir=SHARED)
    # 00141's socket closes by welding; 00444's parts are closed as released, and trimesh's
    # merging of duplicate vertices would pinch them
    for object_id in ("00141", "00444"):
        obj = get_object(object_id, assets_dir=SHARED)
        assert obj.held_mesh.is_watertight and obj.target_mesh.is_watertight


@needs_meshes
@pytest.mark.slow
def test_every_automate_id_loads_with_a_plausible_depth():
    published = json.loads((SHARED / "disassembly_dist.json").read_text())
    for object_id in list_objects(SHARED)[:-4]:
        obj = get_object(object_id, assets_dir=SHARED)
        assert obj.grasp is not None
        assert abs(obj.depth_m - published[f"asset_{object_id}"]) < 4e-3, object_id


def test_clearance_check_sees_a_pin_the_key_would_cut():
    """A pin that the inserted key holds 0.5 mm too low overlaps the key's bitting."""
    obj = get_object("L1")
    geometry = collision.collision_geometry(obj)
    pins = list(obj.spring_pins)
    i = int(np.argmax([pin.lift_assembled_m for pin in pins]))  # one held well up
    pins[i] = replace(pins[i], lift_assembled_m=pins[i].lift_assembled_m - 0.5e-3)
    report = collision.check_clearance(replace(obj, spring_pins=tuple(pins)), geometry)
    assert not report.ok and report.assembled_penetration_m > 0.4e-3
    assert collision.check_clearance(obj, geometry).assembled_penetration_m < 1e-4
