"""``estac-assets play --all``: the play survey's rows, its resumable CSV and its table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from user_objects import socket_with_square_hole

from estac.models.fit_play import FitPlay
from estac.pipeline import assets, play_survey
from estac.pipeline.play_survey import PlayRow, kept_min, markdown_table, read_rows, summary


def _row(object_id: str, status: str = "measured", kept: float = 0.9) -> PlayRow:
    return PlayRow(object_id, status, "" if status == "measured" else "the held mesh is open",
                   3, 40, 0.5, 0.5 * kept, kept, 25.0, 12.0)


def test_kept_is_the_least_ratio_over_the_cells_the_meshes_admit() -> None:
    mesh_m = np.array([[5e-4, 4e-4], [np.nan, 1e-3]])
    pieces_m = np.array([[5e-4, 1e-4], [0.0, 9e-4]])
    play = FitPlay(np.zeros(2), np.zeros(2), mesh_m, pieces_m)
    assert kept_min(play) == pytest.approx(0.25)  # the meshes' NaN cell is not counted
    pieces_m[0, 0] = np.nan  # only the pieces interfere there: none of that play is kept
    assert kept_min(FitPlay(np.zeros(2), np.zeros(2), mesh_m, pieces_m)) == 0.0
    assert math.isnan(kept_min(FitPlay(np.zeros(1), np.zeros(1), np.full((1, 1), np.nan),
                                       np.zeros((1, 1)))))


def test_rows_round_trip_and_another_versions_file_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "survey" / "play.csv"
    rows = [_row("00015"), _row("00074", "refused", math.nan)]
    for row in rows:
        play_survey.append_row(out, row)
    back = read_rows(out)
    assert list(back) == ["00015", "00074"]
    assert back["00015"] == rows[0]
    assert back["00074"].reason == rows[1].reason and math.isnan(back["00074"].kept_min)
    other = tmp_path / "other.csv"
    other.write_text("object_id,play\n00015,1\n")
    with pytest.raises(ValueError, match=r"other\.csv is not a play survey of this version"):
        read_rows(other)


def test_the_table_and_summary_count_the_goal() -> None:
    rows = [_row("00015", kept=0.95), _row("00320", kept=0.02), _row("00074", "refused", math.nan)]
    table = markdown_table(rows)
    assert "| 00015 | measured | 95% |" in table and "| 00320 | measured | 2% |" in table
    assert "| 00074 | refused: the held mesh is open | -% |" in table
    assert summary(rows) == ("1 of 2 measured assemblies keep at least 80% of their play "
                             "(1 refused, 0 crashed, 0 failed)")


def _write_assembly(root: Path, object_id: str, *, open_plug: bool = False) -> None:
    """A 10 mm square peg in an 11 mm square hole, in AutoMate's layout (metres)."""
    folder = root / object_id
    folder.mkdir(parents=True)
    socket_with_square_hole(0.02, 0.0055, 0.03, 0.015).export(folder / "asset_socket.obj")
    plug = trimesh.creation.box([0.01, 0.01, 0.04])
    plug.apply_translation([0.0, 0.0, 0.035])
    if open_plug:
        plug = trimesh.Trimesh(plug.vertices, plug.faces[1:], process=False)
    plug.export(folder / "asset_plug.obj")


def test_the_survey_measures_refuses_and_resumes(tmp_path, capsys, monkeypatch) -> None:
    _write_assembly(tmp_path / "meshes", "90001")
    _write_assembly(tmp_path / "meshes", "90002", open_plug=True)
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "play.csv"
    argv = ["--assets", str(tmp_path / "meshes"), "play", "--all", "--out", str(out),
            "--samples", "2000", "--sim-seconds", "0.2", "-q"]
    assert assets.main(argv) == 0
    first = capsys.readouterr().out
    rows = read_rows(out)
    measured, refused = rows["90001"], rows["90002"]
    assert measured.status == "measured" and measured.pieces_held >= 1
    assert measured.pieces_target >= 4  # a hole needs pieces around it
    assert 0.3 < measured.mesh_play_min_mm < 0.7  # 0.5 mm a side, the slide's resolution
    assert 0.0 <= measured.kept_min <= 1.05 and measured.physics_realtime_factor > 0
    assert refused.status == "refused" and "not watertight (closed)" in refused.reason
    assert "assemblies keep at least 80% of their play (1 refused, 0 crashed, 0 failed)" in first

    def measured_again(*_args: object) -> PlayRow:
        raise AssertionError("a surveyed assembly was measured again")

    monkeypatch.setattr(play_survey, "survey_row", measured_again)
    assert assets.main(argv) == 0  # resumed: every id is in the CSV already
    assert capsys.readouterr().out == first


