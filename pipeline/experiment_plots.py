"""``estac-experiment`` figures: success vs perturbation per axis, insertion-time histograms.

Ours are solid lines with dots, the paper's (where it has the cell) dashed, per object.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from estac.pipeline import paper_results as paper
from estac.pipeline.experiment_report import (
    AXIS_UNITS,
    START_COLUMN,
    Row,
    in_bin,
    is_success,
    perturbation,
    stats,
)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    _pyplot().close(fig)
    return path


def _curves(rows: Sequence[Row], axis: str) -> dict[str, list[tuple[float, float]]]:
    """Per object: (perturbation or bin centre, success %) points on ``axis``."""
    curves: dict[str, list[tuple[float, float]]] = {}
    for row in rows:
        curves.setdefault(row["object"], [])
    for object_id in curves:
        mine = [r for r in rows if r["object"] == object_id]
        one_axis = sorted({p[1] for r in mine if (p := perturbation(r)) and p[0] == axis})
        for value in one_axis:
            s = stats(r for r in mine if perturbation(r) == (axis, value))
            curves[object_id].append((value, s.success_pct))
        random = [r for r in mine if r["init"] == "random6dof"]
        bins = paper.TRANSLATION_BINS_MM if AXIS_UNITS[axis] == "mm" else paper.ROTATION_BINS_DEG
        for i, bounds in enumerate(bins if random else ()):
            s = stats(r for r in random
                      if in_bin(float(r[START_COLUMN[axis]]), bounds, i == len(bins) - 1))
            if s.n:
                curves[object_id].append((0.5 * sum(bounds), s.success_pct))
    return {k: v for k, v in curves.items() if v}


def _paper_curve(rows: Sequence[Row], object_id: str, axis: str) -> list[tuple[float, float]]:
    if any(r["init"] == "random6dof" for r in rows):
        table = paper.RANDOM_SUCCESS_PCT.get(object_id, {})
        return [(0.5 * sum(b), v) for (a, b), v in table.items() if a == axis]
    controllers = {r["controller"] for r in rows}
    table = (paper.CMA_SUCCESS_PCT if controllers == {"cma"} else paper.ONE_AXIS_SUCCESS_PCT)
    return [(value, v) for (a, value), v in table.get(object_id, {}).items() if a == axis]


def plot_success_vs_perturbation(rows: Sequence[Row], path: Path) -> Path | None:
    """One panel per perturbed axis; None when no trial was perturbed."""
    axes = [a for a in AXIS_UNITS if _curves(rows, a)]
    if not axes:
        return None
    plt = _pyplot()
    fig, panels = plt.subplots(1, len(axes), figsize=(3.2 * len(axes), 3.6), squeeze=False)
    colours = {o: f"C{i}" for i, o in enumerate(sorted({r["object"] for r in rows}))}
    legend: dict[str, object] = {}
    for panel, axis in zip(panels[0], axes, strict=True):
        for object_id, points in sorted(_curves(rows, axis).items()):
            x, y = np.array(sorted(points)).T
            (legend[f"{object_id} sim"],) = panel.plot(x, y, "o-", color=colours[object_id])
            theirs = _paper_curve(rows, object_id, axis)
            if theirs:
                px, py = np.array(sorted(theirs)).T
                (legend[f"{object_id} paper"],) = panel.plot(
                    px, py, "--", color=colours[object_id], alpha=0.6)
        panel.set_xlabel(f"{axis} ({AXIS_UNITS[axis]})")
        panel.set_ylim(-5, 105)
    panels[0][0].set_ylabel("success (%)")
    fig.legend(list(legend.values()), list(legend), loc="lower center", fontsize=7,
               ncol=min(len(legend), 8))
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return _save(fig, path)


def plot_insertion_times(rows: Sequence[Row], path: Path) -> Path | None:
    """Histogram of the successes' insertion times per object; None without a success."""
    successes = [r for r in rows if is_success(r)]
    if not successes:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    objects = sorted({r["object"] for r in successes})
    times = [[float(r["insertion_time_s"]) for r in successes if r["object"] == o]
             for o in objects]
    ax.hist(times, bins=20, stacked=True, label=objects)
    ax.set_xlabel("insertion time of the successes (simulated s)")
    ax.set_ylabel("trials")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)
