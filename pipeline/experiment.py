"""``estac-experiment NAME``: the paper's experiments in the MuJoCo twin, beside its numbers.

Examples::

    estac-experiment smoke                                # 2 short trials, under a minute
    estac-experiment vision --objects 00346 L4 --trials 2 --json
    estac-experiment one-axis --workers 2 --out experiments/one-axis
    estac-experiment cma --ray auto                       # the same trials on a Ray cluster
    estac-experiment paper --workers 2                    # the full protocol, about 2 h
    estac-experiment report experiments/paper --to docs/results.md   # the current tables

Every trial is seeded from (preset, object, start, trial index), so a rerun repeats it. Each
finished trial is appended to ``<out>/trials.csv`` at once; a rerun skips the trials already
there (key: preset, object, chamfer, start, trial index, controller) with the same
``spec_id`` (a hash of everything else that changes an outcome: seed, time budget, the
object's geometry, the estac version), so an interrupted run continues where it stopped and a
changed budget or geometry reruns the trials. Rows of another spec_id are stale: kept in the
file, never used. A trial that raised (perception failed, approach refused, ...) is an error
row, not an outcome: left out of the tables, retried on the next run; the command exits 1.
Then ``tables.md`` (the paper's layout, our numbers beside the
paper's), ``success_vs_perturbation.png`` and ``insertion_times.png`` are written from every
trial of the request found in the CSV.

``report DIR`` runs nothing: it writes the tables of every trials CSV under ``DIR`` (one
section per preset) into one Markdown file, ``--to`` (default ``DIR/results.md``).

``paper`` runs the paper's whole protocol (``PROTOCOL``) in one pool of workers, so no core
idles between presets; each preset's trials and tables go to its own folder under ``--out``.
``--controller`` there replaces the ESC of the ESC presets and leaves the CMA-ES baseline as
it is.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from estac.control.controllers import CONTROLLERS
from estac.models.assets import AUTOMATE_PLUG, AUTOMATE_SOCKET
from estac.models.catalogue import (
    LOCK_IDS,
    PAPER_CHAMFER_MM,
    PAPER_IDS,
    InsertionObject,
    automate_ids_present,
    find_assets_dir,
    get_object,
    list_objects,
)
from estac.models.locks import DEFAULT_CHAMFER_MM as LOCK_CHAMFER_MM  # the locks' default bevel
from estac.models.locks import GEOMETRY_SOURCE as LOCK_GEOMETRY_SOURCE
from estac.models.vision_errors import VisionErrorBudget
from estac.pipeline import paper_results
from estac.pipeline.cli import USER_ERRORS, add_common_arguments, run_tool
from estac.pipeline.devices import add_sensor_arguments, add_twin_argument, twin_sensors
from estac.pipeline.experiment_report import ERROR_PREFIX, is_error
from estac.pipeline.progress import ProgressBar
from estac.pipeline.workers import WorkerDied, run_in_workers

log = logging.getLogger(__name__)

DEFAULT_MAX_TIME_S = 900.0  # as estac-pipeline; the paper states no limit
THREAD_ENV = {
    "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1",
}
CSV_NAME = "trials.csv"
KEY_COLUMNS = ("preset", "object", "chamfer_mm", "init", "trial", "controller")
START_COLUMNS = ("start_x_mm", "start_y_mm", "start_z_mm",
                 "start_rx_deg", "start_ry_deg", "start_rz_deg")
RESULT_COLUMNS = (
    "success", "stop_reason", "insertion_time_s", "wall_time_s", "final_depth_mm",
    "true_depth_mm", "true_lateral_mm", "max_strain_px", "te_mm", "re_deg", "geometry_source",
)
# the physical parameters changed from the twin's defaults (empty: none), part of the key
TWIN_COLUMN = "twin"
LOCK_DEPTH_NAME = "lock_depth_mm"  # --lock-depth-mm, in the twin column
COLUMNS = (*KEY_COLUMNS, "spec_id", "seed", "max_time_s", *START_COLUMNS, *RESULT_COLUMNS,
           TWIN_COLUMN)
COLUMNS_BEFORE_TWIN = COLUMNS[:-1]  # files written before --twin: read as the defaults'


def _perturbations(axes: Sequence[str], values: Sequence[float]) -> tuple[str, ...]:
    return tuple(f"perturb {axis}={value:g}" for axis in axes for value in values)


@dataclass(frozen=True)
class Preset:
    """One of the paper's protocols: which objects, starts, trials and controller."""

    name: str
    summary: str
    objects: tuple[str, ...] | None  # None: every AutoMate id present
    inits: tuple[str, ...]  # InitSpec words, one string each ("vision", "perturb x=2.5")
    trials: int
    controller: str = "esc"
    max_time_s: float = DEFAULT_MAX_TIME_S
    lock_inits: tuple[str, ...] | None = None  # the locks start this way instead
    chamfered_and_not: bool = False  # AutoMate ids also run as released (Ours-NC)


PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("one-axis", "per lock, one axis perturbed: x, z +-1.9/2.5 mm; rx, ry, rz +-5/10 deg",
           LOCK_IDS, _perturbations(("x", "z"), paper_results.TRANSLATIONS_MM)
           + _perturbations(("rx", "ry", "rz"), paper_results.ROTATIONS_DEG),
           paper_results.ONE_AXIS_TRIALS_PER_CELL),
    Preset("random-6dof", "per lock, random starts: uniform +-2.5 mm lateral, +-10 deg",
           LOCK_IDS, ("random6dof",), paper_results.RANDOM_TRIALS_PER_LOCK),
    Preset("vision", "vision-initialised, locks and the paper's assemblies (chamfered and not)",
           LOCK_IDS + PAPER_IDS, ("vision",), paper_results.VISION_TRIALS_PER_OBJECT,
           chamfered_and_not=True),
    Preset("cma", "the CMA-ES baseline, per lock: rx, rz +-2/5 deg",
           LOCK_IDS, _perturbations(("rx", "rz"), paper_results.CMA_ROTATIONS_DEG),
           paper_results.ONE_AXIS_TRIALS_PER_CELL, controller="cma"),
    Preset("automate-100", "vision-initialised, every AutoMate assembly present, chamfered "
           "and not", None, ("vision",), 1, chamfered_and_not=True),
    Preset("smoke", "CI: 00296 vision-initialised and L4 aligned, 60 s each",
           ("00296", "L4"), ("vision",), 1, max_time_s=60.0, lock_inits=("aligned",)),
)}


# the paper's full protocol (450 ESC trials in its count, 96 CMA-ES): ``estac-experiment paper``
PROTOCOL = ("one-axis", "random-6dof", "vision", "cma")
PROTOCOL_NAME = "paper"
PROTOCOL_TARGET_H = 2.0  # on 2 cores (the target)
REPORT_NAME = "report"  # ``estac-experiment report DIR``: tables only, no trials


def derive_seed(preset: str, object_id: str, init: str, trial: int) -> int:
    """A stable 31-bit seed: the same (preset, object, start, trial) always gets the same one.

    The chamfer and the controller are left out on purpose, so chamfered and not chamfered
    (or ESC and CMA-ES) trials of one index start from the same scene and the same pose.
    """
    text = f"{preset}|{object_id}|{init}|{trial}".encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:4], "big") >> 1


@dataclass(frozen=True)
class TrialJob:
    """One trial to run; picklable, so it travels to worker processes."""

    preset: str
    object_id: str
    chamfer_mm: float
    init: str
    trial: int
    controller: str
    max_time_s: float
    assets_dir: str | None = None
    sensor_errors: bool = True  # vision starts with a real cell's error budget
    twin: tuple[tuple[str, float], ...] = ()  # physical parameters changed (TwinParameters)
    # the run's --lock-depth-mm (lock id, mm), on its locks' jobs only: the travel that
    # counts as in for the locks it names
    lock_depths_mm: tuple[tuple[str, float], ...] = ()

    @property
    def depth_m(self) -> float | None:
        """The travel that counts as in for this job's object (None: its whole depth)."""
        depth_mm = dict(self.lock_depths_mm).get(self.object_id)
        return None if depth_mm is None else depth_mm * 1e-3

    @property
    def lock_depths_text(self) -> str:
        return ",".join(f"{lock}:{depth_mm:g}" for lock, depth_mm in self.lock_depths_mm)

    @property
    def sensors(self) -> VisionErrorBudget | None:
        return twin_sensors(self.init.split()[0], self.sensor_errors)

    @property
    def seed(self) -> int:
        return derive_seed(self.preset, self.object_id, self.init, self.trial)

    @property
    def spec_id(self) -> str:
        """A hash of the trial's whole definition; a row counts for this job only with it."""
        return spec_id(self.object_id, self.assets_dir, self.chamfer_mm, self.init,
                       self.seed, self.controller, self.max_time_s,
                       "" if self.sensors is None else repr(self.sensors), self.twin,
                       self.lock_depths_text)

    @property
    def twin_text(self) -> str:
        """The ``twin`` column: ``name=value`` pairs, empty for the twin's defaults; a run's
        ``--lock-depth-mm`` as ``lock_depth_mm=L1:16,L3:6.6`` on its locks' rows."""
        pairs = [f"{name}={value!r}" for name, value in self.twin]
        if self.lock_depths_mm:
            pairs.append(f"{LOCK_DEPTH_NAME}={self.lock_depths_text}")
        return " ".join(pairs)

    @property
    def key(self) -> tuple[str, ...]:
        return trial_key({"preset": self.preset, "object": self.object_id,
                          "chamfer_mm": self.chamfer_mm, "init": self.init,
                          "trial": self.trial, "controller": self.controller,
                          TWIN_COLUMN: self.twin_text})


