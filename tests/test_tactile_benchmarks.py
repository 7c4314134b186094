"""The tactile benchmarks measure the right thing: accuracy against the sequence's true corners
(tracker), and a reduced decode that gives the full decode's image and strain (GelSight
decode). No timing thresholds: only that the timings are there and finite."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from estac.pipeline import bench
from estac.pipeline.benchmarks import gelsight_decode as decode_bench
from estac.pipeline.benchmarks import tracker as tracker_bench
from estac.tactile.gelsight import decode_frame, reduction_factor
from estac.tactile.strain import StrainEstimator, strain_px
from estac.tactile.tracker import HomographyTracker


def run_bench(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert bench.main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def assert_timings(figures: dict, *keys: str) -> None:
    for key in keys:
        assert math.isfinite(figures[key]) and figures[key] > 0.0, key


def test_tracker_benchmark_scores_both_trackers_against_the_true_corners(
    capsys: pytest.CaptureFixture[str],
) -> None:
    figures = run_bench(capsys, "tracker", "--frames", "8")
    assert figures["frames"] == 8
    # the patch moves by pixels between frames: a tracker scored against the wrong frame, or
    # one that does not follow, would be off by pixels, not hundredths
    assert figures["max_inter_frame_motion_px"] > 2.0
    for name in ("ours", "ecc"):
        assert figures[f"{name}_rmse_px_max"] < 0.05, name  # noisy (noise 2, JPEG q90)
        assert 0.0 < figures[f"{name}_clean_rmse_px_median"] < 0.05, name
    assert_timings(
        figures, "ours_ms_median", "ours_ms_p90", "ecc_ms_median", "ecc_ms_p90",
        "ours_cpu_ms_median", "ecc_cpu_ms_median",
    )  # fmt: skip


def test_tracker_benchmark_scores_a_tracker_that_does_not_follow_as_off(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The RMSE is the tracked corners' error against the truth: a tracker stuck on its
    template scores the motion itself, while the ECC baseline beside it stays accurate."""

    class StuckTracker(HomographyTracker):
        def update(self, image: np.ndarray) -> np.ndarray:
            return self.corners0

    monkeypatch.setattr(tracker_bench, "HomographyTracker", StuckTracker)
    figures = run_bench(capsys, "tracker", "--frames", "8", "--max-corner-motion-px", "6")
    # the RMS over four corners of a motion whose largest corner moves 6 px: in (3, 6] px
    assert 3.0 < figures["ours_rmse_px_max"] <= 6.0 + 1e-9
    assert figures["ours_clean_rmse_px_median"] > 1.0
    assert figures["ecc_rmse_px_max"] < 0.05


def test_gelsight_decode_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    figures = run_bench(capsys, "gelsight-decode", "--repeats", "1", "--video-frames", "1")
    factor = reduction_factor(decode_bench.SOURCE_SIZE, decode_bench.OUTPUT_SIZE)
    assert figures["reduction"] == factor == 8  # 3280x2464 -> 410x308 -> 320x240
    # the video path went through the driver's raw buffers at that reduction
    assert figures["video_raw_buffers"] is True and figures["video_reduction"] == factor
    assert figures["reduced_vs_full_mean_abs_grey"] < 2.0
    assert_timings(
        figures, "full_ms_median", "reduced_ms_median", "reduced_to_strain_ms_median",
        "video_read_ms_median",
    )  # fmt: skip


def test_the_reduced_decode_tracks_to_the_strain_of_the_full_decode() -> None:
    """The bench times the reduced decode in place of the full one: on a pressed Mini frame
    (shifted, turned and dilated), both decodes give 320x240 grey images whose tracked
    corners and strain are the true ones."""
    (W, H), (w, h) = decode_bench.SOURCE_SIZE, decode_bench.OUTPUT_SIZE
    shift_px, angle_deg, scale = np.array([2.5, 1.0]), 0.5, 1.015  # in output pixels
    template = decode_bench._mini_frame(1, np.random.default_rng(0))
    M = cv2.getRotationMatrix2D(((W - 1) / 2, (H - 1) / 2), angle_deg, scale)
    M[:, 2] += shift_px * W / w
    pressed = cv2.warpAffine(template, M, (W, H), borderMode=cv2.BORDER_REFLECT)
    jpegs = [cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
             for image in (template, pressed)]  # fmt: skip
    factor = reduction_factor((W, H), (w, h))
    decodes = {
        "full": [decode_bench._full_decode(jpeg) for jpeg in jpegs],
        "reduced": [decode_frame(jpeg, (w, h), factor) for jpeg in jpegs],
    }
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle_deg, scale)
    m[:, 2] += shift_px
    readings = {}
    for name, (first, second) in decodes.items():
        assert first.shape == second.shape == (h, w) and second.dtype == np.uint8, name
        estimator = StrainEstimator(first)
        corners0 = estimator.corners0
        readings[name] = estimator.update(second)
        true_corners = corners0 @ m[:, :2].T + m[:, 2]
        np.testing.assert_allclose(readings[name].corners_px, true_corners, atol=0.1)
        assert readings[name].raw_strain_px == pytest.approx(
            strain_px(true_corners, corners0), abs=0.1
        )
    assert readings["reduced"].raw_strain_px > 5.0  # a press the loop acts on (deadband 3)
    assert readings["reduced"].raw_strain_px == pytest.approx(
        readings["full"].raw_strain_px, abs=0.05
    )


def test_bad_argument_is_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["tracker", "--frames", "1"]) == 2
    assert capsys.readouterr().err.strip() == "estac-bench: error: --frames must be >= 2, got 1"
