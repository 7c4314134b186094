"""estac-experiment: presets, seeds, resuming, the tables' layout and the paper's numbers.

Only ``test_smoke_preset_runs_once_and_resumes`` simulates (two short trials); everything
else runs on hand-made rows.
"""

from __future__ import annotations

import importlib.util
import io
import json
import math

import numpy as np
import pytest

from estac.pipeline import paper_results as paper
from estac.pipeline.experiment import (
    COLUMNS,
    KEY_COLUMNS,
    LOCK_CHAMFER_MM,
    PRESETS,
    TrialJob,
    TrialProgress,
    build_jobs,
    derive_seed,
    main,
    read_trials,
    run_experiment,
    run_job,
    start_theta,
    trial_key,
)
from estac.pipeline.experiment_report import (
    group_stats,
    stats,
    summarise,
    summary_lines,
    tables_markdown,
    write_report,
)

RAY_INSTALLED = importlib.util.find_spec("ray") is not None


def _jobs(name: str) -> list[TrialJob]:
    preset = PRESETS[name]
    return build_jobs(preset, list(preset.objects), preset.trials, preset.controller,
                      preset.max_time_s)


def _row(**fields: object) -> dict[str, str]:
    """A trials.csv row as csv.DictReader gives it."""
    row = {name: "" for name in COLUMNS}
    row.update({"preset": "one-axis", "object": "L4", "chamfer_mm": "0.300", "init": "aligned",
                "trial": "0", "controller": "esc", "success": "0", "stop_reason": "timeout",
                "insertion_time_s": "900", "wall_time_s": "300", "max_time_s": "900",
                "geometry_source": "parametric (estac lock design)"})
    row.update({k: str(v) for k, v in fields.items()})
    return row


def _trials(n: int, successes: int, time_s: float = 100.0, **fields: object) -> list[dict]:
    return [_row(trial=i, success=int(i < successes),
                 stop_reason="success" if i < successes else "timeout",
                 insertion_time_s=time_s if i < successes else 900, **fields)
            for i in range(n)]


def test_seeds_are_stable_and_distinct_per_trial_but_shared_by_chamfer_and_controller():
    assert derive_seed("one-axis", "L1", "perturb x=2.5", 0) == 841429564
    assert derive_seed("smoke", "00346", "vision", 0) == 616387106
    seeds = {job.seed for job in _jobs("one-axis")}
    assert len(seeds) == 240 and all(0 <= s < 2**31 for s in seeds)
    chamfered = TrialJob("vision", "00346", 0.707, "vision", 3, "esc", 900.0)
    plain = TrialJob("vision", "00346", 0.0, "vision", 3, "cma", 900.0)
    assert chamfered.seed == plain.seed and chamfered.key != plain.key


def test_presets_follow_the_papers_protocols():
    counts = {name: len(_jobs(name)) for name in ("one-axis", "random-6dof", "vision", "cma")}
    assert counts == {"one-axis": 240, "random-6dof": 120, "vision": 140, "cma": 96}
    for name in counts:
        keys = [job.key for job in _jobs(name)]
        assert len(set(keys)) == len(keys)
    vision = _jobs("vision")
    assert {j.chamfer_mm for j in vision if j.object_id == "00296"} == {0.707, 0.0}
    assert {j.chamfer_mm for j in vision if j.object_id == "L1"} == {LOCK_CHAMFER_MM}
    assert {j.controller for j in _jobs("cma")} == {"cma"}
    smoke = _jobs("smoke")
    assert len(smoke) <= 3 and all(j.max_time_s <= 60 for j in smoke)


def test_a_lock_chamfer_rebuilds_the_locks_alone_on_the_same_starts():
    vision = PRESETS["vision"]
    designed = build_jobs(vision, ["L1", "00296"], 1, "esc", 900.0)
    bevelled = build_jobs(vision, ["L1", "00296"], 1, "esc", 900.0, lock_chamfer_mm=0.3)
    assert {j.chamfer_mm for j in designed if j.object_id == "L1"} == {LOCK_CHAMFER_MM}
    assert {j.chamfer_mm for j in bevelled if j.object_id == "L1"} == {0.3}
    assert [j for j in bevelled if j.object_id == "00296"] == [
        j for j in designed if j.object_id == "00296"]
    lock = [(a, b) for a, b in zip(designed, bevelled, strict=True) if a.object_id == "L1"]
    assert all(a.seed == b.seed and a.key != b.key for a, b in lock)