@functools.lru_cache(maxsize=256)
def object_definition(object_id: str, assets_dir: str | None) -> str:
    """The object's id and geometry source, without building it: for AutoMate meshes a hash
    of the plug's and socket's bytes; for parametric objects their geometry_source."""
    if object_id in LOCK_IDS:
        return f"{object_id}|{LOCK_GEOMETRY_SOURCE}"
    root = find_assets_dir(assets_dir)
    if root is not None and (root / object_id / AUTOMATE_PLUG).is_file() \
            and (root / object_id / AUTOMATE_SOCKET).is_file():
        digest = hashlib.sha256()
        for name in (AUTOMATE_PLUG, AUTOMATE_SOCKET):
            digest.update((root / object_id / name).read_bytes())
        return f"{object_id}|automate sha256:{digest.hexdigest()}"
    from estac.models.parametric import STAND_IN_SOURCE

    return f"{object_id}|{STAND_IN_SOURCE}"


def estac_version() -> str:
    try:
        return importlib.metadata.version("estac")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


@functools.lru_cache(maxsize=4096)
def spec_id(object_id: str, assets_dir: str | None, chamfer_mm: float, init: str, seed: int,
            controller: str, max_time_s: float, sensors: str = "",
            twin: tuple[tuple[str, float], ...] = (), lock_depths: str = "") -> str:
    """16 hex digits of sha256 over what changes a trial's outcome besides its key;
    ``sensors``: the vision error budget, when a vision start has one (empty: ideal sensors,
    as every row before the budget was); ``twin``: the physical parameters changed (none:
    the rows before ``--twin`` keep their spec); ``lock_depths``: a run's --lock-depth-mm."""
    parts = [object_definition(object_id, assets_dir), f"{float(chamfer_mm):.3f}", init,
             str(seed), controller, f"{float(max_time_s):g}", estac_version()]
    if sensors:
        parts.append(sensors)
    if twin:
        parts.append("twin " + " ".join(f"{name}={value!r}" for name, value in twin))
    if lock_depths:
        parts.append(f"{LOCK_DEPTH_NAME} {lock_depths}")
    text = "|".join(parts)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def current_rows(rows: Iterable[dict[str, str]], jobs: Iterable[TrialJob],
                 ) -> tuple[list[dict[str, str]], int]:
    """Each job's newest row of its spec_id (error rows included), in job order, and how
    many rows of the jobs' keys carry another spec_id (stale: ignored)."""
    specs = {job.key: job.spec_id for job in jobs}
    chosen: dict[tuple[str, ...], dict[str, str]] = {}
    stale = 0
    for row in rows:
        key = trial_key(row)
        if key not in specs:
            continue
        if row["spec_id"] == specs[key]:
            chosen[key] = row  # later rows are newer
        else:
            stale += 1
    return [chosen[key] for key in specs if key in chosen], stale


def trial_key(row: dict[str, object]) -> tuple[str, ...]:
    """The resume key of a CSV row (or of a job's fields), numbers normalised."""
    return (str(row["preset"]), str(row["object"]), f"{float(row['chamfer_mm']):.3f}",
            str(row["init"]), str(int(row["trial"])), str(row["controller"]),
            str(row[TWIN_COLUMN]))


def build_jobs(
    preset: Preset,
    objects: Sequence[str],
    trials: int,
    controller: str,
    max_time_s: float,
    assets_dir: str | None = None,
    sensor_errors: bool = True,
    twin: tuple[tuple[str, float], ...] = (),
    lock_chamfer_mm: float = LOCK_CHAMFER_MM,
    lock_depths_mm: tuple[tuple[str, float], ...] = (),
) -> list[TrialJob]:
    """Every trial of the request, in a stable order; the locks built with
    ``lock_chamfer_mm`` on their key tips and keyway mouths, and counted in at the travels
    of ``lock_depths_mm`` (lock id, mm) for those it names."""
    jobs = []
    for object_id in objects:
        is_lock = object_id in LOCK_IDS
        chamfers = (lock_chamfer_mm,) if is_lock else (PAPER_CHAMFER_MM,)
        if preset.chamfered_and_not and not is_lock:
            chamfers = (PAPER_CHAMFER_MM, 0.0)
        inits = preset.lock_inits if is_lock and preset.lock_inits else preset.inits
        jobs += [
            TrialJob(preset.name, object_id, chamfer_mm, init, trial, controller, max_time_s,
                     assets_dir, sensor_errors, twin, lock_depths_mm if is_lock else ())
            for chamfer_mm in chamfers for init in inits for trial in range(trials)
        ]
    return jobs


def start_theta(job: TrialJob) -> np.ndarray:
    """The start's offset from the true opening (task frame, m and rad), drawn from the seed
    for random starts; the trial then runs from exactly this offset."""
    from estac.pipeline.trial import InitSpec

    return InitSpec.parse(job.init.split()).start_theta(np.random.default_rng(job.seed))


def _format(value: object) -> object:
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return f"{value:.4f}"
    return value


