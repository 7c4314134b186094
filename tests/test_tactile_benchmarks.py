"""The tactile benchmarks run end to end and report the keys others read (no timing asserts)."""

from __future__ import annotations

import json

import pytest

from pipeline import bench


def run_bench(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert bench.main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_tracker_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    figures = run_bench(capsys, "tracker", "--frames", "8")
    for key in (
        "ours_ms_median",
        "ours_ms_p90",
        "ecc_ms_median",
        "speedup_vs_ecc",
        "ours_rmse_px_median",
        "ecc_rmse_px_median",
        "ours_clean_rmse_px_median",
        "ecc_clean_rmse_px_median",
    ):
        assert figures[key] > 0, key
    assert figures["ours_rmse_px_median"] < 0.05
    assert figures["ecc_rmse_px_median"] < 0.05
    assert figures["speedup_vs_ecc"] == pytest.approx(
        figures["ecc_ms_median"] / figures["ours_ms_median"]
    )


def test_gelsight_decode_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    figures = run_bench(capsys, "gelsight-decode", "--repeats", "1", "--video-frames", "1")
    assert figures["full_ms_median"] > 0 and figures["reduced_ms_median"] > 0
    assert figures["reduction"] == 8
    assert figures["video_raw_buffers"] is True and figures["video_reduction"] == 8
    assert figures["reduced_vs_full_mean_abs_grey"] < 2.0


def test_bad_argument_is_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["tracker", "--frames", "1"]) == 2
    assert capsys.readouterr().err.strip() == "estac-bench: error: --frames must be >= 2, got 1"
