"""What ``estac-experiment`` writes from its trials CSV: the paper's tables with our numbers
beside the paper's, a note on how the simulation differs, plots and the JSON summary.

Everything here is a pure function of the CSV rows (strings, as ``csv.DictReader`` gives
them), so it is tested on hand-made rows without simulating.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estac.core.strain_limits import PAPER_STRAIN_LIMITS
from estac.pipeline import paper_results as paper
from estac.pipeline.failure_modes import (
    MODES,
    PAPER_FAILURES,
    PAPER_UNRECORDED,
    failure_mode,
)

Row = dict[str, str]
GROUP_COLUMNS = ("object", "chamfer_mm", "init", "controller")
AXIS_UNITS = {"x": "mm", "y": "mm", "z": "mm", "rx": "deg", "ry": "deg", "rz": "deg"}
START_COLUMN = {axis: f"start_{axis}_{unit}" for axis, unit in AXIS_UNITS.items()}
TIMEOUT = "timeout"
ERROR_PREFIX = "error: "  # stop_reason of a trial that raised; its success is empty
PAPER_VISION_TE_MM = (1.0, 7.0)  # tab:vision_accuracy: per-axis translation errors, mean
FLIP_DEG = 45.0  # a rotation error this large is a flip onto a near-symmetric pose


@dataclass(frozen=True)
class Stats:
    """Success and mean insertion time (of the successes, as the paper reports) of a set."""

    n: int
    successes: int
    mean_time_s: float | None
    errors: int  # trials that raised (perception failed, ...): left out of n and successes

    @property
    def success_pct(self) -> float | None:
        return 100.0 * self.successes / self.n if self.n else None


def is_success(row: Row) -> bool:
    return row["success"] == "1"


def is_error(row: Row) -> bool:
    """A row of a trial that raised: not an outcome (no success), retried on the next run."""
    return str(row["success"]) == "" and str(row["stop_reason"]).startswith(ERROR_PREFIX)


def outcomes(rows: Iterable[Row]) -> list[Row]:
    """The rows that are outcomes: every row but the error rows."""
    return [r for r in rows if not is_error(r)]


def stats(rows: Iterable[Row]) -> Stats:
    rows = list(rows)
    done = outcomes(rows)
    times = [float(r["insertion_time_s"]) for r in done if is_success(r)]
    return Stats(len(done), len(times), float(np.mean(times)) if times else None,
                 len(rows) - len(done))


def perturbation(row: Row) -> tuple[str, float] | None:
    """``("x", 2.5)`` for a one-axis start ``perturb x=2.5``; None for any other start."""
    words = row["init"].split()
    if len(words) != 2 or words[0] != "perturb" or "=" not in words[1]:
        return None
    axis, value = words[1].split("=")
    return axis, float(value)


def in_bin(value: float, bounds: tuple[float, float], last: bool) -> bool:
    low, high = bounds
    return low <= value < high or (last and value == high)


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def _cell(ours: float | None, theirs: float | None, n: int) -> str:
    return "." if n == 0 else f"{_pct(ours)} / {_pct(theirs)}"


def _markdown(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _by(rows: Iterable[Row], key: Callable[[Row], object]) -> dict[object, list[Row]]:
    groups: dict[object, list[Row]] = {}
    for row in rows:
        groups.setdefault(key(row), []).append(row)
    return groups


def _objects(rows: Sequence[Row], first: Sequence[str]) -> list[str]:
    """The paper's objects first (in its order), then any other object we ran."""
    present = {r["object"] for r in rows}
    return [o for o in first if o in present] + sorted(present - set(first))