@functools.lru_cache(maxsize=2)
def _trial_object(object_id: str, assets_dir: str | None, chamfer_mm: float) -> InsertionObject:
    """The catalogue object, loaded once per worker for consecutive trials of it: building one
    takes up to 6 s (00320's symmetry search), and nothing downstream modifies it."""
    return get_object(object_id, assets_dir=assets_dir, chamfer_mm=chamfer_mm)


def run_job(job: TrialJob) -> dict[str, object]:
    """Run one simulated trial and return its CSV row. A trial that raises (perception failed,
    approach refused, a bug) gives an error row (success empty, stop_reason ``error: Type:
    message``): not an outcome, retried on the next run, and the command exits 1."""
    from estac.models.twin_parameters import TwinParameters
    from estac.pipeline.devices import build_sim_devices
    from estac.pipeline.trial import InitSpec, TrialSpec, run_trial

    wall_start = time.monotonic()
    try:
        obj = _trial_object(job.object_id, job.assets_dir, job.chamfer_mm)
        init = InitSpec.parse(job.init.split())
        if init.mode == "random6dof":
            init = InitSpec("perturb", tuple(float(v) for v in start_theta(job)))
        spec = TrialSpec(seed=job.seed, init=init, controller=job.controller,
                         max_time_s=job.max_time_s, depth_m=job.depth_m)
        twin = TwinParameters(job.twin)
        with build_sim_devices(obj, job.seed, job.sensors, twin) as devices:
            result = run_trial(devices, obj, spec).to_json()
    except Exception as exc:
        if isinstance(exc, USER_ERRORS):
            log.warning("%s %s trial %d: %s", job.object_id, job.init, job.trial, exc)
        else:  # a bug: its traceback goes to the log, the row says what it was
            log.exception("%s %s trial %d", job.object_id, job.init, job.trial)
        return error_row(job, f"{type(exc).__name__}: {exc}", time.monotonic() - wall_start)
    return job_row(job, result)


def job_row(job: TrialJob, result: Mapping[str, object]) -> dict[str, object]:
    """The CSV row of a job: its key, spec and start, and the trial's result fields."""
    theta = start_theta(job)
    error = dict(result.get("pose_error") or {})
    row: dict[str, object] = {
        "preset": job.preset, "object": job.object_id, "chamfer_mm": f"{job.chamfer_mm:.3f}",
        "init": job.init, "trial": job.trial, "controller": job.controller,
        "spec_id": job.spec_id, "seed": job.seed, "max_time_s": f"{job.max_time_s:g}",
        **dict(zip(START_COLUMNS, [*(theta[:3] * 1e3), *np.degrees(theta[3:])], strict=True)),
        **{name: result.get(name) for name in RESULT_COLUMNS},
        "te_mm": error.get("te_mm"), "re_deg": error.get("re_deg"),
        TWIN_COLUMN: job.twin_text,
    }
    return {name: _format(row.get(name)) for name in COLUMNS}


def error_row(job: TrialJob, message: str, wall_time_s: float | None = None) -> dict[str, object]:
    """The row of a trial that ended without an outcome (it raised, or its worker died)."""
    return job_row(job, {"success": None, "stop_reason": f"{ERROR_PREFIX}{message}",
                         "wall_time_s": wall_time_s})


def _init_worker() -> None:
    """Each worker: headless rendering and one thread (the pool owns the cores)."""
    os.environ.update(THREAD_ENV)
    import cv2

    cv2.setNumThreads(1)


@contextmanager
def _one_thread_each() -> Iterator[None]:
    """This process and the workers it spawns (which inherit the environment at start, before
    numpy loads its BLAS): headless rendering and one thread each; restored afterwards."""
    import cv2

    saved_env = {name: os.environ.get(name) for name in THREAD_ENV}
    saved_threads = cv2.getNumThreads()
    _init_worker()
    try:
        yield
    finally:
        cv2.setNumThreads(saved_threads)
        for name, value in saved_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _local_results(
    jobs: list[TrialJob], workers: int,
    run: Callable[[TrialJob], dict[str, object]] | None = None,
) -> Iterator[dict[str, object]]:
    """The rows of ``run`` (default ``run_job``) over the jobs: in this process for one
    worker (no start-up cost), else in worker processes, where a worker's death is its
    trial's error row."""
    run = run or run_job
    with _one_thread_each():
        if workers <= 1 or len(jobs) <= 1:
            yield from map(run, jobs)
            return
        for job, outcome in run_in_workers(run, jobs, workers, _init_worker):
            if isinstance(outcome, WorkerDied):  # a native crash or the OOM killer
                log.error("%s %s trial %d: %s", job.object_id, job.init, job.trial, outcome)
                outcome = error_row(job, f"WorkerDied: {outcome}")
            yield outcome


def _ray_task(job: TrialJob) -> dict[str, object]:
    _init_worker()
    return run_job(job)


RAY_TASK_RETRIES = 2  # a task whose worker or node died runs again, on any node


