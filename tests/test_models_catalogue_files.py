"""User object files (--object-file) and estac-assets (fetch against a local mirror)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from estac.models import assets, catalogue, collision
from estac.models.catalogue import load_object_file
from estac.pipeline import assets as assets_cli

SHARED = Path(__file__).resolve().parents[2] / "shared" / "automate"


def write_peg_in_tube(folder: Path, *, scale: float = 1.0, depth_mm: float = 20.0) -> dict:
    """A 6.4 mm peg in a 7 mm bore of a 20 mm tall tube, assembled (metres unless scaled)."""
    plug = trimesh.creation.cylinder(radius=0.0032, height=0.03)
    plug.apply_translation([0.0, 0.0, 0.015])  # tip at z = 0, the socket's base
    socket = trimesh.creation.annulus(r_min=0.0035, r_max=0.01, height=0.02)
    socket.apply_translation([0.0, 0.0, 0.01])
    for mesh, name in ((plug, "plug.obj"), (socket, "socket.obj")):
        mesh.apply_scale(scale)
        mesh.export(folder / name)
    return {"plug_mesh": "plug.obj", "socket_mesh": "socket.obj", "depth_mm": depth_mm}


def write_spec(folder: Path, spec: dict) -> Path:
    path = folder / "part.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_user_object_file_loads(tmp_path):
    spec = write_peg_in_tube(tmp_path) | {"name": "my peg", "chamfer_mm": 0.5}
    obj = load_object_file(write_spec(tmp_path, spec))
    assert obj.kind == "user" and obj.name == "my peg" and obj.chamfer_mm == 0.5
    assert obj.depth_m == pytest.approx(0.02)
    assert np.allclose(obj.T_target_opening[:3, 3], [0.0, 0.0, 0.02], atol=1e-4)
    assert not obj.inverse and obj.symmetry.order == 0  # a tube: any angle
    assert obj.grasp is not None and obj.grasp.grip_width_m == pytest.approx(0.0064, abs=2e-4)


def test_a_hollow_plug_is_no_bore_and_a_sleeve_is(tmp_path):
    """The axis line misses a hollow plug as it misses a bore (00175's and 00210's tubes
    were taken for bores, and their chamfer was looked for on a post they lack); the fitting
    walls tell them apart: a plug's lie inside the target's, a sleeve's outside."""
    def tube(r_min: float, r_max: float, height: float, base: float) -> trimesh.Trimesh:
        mesh = trimesh.creation.annulus(r_min=r_min, r_max=r_max, height=height)
        return mesh.apply_translation([0.0, 0.0, base + height / 2])

    hollow_plug = tube(0.002, 0.0032, 0.03, 0.0)
    socket = tube(0.0035, 0.01, 0.02, 0.0)
    post = trimesh.creation.cylinder(radius=0.0032, height=0.02)
    post.apply_translation([0.0, 0.0, 0.01])
    sleeve = tube(0.0035, 0.006, 0.03, 0.0)
    for held, target, inverse in ((hollow_plug, socket, False), (sleeve, post, True)):
        held.export(tmp_path / "plug.obj")
        target.export(tmp_path / "socket.obj")
        spec = {"plug_mesh": "plug.obj", "socket_mesh": "socket.obj", "depth_mm": 20.0}
        assert load_object_file(write_spec(tmp_path, spec)).inverse == inverse


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"depth_mm": None}, "missing field.*depth_mm"),
        ({"plug_mesh": None}, "missing field.*plug_mesh"),
        ({"colour": "red"}, "unknown field.*colour"),
        ({"depth_mm": "deep"}, "must be numbers"),
        ({"depth_mm": -3}, "depth_mm > 0"),
        ({"depth_mm": float("inf")}, "must be finite numbers"),
        ({"chamfer_mm": "nan"}, "must be finite numbers"),
        ({"chamfer_mm": 50}, r"part.yaml: chamfer_mm 50 is too large for part: .* below 3.2 mm"),
        ({"chamfer_mm": 3.2}, "chamfer_mm 3.2 is too large"),  # half the 6.4 mm peg
        ({"socket_mesh": "nowhere.obj"}, "socket_mesh .*nowhere.obj: cannot read"),
        ({"socket_mesh": "garbage.obj"}, "socket_mesh .*garbage.obj"),
        ({"socket_mesh": "open.obj"}, "not watertight"),
        ({"socket_mesh": "solid.obj"}, r"the socket does not admit the plug: 4\.0 mm out"),
        ({"socket_mesh": "narrow.obj"}, "the socket does not admit the plug"),
    ],
)
def test_user_object_file_errors_name_the_problem(tmp_path, change, message):
    spec = write_peg_in_tube(tmp_path)
    (tmp_path / "garbage.obj").write_text("this is not a mesh\n")
    box = trimesh.creation.box((0.01, 0.01, 0.01))  # less a face: too wide a hole to repair
    trimesh.Trimesh(box.vertices, box.faces[:-1]).export(tmp_path / "open.obj")
    solid = trimesh.creation.cylinder(radius=0.01, height=0.02)  # the tube without its bore
    solid.apply_translation([0.0, 0.0, 0.01])
    solid.export(tmp_path / "solid.obj")
    narrow = trimesh.creation.annulus(r_min=0.0025, r_max=0.01, height=0.02)  # 5 mm bore
    narrow.apply_translation([0.0, 0.0, 0.01])
    narrow.export(tmp_path / "narrow.obj")
    for key, value in change.items():
        if value is None:
            del spec[key]
        else:
            spec[key] = value
    with pytest.raises(ValueError, match=message):
        load_object_file(write_spec(tmp_path, spec))