def cell_table(
    rows: Sequence[Row],
    columns: Sequence[tuple[str, object]],
    select: Callable[[Row, str, object, bool], bool],
    paper_success: dict[str, dict],
    paper_time: dict[str, dict],
    label: Callable[[str, object], str],
) -> list[str]:
    """Success % and mean insertion time per object and column: "ours / paper" each."""
    objects = _objects(rows, list(paper_success))
    header = ["object", *(label(axis, value) for axis, value in columns)]
    success_rows, time_rows, count_rows = [], [], []
    for object_id in objects:
        mine = [r for r in rows if r["object"] == object_id]
        cells = [stats(r for r in mine if select(r, axis, value, i == len(columns) - 1
                                                 or columns[i + 1][0] != axis))
                 for i, (axis, value) in enumerate(columns)]
        theirs_s = paper_success.get(object_id, {})
        theirs_t = paper_time.get(object_id, {})
        success_rows.append([object_id, *(_cell(c.success_pct, theirs_s.get(k), c.n)
                                          for c, k in zip(cells, columns, strict=True))])
        time_rows.append([object_id, *(_cell(c.mean_time_s, theirs_t.get(k), c.n)
                                       for c, k in zip(cells, columns, strict=True))])
        count_rows.append([object_id, *(str(c.n) for c in cells)])
    return [
        "Success rate (%), ours / paper:", "", *_markdown(header, success_rows), "",
        "Mean insertion time of the successes (s), ours / paper:", "",
        *_markdown(header, time_rows), "", "Our trials per cell:", "",
        *_markdown(header, count_rows), "",
    ]


def _one_axis_select(row: Row, axis: str, value: object, last: bool) -> bool:
    found = perturbation(row)
    return found is not None and found[0] == axis and math.isclose(found[1], float(value))


def _random_select(row: Row, axis: str, bounds: object, last: bool) -> bool:
    return row["init"] == "random6dof" and in_bin(float(row[START_COLUMN[axis]]), bounds, last)


def one_axis_tables(rows: Sequence[Row], cma: bool = False) -> list[str]:
    columns = paper.CMA_COLUMNS if cma else paper.ONE_AXIS_COLUMNS
    success = paper.CMA_SUCCESS_PCT if cma else paper.ONE_AXIS_SUCCESS_PCT
    times = paper.CMA_TIME_S if cma else paper.ONE_AXIS_TIME_S
    return cell_table(rows, columns, _one_axis_select, success, times,
                      lambda axis, value: f"{axis} {value:g} {AXIS_UNITS[axis]}")


def random_tables(rows: Sequence[Row]) -> list[str]:
    paper_counts = ["paper", *(str(paper.RANDOM_TRIALS_PER_BIN[k]) for k in paper.RANDOM_COLUMNS)]
    lines = cell_table(rows, paper.RANDOM_COLUMNS, _random_select, paper.RANDOM_SUCCESS_PCT,
                       paper.RANDOM_TIME_S,
                       lambda axis, b: f"{axis} ({b[0]:g},{b[1]:g}) {AXIS_UNITS[axis]}")
    return [*lines[:-1], "| " + " | ".join(paper_counts) + " |", ""]


def vision_table(rows: Sequence[Row]) -> list[str]:
    """tab:insertion_success_vision: Ours (chamfered / locks as designed) and Ours-NC."""
    chamfered = [r for r in rows if float(r["chamfer_mm"]) > 0]
    plain = [r for r in rows if float(r["chamfer_mm"]) == 0]
    header = ["object", "Ours sim / paper", "Ours-NC sim / paper", "AutoMate paper",
              "mean time sim (s)", "n sim"]
    lines = []
    for object_id in _objects(rows, [*paper.VISION_LOCKS, *paper.VISION_ASSEMBLIES]):
        ours = stats(r for r in chamfered if r["object"] == object_id)
        nc = stats(r for r in plain if r["object"] == object_id)
        lines.append([
            object_id, _cell(ours.success_pct, paper.VISION_OURS_PCT.get(object_id), ours.n),
            _cell(nc.success_pct, paper.VISION_OURS_NC_PCT.get(object_id), nc.n),
            _pct(paper.VISION_AUTOMATE_PCT.get(object_id)), _pct(ours.mean_time_s),
            f"{ours.n} + {nc.n}" if nc.n else str(ours.n),
        ])
    return ["Vision-initialised success rate (%):", "", *_markdown(header, lines), ""]


