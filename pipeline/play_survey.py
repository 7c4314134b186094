"""``estac-assets play --all``: the play survey over every AutoMate assembly present.

For each assembly: whether the catalogue accepts it (and why not), its collision pieces, the
share of its play the pieces keep (``estac.models.fit_play``: the least ratio, pieces over
meshes, over every lift and direction measured), and the physics' speed in wiggling contact
(``estac-bench sim``'s motion without tactile frames). One CSV row an assembly, appended as
each is done, so an interrupted survey resumes where it stopped (``--out``); the table is
printed at the end. The goal (issue 25): every accepted assembly keeps ``KEPT_GOAL`` of its
play.
"""

from __future__ import annotations

import csv
import logging
import math
import sys
import time
from dataclasses import astuple, dataclass, fields
from pathlib import Path

import numpy as np

from estac.core.isolated import ChildProcessCrashed
from estac.models import catalogue
from estac.models.fit_play import FitPlay

log = logging.getLogger(__name__)

KEPT_GOAL = 0.8
OTHER_STATUSES = ("refused", "crashed", "failed")
SURVEY_SIM_SECONDS = 4.0  # simulated seconds of wiggling timed for the physics' speed


@dataclass(frozen=True)
class PlayRow:
    """One assembly's line of the survey (lengths in mm; NaN where not measured)."""

    object_id: str
    status: str  # "measured", "refused" (the catalogue or the play measure turned it down),
    # "crashed" (native code died: CoACD) or "failed" (any other exception: a fault)
    reason: str  # why it was refused, crashed or failed; for a measured one, what was not
    # measured
    pieces_held: int
    pieces_target: int
    mesh_play_min_mm: float  # the least play on the meshes, any lift and direction
    pieces_play_min_mm: float  # the same on the pieces
    kept_min: float  # the least ratio pieces / meshes over the cells measured
    physics_realtime_factor: float  # simulated / wall seconds, wiggling in contact
    wall_s: float  # what measuring this assembly took

    @property
    def meets_goal(self) -> bool:
        return self.status == "measured" and self.kept_min >= KEPT_GOAL


COLUMNS = tuple(f.name for f in fields(PlayRow))


def kept_min(play: FitPlay) -> float:
    """The least share of the meshes' play the pieces keep. Cells where the meshes interfere
    unslid (NaN) are not counted; where only the pieces do, they keep none."""
    measured = np.isfinite(play.mesh_m) & (play.mesh_m > 0)
    if not measured.any():
        return math.nan
    pieces_m = np.nan_to_num(play.pieces_m[measured], nan=0.0)
    return float(np.min(pieces_m / play.mesh_m[measured]))


def survey_row(object_id: str, assets_dir: Path, samples: int, sim_seconds: float) -> PlayRow:
    """Measure one assembly. The catalogue's refusals, CoACD's crashes and any other
    exception (a fault, logged with its traceback) become rows."""
    from estac.models.collision import collision_geometry
    from estac.models.fit_play import measure_fit_play
    from estac.models.world import SimWorld
    from estac.pipeline.benchmarks.sim import NoRimContact, time_wiggling

    start_s = time.perf_counter()

    def row(status: str, reason: str = "", pieces: tuple[int, int] = (0, 0),
            figures: tuple[float, float, float, float] = (math.nan,) * 4) -> PlayRow:
        return PlayRow(object_id, status, reason, *pieces, *figures,
                       time.perf_counter() - start_s)

    try:
        obj = catalogue.get_object(object_id, assets_dir=assets_dir)
        geometry = collision_geometry(obj)
        play = measure_fit_play(obj, geometry, samples=samples)
        try:  # the bench's set-up needs a rim 1.5 mm off the axis, which not every part has
            speed, note = time_wiggling(SimWorld(obj), sim_seconds, tactile=False)[
                "realtime_factor"], ""
        except NoRimContact as exc:
            speed, note = math.nan, f"speed not measured: {exc}"
    except catalogue.Refused as exc:
        return row("refused", str(exc))
    except ChildProcessCrashed as exc:
        return row("crashed", str(exc))
    except Exception as exc:  # a fault, not a property of the assembly
        log.exception("surveying %s", object_id)
        return row("failed", f"{type(exc).__name__}: {exc}")
    return row("measured", note, pieces=(len(geometry.held), len(geometry.target)), figures=(
        1e3 * float(np.nanmin(play.mesh_m)), 1e3 * float(np.nanmin(play.pieces_m)),
        kept_min(play), speed))