def _ray_results(jobs: list[TrialJob], address: str) -> Iterator[dict[str, object]]:
    """The rows of the jobs run as Ray tasks, one CPU each, in the order they finish. Ray
    reruns a task whose worker died (``RAY_TASK_RETRIES``); one that still has no result is
    its trial's error row. Unfinished tasks are cancelled when the caller stops."""
    import ray
    from ray.exceptions import RayError

    check_ray_available()
    try:
        ray.init(address=address, runtime_env={"env_vars": THREAD_ENV},
                 logging_level=logging.WARNING, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RuntimeError(f"--ray {address}: cannot connect to the Ray cluster: {exc}") from None
    pending: dict[object, TrialJob] = {}
    try:
        remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(_ray_task)
        pending.update((remote.remote(job), job) for job in jobs)
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ref)
            try:
                row = ray.get(ref)
            except RayError as exc:  # retries spent: the worker or node kept dying
                lines = [line for line in str(exc).splitlines() if line.strip()]
                message = lines[-1].strip() if lines else ""  # Ray's first line is a header
                log.error("%s %s trial %d: %s", job.object_id, job.init, job.trial, message)
                row = error_row(job, f"{type(exc).__name__}: {message}")
            yield row
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()


def check_ray_available() -> None:
    if importlib.util.find_spec("ray") is None:
        raise RuntimeError("--ray needs the 'ray' package, which is not installed "
                           "(pip install 'estac[ray]'), or run without --ray")


def read_trials(path: Path) -> list[dict[str, str]]:
    """The rows of a trials CSV ([] when there is none yet)."""
    if not path.is_file():
        return []
    with path.open(newline="") as stream:
        reader = csv.DictReader(stream)
        columns = tuple(reader.fieldnames or ())
        if columns == COLUMNS_BEFORE_TWIN:
            return [{**row, TWIN_COLUMN: ""} for row in reader]
        if reader.fieldnames is not None and columns != COLUMNS:
            raise ValueError(f"{path}: not a trials file of this version (columns differ); "
                             "use another --out")
        return list(reader)


def _add_twin_column(path: Path) -> None:
    """Rewrite a trials file of the version before ``--twin`` with the column (empty)."""
    with path.open(newline="") as stream:
        if tuple(csv.DictReader(stream).fieldnames or ()) != COLUMNS_BEFORE_TWIN:
            return
    rows = read_trials(path)
    partial = path.with_suffix(".tmp")
    with partial.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    partial.replace(path)