def _small(row: Row) -> bool:
    found = perturbation(row)
    return found is not None and abs(found[1]) in (1.9, 5.0)


def _locks(row: Row) -> bool:
    return row["object"] in paper.VISION_LOCKS


def _assembly(chamfered: bool) -> Callable[[Row], bool]:
    return lambda row: (not _locks(row)) and (float(row["chamfer_mm"]) > 0) == chamfered


def _lock(lock_id: str) -> Callable[[Row], bool]:
    return lambda row: row["object"] == lock_id


# The paper's summary numbers per preset, with the rows each one is about.
SUMMARY_SELECTIONS: dict[str, dict[str, Callable[[Row], bool]]] = {
    "one-axis": {
        "one-axis": lambda row: True,
        "one-axis small (1.9 mm, 5 deg)": _small,
        "one-axis large (2.5 mm, 10 deg)": lambda row: not _small(row),
        **{f"one-axis {lock}": _lock(lock) for lock in paper.VISION_LOCKS},
    },
    "random-6dof": {
        "random-6dof": lambda row: True,
        **{f"random-6dof {lock}": _lock(lock) for lock in paper.VISION_LOCKS},
    },
    "vision": {
        "vision locks": _locks,
        "vision assemblies chamfered (Ours)": _assembly(True),
        "vision assemblies not chamfered (Ours-NC)": _assembly(False),
    },
    "cma": {"cma": lambda row: True},
    "automate-100": {
        "vision assemblies chamfered (Ours)": _assembly(True),
        "vision assemblies not chamfered (Ours-NC)": _assembly(False),
    },
}


def _number(text: str) -> float | None:
    return float(text) if text not in ("", None) else None


def row_failure_mode(row: Row) -> str:
    """``failure_mode`` of a failed row (``estac.pipeline.failure_modes``)."""
    return failure_mode(row["stop_reason"], _number(row["true_depth_mm"]),
                        _number(row.get("true_lateral_mm", "")))


def failure_counts(rows: Sequence[Row]) -> dict[str, Counter[str]]:
    """Per object, how many of its failed trials ended in each mode."""
    counts: dict[str, Counter[str]] = {}
    for row in outcomes(rows):
        if not is_success(row):
            counts.setdefault(row["object"], Counter())[row_failure_mode(row)] += 1
    return counts


def failure_table(rows: Sequence[Row]) -> list[str]:
    """Failures per object and mode; beside the locks, the paper's counts (its experiments 1
    and 2 together, so a single preset's run shows fewer)."""
    counts = failure_counts(rows)
    if not counts:
        return []
    objects = _objects(list(outcomes(rows)), first=list(PAPER_FAILURES))
    with_paper = any(obj in PAPER_FAILURES for obj in counts)
    lines = _markdown(
        ["object", "failed", *MODES],
        ([obj, str(sum(counts.get(obj, Counter()).values())),
          *(f"{counts.get(obj, Counter())[mode]}" + (
              f" / {PAPER_FAILURES[obj].get(mode, 0)}" if obj in PAPER_FAILURES else "")
            for mode in MODES)]
         for obj in objects if obj in counts or obj in PAPER_FAILURES))
    if with_paper:
        lines += ["", "Cells: ours / the paper's (its one-axis and random 6-DoF experiments "
                  f"together, 360 trials; {PAPER_UNRECORDED} more failures unrecorded there). "
                  "Modes from the tip's final place (estac.pipeline.failure_modes)."]
    return lines


