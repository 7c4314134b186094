"""``estac-bench sim`` runs end to end and reports the figures the issue names."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from estac.pipeline.bench import main


def test_bench_sim_reports_speed_in_wiggling_contact(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    no_meshes = tmp_path / "assets"  # an empty assets dir selects the parametric stand-ins
    no_meshes.mkdir()
    argv = ["sim", "--json", "--sim-seconds", "0.4", "--rgbd-frames", "1", "--repeats", "1",
            "--assets", str(no_meshes)]
    assert main(argv) == 0
    figures = json.loads(capsys.readouterr().out)
    for key in ("realtime_factor_lock", "realtime_factor_automate", "rgbd_ms_median"):
        assert np.isfinite(figures[key]) and figures[key] > 0
    for key in ("lock", "automate"):  # the loop really was in contact, seen by the tracker
        assert figures[f"max_strain_px_{key}"] > 3.0
        assert np.isfinite(figures[f"physics_only_realtime_factor_{key}"])  # the baseline ran
    assert "stand-in" in figures["object_automate"]
    assert figures["repeats"] == 1


def test_bench_sim_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    for bad in (["--sim-seconds", "0"], ["--repeats", "0"]):
        assert main(["sim", *bad]) == 2
        assert capsys.readouterr().err.strip() == (
            "estac-bench: error: --sim-seconds must be > 0, --rgbd-frames and --repeats >= 1"
        )