def test_a_lock_depth_counts_the_named_locks_in_there_on_the_same_starts():
    vision = PRESETS["vision"]
    whole = build_jobs(vision, ["L1", "L3", "00296"], 1, "esc", 900.0)
    shorter = build_jobs(vision, ["L1", "L3", "00296"], 1, "esc", 900.0,
                         lock_depths_mm=(("L3", 6.6),))
    assert all(j.depth_m == pytest.approx(0.0066) for j in shorter if j.object_id == "L3")
    assert {j.depth_m for j in shorter if j.object_id == "L1"} == {None}
    assert [j for j in shorter if j.object_id == "00296"] == [
        j for j in whole if j.object_id == "00296"]
    locks = [(a, b) for a, b in zip(whole, shorter, strict=True) if a.object_id != "00296"]
    assert all(a.seed == b.seed and a.key != b.key and a.spec_id != b.spec_id
               for a, b in locks)  # the run's locks are keyed apart from the whole depth's
    assert {b.twin_text for _, b in locks} == {"lock_depth_mm=L3:6.6"}


def test_random_starts_are_drawn_from_the_seed_within_the_papers_ranges():
    jobs = [TrialJob("random-6dof", "L2", 0.3, "random6dof", i, "esc", 900.0) for i in range(20)]
    thetas = np.array([start_theta(job) for job in jobs])
    np.testing.assert_array_equal(thetas, [start_theta(job) for job in jobs])
    assert np.all(thetas[:, 1] == 0) and np.all(np.abs(thetas[:, [0, 2]]) <= 0.0025)
    assert np.all(np.abs(thetas[:, 3:]) <= math.radians(10)) and len(np.unique(thetas[:, 0])) == 20
    one_axis = TrialJob("one-axis", "L2", 0.3, "perturb rz=-5", 0, "esc", 900.0)
    np.testing.assert_allclose(start_theta(one_axis), [0, 0, 0, 0, 0, math.radians(-5)])


def test_resume_runs_only_the_trials_missing_from_the_csv(tmp_path):
    jobs = _jobs("cma")[:5]
    csv_path = tmp_path / "trials.csv"
    ran: list[list[TrialJob]] = []

    def fake_results(todo):
        ran.append(todo)
        return [_row(preset=j.preset, object=j.object_id, chamfer_mm=j.chamfer_mm, init=j.init,
                     trial=j.trial, controller=j.controller) for j in todo]

    sink = io.StringIO()
    paths = {"cma": csv_path}
    first = run_experiment(jobs[:3], paths, results=fake_results, progress=TrialProgress(3, sink))
    second = run_experiment(jobs, paths, results=fake_results, progress=TrialProgress(2, sink))
    assert (first["cma"].run, second["cma"].run, second["cma"].skipped) == (3, 2, 3)
    assert [j.key for j in ran[1]] == [j.key for j in jobs[3:]]
    assert sorted(trial_key(r) for r in read_trials(csv_path)) == sorted(j.key for j in jobs)
    assert run_experiment(jobs, paths, results=fake_results)["cma"].run == 0 and len(ran) == 2
    csv_path.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="columns differ"):
        run_experiment(jobs, paths, results=fake_results)


def test_presets_share_one_pool_and_each_row_goes_to_its_presets_csv(tmp_path):
    jobs = _jobs("vision")[:2] + _jobs("cma")[:3]
    paths = {"vision": tmp_path / "vision.csv", "cma": tmp_path / "cma.csv"}
    calls: list[list[TrialJob]] = []

    def fake_results(todo):
        calls.append(todo)
        for j in reversed(todo):  # in any order, as a pool returns them
            yield _row(preset=j.preset, object=j.object_id, chamfer_mm=j.chamfer_mm,
                       init=j.init, trial=j.trial, controller=j.controller)

    stats = run_experiment(jobs, paths, results=fake_results,
                           progress=TrialProgress(5, io.StringIO()))
    assert len(calls) == 1 and [j.key for j in calls[0]] == [j.key for j in jobs]
    for preset, n in (("vision", 2), ("cma", 3)):
        assert {r["preset"] for r in read_trials(paths[preset])} == {preset}
        assert (stats[preset].run, len(read_trials(paths[preset]))) == (n, n)
    assert stats["cma"].wall_time_s >= 0.0 and stats["vision"].wall_time_s >= 0.0


