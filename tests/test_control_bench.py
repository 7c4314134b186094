"""``estac-bench esc`` runs, compares equal computations and reports the target."""

from __future__ import annotations

import json

from pipeline.bench import main


def test_esc_benchmark_reports_step_times_against_its_baselines(capsys):
    assert main(["esc", "--json", "--steps", "300", "--repeats", "1"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["max_theta_hat_difference"] < 1e-9
    for key in ("esc_step_us", "baseline_step_us", "frames_baseline_us_per_iteration"):
        assert figures[key] > 0.0
    assert figures["meets_target"] == (figures["esc_step_us"] <= figures["target_us"] == 50.0)


def test_esc_benchmark_rejects_bad_arguments(capsys):
    assert main(["esc", "--steps", "0"]) == 2
    assert capsys.readouterr().err.startswith("estac-bench: error: ")