def read_rows(path: Path) -> dict[str, PlayRow]:
    """The rows of an earlier survey in ``path`` (none if it does not exist)."""
    if not path.exists():
        return {}
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{path} is not a play survey of this version (columns "
                             f"{', '.join(COLUMNS)}); remove it or give another --out")
        types = {f.name: f.type for f in fields(PlayRow)}
        casts = {"int": int, "float": float, "str": str}
        return {r["object_id"]: PlayRow(**{k: casts[types[k]](v) for k, v in r.items()})
                for r in reader}


def append_row(path: Path, row: PlayRow) -> None:
    new = not path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as handle:
        writer = csv.writer(handle)
        if new:
            writer.writerow(COLUMNS)
        writer.writerow(astuple(row))


def _figure(value: float, digits: int) -> str:
    return "-" if math.isnan(value) else f"{value:.{digits}f}"


def markdown_table(rows: list[PlayRow]) -> str:
    lines = ["| id | status | play kept (least) | play on meshes / pieces, mm (least) | pieces "
             "(held + target) | physics x real time |", "|---|---|---|---|---|---|"]
    for r in rows:
        status = r.status if r.status == "measured" else f"{r.status}: {r.reason}"
        lines.append(
            f"| {r.object_id} | {status} | {_figure(100 * r.kept_min, 0)}% | "
            f"{_figure(r.mesh_play_min_mm, 3)} / {_figure(r.pieces_play_min_mm, 3)} | "
            f"{r.pieces_held} + {r.pieces_target} | {_figure(r.physics_realtime_factor, 1)} |")
    return "\n".join(lines)


def summary(rows: list[PlayRow]) -> str:
    measured = [r for r in rows if r.status == "measured"]
    meeting = sum(r.meets_goal for r in measured)
    others = ", ".join(f"{sum(r.status == s for r in rows)} {s}" for s in OTHER_STATUSES)
    return (f"{meeting} of {len(measured)} measured assemblies keep at least "
            f"{100 * KEPT_GOAL:.0f}% of their play ({others})")


def run_survey(assets_dir: Path | None, out: Path, ids: list[str] | None, samples: int,
               sim_seconds: float, quiet: bool) -> list[PlayRow]:
    """Measure every assembly present (or ``ids``) not yet in ``out``; all rows, in id order."""
    present = catalogue.automate_ids_present(assets_dir)
    if assets_dir is None or not present:
        raise FileNotFoundError("no AutoMate meshes found: give --assets or run estac-assets "
                                "fetch")
    unknown = sorted(set(ids or ()) - set(present))
    if unknown:
        raise ValueError(f"--ids: not in {assets_dir}: {', '.join(unknown)}")
    wanted = ids or present
    rows = read_rows(out)
    todo = [i for i in wanted if i not in rows or rows[i].status == "failed"]  # faults: again
    for n, object_id in enumerate(todo, 1):
        row = survey_row(object_id, assets_dir, samples, sim_seconds)
        append_row(out, row)
        rows[object_id] = row
        if not quiet:
            kept = _figure(100 * row.kept_min, 0)
            print(f"[{n}/{len(todo)}] {object_id}: {row.status}, kept {kept}% "
                  f"({row.wall_s:.0f} s)", file=sys.stderr)
    return [rows[i] for i in sorted(wanted)]
