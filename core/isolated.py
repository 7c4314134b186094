"""Native code that can crash, run where a crash is an exception rather than the end of us.

CoACD (the convex decomposition of user meshes) is C++ and has segfaulted on AutoMate
assemblies; in-process that kills the tool with "Fatal Python error" and, inside an
experiment worker, the worker. ``call_isolated`` runs one call in a fresh Python process and
turns its death by a signal into a ``ChildProcessCrashed`` that names the work and the
signal, which entry points print in one line. The child is a plain ``python -c`` (not a
multiprocessing ``spawn``, which would re-run a caller's script lacking a ``__main__`` guard)
and is given the caller's ``sys.path``. ``exit_description`` is shared with the experiment's
worker pool.

``IsolatedObject`` keeps one object in a child for a whole session (ur_rtde's interfaces,
which crash when a robot's link drops): each method call is one length-prefixed pickle each
way over a pair of pipes, bounded in time. ``InProcessObject`` offers the same ``call`` on an
object here.
"""

from __future__ import annotations

import logging
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

log = logging.getLogger(__name__)

Result = TypeVar("Result")


class ChildProcessCrashed(RuntimeError):
    """A child process died (a signal, or an exit without a result) instead of returning."""


def exit_description(exitcode: int | None) -> str:
    """``killed by SIGSEGV`` for a negative exit code (multiprocessing's signal convention),
    ``exited with status 3`` otherwise."""
    if exitcode is not None and exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exited with status {exitcode}"


_CHILD = """
import os, pickle, sys
sys.path[:0] = pickle.load(sys.stdin.buffer)
fn, args = pickle.load(sys.stdin.buffer)
try:
    outcome = ("ok", fn(*args))
except BaseException as exc:  # any failure travels back to the parent
    outcome = ("raised", exc)
with os.fdopen(int(sys.argv[1]), "wb") as answer:
    pickle.dump(outcome, answer)
"""


def call_isolated(fn: Callable[..., Result], *args: Any, what: str) -> Result:
    """``fn(*args)`` in a child process; its return value, or its exception re-raised here.

    ``fn`` and ``args`` must be picklable (``fn`` a module-level function). A child that
    dies without answering raises ``ChildProcessCrashed("<what> crashed: killed by SIGSEGV")``.
    """
    receive_fd, send_fd = os.pipe()
    try:
        child = subprocess.Popen([sys.executable, "-c", _CHILD, str(send_fd)],
                                 stdin=subprocess.PIPE, pass_fds=(send_fd,))
    finally:
        os.close(send_fd)  # the child's now: EOF here once it is gone
    try:
        with os.fdopen(receive_fd, "rb") as answer:
            try:
                with child.stdin:
                    pickle.dump(sys.path, child.stdin)
                    pickle.dump((fn, args), child.stdin)
            except BrokenPipeError:  # it died before reading: no answer will come
                pass
            data = answer.read()
    except BaseException:  # interrupted while waiting
        child.kill()
        raise
    finally:
        child.wait()
    if not data:
        raise ChildProcessCrashed(f"{what} crashed: {exit_description(child.returncode)}")
    status, value = pickle.loads(data)
    if status == "raised":
        raise value
    return value


_FRAME_HEADER = struct.Struct("<I")  # the pickle's length in bytes


def _write_frame(fd: int, value: Any) -> None:
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_FRAME_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view):]


def _read_exactly(fd: int, size: int, deadline_s: float | None) -> bytes | None:
    """``size`` bytes from ``fd``; None at EOF; ``TimeoutError`` past ``deadline_s``
    (``time.monotonic``; None waits for ever)."""
    data = bytearray()
    while len(data) < size:
        if deadline_s is not None:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline_s - time.monotonic()))
            if not ready:
                raise TimeoutError
        chunk = os.read(fd, size - len(data))
        if not chunk:
            return None
        data += chunk
    return bytes(data)


def _read_frame(fd: int, deadline_s: float | None = None) -> Any:
    """The next value sent with ``_write_frame``; ``EOFError`` once the writer is gone."""
    header = _read_exactly(fd, _FRAME_HEADER.size, deadline_s)
    body = None if header is None else _read_exactly(fd, *_FRAME_HEADER.unpack(header),
                                                     deadline_s)
    if body is None:
        raise EOFError
    return pickle.loads(body)


def _answer(value: Any) -> tuple[str, Any]:
    """``("ok", value)``, or what an exception becomes when it does not pickle."""
    status = "raised" if isinstance(value, BaseException) else "ok"
    try:
        pickle.dumps(value)
    except Exception:
        value = RuntimeError(f"{type(value).__name__}: {value}")
    return status, value


