"""The paper's failure modes, sorted from a failed trial's stop and where its tip ended."""

from __future__ import annotations

import pytest
from test_pipeline_experiment import _row

from estac.pipeline.experiment_report import failure_counts, failure_table, group_stats
from estac.pipeline.failure_modes import (
    AT_ENTRANCE,
    NOT_JUDGED,
    OFF_THE_HOLE,
    STRAIN_ABORT,
    WEDGED,
    failure_mode,
)


@pytest.mark.parametrize(("stop", "depth_mm", "lateral_mm", "mode"), [
    ("strain_limit", 10.0, 0.1, STRAIN_ABORT),  # the stop decides, wherever the tip is
    ("timeout", 8.0, 0.2, WEDGED),
    ("timeout", 2.0, 0.9, WEDGED),  # just entered
    ("timeout", 1.9, 0.9, AT_ENTRANCE),
    ("success", 0.5, 1.5, AT_ENTRANCE),  # the controller's claim the judge refused
    ("timeout", 0.1, 1.6, OFF_THE_HOLE),
    ("timeout", 2.4, 6.3, OFF_THE_HOLE),  # over L2's raised rim, down the face beside it
    ("following_error", -0.5, 4.0, OFF_THE_HOLE),
    ("timeout", None, None, NOT_JUDGED),
])
def test_a_failure_is_sorted_by_its_stop_then_its_tip(stop, depth_mm, lateral_mm, mode):
    assert failure_mode(stop, depth_mm, lateral_mm) == mode


def test_the_table_counts_ours_beside_the_papers_per_lock():
    rows = [
        _row(object="L1", trial=0, true_depth_mm="6.0", true_lateral_mm="0.2"),
        _row(object="L1", trial=1, true_depth_mm="5.0", true_lateral_mm="0.3"),
        _row(object="L3", trial=0, true_depth_mm="0.0", true_lateral_mm="3.0"),
        _row(object="L3", trial=1, stop_reason="strain_limit", true_depth_mm="0.4",
             true_lateral_mm="1.0"),
        _row(object="L4", trial=0, success="1", stop_reason="success",
             true_depth_mm="19.5", true_lateral_mm="0.1"),
        _row(object="L2", trial=0, success="", stop_reason="error: KeyError: x"),  # no outcome
    ]
    counts = failure_counts(rows)
    assert counts["L1"] == {WEDGED: 2}
    assert counts["L3"] == {OFF_THE_HOLE: 1, STRAIN_ABORT: 1}
    assert "L4" not in counts and "L2" not in counts
    table = failure_table(rows)
    header = [cell.strip() for cell in table[0].strip("|").split("|")]
    assert header == ["object", "failed", WEDGED, AT_ENTRANCE, OFF_THE_HOLE, STRAIN_ABORT,
                      NOT_JUDGED]
    l1 = [cell.strip() for cell in next(r for r in table if r.startswith("| L1")).split("|")]
    assert l1[1:4] == ["L1", "2", "2 / 12"]
    l3 = [cell.strip() for cell in next(r for r in table if r.startswith("| L3")).split("|")]
    assert l3[5:7] == ["1 / 33", "1 / 3"]
    assert any("360 trials" in line for line in table)
    (l3_group,) = [g for g in group_stats(rows) if g["object"] == "L3"]
    assert l3_group["failure_modes"] == {OFF_THE_HOLE: 1, STRAIN_ABORT: 1}


def test_no_failures_no_table():
    assert failure_table([_row(success="1", stop_reason="success")]) == []