def test_user_object_in_millimetres_is_rejected(tmp_path):
    spec = write_peg_in_tube(tmp_path, scale=1000.0)
    with pytest.raises(ValueError, match="millimetres"):
        load_object_file(write_spec(tmp_path, spec))


def test_unreadable_object_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read object file"):
        load_object_file(tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- a\n- b\n")
    with pytest.raises(ValueError, match="expected a mapping"):
        load_object_file(tmp_path / "list.yaml")
    (tmp_path / "binary.yaml").write_bytes(bytes(range(128, 256)))
    with pytest.raises(ValueError, match=r"binary.yaml: cannot read object file"):
        load_object_file(tmp_path / "binary.yaml")


def make_mirror(root: Path) -> tuple[Path, dict[str, bytes]]:
    """A local mirror laid out like the upstream mesh folder, with one small assembly."""
    mirror = root / "mirror"
    files = {
        "00001/asset_plug.obj": b"o plug\nv 0 0 0\n",
        "00001/asset_socket.obj": b"o socket\nv 0 0 1\n",
    }
    for rel, data in files.items():
        (mirror / rel).parent.mkdir(parents=True, exist_ok=True)
        (mirror / rel).write_bytes(data)
    return mirror, files


def write_manifest(path: Path, files: dict[str, bytes], *, corrupt: str | None = None) -> Path:
    sums = {rel: hashlib.sha256(data).hexdigest() for rel, data in files.items()}
    if corrupt:
        sums[corrupt] = "0" * 64
    upstream = {"repo": "example/none", "commit": "0" * 40, "path": "mesh"}
    path.write_text(json.dumps({"upstream": upstream, "files": sums}))
    return path


def test_fetch_from_local_mirror_checks_sha256(tmp_path):
    mirror, files = make_mirror(tmp_path)
    manifest = write_manifest(tmp_path / "manifest.json", files)
    dest = tmp_path / "dest"
    written = assets.fetch(dest, mirror=mirror.as_uri(), manifest_path=manifest)
    assert sorted(p.relative_to(dest).as_posix() for p in written) == sorted(files)
    for rel, data in files.items():
        assert (dest / rel).read_bytes() == data
    # already there and verified: nothing downloaded again (a plain directory works too)
    assert assets.fetch(dest, mirror=str(mirror), manifest_path=manifest) == []


def test_fetch_rejects_a_wrong_sha256_and_leaves_nothing(tmp_path, capsys):
    mirror, files = make_mirror(tmp_path)
    bad = "00001/asset_socket.obj"
    manifest = write_manifest(tmp_path / "manifest.json", files, corrupt=bad)
    dest = tmp_path / "dest"
    argv = ["--manifest", str(manifest), "fetch", "--mirror", mirror.as_uri(), "--dest", str(dest)]
    assert assets_cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("estac-assets: error: sha256 mismatch for 00001/asset_socket.obj")
    assert len(err.splitlines()) == 1
    assert not (dest / bad).exists()
    assert not list(dest.rglob("*.part"))


def test_fetch_unknown_id_and_missing_mirror(tmp_path):
    mirror, files = make_mirror(tmp_path)
    manifest = write_manifest(tmp_path / "manifest.json", files)
    with pytest.raises(ValueError, match="99999"):
        assets.fetch(tmp_path / "d", mirror=str(mirror), ids=["99999"], manifest_path=manifest)
    with pytest.raises(OSError, match="cannot download"):
        assets.fetch(tmp_path / "d", mirror=str(tmp_path / "nowhere"), manifest_path=manifest)


def test_shipped_manifest_pins_upstream_and_covers_the_paper_ids():
    manifest = assets.load_manifest()
    assert len(manifest["upstream"]["commit"]) == 40
    assert assets.upstream_url(manifest).startswith("https://raw.githubusercontent.com/")
    for object_id in catalogue.PAPER_IDS:
        assert f"{object_id}/{assets.AUTOMATE_PLUG}" in manifest["files"]
        assert f"{object_id}/{assets.AUTOMATE_SOCKET}" in manifest["files"]
    if SHARED.is_dir():  # the reference copy matches the pinned sums
        rel = f"00015/{assets.AUTOMATE_PLUG}"
        assert assets.sha256_file(SHARED / rel) == manifest["files"][rel]


def test_cli_path_and_list_label_stand_ins(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(catalogue.ASSETS_ENV, str(tmp_path))
    assert assets_cli.main(["path"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path)
    assert assets_cli.main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split("\t")[0] for line in lines] == catalogue.list_objects()
    for line in lines[:5]:
        assert "stand-in" in line


def test_parametric_peg_in_hole_from_file(tmp_path):
    spec = {"peg_diameter_mm": 8.0, "hole_diameter_mm": 8.6, "depth_mm": 15, "chamfer_mm": 0.5}
    obj = load_object_file(write_spec(tmp_path, spec))
    assert obj.kind == "user" and obj.depth_m == pytest.approx(0.015) and obj.held_pieces
    report = collision.check_clearance(obj, collision.collision_geometry(obj))
    assert report.ok, report
    assert obj.grasp is not None and obj.grasp.grip_width_m == pytest.approx(0.008)
    with pytest.raises(ValueError, match="peg diameter < hole diameter"):
        load_object_file(write_spec(tmp_path, spec | {"hole_diameter_mm": 7.9}))
    with pytest.raises(ValueError, match=r"part\.yaml: chamfer_mm 50 is too large for the peg"):
        load_object_file(write_spec(tmp_path, spec | {"chamfer_mm": 50}))
    shallow = spec | {"depth_mm": 6, "chamfer_mm": 3.5}  # within the 4 mm radius, not 3 mm deep
    with pytest.raises(ValueError, match=r"part\.yaml: chamfer_mm 3\.5 .* must be below 3 mm"):
        load_object_file(write_spec(tmp_path, shallow))
    with pytest.raises(ValueError, match=r"missing field.*hole_diameter_mm"):
        load_object_file(write_spec(tmp_path, {"peg_diameter_mm": 8.0, "depth_mm": 15}))


def test_the_chamfer_finds_the_hole_of_a_plug_with_a_narrow_tip(tmp_path):
    """00345's and 00700's plugs end in a pin far narrower than the fit: the hole's wall is
    not within the tip's radius, and the chamfer's edge was not found."""
    from estac.models.chamfer import mesh_edges

    shaft = trimesh.creation.cylinder(radius=0.004, height=0.028)
    shaft.apply_translation([0.0, 0.0, 0.016])  # from z = 2 mm up
    pin = trimesh.creation.cylinder(radius=0.001, height=0.0021)
    pin.apply_translation([0.0, 0.0, 0.00105])  # the tip at z = 0, into the shaft
    plug = trimesh.util.concatenate([shaft, pin])  # two closed solids, overlapping
    socket = trimesh.creation.annulus(r_min=0.0043, r_max=0.01, height=0.02)
    socket.apply_translation([0.0, 0.0, 0.01])
    plug.export(tmp_path / "plug.obj")
    socket.export(tmp_path / "socket.obj")
    spec = {"plug_mesh": "plug.obj", "socket_mesh": "socket.obj", "depth_mm": 20.0}
    target_edge, held_edge = mesh_edges(load_object_file(write_spec(tmp_path, spec)))
    assert target_edge.hole and target_edge.z_m == pytest.approx(0.02, abs=2e-4)
    assert target_edge.radius_m == pytest.approx(0.0043, abs=1e-4)
    assert held_edge.radius_m == pytest.approx(0.001, abs=1e-4)


def test_the_chamfer_finds_a_post_below_the_mouth(tmp_path):
    """00703's mouth, the highest target surface near the axis, lies outside its bore: the
    post's top is then the top of the walls the bore touches."""
    from estac.models.chamfer import mesh_edges

    sleeve = trimesh.creation.annulus(r_min=0.0035, r_max=0.006, height=0.03)
    sleeve.apply_translation([0.0, 0.0, 0.015])
    post = trimesh.creation.cylinder(radius=0.0032, height=0.02)
    post.apply_translation([0.0, 0.0, 0.01])
    sleeve.export(tmp_path / "plug.obj")
    post.export(tmp_path / "socket.obj")
    spec = {"plug_mesh": "plug.obj", "socket_mesh": "socket.obj", "depth_mm": 22.0}
    obj = load_object_file(write_spec(tmp_path, spec))
    assert obj.inverse
    target_edge, _ = mesh_edges(obj)
    assert not target_edge.hole and target_edge.z_m == pytest.approx(0.02, abs=2e-4)
    assert target_edge.radius_m == pytest.approx(0.0032, abs=1e-4)