class TrialLog:
    """Appends rows to the CSV as trials finish, flushed, so a crash loses nothing."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        is_new = not path.is_file() or path.stat().st_size == 0
        if not is_new:
            _add_twin_column(path)
        self._stream = path.open("a", newline="")
        self._writer = csv.DictWriter(self._stream, fieldnames=COLUMNS)
        if is_new:
            self._writer.writeheader()
            self._stream.flush()

    def append(self, row: dict[str, object]) -> None:
        self._writer.writerow(row)
        self._stream.flush()

    def close(self) -> None:
        self._stream.close()


class TrialProgress(ProgressBar):
    """The shared progress line, a step per trial: ``... ETA 2m05s  last: ok 2; L4 aligned #0
    success``."""

    def __init__(self, total: int, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(total, stream, clock=clock)
        self.ok = 0

    def update(self, row: dict[str, object]) -> None:
        self.ok += str(row["success"]) == "1"
        self.advance(f"ok {self.ok}; {row['object']} {row['init']} #{row['trial']} "
                     f"{row['stop_reason']}")


@dataclass
class RunStats:
    run: int  # trials run now
    skipped: int  # already in the CSV
    wall_time_s: float

    @property
    def trials_per_hour(self) -> float | None:
        return 3600.0 * self.run / self.wall_time_s if self.run and self.wall_time_s else None


def run_experiment(
    jobs: list[TrialJob],
    csv_paths: Mapping[str, Path],
    workers: int = 1,
    ray_address: str | None = None,
    progress: TrialProgress | None = None,
    results: Callable[[list[TrialJob]], Iterable[dict[str, object]]] | None = None,
) -> dict[str, RunStats]:
    """Run, in one pool, the jobs not yet in their preset's CSV (``csv_paths[job.preset]``),
    appending each row to it as it finishes; returns each preset's figures.

    The presets share the workers, so a preset's wall time is the span from the previous
    preset's last trial to its own: the spans add up to the run's wall time.
    """
    found = [row for path in csv_paths.values() for row in read_trials(path)]
    done = {trial_key(row) for row in current_rows(found, jobs)[0] if not is_error(row)}
    todo = [job for job in jobs if job.key not in done]  # missing, stale or an error
    specs = {job.key: job.spec_id for job in todo}
    if ray_address is not None:
        check_ray_available()
    if results is None:
        results = ((lambda todo: _ray_results(todo, ray_address)) if ray_address is not None
                   else (lambda todo: _local_results(todo, workers)))
    start_s = time.monotonic()
    last_row_s: dict[str, float] = {}
    if todo:
        progress = progress or TrialProgress(len(todo))
        # a preset's CSV is opened at its first row: a run that cannot start (no Ray
        # cluster) leaves nothing behind
        trial_logs: dict[str, TrialLog] = {}
        try:
            for row in results(todo):
                if not row.get("spec_id"):  # the definition this process asked for
                    row = {**row, "spec_id": specs[trial_key(row)]}
                preset = str(row["preset"])
                if preset not in trial_logs:
                    trial_logs[preset] = TrialLog(csv_paths[preset])
                trial_logs[preset].append(row)
                last_row_s[str(row["preset"])] = time.monotonic()
                progress.update(row)
        finally:
            for trial_log in trial_logs.values():
                trial_log.close()
    span_s, previous_s = {}, start_s
    for preset, end_s in sorted(last_row_s.items(), key=lambda item: item[1]):
        span_s[preset], previous_s = end_s - previous_s, end_s
    n_jobs = {preset: sum(j.preset == preset for j in jobs) for preset in csv_paths}
    n_todo = {preset: sum(j.preset == preset for j in todo) for preset in csv_paths}
    return {preset: RunStats(n_todo[preset], n_jobs[preset] - n_todo[preset],
                             span_s.get(preset, 0.0)) for preset in csv_paths}


def build_parser() -> argparse.ArgumentParser:
    names = ", ".join([*PRESETS, PROTOCOL_NAME])
    epilog = "presets:\n" + "\n".join(f"  {p.name:13s} {p.summary}" for p in PRESETS.values())
    epilog += f"\n  {PROTOCOL_NAME:13s} the full protocol: {', '.join(PROTOCOL)}, in one pool"
    parser = argparse.ArgumentParser(
        prog="estac-experiment", description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=epilog + "\n\n" + __doc__.split("\n", 2)[2],
    )
    add_common_arguments(parser)
    parser.add_argument("name", metavar="NAME", help=f"the preset: {names}; or {REPORT_NAME}")
    parser.add_argument("folder", nargs="?", type=Path, metavar="DIR",
                        help=f"{REPORT_NAME} only: the folder of a run's trials CSVs")
    parser.add_argument("--to", type=Path, metavar="FILE",
                        help=f"{REPORT_NAME} only: the Markdown file (default: DIR/results.md)")
    parser.add_argument("--objects", nargs="+", metavar="ID", help="only these catalogue ids")
    parser.add_argument("--trials", type=int, help="trials per condition (default: the preset's)")
    parser.add_argument("--controller", help=f"{', '.join(CONTROLLERS)} (default: the preset's)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: all cores)")
    parser.add_argument("--ray", metavar="ADDRESS", help="run the trials on a Ray cluster")
    parser.add_argument("--out", type=Path, help="output folder (default: experiments/NAME)")
    parser.add_argument("--max-time-s", type=float,
                        help="insertion time budget per trial, simulated seconds "
                        "(default: the preset's; 900 for the paper's protocols)")
    parser.add_argument("--assets", type=Path, help="folder of the AutoMate meshes")
    add_sensor_arguments(parser, "vision starts")
    add_twin_argument(parser)
    parser.add_argument("--lock-chamfer-mm", type=float, default=LOCK_CHAMFER_MM, metavar="MM",
                        help="the locks built with this chamfer on key tips and keyway mouths "
                        f"(default: {LOCK_CHAMFER_MM:g}, as identified; docs/simulation.md)")
    parser.add_argument("--lock-depth-mm", nargs="+", default=[], metavar="LOCK=MM",
                        help="count a lock's key in at this travel past the mouth (d of "
                        "L_insertion and the judge's full depth), e.g. L3=6.6; the geometry "
                        "stays as designed (default: each lock's whole depth)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    return parser


def _objects(preset: Preset, args: argparse.Namespace) -> list[str]:
    assets = args.assets
    if args.objects:
        valid = list_objects(assets)
        unknown = [o for o in args.objects if o not in valid]
        if unknown:
            raise ValueError(f"unknown object id {unknown[0]!r}; valid ids: {', '.join(valid)}")
        return list(dict.fromkeys(args.objects))
    if preset.objects is not None:
        return list(preset.objects)
    present = automate_ids_present(find_assets_dir(assets))
    if not present:
        raise ValueError(f"{preset.name} needs the AutoMate meshes and none were found "
                         "(estac-assets fetch, or --assets DIR)")
    return present


def _request(args: argparse.Namespace, name: str) -> tuple[Preset, list[TrialJob]]:
    preset = PRESETS[name]
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    trials = preset.trials if args.trials is None else args.trials
    if trials < 1:
        raise ValueError(f"--trials must be >= 1, got {trials}")
    controller = args.controller or preset.controller
    if args.name == PROTOCOL_NAME and preset.controller == "cma":
        controller = preset.controller  # the baseline stays the baseline
    if controller not in CONTROLLERS:
        choices = ", ".join(CONTROLLERS)
        raise ValueError(f"--controller must be one of {choices}, not {controller!r}")
    max_time_s = preset.max_time_s if args.max_time_s is None else args.max_time_s
    if not (math.isfinite(max_time_s) and max_time_s > 0):
        raise ValueError(f"--max-time-s must be > 0, got {max_time_s}")
    if args.ray is not None:
        check_ray_available()
    assets = str(args.assets) if args.assets else None
    from estac.models.twin_parameters import TwinParameters

    twin = TwinParameters.parse(args.twin).changes
    objects = _objects(preset, args)
    if args.lock_chamfer_mm != LOCK_CHAMFER_MM:
        _check_lock_chamfer(objects, args.lock_chamfer_mm)
    lock_depths_mm = parse_lock_depths(args.lock_depth_mm, objects)
    return preset, build_jobs(preset, objects, trials, controller, max_time_s, assets,
                              args.sensor_errors, twin, args.lock_chamfer_mm, lock_depths_mm)


def parse_lock_depths(entries: Sequence[str], objects: Sequence[str],
                      ) -> tuple[tuple[str, float], ...]:
    """``--lock-depth-mm`` entries (``L3=6.6``) as (lock id, mm) pairs in lock order; a lock
    the run does not include, named twice, or a travel outside (1.5 mm, its whole depth] is
    refused in one line: 1.5 mm is the judge's tolerance, so less would count at the mouth."""
    from estac.pipeline.trial import JUDGE_DEPTH_TOLERANCE_M

    depths: dict[str, float] = {}
    for entry in entries:
        lock, equals, text = entry.partition("=")
        prefix = f"--lock-depth-mm {entry}"
        if not equals or lock not in LOCK_IDS:
            raise ValueError(f"{prefix}: want LOCK=MM with LOCK one of {', '.join(LOCK_IDS)}")
        if lock not in objects:
            raise ValueError(f"{prefix}: this run does not include {lock}")
        if lock in depths:
            raise ValueError(f"{prefix}: {lock} is named twice")
        try:
            depth_mm = float(text)
        except ValueError:
            raise ValueError(f"{prefix}: {text!r} is not a number of millimetres") from None
        whole_mm = get_object(lock).depth_m * 1e3
        least_mm = JUDGE_DEPTH_TOLERANCE_M * 1e3
        if not (math.isfinite(depth_mm) and least_mm < depth_mm <= whole_mm):
            raise ValueError(f"{prefix}: must be above {least_mm:g} mm (the judge's tolerance) "
                             f"and at most {lock}'s whole depth, {whole_mm:g} mm")
        depths[lock] = depth_mm
    return tuple((lock, depths[lock]) for lock in LOCK_IDS if lock in depths)


