"""ur_rtde's receive and control interfaces for one controller, behind the few calls
``UR10Arm`` makes, and the child process they run in.

ur_rtde 1.6.5 can die in native code when its link drops: its command path and its receive
thread both reconnect, and the race has ended the process with SIGSEGV or SIGABRT ("pure
virtual method called"), against the UR twin as on a real cell (docs/decisions.md). Such a
death must not take the pipeline with it, whose ``finally`` has to report the fault and
record the trial. ``open_isolated_session`` therefore makes the session in a child process
(``estac.core.isolated.IsolatedObject``): a crash there is a ``ChildProcessCrashed`` here, a
``RuntimeError`` like ur_rtde's own errors, which ``UR10Arm`` reads as a lost link.

Each method is one round trip to the child, so a servo step costs two: ``state`` and
``servo``.

A link that drops is lost for good, even where ur_rtde reconnects by itself: the controller
may have stopped the script, and a command sent on the new connection would move an arm whose
state the loop no longer knows. ``LinkWatch`` notices a drop between the loop's calls
(ur_rtde's reconnect took tens of milliseconds against the twin, the loop calls about every
45 ms).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

from estac.core.isolated import IsolatedObject

CONNECT_TIMEOUT_S = 30.0  # ur_rtde uploads its control script while connecting
CALL_TIMEOUT_S = 2.0  # any call but moveL answers within a control period or two
LINK_WATCH_PERIOD_S = 0.002  # well under the time ur_rtde takes to reconnect


@dataclass(frozen=True)
class RobotState:
    """What the controller's newest state package says, read in one call."""

    connected: bool  # both interfaces hold their link
    protective_stopped: bool
    emergency_stopped: bool
    program_running: bool  # ur_rtde's control script runs on the controller
    timestamp_s: float  # the controller's clock in that package
    tcp_pose: tuple[float, ...]  # the TCP that setTcp set, base frame [x, y, z, rx, ry, rz]


class LinkWatch:
    """Polls ``connected()`` every ``period_s`` in a thread and remembers the first time it
    was false."""

    def __init__(self, connected: Callable[[], bool], period_s: float) -> None:
        self._connected = connected
        self._period_s = period_s
        self._dropped = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True, name="link watch")
        self._thread.start()

    def _watch(self) -> None:
        while not self._done.wait(self._period_s):
            if not self._connected():
                self._dropped.set()
                return

    def holds(self) -> bool:
        """Whether the link has never dropped (and holds now)."""
        if not self._dropped.is_set() and not self._connected():
            self._dropped.set()
        return not self._dropped.is_set()

    def stop(self) -> None:
        self._done.set()
        self._thread.join()


class UrRtdeSession:
    """One controller's ``RTDEReceiveInterface`` and ``RTDEControlInterface`` (ur_rtde is
    imported here, so that only a UR session needs it)."""

    def __init__(self, host: str) -> None:
        import rtde_control
        import rtde_receive

        self._receive = rtde_receive.RTDEReceiveInterface(host)
        try:
            self._control = rtde_control.RTDEControlInterface(host)
        except BaseException:
            self._receive.disconnect()
            raise
        self._link = LinkWatch(self._both_connected, LINK_WATCH_PERIOD_S)

    def _both_connected(self) -> bool:
        return bool(self._receive.isConnected() and self._control.isConnected())

    def is_connected(self) -> bool:
        """Whether the link holds and never dropped since the session began."""
        return self._link.holds()

    def timestamp_s(self) -> float:
        return float(self._receive.getTimestamp())

    def state(self) -> RobotState:
        receive, control = self._receive, self._control
        if not self._link.holds():  # the rest would be read from a stale package, or throw
            return RobotState(False, False, False, False, float("nan"), ())
        return RobotState(
            connected=True,
            protective_stopped=bool(receive.isProtectiveStopped()),
            emergency_stopped=bool(receive.isEmergencyStopped()),
            program_running=bool(control.isProgramRunning()),
            timestamp_s=float(receive.getTimestamp()),
            tcp_pose=tuple(receive.getActualTCPPose()),
        )

    def _require_link(self, command: str) -> None:
        """Refuse to send ``command`` once the link dropped: ur_rtde would reconnect inside the
        call and send it on the new connection. Checked here, just before the send: a check a
        round trip earlier in the parent could miss a drop."""
        if not self._link.holds():
            raise RuntimeError(f"the link dropped before {command} was sent")

    def set_tcp(self, offset: list[float]) -> bool:
        return bool(self._control.setTcp(offset))

    def servo(self, target: list[float], speed_m_s: float, acceleration_m_s2: float,
              time_s: float, lookahead_s: float, gain: float) -> bool:
        """One servoL, paced to the controller's period by initPeriod/waitPeriod; whether the
        controller took it."""
        control = self._control
        self._require_link("servoL")
        t_start = control.initPeriod()
        accepted = bool(control.servoL(target, speed_m_s, acceleration_m_s2, time_s,
                                       lookahead_s, gain))
        if accepted:
            control.waitPeriod(t_start)
        return accepted

    def move(self, target: list[float], speed_m_s: float, acceleration_m_s2: float) -> bool:
        self._require_link("moveL")
        return bool(self._control.moveL(target, speed_m_s, acceleration_m_s2))

    def servo_stop(self) -> bool:
        return bool(self._control.servoStop())

    def stop_script(self) -> None:
        self._control.stopScript()

    def disconnect(self) -> None:
        self._link.stop()
        try:
            self._control.disconnect()
        finally:
            self._receive.disconnect()


def open_isolated_session(host: str) -> IsolatedObject:
    """A ``UrRtdeSession`` in a child process; calls as ``session.call("state")``."""
    return IsolatedObject(UrRtdeSession, host, what=f"ur_rtde ({host})",
                          start_timeout_s=CONNECT_TIMEOUT_S, call_timeout_s=CALL_TIMEOUT_S)