def test_a_part_the_speed_bench_cannot_set_up_is_still_measured(tmp_path, monkeypatch) -> None:
    """00032: the bench found no rim 1.5 mm off the axis; its play is measured all the same."""
    from estac.pipeline.benchmarks import sim

    def no_rim(*_args: object, **_kwargs: object) -> dict:
        raise sim.NoRimContact("90001: no contact 1.5 mm off the axis")

    _write_assembly(tmp_path / "meshes", "90001")
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(sim, "time_wiggling", no_rim)
    row = play_survey.survey_row("90001", tmp_path / "meshes", 2000, 0.2)
    assert row.status == "measured" and math.isfinite(row.kept_min)
    assert math.isnan(row.physics_realtime_factor)
    assert row.reason == "speed not measured: 90001: no contact 1.5 mm off the axis"


def test_a_fault_is_no_refusal_and_is_surveyed_again(tmp_path, capsys, monkeypatch) -> None:
    """01092's MuJoCo compile error had passed as a refusal: any exception but the
    catalogue's ``Refused`` is a failed row, the command exits 1, and a rerun measures it."""
    from estac.models import collision

    _write_assembly(tmp_path / "meshes", "90001")
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "play.csv"
    argv = ["--assets", str(tmp_path / "meshes"), "play", "--all", "--out", str(out),
            "--samples", "2000", "--sim-seconds", "0.2", "-q"]
    real_geometry = collision.collision_geometry

    def compile_error(*_args: object, **_kwargs: object) -> None:
        raise ValueError("Error: mesh has coplanar vertices")

    monkeypatch.setattr(collision, "collision_geometry", compile_error)
    assert assets.main(argv) == 1
    assert "(0 refused, 0 crashed, 1 failed)" in capsys.readouterr().out
    row = read_rows(out)["90001"]
    assert row.status == "failed" and row.reason == "ValueError: Error: mesh has coplanar vertices"
    monkeypatch.setattr(collision, "collision_geometry", real_geometry)
    assert assets.main(argv) == 0
    assert read_rows(out)["90001"].status == "measured"  # the newer row wins


def test_bad_survey_input_is_one_line(tmp_path, capsys) -> None:
    _write_assembly(tmp_path, "90001")
    base = ["--assets", str(tmp_path), "play", "--all"]
    cases = [
        ([*base, "90001"], "give no object id"),
        ([*base, "--ids", "12345", "--out", str(tmp_path / "p.csv")], "--ids: not in"),
        ([*base, "--out", str(tmp_path)], "is a directory"),
        ([*base, "--sim-seconds", "0"], "--sim-seconds and --samples must be > 0"),
    ]
    for argv, message in cases:
        assert assets.main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.splitlines()) == 1


SHARED = Path(__file__).resolve().parents[2] / "shared" / "automate"


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED / "00015").is_dir(), reason="AutoMate meshes not present")
def test_every_assembly_the_twin_takes_keeps_80_percent_of_its_play(tmp_path) -> None:
    """Issue 25's check over every AutoMate assembly present (about 1.5 h on 2 cores, CoACD
    included; decompositions come from the user's cache). Refused rows must be the stated
    refusals: a mesh no standard repair closes, or a fit the twin's contacts cannot resolve."""
    out = tmp_path / "play.csv"
    assert assets.main(["--assets", str(SHARED), "play", "--all", "--out", str(out), "-q"]) == 0
    rows = list(read_rows(out).values())
    assert [r.object_id for r in rows if r.status == "measured" and not r.meets_goal] == []
    refused = [r for r in rows if r.status == "refused"]
    assert all("not watertight" in r.reason or "tighter than the twin's contacts" in r.reason
               for r in refused), [r.reason for r in refused]
    assert len(rows) - len(refused) >= 85  # of the 100 released