def test_progress_bar_shows_count_and_eta():
    now = [0.0]
    sink = io.StringIO()
    bar = TrialProgress(4, sink, clock=lambda: now[0])
    now[0] = 30.0
    bar.update(_row(success=1, stop_reason="success"))
    line = sink.getvalue().strip()
    assert "1/4" in line and "ok 1" in line and "ETA 1m30s" in line and "elapsed 0m30s" in line


def test_one_axis_table_puts_ours_beside_the_papers_cells():
    rows = (_trials(3, 2, 100.0, init="perturb x=-2.5") + _trials(3, 3, 50.0, init="perturb rz=10")
            + _trials(3, 0, object="L2", init="perturb x=2.5"))
    text = tables_markdown("one-axis", rows)
    header = next(line for line in text.splitlines() if line.startswith("| object | x -2.5 mm"))
    assert header.split(" | ")[-1] == "rz 10 deg |" and header.count("|") == 22
    success = text.split("Success rate (%), ours / paper:")[1]
    l4 = next(line for line in success.splitlines() if line.startswith("| L4 |"))
    cells = [c.strip() for c in l4.strip("|").split("|")]
    assert cells[1] == "67 / 100" and cells[2] == "." and cells[20] == "100 / 100"
    l2 = next(line for line in success.splitlines() if line.startswith("| L2 |"))
    assert [c.strip() for c in l2.strip("|").split("|")][4] == "0 / 0"
    times = text.split("Mean insertion time")[1]
    l4_times = next(line for line in times.splitlines() if line.startswith("| L4 |"))
    assert [c.strip() for c in l4_times.strip("|").split("|")][1] == "100 / 86"
    summary = {s["label"]: s for s in summary_lines("one-axis", rows)}
    assert summary["one-axis"]["n"] == 9 and summary["one-axis"]["success_pct"] == 5 / 9 * 100
    assert summary["one-axis L4"]["paper_success_pct"] == 98.0
    assert "one-axis small (1.9 mm, 5 deg)" not in summary  # no small perturbation run


def test_random_table_bins_the_drawn_starts():
    rows = [_row(preset="random-6dof", init="random6dof", trial=i, start_x_mm=x,
                 start_z_mm=0.5, start_rx_deg=-7, start_ry_deg=1, start_rz_deg=9,
                 success=int(x > 0), stop_reason="success" if x > 0 else "timeout",
                 insertion_time_s=200)
            for i, x in enumerate((-2.2, -1.0, 0.5, 1.0, 2.5))]
    text = tables_markdown("random-6dof", rows)
    counts = text.split("Our trials per cell:")[1]
    l4 = next(line for line in counts.splitlines() if line.startswith("| L4 |"))
    assert [c.strip() for c in l4.strip("|").split("|")][1:5] == ["1", "1", "2", "1"]
    assert "| paper | 2 | 9 | 15 | 4 |" in counts
    success = text.split("Success rate (%), ours / paper:")[1]
    l4 = next(line for line in success.splitlines() if line.startswith("| L4 |"))
    assert [c.strip() for c in l4.strip("|").split("|")][1:5] == [
        "0 / 100", "0 / 100", "100 / 100", "100 / 100"]