def sensitivity_table(rows: Sequence[Row]) -> list[str]:
    """The findings per twin (``--twin``) and controller: success and mean time overall and
    per object, and how the failures ended; the defaults first. Empty for one twin only."""
    rows = outcomes(rows)
    if len({r["twin"] for r in rows}) < 2:
        return []
    objects = _objects(rows, first=[*paper.VISION_LOCKS, *paper.VISION_ASSEMBLIES])
    groups = _by(rows, lambda r: (r["twin"], r["controller"]))
    lines = _markdown(
        ["twin", "controller", "n", "success %", "mean time (s)",
         *(f"{obj} %" for obj in objects), *MODES],
        ([twin or "defaults", controller, str(stats(members).n),
          _pct(stats(members).success_pct), _pct(stats(members).mean_time_s),
          *(_pct(stats(r for r in members if r["object"] == obj).success_pct)
            for obj in objects),
          *(str(sum(row_failure_mode(r) == mode for r in members if not is_success(r)))
            for mode in MODES)]
         for (twin, controller), members in sorted(groups.items())))
    return [*lines, "", "Rows: the twin's physical parameters changed (`--twin`), each on the "
            "same seeds and starts; the failure modes count failed trials."]


def summary_lines(preset: str, rows: Sequence[Row]) -> list[dict[str, object]]:
    """Our figure beside the paper's summary number, for each one this preset measures."""
    found = []
    for label, select in SUMMARY_SELECTIONS.get(preset, {}).items():
        ours = stats(r for r in rows if select(r))
        if ours.n == 0:
            continue
        pct, time_s, n = paper.SUMMARY[label]
        found.append({"label": label, "n": ours.n, "success_pct": ours.success_pct,
                      "mean_insertion_time_s": ours.mean_time_s, "paper_success_pct": pct,
                      "paper_mean_insertion_time_s": time_s, "paper_n": n})
    return found


def group_stats(rows: Sequence[Row]) -> list[dict[str, object]]:
    """Per condition (object, chamfer, start, controller): n, success rate, mean time."""
    found = []
    for key, members in _by(outcomes(rows),
                            lambda r: tuple(r[c] for c in GROUP_COLUMNS)).items():
        s = stats(members)
        reasons = Counter(r["stop_reason"].split(":")[0] for r in members)
        modes = Counter(row_failure_mode(r) for r in members if not is_success(r))
        found.append({**dict(zip(GROUP_COLUMNS, key, strict=True)), "n": s.n,
                      "successes": s.successes, "success_rate": s.successes / s.n,
                      "mean_insertion_time_s": s.mean_time_s,
                      "stop_reasons": dict(reasons), "failure_modes": dict(modes)})
    return found


# the registered controllers that are ours, and what they add (named in a report's notes)
BEYOND_THE_PAPER = {
    "esc-search": "the paper's ESC with our search on a stall (a twist sweep, then a "
                  "lateral spiral; control.search)",
    "esc-adaptive": "esc-search with a 1 mm/s feed along the axis while no strain is felt "
                    "(0.5 mm/s under a light one once the tip is in); a back-off when "
                    "wedged or strained; rotation gains 6x the paper's (control.adaptive)",
}

