"""``estac-pose-eval`` end to end on a few rendered samples, its JSON and files; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from estac.models.catalogue import InsertionObject, Symmetry, get_object
from estac.pipeline.pose_eval import main, target_symmetry

JSON_KEYS = {"object", "samples", "estimator", "rot_err_deg", "trans_err_m", "re_deg_median",
             "te_mm_median", "within_basin", "time_s_median", "start_te_mm_median",
             "start_re_deg_median"}


def run_json(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_sim_run_reports_the_paper_table_and_replays(tmp_path, capsys):
    out = tmp_path / "out"
    figures = run_json(capsys, ["--object", "00320", "--samples", "2", "--seed", "3",
                                "--out", str(out), "--save-bop", "--json", "--ideal-sensors"])
    assert set(figures) == JSON_KEYS
    # exact sensors: the start is off by the estimate's own error
    assert figures["start_te_mm_median"] == pytest.approx(figures["te_mm_median"])
    assert figures["object"] == "00320" and figures["samples"] == 2
    assert figures["estimator"] == "icp"
    assert set(figures["rot_err_deg"]) == {"pitch", "roll", "yaw"}
    assert set(figures["trans_err_m"]) == {"x", "y", "z"}
    assert all(len(v) == 2 and v[0] >= 0 for v in figures["rot_err_deg"].values())
    assert figures["te_mm_median"] < 1.0 and figures["re_deg_median"] < 1.0
    assert figures["within_basin"] == 1.0 and figures["time_s_median"] > 0
    table = (out / "pose_eval.md").read_text()
    assert "| 00320 |" in table and "pitch (deg)" in table
    assert len((out / "pose_eval.csv").read_text().strip().splitlines()) == 3  # header + 2
    assert (out / "pose_eval.png").stat().st_size > 1000

    replayed = run_json(capsys, ["--object", "00320", "--replay", str(out / "bop"),
                                 "--out", str(tmp_path / "replay"), "--json"])
    assert replayed["samples"] == 2
    assert replayed["te_mm_median"] == pytest.approx(figures["te_mm_median"], abs=1e-3)


def test_a_real_cells_errors_put_the_start_millimetres_off(tmp_path, capsys):
    """With the budget: the lens, depth bias and click move the estimate in the camera
    frame; hand-eye and TCP offset move the start further, to the paper's order."""
    budget = run_json(capsys, ["--object", "00320", "--samples", "2", "--seed", "3",
                               "--out", str(tmp_path / "budget"), "--json", "-q",
                               "--sensor-errors"])
    assert 0.5 < budget["te_mm_median"] < 5.0
    assert budget["start_te_mm_median"] != pytest.approx(budget["te_mm_median"])
    assert 1.0 < budget["start_te_mm_median"] < 7.0


@pytest.mark.parametrize(("argv", "message"), [
    (["--object", "nope"], "unknown object id 'nope'"),
    (["--object", "00320", "--estimator", "magic"], "unknown pose estimator 'magic'"),
    (["--object", "00320", "--samples", "0"], "--samples must be >= 1"),
    (["--object", "00320", "--seed", "-1"], "--seed must be in 0..4294967295, got -1"),
    (["--object", "00320", "--seed", str(2**32)], "--seed must be in 0..4294967295"),
])
def test_bad_input_exits_2_with_one_line(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("estac-pose-eval: error: ") and message in err[0]


def test_replay_of_a_missing_folder_exits_2(capsys, tmp_path):
    assert main(["--object", "00320", "--replay", str(tmp_path / "none"),
                 "--out", str(tmp_path)]) == 2
    assert "not a BOP scene" in capsys.readouterr().err


def test_symmetry_is_the_one_the_cameras_see():
    block = trimesh.creation.box((0.03, 0.02, 0.01))
    block.apply_translation((0.0, 0.0, 0.005))
    opening = np.eye(4)
    opening[2, 3] = 0.01
    obj = InsertionObject("block", "block", block, block, opening, 0.005, "parametric")
    assert target_symmetry(obj).order == 2  # an oblong block maps onto itself turned 180 deg
    declared = InsertionObject("block", "block", block, block, opening, 0.005, "parametric",
                               symmetry=Symmetry(4))
    assert target_symmetry(declared).order == 4  # the catalogue's word wins when it has one


def test_a_lock_keeps_the_symmetry_of_its_keyway():
    """L3's body looks the same turned a quarter (bar its lug) but its key fits one way; L2's
    dimple key is reversible. The design, not the look of the body, decides."""
    assert target_symmetry(get_object("L3")).order == 1
    assert target_symmetry(get_object("L2")).order == 2
    block = trimesh.creation.box((0.02, 0.02, 0.01))
    block.apply_translation((0.0, 0.0, 0.005))
    opening = np.eye(4)
    opening[2, 3] = 0.01
    square_lock = InsertionObject("sq", "sq", block, block, opening, 0.005, "parametric",
                                  kind="lock")
    assert target_symmetry(square_lock).order == 1  # no keyway symmetry declared