def test_vision_table_splits_chamfered_and_not():
    rows = (_trials(10, 8, preset="vision", object="L1", init="vision")
            + _trials(10, 10, preset="vision", object="00340", chamfer_mm="0.707", init="vision")
            + _trials(10, 3, preset="vision", object="00340", chamfer_mm="0.000", init="vision"))
    text = tables_markdown("vision", rows)
    assert "| L1 | 80 / 80 | . | - | 100 | 10 |" in text
    assert "| 00340 | 100 / 100 | 30 / 30 | 80 | 100 | 10 + 10 |" in text
    summary = {s["label"]: s["success_pct"] for s in summary_lines("vision", rows)}
    assert summary == {"vision locks": 80.0, "vision assemblies chamfered (Ours)": 100.0,
                       "vision assemblies not chamfered (Ours-NC)": 30.0}
    groups = group_stats(rows)
    assert [(g["object"], g["chamfer_mm"], g["successes"]) for g in groups] == [
        ("L1", "0.300", 8), ("00340", "0.707", 10), ("00340", "0.000", 3)]
    result = summarise("vision", rows, run=6, skipped=24, wall_time_s=1800.0, requested=30)
    assert result["trials_per_hour"] == 12.0 and result["projected_wall_h"] == 2.5
    assert result["success_rate"] == 21 / 30


def test_report_writes_tables_notes_and_plots(tmp_path):
    rows = (_trials(3, 2, init="perturb x=-2.5", max_strain_px=4.0)
            + _trials(3, 1, init="perturb x=1.9", max_strain_px=0.0, controller="esc-search")
            + _trials(2, 2, init="perturb z=1.9", max_strain_px=0.0, controller="esc-adaptive"))
    written = write_report("one-axis", rows, tmp_path)
    assert {p.name for p in written} == {"tables.md", "success_vs_perturbation.png",
                                         "insertion_times.png"}
    assert all(p.stat().st_size > 1000 for p in written)
    notes = (tmp_path / "tables.md").read_text().split("How the simulation differs")[1]
    assert "parametric locks (L4; estac.models.locks)" in notes
    assert "3 of 8 trials ran out of time" in notes
    assert "in 5 of 8 trials it never left the 3 px dead band" in notes
    assert "3 trials ran esc-search" in notes  # beyond the paper, and said so
    assert "2 trials ran esc-adaptive: esc-search with a 1 mm/s feed" in notes


def test_paper_results_spot_checks():
    l4 = [paper.ONE_AXIS_SUCCESS_PCT["L4"][column] for column in paper.ONE_AXIS_COLUMNS]
    assert l4 == [100] * 11 + [67] + [100] * 8
    assert paper.ONE_AXIS_TIME_S["L1"][("z", 2.5)] is None
    assert paper.ONE_AXIS_TIME_S["L2"][("z", 1.9)] == 739
    assert paper.CMA_SUCCESS_PCT["L3"][("rz", -5.0)] == 100
    assert np.mean(l4) == pytest.approx(paper.SUMMARY["one-axis L4"][0], abs=0.5)
    cma = [v for row in paper.CMA_SUCCESS_PCT.values() for v in row.values()]
    assert np.mean(cma) == pytest.approx(paper.SUMMARY["cma"][0], abs=0.5)

    def mean(table, ids):
        return np.mean([table[i] for i in ids])

    assert mean(paper.VISION_OURS_PCT, paper.VISION_LOCKS) == 75
    assert mean(paper.VISION_OURS_PCT, paper.VISION_ASSEMBLIES) == 98
    assert mean(paper.VISION_OURS_NC_PCT, paper.VISION_ASSEMBLIES) == 50
    assert mean(paper.VISION_AUTOMATE_PCT, paper.VISION_ASSEMBLIES) == 86
    for axis in ("x", "z", "rx", "ry", "rz"):
        n = sum(v for (a, _), v in paper.RANDOM_TRIALS_PER_BIN.items() if a == axis)
        assert n == paper.RANDOM_TRIALS_PER_LOCK
    assert paper.RANDOM_TIME_S["L2"][("x", (-2.5, -1.9))] == 1360


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["sideways"], "valid names: one-axis, random-6dof, vision, cma, automate-100, smoke, "
                       "paper"),
        (["paper", "--trials", "0"], "--trials must be >= 1"),
        (["smoke", "--objects", "99999"], "valid ids"),
        (["smoke", "--workers", "0"], "--workers must be >= 1"),
        (["smoke", "--trials", "0"], "--trials must be >= 1"),
        (["smoke", "--controller", "pid"],
         "--controller must be one of esc, esc-search, esc-adaptive, cma"),
        (["smoke", "--max-time-s", "-5"], "--max-time-s must be > 0"),
        (["smoke", "--lock-chamfer-mm", "2"], "--lock-chamfer-mm 2 is too large for L4"),
        (["smoke", "--lock-chamfer-mm", "-1"], "--lock-chamfer-mm must be finite and >= 0"),
        (["smoke", "--lock-depth-mm", "L4=30"], "--lock-depth-mm L4=30: must be above 1.5 mm "
                                                "(the judge's tolerance) and at most L4's whole "
                                                "depth, 20 mm"),
        (["smoke", "--lock-depth-mm", "L4=1"], "must be above 1.5 mm"),
        (["smoke", "--lock-depth-mm", "L4=deep"], "'deep' is not a number of millimetres"),
        (["smoke", "--lock-depth-mm", "L4"], "want LOCK=MM with LOCK one of L1, L2, L3, L4"),
        (["smoke", "--lock-depth-mm", "L1=10"], "this run does not include L1"),
        (["smoke", "--lock-depth-mm", "L4=10", "L4=12"], "L4 is named twice"),
        (["smoke", "--ray", "auto"],
         "--ray auto: cannot connect" if RAY_INSTALLED else "'ray' package"),
    ],
)
def test_bad_input_is_one_line_and_runs_nothing(capsys, tmp_path, argv, needle):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("estac-experiment: error:")
    assert needle in err
    assert not (tmp_path / "out").exists()


