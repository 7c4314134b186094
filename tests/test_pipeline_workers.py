"""A worker that dies costs only its trial: the pool, and the experiment over it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from estac.pipeline.experiment import (
    LOCK_CHAMFER_MM,
    TrialJob,
    _local_results,
    job_row,
    read_trials,
    run_experiment,
    run_job,
)
from estac.pipeline.workers import WorkerDied, run_in_workers

DEADLINE_S = 120  # the old pool waited for a dead worker's result for ever


@contextmanager
def _deadline(seconds: int) -> Iterator[None]:
    def expire(*_args: object) -> None:
        raise TimeoutError(f"no end after {seconds} s: the pool hangs")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _square_or_die(n: int) -> int:
    """Module-level (the workers import it): 3 segfaults, 4 is killed as by the OOM killer."""
    if n == 3:
        os.kill(os.getpid(), signal.SIGSEGV)
    if n == 4:
        os.kill(os.getpid(), signal.SIGKILL)
    return n * n


def test_every_job_is_answered_and_a_dead_worker_costs_only_its_job() -> None:
    with _deadline(DEADLINE_S):
        outcomes = dict(run_in_workers(_square_or_die, range(8), workers=2))
    assert sorted(outcomes) == list(range(8))
    assert outcomes[3] == WorkerDied(-signal.SIGSEGV)
    assert str(outcomes[3]) == "worker process killed by SIGSEGV"
    assert str(outcomes[4]) == "worker process killed by SIGKILL"
    assert {n: outcomes[n] for n in (0, 1, 2, 5, 6, 7)} == {n: n * n for n in (0, 1, 2, 5, 6, 7)}


def test_the_workers_are_gone_when_the_caller_stops_early() -> None:
    with _deadline(DEADLINE_S):
        results = run_in_workers(_square_or_die, [0, 1, 2], workers=2)
        next(results)
        results.close()  # as on Ctrl-C or an error in the caller
    assert not [p for p in __import__("multiprocessing").active_children() if p.is_alive()]


def _record_pid_and_wait(path: str) -> None:
    """Module-level (the workers import it): a job that says who runs it, then runs long."""
    Path(path).write_text(str(os.getpid()))
    time.sleep(DEADLINE_S)


TOOL = """
import sys
sys.path.insert(0, {tests!r})
from estac.pipeline.cli import run_tool, tool_parser
from estac.pipeline.workers import run_in_workers
from test_pipeline_workers import _record_pid_and_wait

def body(args):
    for _ in run_in_workers(_record_pid_and_wait, [{pid_file!r}], workers=1):
        pass
    return 0

if __name__ == "__main__":
    sys.exit(run_tool("estac-test", tool_parser("estac-test", None), body, []))
"""


def test_a_sigterm_ends_a_tool_as_ctrl_c_does_and_its_workers_with_it(tmp_path) -> None:
    """Python's default SIGTERM would end the tool with no finally run: its worker (or an
    arm) left running."""
    pid_file, script = tmp_path / "worker.pid", tmp_path / "tool.py"
    script.write_text(TOOL.format(tests=str(Path(__file__).parent), pid_file=str(pid_file)))
    tool = subprocess.Popen([sys.executable, str(script)], stderr=subprocess.PIPE, text=True)
    worker_pid = None
    try:
        deadline_s = time.monotonic() + DEADLINE_S
        while not (pid_file.exists() and pid_file.read_text()):
            assert tool.poll() is None and time.monotonic() < deadline_s, "no worker started"
            time.sleep(0.1)
        worker_pid = int(pid_file.read_text())
        tool.send_signal(signal.SIGTERM)
        _, stderr = tool.communicate(timeout=30)  # an orphaned worker would hold stderr open
        assert tool.returncode == 128 + signal.SIGTERM
        assert "estac-test: terminated" in stderr
        assert not Path(f"/proc/{worker_pid}").exists()  # killed and reaped before the end
    finally:
        tool.kill()  # nothing, once it has ended
        if worker_pid is not None and Path(f"/proc/{worker_pid}").exists():
            os.kill(worker_pid, signal.SIGKILL)


def _trial_or_crash(job: TrialJob) -> dict[str, object]:
    """A stand-in trial: trial 1 dies in native code; the others end in success at once."""
    if job.trial == 1:
        os.kill(os.getpid(), signal.SIGSEGV)
    return job_row(job, {"success": True, "stop_reason": "success", "insertion_time_s": 1.0})


def test_a_segfaulting_trial_is_an_error_row_and_the_run_ends(tmp_path) -> None:
    jobs = [TrialJob("smoke", "L4", LOCK_CHAMFER_MM, "aligned", i, "esc", 60.0) for i in range(4)]
    csv_path = tmp_path / "trials.csv"
    with _deadline(DEADLINE_S):
        run_experiment(jobs, {"smoke": csv_path},
                       results=lambda todo: _local_results(todo, 2, run=_trial_or_crash))
    rows = {int(row["trial"]): row for row in read_trials(csv_path)}
    assert sorted(rows) == [0, 1, 2, 3]
    assert rows[1]["stop_reason"] == "error: WorkerDied: worker process killed by SIGSEGV"
    assert rows[1]["success"] == "" and rows[1]["spec_id"] == jobs[1].spec_id
    assert all(rows[i]["success"] == "1" for i in (0, 2, 3))


def test_an_unexpected_exception_is_an_error_row(monkeypatch: pytest.MonkeyPatch) -> None:
    def bug(*_args: object) -> None:
        raise KeyError("site 'tcp'")

    monkeypatch.setattr("estac.pipeline.experiment._trial_object", bug)
    row = run_job(TrialJob("smoke", "L4", LOCK_CHAMFER_MM, "aligned", 0, "esc", 60.0))
    assert row["success"] == "" and row["stop_reason"] == "error: KeyError: \"site 'tcp'\""
