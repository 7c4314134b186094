"""``UR10Arm``: the ``Arm`` interface over ur-rtde, with the servoL settings the authors used.

ur-rtde is imported inside ``connect()``, so this module imports (and its config validates)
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
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estac.control.arm import Arm
from estac.core.device import DeviceFault, DeviceNotConnectedError
from estac.core.native_output import native_output_logged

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

    Every reading and command checks the controller's health first: a lost connection, a
    protective stop, a stopped control script, robot state arriving late
    (``STATE_LATENCY_LIMIT_S``) or a frozen TCP reading (``FROZEN_TCP_S``) stop the arm and
    raise ``DeviceFault`` naming the fault.
    """

    def __init__(self, config: UR10Config) -> None:
        self.config = config
        self._control: Any = None
        self._receive: Any = None
        self._link_lost = False  # once lost, nothing more is sent: only the release
        self._clock_offset_s = math.inf  # least (local clock - robot clock) seen: no latency
        self._unchanged_pose: list[float] | None = None  # the TCP reading last seen, and ...
        self._stuck_since_s = 0.0  # ... the robot time since which targets lie away from it

    @property
    def is_connected(self) -> bool:
        return self._control is not None

    def connect(self) -> None:
        if self.is_connected:
            return
        try:
            import rtde_control
            import rtde_receive
        except ImportError as exc:
            raise RuntimeError(f"UR10Arm needs the ur-rtde package: {exc}") from None

        host = self.config.host
        self._link_lost = False
        try:
            with native_output_logged(log, f"ur_rtde connecting to {host}"):
                self._receive = rtde_receive.RTDEReceiveInterface(host)
                self._control = rtde_control.RTDEControlInterface(host)
        except RuntimeError as exc:
            self._release()
            raise ConnectionError(f"cannot reach the UR controller at {host}: {exc}") from None
        try:
            if not self._control.setTcp(list(self.config.tcp_offset)):
                raise ConnectionError(f"the UR controller at {host} refused setTcp")
            self._await_fresh_state()
        except BaseException:
            self.disconnect()
            raise
        log.info("connected to UR at %s", host)

    def _await_fresh_state(self) -> None:
        """Wait until the receive stream has moved ``FRESH_STATE_PERIODS`` control periods
        past the state it held when setTcp returned, so that the first ``tcp_pose`` is of the
        TCP just set (seen against the UR twin on a loaded machine: a pose of the flange)."""
        start_s = self._receive.getTimestamp()
        wanted_s = start_s + FRESH_STATE_PERIODS * self.config.servo_time_s
        deadline_s = time.monotonic() + FRESH_STATE_TIMEOUT_S
        while self._receive.getTimestamp() < wanted_s:
            if time.monotonic() > deadline_s:
                raise ConnectionError(
                    f"the UR controller at {self.config.host} sent no robot state for "
                    f"{FRESH_STATE_TIMEOUT_S:g} s after setTcp")
            self._state_lag_s()  # learns the clock offset while the stream is fresh
            time.sleep(self.config.servo_time_s / 4)

    def _state_lag_s(self) -> float:
        """How much later than its best the newest robot state is (0 s: as fresh as ever)."""
        offset_s = time.monotonic() - self._receive.getTimestamp()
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
        has crashed ur_rtde 1.6.5 (heap corruption; docs/decisions.md)."""
        if self._link_lost:
            return False
        try:
            return bool(self._control.isConnected())
        except RuntimeError:
            return False

    def _health_problem(self) -> str | None:
        """What the controller's state says is wrong (None: nothing)."""
        receive, control = self._receive, self._control
        try:
            if not (receive.isConnected() and control.isConnected()):
                return LINK_LOST
            if receive.isProtectiveStopped():
                return "protective stop"
            if receive.isEmergencyStopped():
                return "emergency stop"
            if not control.isProgramRunning():
                return "the control script stopped (program stop)"
            lag_s = self._state_lag_s()
        except RuntimeError as exc:  # ur_rtde's own error on a link that just went
            return f"{LINK_LOST} ({exc})"
        if lag_s > STATE_LATENCY_LIMIT_S:
            return (f"robot state {1e3 * lag_s:.0f} ms late (limit "
                    f"{1e3 * STATE_LATENCY_LIMIT_S:.0f} ms): network latency")
        return None

    def _check_health(self) -> None:
        problem = self._health_problem()
        if problem is not None:
            raise self._fault(problem)

    @contextmanager
    def _commanding(self, what: str) -> Iterator[None]:
        """ur_rtde's own errors (``RuntimeError``) while reading or commanding, as a
        ``DeviceFault`` named by the controller's state where it shows the cause."""
        try:
            yield
        except DeviceFault:
            raise
        except RuntimeError as exc:
            cause = self._health_problem() or "ur_rtde error"
            self._link_lost = True  # the library failed under a call: send it nothing more
            raise self._fault(f"{cause}; {what} failed: {exc}") from None

    def _check_tcp_moves(self, target: list[float]) -> None:
        """Raise when the TCP reading has stayed bit-identical for ``FROZEN_TCP_S`` of robot
        time while every servo target sent in that time lay ``FROZEN_TCP_OFFSET_M`` or more
        from it (an arm held still may read the same pose)."""
        pose = list(self._receive.getActualTCPPose())
        now_s = self._receive.getTimestamp()
        if pose != self._unchanged_pose or math.dist(target[:3], pose[:3]) < FROZEN_TCP_OFFSET_M:
            self._unchanged_pose, self._stuck_since_s = pose, now_s
            return
        stuck_s = now_s - self._stuck_since_s
        if stuck_s > FROZEN_TCP_S:
            raise self._fault(f"frozen TCP reading: unchanged for {stuck_s:.2f} s while "
                              f"commanded {1e3 * math.dist(target[:3], pose[:3]):.2f} mm away")

    def _require(self) -> Any:
        if self._control is None:
            raise DeviceNotConnectedError("UR10Arm is not connected; call connect() first")
        return self._control

    def tcp_pose(self) -> NDArray:
        self._require()
        with self._commanding("reading the TCP pose"):
            self._check_health()
            return np.asarray(self._receive.getActualTCPPose(), dtype=float)

    def servo(self, pose: NDArray) -> None:
        control = self._require()
        target = _pose_list("pose", pose)
        c = self.config
        with self._commanding("servoL"):
            self._check_health()
            self._check_tcp_moves(target)
            t_start = control.initPeriod()
            accepted = control.servoL(
                target, c.servo_speed_m_s, c.servo_acceleration_m_s2, c.servo_time_s,
                c.servo_lookahead_s, c.servo_gain,
            )  # fmt: skip
            if not accepted:
                self._check_health()  # names the cause where the state shows one
                raise self._fault("servoL refused")
            control.waitPeriod(t_start)

    def move_to(self, pose: NDArray, speed_m_s: float) -> None:
        control = self._require()
        target = _pose_list("pose", pose)
        if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= self.config.max_move_speed_m_s):
            raise ValueError(
                f"speed_m_s must be in (0, {self.config.max_move_speed_m_s}], got {speed_m_s}"
            )
        self.stop()
        with self._commanding("moveL"):
            self._check_health()
            if not control.moveL(target, speed_m_s, self.config.move_acceleration_m_s2):
                self._check_health()
                raise self._fault("moveL did not complete")

    def stop(self) -> None:
        """servoStop; a controller that no longer answers is logged, not raised, so that a
        ``finally`` stopping the arm keeps the fault that brought it there."""
        if self._control is None:
            return
        if not self._reachable():
            log.error("servoStop not sent: the UR controller at %s is unreachable",
                      self.config.host)
            return
        try:
            if not self._control.servoStop():
                log.warning("the UR controller refused servoStop (the script is not running)")
        except RuntimeError as exc:
            log.error("servoStop failed: %s", exc)

    def disconnect(self) -> None:
        if self._control is None:
            return
        try:
            if self._reachable():
                self.stop()
                self._control.stopScript()
        finally:
            self._release()
        log.info("disconnected from UR at %s", self.config.host)

    def _release(self) -> None:
        for interface in (self._control, self._receive):
            if interface is not None:
                interface.disconnect()
        self._control = None
        self._receive = None