def simulation_notes(rows: Sequence[Row]) -> list[str]:
    """How this simulation differs from the paper's robot, from what the rows measured."""
    notes = []
    sources = Counter(r["geometry_source"] for r in rows if r["geometry_source"])
    for source, n in sorted(sources.items()):
        if source.startswith("parametric (estac lock"):
            locks = sorted({r["object"] for r in rows if r["geometry_source"] == source})
            notes.append(f"{n} trials on our parametric locks ({', '.join(locks)}; "
                         "estac.models.locks), not the paper's: their pins are spring-loaded slide "
                         "joints, L4's rotating detainer discs are not modelled (a static "
                         "keyway), and the real locks' friction and tolerances are unknown.")
        elif "stand-in" in source:
            notes.append(f"{n} trials on parametric stand-ins ({source}): the AutoMate meshes "
                         "were not found.")
    estimated = [r for r in rows if r["te_mm"]]
    if estimated:
        te = np.array([float(r["te_mm"]) for r in estimated])
        re = np.array([float(r["re_deg"]) for r in estimated])
        median_te = float(np.median(te))
        where = ("closer to aligned than" if median_te < PAPER_VISION_TE_MM[0] else
                 "further off than" if median_te > PAPER_VISION_TE_MM[1] else "comparable to")
        notes.append(
            f"Vision starts: the estimate was off by a median {median_te:.2f} mm "
            f"(max {te.max():.2f}) and {np.median(re):.2f} deg (max {re.max():.2f}) over "
            f"{len(estimated)} trials (perception.metrics.pose_error); "
            f"{int(np.sum(re > FLIP_DEG))} of them turned by over {FLIP_DEG:g} deg. By "
            f"translation that is {where} the paper's {PAPER_VISION_TE_MM[0]:g}-"
            f"{PAPER_VISION_TE_MM[1]:g} mm per axis (tab:vision_accuracy): the simulated "
            "camera has D435-like depth noise but exact intrinsics and hand-eye calibration, "
            "and ICP registers the exact mesh (the paper: FoundationPose on real images).")
    strained = [float(r["max_strain_px"]) for r in rows if r["max_strain_px"]]
    if strained:
        deadband_px = PAPER_STRAIN_LIMITS.deadband_px
        quiet = sum(s < deadband_px for s in strained)
        notes.append(
            f"Tactile: the tracked strain (synthetic gel images) peaked at a median "
            f"{np.median(strained):.1f} px per trial (max {max(strained):.1f} px, abort at "
            f"15 px); " + (
                f"in {quiet} of {len(strained)} trials it never left the {deadband_px:g} px "
                "dead band, so there the ESC climbed on depth alone."
                if quiet else f"it left the {deadband_px:g} px dead band in every trial."))
    for controller, what in BEYOND_THE_PAPER.items():
        count = sum(r["controller"] == controller for r in rows)
        if count:
            notes.append(f"{count} trials ran {controller}: {what}, which the paper does not "
                         "have. The paper's numbers beside them are its plain ESC's.")
    timeouts = [r for r in rows if r["stop_reason"] == TIMEOUT]
    if timeouts:
        limit = sorted({r["max_time_s"] for r in timeouts})
        notes.append(f"{len(timeouts)} of {len(rows)} trials ran out of time "
                     f"(--max-time-s {', '.join(limit)}, simulated s; the paper states no "
                     "limit and its successes took up to ~1400 s).")
    failed = Counter(r["stop_reason"] for r in rows if not is_success(r) and
                     r["stop_reason"] != TIMEOUT)
    if failed:
        notes.append("Other stops: " + ", ".join(f"{k} x{n}" for k, n in failed.most_common()))
    sim_s = sum(float(r["insertion_time_s"]) for r in rows if r["insertion_time_s"])
    wall_s = sum(float(r["wall_time_s"]) for r in rows if r["wall_time_s"])
    if wall_s > 0:
        notes.append(f"Insertion times are simulated seconds (sensor clock); the trials ran "
                     f"at {sim_s / wall_s:.1f}x real time on one core each "
                     f"({wall_s:.0f} s wall for {len(rows)} trials).")
    return notes


PRESET_TABLES: dict[str, Callable[[Sequence[Row]], list[str]]] = {
    "one-axis": one_axis_tables,
    "cma": lambda rows: one_axis_tables(rows, cma=True),
    "random-6dof": random_tables,
    "vision": vision_table,
    "automate-100": vision_table,
}


def _budget(rows: Sequence[Row]) -> str:
    """The budget, geometry and twin parameters the rows ran with, so a table says what it
    measured."""
    limits = sorted({r["max_time_s"] for r in rows if r["max_time_s"]}, key=float)
    sources = Counter(r["geometry_source"] for r in rows if r["geometry_source"])
    twins = Counter(r["twin"] or "defaults" for r in rows)
    return (f"Budget: --max-time-s {', '.join(limits) or '-'} (simulated s per trial). "
            "Geometry: " + ("; ".join(f"{source} ({n} trials)" for source, n
                                      in sorted(sources.items())) or "-") + ". "
            "Twin (--twin): " + ("; ".join(f"{twin} ({n} trials)" for twin, n
                                           in sorted(twins.items())) or "-") + ".")


