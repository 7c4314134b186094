"""``UR10Arm``: the ``Arm`` interface over ur-rtde, with the servoL settings the authors used.

ur-rtde runs in a child process (``estac.control.ur_rtde_session``: it can crash natively
when the link drops), imported only there, so this module imports (and its config validates)
without the SDK. The robot's address and the tool offset come from ``UR10Config`` (set from
the command line or a config file), never from code.

Example::

    with UR10Arm(UR10Config(host="192.168.1.10", tcp_offset=(0, 0, 0.21, 0, 0, 0))) as arm:
        print(arm.tcp_pose())
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from estac.control.arm import Arm
from estac.control.ur_rtde_session import RobotState, open_isolated_session
from estac.core.device import DeviceFault, DeviceNotConnectedError

log = logging.getLogger(__name__)

FRESH_STATE_PERIODS = 3  # robot-state packages to wait for after setTcp
FRESH_STATE_TIMEOUT_S = 1.0
# Robot state this much later than the stream's own pace is refused: a servo loop on it would
# correct a pose the arm left long ago (UR's RTDE jitter on a direct link is under 1 ms).
STATE_LATENCY_LIMIT_S = 0.1
# A reported TCP that stays bit-identical this long (robot clock) while servo targets lie at
# least FROZEN_TCP_OFFSET_M away is a frozen reading: encoders always move a moving arm.
FROZEN_TCP_S = 0.25
FROZEN_TCP_OFFSET_M = 1e-4
LINK_LOST = "connection lost"
MOVE_TIMEOUT_MARGIN_S = 5.0  # a moveL's answer may come this long after its nominal duration


class Session(Protocol):
    """``UrRtdeSession``'s methods, called by name (in a child process, or here)."""

    def call(self, method: str, *args: Any, timeout_s: float | None = None) -> Any: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class UR10Config:
    """Connection and servo settings; servo values from the authors' scripts (docs/hardware.md)."""

    host: str  # robot controller address (no default on purpose)
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # flange -> tip, m + rotvec
    servo_speed_m_s: float = 0.01  # servoL speed (unused by current UR firmware)
    servo_acceleration_m_s2: float = 0.5  # servoL acceleration (likewise)
    servo_time_s: float = 1.0 / 125.0  # servoL control time and the pacing period
    servo_lookahead_s: float = 0.06  # servoL lookahead, 0.03..0.2
    servo_gain: float = 100.0  # servoL proportional gain, 100..2000
    move_acceleration_m_s2: float = 0.25  # moveL acceleration
    max_move_speed_m_s: float = 0.05  # move_to refuses faster moves

    def __post_init__(self) -> None:
        if not self.host:
            raise ValueError("host must name the robot controller (e.g. --robot-host)")
        if len(self.tcp_offset) != 6 or not all(math.isfinite(v) for v in self.tcp_offset):
            raise ValueError("tcp_offset must be 6 finite numbers [x, y, z, rx, ry, rz]")
        if not 0.03 <= self.servo_lookahead_s <= 0.2:
            raise ValueError(
                f"servo_lookahead_s must be in 0.03..0.2, got {self.servo_lookahead_s}"
            )
        if not 100.0 <= self.servo_gain <= 2000.0:
            raise ValueError(f"servo_gain must be in 100..2000, got {self.servo_gain}")
        for name in (
            "servo_speed_m_s",
            "servo_acceleration_m_s2",
            "servo_time_s",
            "move_acceleration_m_s2",
            "max_move_speed_m_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


def _pose_list(name: str, pose: NDArray) -> list[float]:
    array = np.asarray(pose, dtype=float)
    if array.shape != (6,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 6 finite numbers [x, y, z, rx, ry, rz], got {pose!r}")
    return [float(v) for v in array]


class UR10Arm(Arm):
    """A UR10 (any e-Series/CB3 UR) servoed through ur-rtde's control and receive interfaces.

    Every reading and command checks the controller's health first: a lost connection (ur_rtde
    crashing among them), a protective stop, a stopped control script, robot state arriving
    late (``STATE_LATENCY_LIMIT_S``) or a frozen TCP reading (``FROZEN_TCP_S``) stop the arm
    and raise ``DeviceFault`` naming the fault. ``open_session(host)`` makes the ur_rtde
    session (by default in a child process).
    """

    def __init__(self, config: UR10Config,
                 open_session: Callable[[str], Session] = open_isolated_session) -> None:
        self.config = config
        self._open_session = open_session
        self._session: Session | None = None
        self._link_lost = False  # once lost, nothing more is sent: only the release
        self._clock_offset_s = math.inf  # least (local clock - robot clock) seen: no latency
        self._unchanged_pose: list[float] | None = None  # the TCP reading last seen, and ...
        self._stuck_since_s = 0.0  # ... the robot time since which targets lie away from it

    @property
    def is_connected(self) -> bool:
        return self._session is not None

    def connect(self) -> None:
        if self.is_connected:
            return
        host = self.config.host
        self._link_lost = False
        try:
            self._session = self._open_session(host)
        except ImportError as exc:
            raise RuntimeError(f"UR10Arm needs the ur-rtde package: {exc}") from None
        except RuntimeError as exc:  # ur_rtde's, or its process's death
            raise ConnectionError(f"cannot reach the UR controller at {host}: {exc}") from None
        try:
            if not self._call("set_tcp", list(self.config.tcp_offset)):
                raise ConnectionError(f"the UR controller at {host} refused setTcp")
            self._await_fresh_state()
        except BaseException:
            self.disconnect()
            raise
        log.info("connected to UR at %s", host)

    def _call(self, method: str, *args: Any, timeout_s: float | None = None) -> Any:
        if self._session is None:
            raise DeviceNotConnectedError("UR10Arm is not connected; call connect() first")
        return self._session.call(method, *args, timeout_s=timeout_s)

    def _await_fresh_state(self) -> None:
        """Wait until the receive stream has moved ``FRESH_STATE_PERIODS`` control periods
        past the state it held when setTcp returned, so that the first ``tcp_pose`` is of the
        TCP just set (seen against the UR twin on a loaded machine: a pose of the flange)."""
        start_s = self._call("timestamp_s")
        wanted_s = start_s + FRESH_STATE_PERIODS * self.config.servo_time_s
        deadline_s = time.monotonic() + FRESH_STATE_TIMEOUT_S
        while (robot_s := self._call("timestamp_s")) < wanted_s:
            if time.monotonic() > deadline_s:
                raise ConnectionError(
                    f"the UR controller at {self.config.host} sent no robot state for "
                    f"{FRESH_STATE_TIMEOUT_S:g} s after setTcp")
            self._state_lag_s(robot_s)  # learns the clock offset while the stream is fresh
            time.sleep(self.config.servo_time_s / 4)

    def _state_lag_s(self, robot_s: float) -> float:
        """How much later than its best the robot state of time ``robot_s`` is (0 s: as fresh
        as ever)."""
        offset_s = time.monotonic() - robot_s
        self._clock_offset_s = min(self._clock_offset_s, offset_s)
        return offset_s - self._clock_offset_s

    def _fault(self, what: str) -> DeviceFault:
        """Stop the arm (as far as the controller still listens) and name the fault. After a
        lost link nothing more is sent (see ``_reachable``)."""
        self._link_lost = self._link_lost or what.startswith(LINK_LOST)
        self.stop()
        return DeviceFault(f"UR controller at {self.config.host}: {what}")

    def _reachable(self) -> bool:
        """Whether commands may still go to the controller: not once its link was lost. A
        command then enters ur_rtde's own reconnect, which retries for as long as the
        controller is gone and, racing the interface's receive thread that reconnects too,
        has crashed ur_rtde 1.6.5 (docs/decisions.md)."""
        if self._link_lost:
            return False
        try:
            return bool(self._call("is_connected"))
        except RuntimeError:
            return False

    def _health_problem(self, state: RobotState) -> str | None:
        """What the controller's state says is wrong (None: nothing)."""
        if not state.connected:
            return LINK_LOST
        if state.protective_stopped:
            return "protective stop"
        if state.emergency_stopped:
            return "emergency stop"
        if not state.program_running:
            return "the control script stopped (program stop)"
        lag_s = self._state_lag_s(state.timestamp_s)
        if lag_s > STATE_LATENCY_LIMIT_S:
            return (f"robot state {1e3 * lag_s:.0f} ms late (limit "
                    f"{1e3 * STATE_LATENCY_LIMIT_S:.0f} ms): network latency")
        return None

    def _read_state(self) -> tuple[RobotState, str | None]:
        """The newest state and what is wrong with it; a failing read is a lost link."""
        try:
            state = self._call("state")
        except RuntimeError as exc:  # ur_rtde's own error on a link that just went, or its death
            return RobotState(False, False, False, False, math.nan, ()), f"{LINK_LOST} ({exc})"
        return state, self._health_problem(state)

    def _healthy_state(self) -> RobotState:
        state, problem = self._read_state()
        if problem is not None:
            raise self._fault(problem)
        return state

    @contextmanager
    def _commanding(self, what: str) -> Iterator[None]:
        """ur_rtde's own errors (``RuntimeError``) while commanding, as a ``DeviceFault``
        named by the controller's state where it shows the cause."""
        try:
            yield
        except DeviceFault:
            raise
        except RuntimeError as exc:
            cause = self._read_state()[1] or "ur_rtde error"
            self._link_lost = True  # the library failed under a call: send it nothing more
            raise self._fault(f"{cause}; {what} failed: {exc}") from None

    def _check_tcp_moves(self, state: RobotState, target: list[float]) -> None:
        """Raise when the TCP reading has stayed bit-identical for ``FROZEN_TCP_S`` of robot
        time while every servo target sent in that time lay ``FROZEN_TCP_OFFSET_M`` or more
        from it (an arm held still may read the same pose)."""
        pose = list(state.tcp_pose)
        if pose != self._unchanged_pose or math.dist(target[:3], pose[:3]) < FROZEN_TCP_OFFSET_M:
            self._unchanged_pose, self._stuck_since_s = pose, state.timestamp_s
            return
        stuck_s = state.timestamp_s - self._stuck_since_s
        if stuck_s > FROZEN_TCP_S:
            raise self._fault(f"frozen TCP reading: unchanged for {stuck_s:.2f} s while "
                              f"commanded {1e3 * math.dist(target[:3], pose[:3]):.2f} mm away")

    def tcp_pose(self) -> NDArray:
        return np.asarray(self._healthy_state().tcp_pose, dtype=float)

    def servo(self, pose: NDArray) -> None:
        target = _pose_list("pose", pose)
        c = self.config
        with self._commanding("servoL"):
            self._check_tcp_moves(self._healthy_state(), target)
            accepted = self._call(
                "servo", target, c.servo_speed_m_s, c.servo_acceleration_m_s2, c.servo_time_s,
                c.servo_lookahead_s, c.servo_gain,
            )  # fmt: skip
            if not accepted:
                self._healthy_state()  # names the cause where the state shows one
                raise self._fault("servoL refused")

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        target = _pose_list("pose", pose)
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= self.config.max_move_speed_m_s):
            raise ValueError(
                f"speed_m_s must be in (0, {self.config.max_move_speed_m_s}], got {speed_m_s}"
            )
        self.stop()
        with self._commanding("moveL"):
            start = self._healthy_state()
            duration_s = math.dist(start.tcp_pose[:3], target[:3]) / speed_m_s
            if not self._call("move", target, speed_m_s, self.config.move_acceleration_m_s2,
                              timeout_s=2.0 * duration_s + MOVE_TIMEOUT_MARGIN_S):
                self._healthy_state()
                raise self._fault("moveL did not complete")

    def stop(self) -> None:
        """servoStop; a controller that no longer answers is logged, not raised, so that a
        ``finally`` stopping the arm keeps the fault that brought it there."""
        if self._session is None:
            return
        if not self._reachable():
            log.error("servoStop not sent: the UR controller at %s is unreachable",
                      self.config.host)
            return
        try:
            if not self._call("servo_stop"):
                log.warning("the UR controller refused servoStop (the script is not running)")
        except RuntimeError as exc:
            log.error("servoStop failed: %s", exc)

    def disconnect(self) -> None:
        if self._session is None:
            return
        try:
            if self._reachable():
                self.stop()
                self._call("stop_script")
        except RuntimeError as exc:
            log.error("stopping the control script failed: %s", exc)
        finally:
            self._release()
        log.info("disconnected from UR at %s", self.config.host)

    def _release(self) -> None:
        session, self._session = self._session, None
        try:  # in its child, ur_rtde's disconnect may crash or hang on a lost link: bounded
            session.call("disconnect")
        except RuntimeError as exc:
            log.warning("releasing ur_rtde: %s", exc)
        finally:
            session.close()