def _check_lock_chamfer(objects: Sequence[str], chamfer_mm: float) -> None:
    """Refuse, before any trial runs, a chamfer one of the requested locks cannot take."""
    from estac.models.catalogue import ChamferError, check_chamfer_finite

    try:
        check_chamfer_finite(chamfer_mm)
        for lock_id in (object_id for object_id in objects if object_id in LOCK_IDS):
            get_object(lock_id, chamfer_mm=chamfer_mm)
    except ChamferError as exc:
        raise ValueError(f"--lock-chamfer-mm {exc.detail}") from exc


def _preset_names(name: str) -> tuple[str, ...]:
    if name == PROTOCOL_NAME:
        return PROTOCOL
    if name not in PRESETS:
        valid = ", ".join([*PRESETS, PROTOCOL_NAME])
        raise ValueError(f"unknown experiment {name!r}; valid names: {valid}")
    return (name,)


def _report_preset(
    args: argparse.Namespace, preset: Preset, jobs: list[TrialJob], csv_path: Path,
    stats: RunStats,
) -> dict[str, object]:
    """Write one preset's report from its CSV; returns its summary."""
    from estac.pipeline.experiment_report import summarise, write_report

    rows, n_stale = current_rows(read_trials(csv_path), jobs)
    write_report(preset.name, rows, csv_path.parent)
    summary = summarise(preset.name, rows, stats.run, stats.skipped, stats.wall_time_s,
                        len(jobs), n_stale=n_stale)
    summary["out"] = str(csv_path.parent)
    if not args.json:
        _print_summary(args, summary, csv_path)
    return summary