def serve_object(requests_fd: int, answers_fd: int) -> None:
    """The child's side of ``IsolatedObject``: make the object, then answer calls until the
    parent closes its end. Ctrl-C is the parent's to handle (it still has to stop the arm)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    factory, args = _read_frame(requests_fd)
    try:
        target = factory(*args)
    except BaseException as exc:  # any failure travels back to the parent
        _write_frame(answers_fd, _answer(exc))
        return
    _write_frame(answers_fd, ("ok", None))
    while True:
        try:
            method, call_args = _read_frame(requests_fd)
        except EOFError:
            return
        try:
            outcome = _answer(getattr(target, method)(*call_args))
        except BaseException as exc:
            outcome = _answer(exc)
        _write_frame(answers_fd, outcome)


_SERVER = """
import sys
sys.path[:0] = {path!r}
from estac.core.isolated import serve_object
serve_object({requests_fd}, {answers_fd})
"""


class IsolatedObject:
    """``factory(*args)`` made and kept in a fresh Python process; its methods called from
    here with ``call``, one at a time.

    The child's stdout and stderr (native libraries print there) are logged at DEBUG. A child
    that dies, or does not answer within the call's timeout (it is then killed), raises
    ``ChildProcessCrashed`` naming ``what`` and the call; so does every call after it. An
    exception raised in the child is re-raised here.
    """

    def __init__(self, factory: Callable[..., Any], *args: Any, what: str,
                 start_timeout_s: float, call_timeout_s: float) -> None:
        self.what = what
        self.call_timeout_s = call_timeout_s
        self._lock = threading.Lock()
        self._dead: str | None = None  # why no more calls can be answered
        child_requests, self._requests = os.pipe()
        self._answers, child_answers = os.pipe()
        code = _SERVER.format(path=sys.path, requests_fd=child_requests,
                              answers_fd=child_answers)
        try:
            self._child = subprocess.Popen(
                [sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                pass_fds=(child_requests, child_answers))
        except BaseException:
            for fd in (self._requests, self._answers):
                os.close(fd)
            raise
        finally:
            os.close(child_requests)  # the child's now: EOF on each side once one is gone
            os.close(child_answers)
        self._output = threading.Thread(target=self._log_output, daemon=True,
                                        name=f"{what} output")
        self._output.start()
        try:
            self._exchange((factory, args), "starting", start_timeout_s)
        except BaseException:
            self.close()
            raise

    def _log_output(self) -> None:
        assert self._child.stdout is not None
        for line in self._child.stdout:
            log.debug("%s printed: %s", self.what, line.decode(errors="replace").rstrip())

    def call(self, method: str, *args: Any, timeout_s: float | None = None) -> Any:
        """``method(*args)`` on the child's object; ``timeout_s`` defaults to
        ``call_timeout_s``."""
        return self._exchange((method, args), method,
                              self.call_timeout_s if timeout_s is None else timeout_s)

    def _exchange(self, request: Any, name: str, timeout_s: float) -> Any:
        with self._lock:
            if self._dead is not None:
                raise ChildProcessCrashed(self._dead)
            try:
                _write_frame(self._requests, request)
                status, value = _read_frame(self._answers, time.monotonic() + timeout_s)
            except TimeoutError:
                self._child.kill()
                self._dead = f"{self.what} did not answer {name} within {timeout_s:g} s (stopped)"
                raise ChildProcessCrashed(self._dead) from None
            except (EOFError, BrokenPipeError):
                try:
                    self._child.wait(timeout=1.0)
                except subprocess.TimeoutExpired:  # its pipe closed, yet it lives on
                    self._child.kill()
                    self._child.wait()
                self._dead = (f"{self.what} crashed during {name}: "
                              f"{exit_description(self._child.poll())}")
                raise ChildProcessCrashed(self._dead) from None
        if status == "raised":
            raise value
        return value

    def close(self, timeout_s: float = 5.0) -> None:
        """End the child (it returns once its requests pipe closes); safe to call twice."""
        with self._lock:
            if self._requests < 0:
                return
            os.close(self._requests)
            self._requests = -1
            self._dead = self._dead or f"{self.what} was closed"
        try:
            self._child.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("%s did not exit within %g s; killed", self.what, timeout_s)
            self._child.kill()
            self._child.wait()
        os.close(self._answers)
        self._output.join(timeout=timeout_s)


class InProcessObject:
    """``IsolatedObject``'s ``call`` on an object in this process (no crash isolation)."""

    def __init__(self, target: Any) -> None:
        self._target = target

    def call(self, method: str, *args: Any, timeout_s: float | None = None) -> Any:
        return getattr(self._target, method)(*args)

    def close(self) -> None:
        """Nothing to end: the object lives here."""
