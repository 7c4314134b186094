"""Native crashes become one-line errors: ``call_isolated`` and the CoACD decomposition in it."""

from __future__ import annotations

import logging
import os
import signal
import time
from pathlib import Path

import pytest
import trimesh
from user_objects import write_peg_object

from estac.core.isolated import (
    ChildProcessCrashed,
    IsolatedObject,
    call_isolated,
    exit_description,
)
from estac.models import collision
from estac.pipeline import run


def _segfault(*_args: object) -> None:
    """What CoACD does on some meshes: the process dies by SIGSEGV (module-level: the child
    imports it by name)."""
    os.kill(os.getpid(), signal.SIGSEGV)


def _add(a: int, b: int) -> int:
    return a + b


def _refuse(message: str) -> None:
    raise ValueError(message)


def test_call_isolated_returns_the_childs_value() -> None:
    assert call_isolated(_add, 2, 3, what="adding") == 5


def test_call_isolated_reraises_the_childs_exception() -> None:
    with pytest.raises(ValueError, match="no hole"):
        call_isolated(_refuse, "no hole", what="refusing")


def test_a_crash_in_the_child_is_an_exception_naming_the_work_and_signal() -> None:
    with pytest.raises(ChildProcessCrashed, match=r"^decomposing x crashed: killed by SIGSEGV$"):
        call_isolated(_segfault, what="decomposing x")


class Counter:
    """An object kept in a child (module-level: the child imports it by name)."""

    def __init__(self, start: int) -> None:
        self.count = start

    def add(self, step: int) -> int:
        self.count += step
        return self.count

    def refuse(self) -> None:
        raise ValueError("not now")

    def talk(self) -> int:
        os.write(1, b"native hello\n")
        return os.getpid()

    def crash(self) -> None:
        os.kill(os.getpid(), signal.SIGABRT)

    def hang(self) -> None:
        time.sleep(60)


def _counter(start: int = 1) -> IsolatedObject:
    return IsolatedObject(Counter, start, what="counting", start_timeout_s=30.0,
                          call_timeout_s=0.5)


def test_an_isolated_object_keeps_its_state_and_reraises(caplog) -> None:
    counter = _counter(1)
    try:
        assert counter.call("add", 2) == 3
        assert counter.call("add", 4) == 7
        with pytest.raises(ValueError, match="not now"):
            counter.call("refuse")
        with caplog.at_level(logging.DEBUG, logger="estac.core.isolated"):
            child_pid = counter.call("talk")
            counter.close()
        assert child_pid != os.getpid()
        assert "counting printed: native hello" in caplog.text
    finally:
        counter.close()


def test_an_isolated_objects_crash_is_named_and_final() -> None:
    counter = _counter()
    try:
        with pytest.raises(ChildProcessCrashed,
                           match=r"^counting crashed during crash: killed by SIGABRT$"):
            counter.call("crash")
        with pytest.raises(ChildProcessCrashed, match="crashed during crash"):
            counter.call("add", 1)
    finally:
        counter.close()


def test_an_isolated_object_that_hangs_is_stopped_at_the_timeout() -> None:
    counter = _counter()
    start_s = time.monotonic()
    try:
        with pytest.raises(ChildProcessCrashed, match=r"did not answer hang within 0\.5 s"):
            counter.call("hang")
        assert time.monotonic() - start_s < 5.0
    finally:
        counter.close()


def test_an_isolated_object_that_cannot_be_made_raises_its_error() -> None:
    with pytest.raises(TypeError):
        IsolatedObject(Counter, "a", "b", what="counting", start_timeout_s=30.0,
                       call_timeout_s=0.5)


def test_exit_description() -> None:
    assert exit_description(-9) == "killed by SIGKILL"
    assert exit_description(3) == "exited with status 3"


def test_a_coacd_crash_names_the_part(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(collision, "_coacd_hull_points", _segfault)
    with pytest.raises(ChildProcessCrashed, match="CoACD decomposing my part crashed"):
        collision.decompose(trimesh.creation.box([0.01] * 3), collision.CoacdParams(), tmp_path,
                            "my part")
    assert not list(tmp_path.iterdir())  # nothing cached from a crash


def test_the_pipeline_reports_a_coacd_crash_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("ESTAC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(collision, "_coacd_hull_points", _segfault)
    code = run.main(["--object-file", str(write_peg_object(tmp_path)), "--init", "aligned"])
    error = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(error) == 1
    assert "CoACD decomposing" in error[0] and "killed by SIGSEGV" in error[0]