def _print_summary(args: argparse.Namespace, summary: dict, csv_path: Path) -> None:
    print(f"estac-experiment {summary['preset']}: {summary['n_run']} trials run, "
          f"{summary['n_skipped']} kept from {csv_path}; tables in "
          f"{Path(summary['out']) / 'tables.md'}")
    if summary["n_stale"]:
        print(f"  {summary['n_stale']} stale rows ignored (another spec_id: budget, geometry "
              "or estac version changed)")
    if summary["n_error"]:
        print(f"  {summary['n_error']} trials ended in an error (not counted; retried on the "
              "next run):")
        for error in summary["errors"]:
            print(f"    {error['object']} {error['init']} #{error['trial']}: {error['message']}")
    for group in summary["groups"]:
        time_text = ("-" if group["mean_insertion_time_s"] is None
                     else f"{group['mean_insertion_time_s']:.0f} s")
        print(f"  {group['object']:6s} chamfer {group['chamfer_mm']} {group['init']:18s} "
              f"{group['controller']}: {group['successes']}/{group['n']} inserted, "
              f"mean time {time_text}")
    if summary["trials_per_hour"] is not None:
        where = f"Ray at {args.ray}" if args.ray else f"{args.workers} workers"
        print(f"  {summary['trials_per_hour']:.0f} trials/hour (wall "
              f"{summary['wall_time_s']:.0f} s, {where}): the whole request would take "
              f"{summary['projected_wall_h']:.1f} h")


def write_results(folder: Path, to: Path) -> Path:
    """``estac-experiment report``: every preset's tables found under ``folder``, in one file."""
    from estac.pipeline.experiment_report import sensitivity_table, tables_markdown

    csv_files = sorted(folder.rglob(CSV_NAME))
    newest: dict[tuple[str, ...], dict[str, str]] = {}
    for row in (row for path in csv_files for row in read_trials(path)):
        newest[trial_key(row)] = row  # a rerun's row (another spec_id) replaces the older
    rows = list(newest.values())
    if not rows:
        raise ValueError(f"{folder}: no trials ({CSV_NAME}) found under it")
    by_preset: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        by_preset.setdefault(row["preset"], []).append(row)
    ordered = sorted(by_preset, key=lambda p: (list(PRESETS).index(p) if p in PRESETS else 99, p))
    sections = []
    for preset in ordered:  # a preset's tables per twin, then their sensitivity (--twin)
        by_twin = sorted(_by_twin(by_preset[preset]).items())
        sections += [tables_markdown(preset, twin_rows) for _, twin_rows in by_twin]
        sensitivity = sensitivity_table(by_preset[preset])
        if sensitivity:
            sections.append("\n".join([f"# estac-experiment {preset}: sensitivity to the "
                                        "twin's parameters", "", *sensitivity, ""]))
    header = (f"# Results\n\nWritten by `estac-experiment report {folder}` from "
              f"{len(rows)} trials in {len(csv_files)} file(s); every table below is regenerated "
              "by that command, so edit nothing here by hand.\n\n")
    to.parent.mkdir(parents=True, exist_ok=True)
    to.write_text(header + "\n".join(_demoted(section) for section in sections))
    return to


def _by_twin(rows: list[dict[str, str]]) -> dict[str, list[dict[str, str]]]:
    groups: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        groups.setdefault(row[TWIN_COLUMN], []).append(row)
    return groups


def _demoted(markdown: str) -> str:
    """One heading level down, so a preset's tables nest under the file's title."""
    return "\n".join("#" + line if line.startswith("#") else line for line in markdown.split("\n"))


def _body(args: argparse.Namespace) -> int:
    if args.name == REPORT_NAME:
        if args.folder is None:
            raise ValueError(f"{REPORT_NAME} needs DIR, the folder of a run")
        if not args.folder.is_dir():
            raise ValueError(f"{args.folder}: no such folder")
        written = write_results(args.folder, args.to or args.folder / "results.md")
        print(f"estac-experiment {REPORT_NAME}: {written}")
        return 0
    if args.folder is not None or args.to is not None:
        raise ValueError(f"DIR and --to belong to '{REPORT_NAME}' only")
    names = _preset_names(args.name)
    requests = [_request(args, name) for name in names]  # every argument checked first
    out_root = args.out or Path("experiments") / args.name
    csv_paths = {preset.name: (out_root / preset.name if args.name == PROTOCOL_NAME
                               else out_root) / CSV_NAME for preset, _ in requests}
    all_jobs = [job for _, jobs in requests for job in jobs]
    stats = run_experiment(all_jobs, csv_paths, args.workers, args.ray)
    summaries = [_report_preset(args, preset, jobs, csv_paths[preset.name], stats[preset.name])
                 for preset, jobs in requests]
    status = 1 if any(s["n_error"] for s in summaries) else 0  # a trial raised: not a result
    if args.name != PROTOCOL_NAME:
        if args.json:
            print(json.dumps(summaries[0]))
        return status
    wall_h = sum(float(s["wall_time_s"]) for s in summaries) / 3600.0
    if args.json:
        print(json.dumps({"preset": PROTOCOL_NAME, "wall_time_h": wall_h,
                          "target_wall_h": PROTOCOL_TARGET_H, "out": str(out_root),
                          "presets": summaries}))
    else:
        print(f"estac-experiment {PROTOCOL_NAME}: {', '.join(names)} in {wall_h:.2f} h of wall "
              f"time this run (target {PROTOCOL_TARGET_H:g} h on 2 cores)")
    return status


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-experiment", build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
