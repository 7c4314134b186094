"""Collision geometry: CoACD on a real AutoMate pair keeps the clearance, chamfers cut where
intended, the decomposition cache, the clearance check failing on a closed hole, and the
fit's lateral play (models.fit_play) on meshes and pieces.

One AutoMate decomposition runs in the default suite: 00190, a small pair (about 20-40 s on
2 cores); the paper's five ids (30-160 s each) are opt-in (-m slow). Decompositions are cached
in the user cache dir, so later runs take about a second.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from estac.models import catalogue, chamfer, collision, fit_play
from estac.models.catalogue import Refused, get_object, load_object_file
from estac.pipeline import assets as assets_cli

SHARED = Path(__file__).resolve().parents[2] / "shared" / "automate"
needs_meshes = pytest.mark.skipif(
    not (SHARED / "00190").is_dir(), reason="AutoMate meshes not in ../shared/automate"
)
RELEASED_CHAMFERED = {("00015", "held")}  # the released 00015 plug's tip is chamfered (AutoMate)
AUTOMATE_IDS = [
    "00190",
    *(pytest.param(i, marks=pytest.mark.slow) for i in catalogue.PAPER_IDS),
]


def inside_any(pieces, points) -> np.ndarray:
    depth = np.max([collision._Convex(p).depth(points) for p in pieces], axis=0)
    return depth > 1e-6


@needs_meshes
@pytest.mark.parametrize("object_id", AUTOMATE_IDS)
def test_automate_decomposition_keeps_clearance_and_takes_the_chamfer(object_id):
    sharp = get_object(object_id, assets_dir=SHARED)
    chamfered = get_object(object_id, assets_dir=SHARED, chamfer_mm=catalogue.PAPER_CHAMFER_MM)
    g_sharp, g_chamfered = (collision.collision_geometry(o) for o in (sharp, chamfered))
    for obj, geometry in ((sharp, g_sharp), (chamfered, g_chamfered)):
        report = collision.check_clearance(obj, geometry)
        assert report.ok, report
    target_edge, held_edge = chamfer.mesh_edges(chamfered)
    for part, edge, sharp_pieces, cut_pieces in (
        ("target", target_edge, g_sharp.target, g_chamfered.target),
        ("held", held_edge, g_sharp.held, g_chamfered.held),
    ):
        # material just past the edge, within the chamfer: there before, gone after
        corner, deep = _edge_points(edge, 0.25e-3), _edge_points(edge, 2.0e-3)
        before, after = inside_any(sharp_pieces, corner), inside_any(cut_pieces, corner)
        if (object_id, part) not in RELEASED_CHAMFERED:
            assert before.mean() > 0.8
        assert after.mean() < 0.05
        # away from the edge nothing changes
        assert (inside_any(sharp_pieces, deep) == inside_any(cut_pieces, deep)).mean() > 0.95


def _edge_points(edge: chamfer.RoundEdge, inset_m: float, count: int = 36) -> np.ndarray:
    """Points around the edge, ``inset_m`` into the material both sideways and vertically."""
    phi = np.linspace(0, 2 * np.pi, count, endpoint=False) + 0.05
    r = edge.radius_m + (inset_m if edge.hole else -inset_m)
    z = edge.z_m - inset_m if edge.up else edge.z_m + inset_m
    return np.c_[
        edge.axis_xy[0] + r * np.cos(phi), edge.axis_xy[1] + r * np.sin(phi), np.full(count, z)
    ]


def peg_in_tube(folder, plug_radius_m: float):
    """A user object: a peg of ``plug_radius_m`` in a 7.2 mm bore, 20 mm deep (24-sided)."""
    plug = trimesh.creation.cylinder(radius=plug_radius_m, height=0.03, sections=24)
    plug.apply_translation([0.0, 0.0, 0.015])
    socket = trimesh.creation.annulus(r_min=0.0036, r_max=0.009, height=0.02, sections=24)
    socket.apply_translation([0.0, 0.0, 0.01])
    plug.export(folder / "plug.obj")
    socket.export(folder / "socket.obj")
    spec = {"plug_mesh": "plug.obj", "socket_mesh": "socket.obj", "depth_mm": 20.0}
    (folder / "peg.yaml").write_text(yaml.safe_dump(spec))
    return load_object_file(folder / "peg.yaml")


@pytest.fixture
def user_object(tmp_path):
    return peg_in_tube(tmp_path, 0.0032)


def test_decomposition_is_cached_on_disk(user_object, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    first = collision.collision_geometry(user_object, cache_dir=cache)
    assert first.source.endswith("(computed)")
    assert list((cache / "collision").glob("coacd-*.npz"))

    import coacd

    def no_decomposition(*args, **kwargs):
        raise AssertionError("CoACD ran although the result is cached")

    monkeypatch.setattr(coacd, "run_coacd", no_decomposition)
    second = collision.collision_geometry(user_object, cache_dir=cache)
    assert second.source.endswith("(cached)")
    assert len(second.held) == len(first.held) and len(second.target) == len(first.target)
    for a, b in zip(first.target, second.target, strict=True):
        assert np.allclose(a.vertices, b.vertices)
    report = collision.check_clearance(user_object, second)
    assert report.ok, report


def test_clearance_check_fails_on_a_closed_hole(user_object):
    closed = collision.CollisionGeometry(
        held=[user_object.held_mesh.convex_hull],
        target=[user_object.target_mesh.convex_hull],  # one hull fills the bore
        source="test",
    )
    report = collision.check_clearance(user_object, closed)
    assert not report.ok
    assert report.assembled_penetration_m > 1e-3 and report.axis_blocked_m > 0.019


def test_clearance_check_fails_on_a_funnel(tmp_path, monkeypatch):
    """A hole so wide that a 2 mm offset still slides in is not the real hole."""
    monkeypatch.setenv(catalogue.ASSETS_ENV, str(tmp_path))
    obj = get_object("00015")
    wide = collision.CollisionGeometry(
        held=list(obj.held_pieces),
        target=[p.copy().apply_scale([1.8, 1.8, 1.0]) for p in obj.target_pieces],
        source="test",
    )
    report = collision.check_clearance(obj, wide)
    assert report.assembled_penetration_m <= report.tolerance_m
    assert report.offset_penetration_m <= report.tolerance_m and not report.ok


def test_trim_overlaps_cuts_a_hull_that_bulges_into_the_plug(user_object):
    from estac.models.parametric import bore, hull, round_outline

    target = bore(3.6e-3, round_outline(9e-3), 0.0, 0.02, sides=24)
    phi = np.pi / 24  # the first sector's middle: a hull bridging a concave stretch
    bulge = [3.0e-3 * np.cos(phi), 3.0e-3 * np.sin(phi), 0.01]
    target[0] = hull(np.vstack([target[0].vertices, bulge]))
    held = [user_object.held_mesh.convex_hull]
    bulged = collision.CollisionGeometry(held, target, "test")
    before = collision.check_clearance(user_object, bulged)
    assert before.assembled_penetration_m > 1.5e-4
    trimmed = collision.trim_overlaps(held, target, user_object.target_mesh)
    after = collision.check_clearance(user_object, collision.CollisionGeometry(held, trimmed, "t"))
    assert after.ok, after
    assert np.allclose(trimmed[1].vertices, target[1].vertices)  # the others are untouched


# --- the fit's lateral play (models.fit_play) ----------------------------------------------


def test_play_search_finds_the_clearance_of_a_known_fit():
    clearance_m = 0.4e-3

    def round_fit(T_moved):  # a round peg in a round hole: overlap grows with the slide
        return max(0.0, float(np.hypot(*T_moved[:2, 3])) - clearance_m)

    directions = np.linspace(0, 2 * np.pi, 5, endpoint=False)
    play = fit_play.lateral_play_m(round_fit, np.eye(4), np.array([0.0, 0.01]), directions)
    assert np.allclose(play, clearance_m + fit_play.TOUCH_M, atol=fit_play.RESOLUTION_M)
    # already grazing a wall at -x: sliding along it or away is play, into it is not
    def grazing(T_moved):
        return max(0.0, 0.05e-3 - T_moved[0, 3])

    directions = np.arange(4) * np.pi / 2  # +x, +y, -x, -y
    play = fit_play.lateral_play_m(grazing, np.eye(4), np.zeros(1), directions)
    assert play[0, 2] < fit_play.TOUCH_M + fit_play.RESOLUTION_M
    assert (np.delete(play[0], 2) == fit_play.MAX_PLAY_M).all()


def test_play_on_the_meshes_is_the_fits_clearance_and_the_pieces_keep_most_of_it(user_object):
    # a 3.2 mm peg in a 3.6 mm hole, both 24-gons: 0.37-0.43 mm of play whichever way
    play = fit_play.measure_fit_play(user_object, lift_fractions=(0.0, 0.5), samples=3000)
    assert ((play.mesh_m > 0.36e-3) & (play.mesh_m < 0.44e-3)).all(), play.mesh_m
    # hulls only add material: CoACD's (threshold 0.02) take up to 0.09 mm of it here
    assert play.widening_m < 0.01e-3 and play.narrowing_m < 0.1e-3, play


def test_play_shows_a_piece_that_narrows_the_fit(user_object):
    geometry = collision.collision_geometry(user_object)
    # a rib on the hole's wall at +x whose face stands 0.3 mm clear of the peg
    rib = trimesh.creation.box(bounds=[[3.5e-3, -0.5e-3, 2e-3], [3.9e-3, 0.5e-3, 18e-3]])
    ribbed = collision.CollisionGeometry(geometry.held, [*geometry.target, rib], "ribbed")
    plain, with_rib = (
        fit_play.measure_fit_play(
            user_object, g, lift_fractions=(0.0,), directions=4, samples=3000
        )  # +x, +y, -x, -y
        for g in (geometry, ribbed)
    )
    slide_m = 0.3e-3 + fit_play.TOUCH_M  # to an overlap of TOUCH_M with the rib's face
    assert abs(with_rib.pieces_m[0, 0] - slide_m) < 2 * fit_play.RESOLUTION_M
    assert (with_rib.pieces_m[0, 1:] == plain.pieces_m[0, 1:]).all()
    assert with_rib.narrowing_m == with_rib.mesh_m[0, 0] - with_rib.pieces_m[0, 0]
    assert with_rib.pieces_m[0, 0] < plain.pieces_m[0, 0] - 0.09e-3


def test_play_needs_closed_meshes_as_released(user_object):
    open_socket = trimesh.creation.box(extents=[0.02, 0.02, 0.02])
    open_socket.faces = open_socket.faces[:-2]
    with pytest.raises(ValueError, match="target mesh is not closed"):
        fit_play.mesh_penetration_of(user_object.held_mesh, open_socket)
    with pytest.raises(ValueError, match="as released"):
        fit_play.measure_fit_play(replace(user_object, chamfer_mm=0.5))


def test_estac_assets_play_prints_the_table_and_refuses_bad_input(user_object, tmp_path, capsys):
    spec = tmp_path / "peg.yaml"  # the fixture's file
    assert assets_cli.main(["play", "--object-file", str(spec), "--samples", "500"]) == 0
    out = capsys.readouterr().out
    assert "meshes/pieces" in out and "the pieces narrow the fit by up to" in out
    assert assets_cli.main(["play"]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    assert assets_cli.main(["play", "nonesuch"]) == 2
    assert "nonesuch" in capsys.readouterr().err
    assert assets_cli.main(["play", "L1"]) == 2
    assert "construction" in capsys.readouterr().err


def test_play_is_not_measured_where_the_parts_interfere_unslid():
    def interfering(T_moved):  # 0.2 mm into each other at the first lift, clear at the second
        return max(0.0, 0.2e-3 - T_moved[2, 3]) + max(0.0, abs(T_moved[0, 3]) - 0.4e-3)

    play = fit_play.lateral_play_m(interfering, np.eye(4), np.array([0.0, 1e-3]), np.zeros(1))
    assert np.isnan(play[0, 0]) and abs(play[1, 0] - 0.41e-3) < 2 * fit_play.RESOLUTION_M


def test_a_fit_tighter_than_the_contacts_resolve_is_refused_before_decomposing(
        tmp_path, monkeypatch):
    """A 0.02 mm fit (the twin's contacts sink about 0.04 mm into a wall): refused, named,
    and nothing decomposed; the measured play is cached, so the refusal costs once."""
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    tight = peg_in_tube(tmp_path, 0.00358)
    monkeypatch.setattr(collision, "decompose", lambda *_: pytest.fail("decomposed"))
    for _ in range(2):
        with pytest.raises(Refused, match=r"a 0\.0[12]\d mm fit (in|[\d.]+ mm out of) "
                                             r"its seat, tighter than the twin's contacts "
                                             r"resolve \(0\.05"):
            collision.collision_geometry(tight)
    assert len(list((tmp_path / "cache" / "fit").glob("*.json"))) == 1


def test_a_fit_tight_only_in_its_seat_is_refused(tmp_path, monkeypatch):
    """00062: 0.037 mm of play in its seat, more out of it. A bore 0.02 mm wider than its peg
    for the last 2 mm of 20, 0.4 mm above: refused, and named in its seat."""
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    plug = trimesh.creation.cylinder(radius=0.0032, height=0.03, sections=64)
    plug.apply_translation([0.0, 0.0, 0.015])
    profile = [[0.00322, 0.0], [0.009, 0.0], [0.009, 0.02], [0.0036, 0.02], [0.0036, 0.002],
               [0.00322, 0.002], [0.00322, 0.0]]  # (radius, height) of a stepped bore
    socket = trimesh.creation.revolve(np.array(profile), sections=64)
    plug.export(tmp_path / "plug.obj")
    socket.export(tmp_path / "socket.obj")
    spec = {"plug_mesh": "plug.obj", "socket_mesh": "socket.obj", "depth_mm": 20.0}
    (tmp_path / "stepped.yaml").write_text(yaml.safe_dump(spec))
    stepped = load_object_file(tmp_path / "stepped.yaml")
    monkeypatch.setattr(collision, "decompose", lambda *_: pytest.fail("decomposed"))
    with pytest.raises(ValueError, match=r"a 0\.0[123]\d mm fit in its seat"):
        collision.collision_geometry(stepped)


def test_a_socket_that_does_not_admit_its_plug_is_refused_before_decomposing(
        tmp_path, monkeypatch):
    """00726: its meshes overlap by 7 mm at every lift, so no play can be kept. A solid block
    for the socket: refused, named, and nothing decomposed."""
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    block = trimesh.creation.box(extents=[0.018, 0.018, 0.02])
    block.apply_translation([0.0, 0.0, 0.01])
    solid = replace(peg_in_tube(tmp_path, 0.0032), target_mesh=block)
    monkeypatch.setattr(collision, "decompose", lambda *_: pytest.fail("decomposed"))
    with pytest.raises(Refused, match=r"does not admit the plug: [\d.]+ mm out of its seat "
                                         r"the meshes still overlap"):
        collision.collision_geometry(solid)


def test_a_coacd_crash_is_decomposed_again_with_its_preprocessing(tmp_path, monkeypatch):
    """00426's socket segfaults CoACD without preprocessing; the retry with "auto" is cached
    under the asked parameters, and a second crash is the caller's."""
    from estac.core.isolated import ChildProcessCrashed

    modes = []

    def crashing_without_preprocessing(fn, vertices, faces, params, *, what):
        modes.append(params.preprocess_mode)
        if params.preprocess_mode == "off":
            raise ChildProcessCrashed(f"{what} crashed: killed by SIGSEGV")
        return [np.asarray(vertices)]

    monkeypatch.setattr(collision, "call_isolated", crashing_without_preprocessing)
    box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    pieces = collision.decompose(box, collision.CoacdParams(), tmp_path, "a box")
    assert modes == ["off", "auto"] and len(pieces) == 1
    assert collision.decompose(box, collision.CoacdParams(), tmp_path, "a box")  # cached
    assert modes == ["off", "auto"]

    def crashing(fn, vertices, faces, params, *, what):
        modes.append(params.preprocess_mode)
        raise ChildProcessCrashed(f"{what} crashed: killed by SIGSEGV")

    monkeypatch.setattr(collision, "call_isolated", crashing)
    with pytest.raises(ChildProcessCrashed, match="a cube crashed"):
        collision.decompose(box.copy().apply_scale(2.0), collision.CoacdParams(), tmp_path,
                            "a cube")
    assert modes[2:] == ["off", "auto"]  # one retry, then the crash is the caller's


def test_flat_hulls_from_coacd_are_dropped(tmp_path, monkeypatch):
    """CoACD left 292 flat hulls on 01092's socket's planar faces; MuJoCo refuses to compile
    one ("coplanar vertices"), and none holds material."""
    box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    square = np.array([[0, 0, 0], [0.001, 0, 0], [0, 0.001, 0], [0.001, 0.001, 0]], dtype=float)
    monkeypatch.setattr(collision, "call_isolated",
                        lambda fn, vertices, faces, params, *, what: [np.asarray(vertices), square])
    pieces = collision.decompose(box, collision.CoacdParams(), tmp_path, "a box")
    assert len(pieces) == 1 and pieces[0].volume == pytest.approx(1e-6)
    pieces = collision.decompose(box, collision.CoacdParams(), tmp_path, "a box")  # cached
    assert len(pieces) == 1


def test_a_mesh_with_pinched_vertices_is_decomposed_with_preprocessing(tmp_path, monkeypatch):
    """CoACD's search without preprocessing did not end on 00480's socket, whose surface
    meets itself at vertices; such a mesh goes to "auto" at once, a closed box does not."""
    modes = []

    def recording(fn, vertices, faces, params, *, what):
        modes.append(params.preprocess_mode)
        return [np.asarray(vertices)]

    monkeypatch.setattr(collision, "call_isolated", recording)
    box = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    touching = trimesh.util.concatenate([box, box.copy().apply_translation(0.01 * np.ones(3))])
    touching.merge_vertices()  # the two boxes now share the one corner vertex
    assert collision.pinched_vertices(touching) == 1 and collision.pinched_vertices(box) == 0
    collision.decompose(touching, collision.CoacdParams(), tmp_path, "two boxes")
    collision.decompose(box, collision.CoacdParams(), tmp_path, "a box")
    assert modes == ["auto", "off"]