def tables_markdown(preset: str, rows: Sequence[Row]) -> str:
    errors = [r for r in rows if is_error(r)]
    rows = outcomes(rows)
    lines = [f"# estac-experiment {preset}: simulation beside the paper", "",
             f"{len(rows)} trials. Paper numbers: real UR10, GelSight Mini, RealSense "
             "(arXiv 2410.02595). Cells: ours / paper; '.' = not run here; '-' = none "
             "(no success, so no time).", "", _budget(rows), ""]
    if errors:
        lines += [f"{len(errors)} trials ended in an error and are left out of every table "
                  "(rerun to retry them): " + ", ".join(
                      f"{r['object']} {r['init']} #{r['trial']} ({r['stop_reason']})"
                      for r in errors), ""]
    if preset in PRESET_TABLES:
        lines += ["## The paper's table", "", *PRESET_TABLES[preset](rows)]
    summary = summary_lines(preset, rows)
    if summary:
        lines += ["## Summary", "", *_markdown(
            ["figure", "n sim / paper", "success % sim / paper", "mean time (s) sim / paper"],
            ([s["label"], f"{s['n']} / {s['paper_n']}",
              f"{_pct(s['success_pct'])} / {_pct(s['paper_success_pct'])}",
              f"{_pct(s['mean_insertion_time_s'])} / {_pct(s['paper_mean_insertion_time_s'])}"]
             for s in summary)), ""]
    failures = failure_table(rows)
    if failures:
        lines += ["## Failure modes", "", *failures, ""]
    lines += ["## Per condition", "", *_markdown(
        [*GROUP_COLUMNS, "n", "success %", "mean time (s)", "stops"],
        ([*(str(g[c]) for c in GROUP_COLUMNS), str(g["n"]), _pct(100 * g["success_rate"]),
          _pct(g["mean_insertion_time_s"]),
          ", ".join(f"{k} {v}" for k, v in g["stop_reasons"].items())]
         for g in group_stats(rows))), ""]
    lines += ["## How the simulation differs from the paper", "",
              *(f"- {note}" for note in simulation_notes(rows)), ""]
    return "\n".join(lines)


def summarise(
    preset: str, rows: Sequence[Row], run: int, skipped: int, wall_time_s: float, requested: int,
    n_stale: int = 0,
) -> dict[str, object]:
    """The ``--json`` summary: per group and paper figures, plus this run's throughput.
    Error rows are counted (``n_error``, ``errors``), not taken as outcomes; ``n_stale``: rows
    of another spec_id that were ignored."""
    errors = [{"object": r["object"], "init": r["init"], "trial": r["trial"],
               "message": r["stop_reason"][len(ERROR_PREFIX):]} for r in rows if is_error(r)]
    rows = outcomes(rows)
    per_hour = 3600.0 * run / wall_time_s if run and wall_time_s > 0 else None
    return {
        "preset": preset, "n_trials": len(rows), "n_requested": requested, "n_run": run,
        "n_skipped": skipped, "wall_time_s": wall_time_s, "trials_per_hour": per_hour,
        "projected_wall_h": requested / per_hour if per_hour else None,
        "success_rate": stats(rows).successes / len(rows) if rows else None,
        "groups": group_stats(rows), "paper": summary_lines(preset, rows),
        "n_stale": n_stale, "n_error": len(errors), "errors": errors,
    }


def write_report(preset: str, rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """``tables.md`` and the plots into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tables = out_dir / "tables.md"
    tables.write_text(tables_markdown(preset, rows))
    rows = outcomes(rows)
    from estac.pipeline.experiment_plots import plot_insertion_times, plot_success_vs_perturbation

    written = [tables]
    for plot, name in ((plot_success_vs_perturbation, "success_vs_perturbation.png"),
                       (plot_insertion_times, "insertion_times.png")):
        path = plot(rows, out_dir / name)
        if path is not None:
            written.append(path)
    return written
