"""``estac-bench esc``: its baseline is the same computation as the ESC, and the bench checks it.

No timing thresholds here (``estac-bench esc`` itself reports against its 50 us target).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from estac.control.esc import EscConfig, ExtremumSeekingController
from estac.pipeline.bench import main
from estac.pipeline.benchmarks import esc as esc_bench

TIMINGS_US = (
    "esc_step_us", "baseline_step_us", "safety_and_frames_us_per_iteration",
    "frames_us_per_iteration", "frames_baseline_us_per_iteration",
)


def test_the_authors_style_baseline_computes_the_same_commands_and_estimates():
    """Fed the bench's samples, the per-axis scalar loop gives the ESC's command and theta_hat
    at every step, on a trajectory that moves (the comparison is not one of two zeros)."""
    config = EscConfig.paper()
    times_s, noise = esc_bench._samples(300)
    ours, baseline = ExtremumSeekingController(config), esc_bench.AuthorsStyleEsc(config)
    for t_s, n in zip(times_s.tolist(), noise.tolist(), strict=True):
        command = ours.command(t_s)
        np.testing.assert_allclose(baseline.command(t_s), command, rtol=0.0, atol=1e-12)
        ours.update(t_s, float(command[1]) + n)
        baseline.update(t_s, baseline.command(t_s)[1] + n)
        np.testing.assert_allclose(baseline.theta_hat, ours.theta_hat, rtol=0.0, atol=1e-12)
    # the objective is theta_y (+ noise): both descended it by millimetres after the warm-up
    assert ours.theta_hat[1] < -1e-3


def test_esc_benchmark_reports_equal_computations_and_its_timings(capsys):
    assert main(["esc", "--json", "--steps", "300", "--repeats", "1"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["steps"] == 300 and figures["target_us"] == esc_bench.TARGET_US
    assert figures["max_theta_hat_difference"] < 1e-9
    for key in TIMINGS_US:
        assert math.isfinite(figures[key]) and figures[key] > 0.0, key
    assert isinstance(figures["meets_target"], bool)


def test_esc_benchmark_refuses_a_baseline_that_computes_something_else(monkeypatch):
    class SlowerGain(esc_bench.AuthorsStyleEsc):
        def __init__(self, config: EscConfig) -> None:
            super().__init__(config)
            self.k = [1.01 * k for k in self.k]

    monkeypatch.setattr(esc_bench, "AuthorsStyleEsc", SlowerGain)
    with pytest.raises(RuntimeError, match="disagree"):
        esc_bench.run(argparse.Namespace(steps=300, repeats=1))


def test_esc_benchmark_rejects_bad_arguments(capsys):
    assert main(["esc", "--steps", "0"]) == 2
    assert capsys.readouterr().err.startswith("estac-bench: error: ")