def test_paper_runs_the_whole_protocol_into_a_folder_per_preset(capsys, tmp_path, monkeypatch):
    ran: list[TrialJob] = []

    def fake_job(job: TrialJob) -> dict[str, str]:
        ran.append(job)
        return _row(preset=job.preset, object=job.object_id, chamfer_mm=f"{job.chamfer_mm:.3f}",
                    init=job.init, trial=job.trial, controller=job.controller, wall_time_s=1.5,
                    **{f"start_{axis}": 0.0 for axis in ("x_mm", "y_mm", "z_mm", "rx_deg",
                                                         "ry_deg", "rz_deg")})

    monkeypatch.setattr("estac.pipeline.experiment.run_job", fake_job)
    argv = ["paper", "--objects", "L4", "--trials", "1", "--controller", "esc-search",
            "--workers", "1", "--out", str(tmp_path), "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    names = [s["preset"] for s in summary["presets"]]
    assert names == ["one-axis", "random-6dof", "vision", "cma"]
    assert [s["n_run"] for s in summary["presets"]] == [20, 1, 1, 8]
    assert {j.controller for j in ran if j.preset != "cma"} == {"esc-search"}
    assert {j.controller for j in ran if j.preset == "cma"} == {"cma"}  # the baseline stays
    for name in names:
        assert (tmp_path / name / "trials.csv").is_file()
        assert (tmp_path / name / "tables.md").is_file()
    assert summary["target_wall_h"] == 2.0 and summary["wall_time_h"] >= 0.0
    assert main(argv) == 0  # resumed: nothing left to run
    again = json.loads(capsys.readouterr().out)
    assert [s["n_run"] for s in again["presets"]] == [0, 0, 0, 0] and len(ran) == 30


def test_smoke_preset_runs_once_and_resumes(capsys, tmp_path):
    """The one simulating test: two short trials, then a rerun that runs none."""
    argv = ["smoke", "--out", str(tmp_path), "--workers", "1", "--json", "--ideal-sensors"]
    assert main(argv) == 0
    first = json.loads(capsys.readouterr().out)
    assert (first["n_run"], first["n_skipped"], first["n_trials"]) == (2, 0, 2)
    assert first["trials_per_hour"] > 0
    rows = {r["object"]: r for r in read_trials(tmp_path / "trials.csv")}
    assert rows["00296"]["success"] == "1" and float(rows["00296"]["true_depth_mm"]) > 5.0
    assert rows["L4"]["stop_reason"] in ("success", "timeout")
    assert int(rows["L4"]["seed"]) == derive_seed("smoke", "L4", "aligned", 0)
    assert main(argv) == 0
    second = json.loads(capsys.readouterr().out)
    assert (second["n_run"], second["n_skipped"], second["n_trials"]) == (0, 2, 2)
    assert second["groups"] == first["groups"]
    assert (tmp_path / "tables.md").read_text().count("| 00296 | 0.707 | vision | esc |") == 1
    assert (tmp_path / "insertion_times.png").stat().st_size > 1000


def _write_csv(path, rows) -> None:
    import csv

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def test_report_gathers_every_presets_csv_into_one_file(capsys, tmp_path):
    """``estac-experiment report DIR``: one section per preset, in the protocol's order, from
    the rows found (vision written first, listed after one-axis)."""
    _write_csv(tmp_path / "run" / "vision" / "trials.csv",
               _trials(4, 1, preset="vision", object="L1", init="vision"))
    _write_csv(tmp_path / "run" / "one-axis" / "trials.csv",
               _trials(3, 2, init="perturb x=2.5"))
    to = tmp_path / "docs" / "results.md"
    assert main(["report", str(tmp_path / "run"), "--to", str(to)]) == 0
    text = to.read_text()
    assert text.startswith("# Results") and "from 7 trials in 2 file(s)" in text
    one_axis = text.index("## estac-experiment one-axis")
    vision = text.index("## estac-experiment vision")
    assert one_axis < vision and "\n3 trials." in text and "\n4 trials." in text
    assert str(to) in capsys.readouterr().out
    assert main(["report", str(tmp_path / "empty")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "no trials" in capsys.readouterr().err
    assert main(["smoke", str(tmp_path)]) == 2  # DIR belongs to report alone


def test_report_takes_the_newest_row_of_each_trial(tmp_path):
    """A rerun appended under another spec_id (another budget): its row replaces the older."""
    older = _trials(2, 0, spec_id="aaaa", max_time_s=30)
    newer = _trials(1, 1, spec_id="bbbb", max_time_s=900)  # trial 0 again: now a success
    _write_csv(tmp_path / "run" / "trials.csv", older + newer)
    to = tmp_path / "results.md"
    assert main(["report", str(tmp_path / "run"), "--to", str(to)]) == 0
    text = to.read_text()
    assert "from 2 trials in 1 file(s)" in text
    assert "| one-axis | 2 / 240 | 50 / 84 |" in text  # trial 0's success, trial 1's timeout
    assert "Budget: --max-time-s 30, 900" in text


def _fake_job(outcome=lambda job: {"success": 0, "stop_reason": "timeout"}):
    """A run_job stand-in: the job's key and budget, the outcome ``outcome(job)`` gives."""
    ran: list[TrialJob] = []

    def fake_job(job: TrialJob) -> dict[str, str]:
        ran.append(job)
        return _row(preset=job.preset, object=job.object_id, chamfer_mm=f"{job.chamfer_mm:.3f}",
                    init=job.init, trial=job.trial, controller=job.controller,
                    max_time_s=f"{job.max_time_s:g}", twin=job.twin_text, **outcome(job))

    return fake_job, ran


def test_spec_id_hashes_the_budget_and_the_geometry(tmp_path):
    job = TrialJob("vision", "00346", 0.707, "vision", 0, "esc", 30.0)
    ideal = TrialJob("vision", "00346", 0.707, "vision", 0, "esc", 30.0, None, False)
    assert job.sensor_errors  # a real cell's budget by default
    assert ideal.key == job.key and ideal.spec_id != job.spec_id
    lock = TrialJob("one-axis", "L4", 0.3, "perturb x=2.5", 0, "esc", 30.0)
    assert TrialJob(*[getattr(lock, f) for f in ("preset", "object_id", "chamfer_mm", "init",
                                                 "trial", "controller", "max_time_s")],
                    None, True).spec_id == lock.spec_id  # no budget off a vision start
    assert len(job.spec_id) == 16 and int(job.spec_id, 16) >= 0
    assert job.spec_id == TrialJob("vision", "00346", 0.707, "vision", 0, "esc", 30.0).spec_id
    longer = TrialJob("vision", "00346", 0.707, "vision", 0, "esc", 900.0)
    assert longer.key == job.key and longer.spec_id != job.spec_id
    empty, meshes, other = tmp_path / "empty", tmp_path / "meshes", tmp_path / "other"
    for folder, plug in ((meshes, b"plug v1"), (other, b"plug v2")):
        (folder / "00346").mkdir(parents=True)
        (folder / "00346" / "asset_plug.obj").write_bytes(plug)
        (folder / "00346" / "asset_socket.obj").write_bytes(b"socket")
    empty.mkdir()
    ids = {TrialJob("vision", "00346", 0.707, "vision", 0, "esc", 30.0, str(folder)).spec_id
           for folder in (empty, meshes, other)}  # a stand-in, then two different meshes
    assert len(ids) == 3


def test_a_changed_budget_reruns_every_trial_and_ignores_the_stale_rows(
        capsys, tmp_path, monkeypatch):
    fake_job, ran = _fake_job()
    monkeypatch.setattr("estac.pipeline.experiment.run_job", fake_job)
    argv = ["cma", "--objects", "L1", "--trials", "1", "--workers", "1", "--out", str(tmp_path)]
    assert main([*argv, "--max-time-s", "30", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert (first["n_run"], first["n_stale"], len(ran)) == (8, 0, 8)
    assert main([*argv, "--max-time-s", "900", "--json"]) == 0  # was "0 run, 8 kept"
    second = json.loads(capsys.readouterr().out)
    assert (second["n_run"], second["n_skipped"], second["n_stale"]) == (8, 0, 8)
    assert second["n_trials"] == 8 and len(ran) == 16
    rows = read_trials(tmp_path / "trials.csv")
    assert len(rows) == 16 and len({r["spec_id"] for r in rows}) == 16  # stale rows stay
    tables = (tmp_path / "tables.md").read_text()
    assert "\n8 trials." in tables and "Budget: --max-time-s 900 (" in tables
    assert "parametric (estac lock design) (8 trials)" in tables
    assert main([*argv, "--max-time-s", "900"]) == 0  # now all current: nothing reruns
    out = capsys.readouterr().out
    assert "0 trials run, 8 kept" in out and "8 stale rows ignored" in out and len(ran) == 16
    assert main([*argv, "--max-time-s", "30", "--json"]) == 0  # the newest matching rows
    back = json.loads(capsys.readouterr().out)
    assert (back["n_run"], back["n_trials"], back["n_stale"]) == (0, 8, 8)


def test_a_twin_change_is_its_own_condition_in_the_key_the_spec_and_the_rows(
        capsys, tmp_path, monkeypatch):
    fake_job, ran = _fake_job()
    monkeypatch.setattr("estac.pipeline.experiment.run_job", fake_job)
    argv = ["cma", "--objects", "L1", "--trials", "1", "--workers", "1", "--out", str(tmp_path),
            "--json"]
    assert main(argv) == 0
    assert main([*argv, "--twin", "grasp.finger_stiffness_n_m=5000"]) == 0
    changed = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert (changed["n_run"], changed["n_stale"], len(ran)) == (8, 0, 16)  # not a rerun
    assert {job.twin for job in ran[8:]} == {(("grasp.finger_stiffness_n_m", 5000.0),)}
    assert ran[0].key != ran[8].key and ran[0].spec_id != ran[8].spec_id
    rows = read_trials(tmp_path / "trials.csv")
    assert sorted({r["twin"] for r in rows}) == ["", "grasp.finger_stiffness_n_m=5000.0"]
    assert "Twin (--twin): grasp.finger_stiffness_n_m=5000.0 (8 trials)." in (
        tmp_path / "tables.md").read_text()
    assert main([*argv, "--twin", "grasp.finger_stiffness_n_m=5e3"]) == 0  # the same value
    assert json.loads(capsys.readouterr().out)["n_run"] == 0 and len(ran) == 16
    assert main([*argv, "--twin", "grasp.finger=1"]) == 2
    assert "--twin: unknown twin parameter 'grasp.finger'" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 0  # each twin's tables, then the sensitivity
    results = (tmp_path / "results.md").read_text()
    assert results.count("Twin (--twin): ") == 2
    sensitivity = results.split("sensitivity to the twin's parameters")[1]
    assert "| defaults | cma | 8 | 0 |" in sensitivity
    assert "| grasp.finger_stiffness_n_m=5000.0 | cma | 8 | 0 |" in sensitivity


def test_a_trials_file_from_before_twin_reads_as_the_defaults_and_gains_the_column(
        capsys, tmp_path, monkeypatch):
    fake_job, ran = _fake_job()
    monkeypatch.setattr("estac.pipeline.experiment.run_job", fake_job)
    argv = ["cma", "--objects", "L1", "--trials", "1", "--workers", "1", "--out", str(tmp_path),
            "--json"]
    assert main(argv) == 0
    path = tmp_path / "trials.csv"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")  # no twin
    assert main(argv) == 0 and json.loads(capsys.readouterr().out.splitlines()[-1])["n_run"] == 0
    assert main([*argv, "--twin", "contact.friction=0.6"]) == 0 and len(ran) == 16
    rows = read_trials(path)
    assert path.read_text().splitlines()[0].endswith(",twin") and len(rows) == 16
    assert [r["twin"] for r in rows] == [""] * 8 + ["contact.friction=0.6"] * 8


def test_a_csv_without_spec_id_is_refused_naming_the_file(capsys, tmp_path):
    old = [c for c in COLUMNS if c != "spec_id"]
    (tmp_path / "trials.csv").write_text(",".join(old) + "\n")
    assert main(["smoke", "--out", str(tmp_path), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "not a trials file of this version" in err and str(tmp_path / "trials.csv") in err
    assert KEY_COLUMNS[0] in COLUMNS and COLUMNS.index("spec_id") == len(KEY_COLUMNS)


def test_a_trial_that_raised_is_an_error_row_not_a_failure(monkeypatch):
    def broken(*args):
        raise ValueError("no mesh here")

    monkeypatch.setattr("estac.pipeline.experiment._trial_object", broken)
    job = TrialJob("smoke", "L4", LOCK_CHAMFER_MM, "aligned", 0, "esc", 60.0)
    row = run_job(job)
    assert row["success"] == "" and row["stop_reason"] == "error: ValueError: no mesh here"
    assert row["spec_id"] == job.spec_id
    rows = [_row(**{k: str(v) for k, v in row.items() if k in ("success", "stop_reason")}),
            *_trials(2, 1)]
    s = stats(rows)
    assert (s.n, s.successes, s.errors, s.success_pct) == (2, 1, 1, 50.0)
    assert [g["n"] for g in group_stats(rows)] == [2]
    summary = summarise("one-axis", rows, run=3, skipped=0, wall_time_s=1.0, requested=3)
    assert summary["success_rate"] == 0.5 and summary["n_error"] == 1
    assert summary["errors"] == [{"object": "L4", "init": "aligned", "trial": "0",
                                  "message": "ValueError: no mesh here"}]
    assert "1 trials ended in an error" in tables_markdown("one-axis", rows)


def test_error_rows_are_retried_left_out_and_make_the_command_fail(capsys, tmp_path, monkeypatch):
    broken = {"perturb rx=2"}

    def outcome(job):
        if job.init in broken:
            return {"success": "", "stop_reason": "error: RuntimeError: approach refused"}
        return {"success": 1, "stop_reason": "success", "insertion_time_s": 50}

    fake_job, ran = _fake_job(outcome)
    monkeypatch.setattr("estac.pipeline.experiment.run_job", fake_job)
    argv = ["cma", "--objects", "L1", "--trials", "1", "--workers", "1", "--out", str(tmp_path)]
    assert main([*argv, "--json"]) == 1
    first = json.loads(capsys.readouterr().out)
    assert (first["n_run"], first["n_error"], first["n_trials"]) == (8, 1, 7)
    assert first["success_rate"] == 1.0 and sum(g["n"] for g in first["groups"]) == 7
    assert first["errors"][0]["init"] == "perturb rx=2"
    assert main(argv) == 1  # the error trial is retried, and raises again
    out = capsys.readouterr().out
    assert "1 trials run, 7 kept" in out and "1 trials ended in an error" in out
    assert "L1 perturb rx=2 #0: RuntimeError: approach refused" in out
    broken.clear()
    assert main([*argv, "--json"]) == 0
    last = json.loads(capsys.readouterr().out)
    assert (last["n_run"], last["n_error"], last["n_trials"], last["n_stale"]) == (1, 0, 8, 0)
    assert len(ran) == 10 and len(read_trials(tmp_path / "trials.csv")) == 10
