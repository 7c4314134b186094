"""UR10Arm against a patched ur-rtde (the Arm contract + what the driver must send), and for
real against a host with nothing listening."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import time
from functools import partial

import numpy as np
import pytest
from contracts import ArmContract

from estac.control import ur10
from estac.control.ur10 import UR10Config
from estac.control.ur_rtde_session import RobotState, UrRtdeSession
from estac.core.device import DeviceFault
from estac.core.isolated import InProcessObject, IsolatedObject
from estac.pipeline.devices import add_device_arguments, ur10_config_from_args

TCP_OFFSET = (0.0, 0.0, 0.21, 0.0, 0.0, 0.0)
START_POSE = [0.45, -0.2, 0.3, 0.0, 3.14, 0.0]


def UR10Arm(config: UR10Config) -> ur10.UR10Arm:
    """The driver with its ur_rtde session in this process, where the patched SDK is."""
    return ur10.UR10Arm(config, open_session=lambda host: InProcessObject(UrRtdeSession(host)))


class FakeRobot:
    """The controller's side: a TCP that servoL/moveL put where they are told, and a call log."""

    def __init__(self) -> None:
        self.pose = list(START_POSE)
        self.calls: list[tuple[str, tuple]] = []
        self.connected = True
        self.states = 0  # robot-state packages the receive interface has seen
        self.protective_stopped = False
        self.program_running = True
        self.frozen = False  # the TCP reading stops following the commands
        self.state_late_s = 0.0  # the state stream's delay

    def names(self) -> list[str]:
        return [name for name, _ in self.calls]


class FakeControl:
    def __init__(self, robot: FakeRobot) -> None:
        self._robot = robot

    def _log(self, name: str, *args) -> None:
        self._robot.calls.append((name, args))

    def setTcp(self, offset):
        self._log("setTcp", offset)
        return True

    def initPeriod(self):
        self._log("initPeriod")
        return time.monotonic()

    def waitPeriod(self, t_start):
        self._log("waitPeriod", t_start)

    def servoL(self, pose, speed, acceleration, time_s, lookahead_s, gain):
        self._log("servoL", pose, speed, acceleration, time_s, lookahead_s, gain)
        if self._robot.protective_stopped or not self._robot.program_running:
            return False
        if not self._robot.frozen:
            self._robot.pose = list(pose)
        return True

    def isConnected(self):
        return self._robot.connected

    def isProgramRunning(self):
        return self._robot.program_running

    def moveL(self, pose, speed, acceleration):
        self._log("moveL", pose, speed, acceleration)
        self._robot.pose = list(pose)
        return True

    def servoStop(self):
        self._log("servoStop")
        return True

    def stopScript(self):
        self._log("stopScript")

    def disconnect(self):
        self._log("control.disconnect")
        self._robot.connected = False


class FakeReceive:
    def __init__(self, robot: FakeRobot) -> None:
        self._robot = robot

    def getActualTCPPose(self):
        return list(self._robot.pose)

    def getTimestamp(self):
        """The controller's clock in the newest state: 8 ms a state, a state a call."""
        self._robot.states += 1
        return 0.008 * self._robot.states - self._robot.state_late_s

    def isConnected(self):
        return self._robot.connected

    def isProtectiveStopped(self):
        return self._robot.protective_stopped

    def isEmergencyStopped(self):
        return False

    def disconnect(self):
        self._robot.calls.append(("receive.disconnect", ()))


@pytest.fixture
def robot(monkeypatch) -> FakeRobot:
    robot = FakeRobot()
    hosts = []

    def control(host, *args, **kwargs):
        hosts.append(host)
        return FakeControl(robot)

    def receive(host, *args, **kwargs):
        hosts.append(host)
        return FakeReceive(robot)

    monkeypatch.setattr("rtde_control.RTDEControlInterface", control)
    monkeypatch.setattr("rtde_receive.RTDEReceiveInterface", receive)
    robot.hosts = hosts
    return robot


class TestUR10ArmContract(ArmContract):
    @pytest.fixture
    def arm(self, robot):
        return UR10Arm(UR10Config(host="ur10.test", tcp_offset=TCP_OFFSET))


def test_connect_uses_config_host_and_tcp(robot):
    arm = UR10Arm(UR10Config(host="ur10.test", tcp_offset=TCP_OFFSET))
    arm.connect()
    assert robot.hosts == ["ur10.test", "ur10.test"]
    assert robot.calls[0] == ("setTcp", (list(TCP_OFFSET),))
    assert robot.states >= 4  # the state after setTcp, then 3 newer ones
    arm.disconnect()


def test_connect_fails_when_no_fresh_state_comes(robot, monkeypatch):
    """A controller whose state stream stopped after setTcp: one clear error, released."""
    monkeypatch.setattr(FakeReceive, "getTimestamp", lambda self: 1.0)
    monkeypatch.setattr("estac.control.ur10.FRESH_STATE_TIMEOUT_S", 0.05)
    arm = UR10Arm(UR10Config(host="ur10.test", tcp_offset=TCP_OFFSET))
    with pytest.raises(ConnectionError, match=r"sent no robot state for 0\.05 s after setTcp"):
        arm.connect()
    assert not arm.is_connected and "control.disconnect" in robot.names()


def test_servo_sends_the_papers_servol_paced_by_the_controller(robot):
    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        target = np.array(START_POSE) + np.array([0.0005, 0, 0, 0, 0, 0])
        arm.servo(target)
        names = robot.names()
        i = names.index("servoL")
        assert names[i - 1] == "initPeriod" and names[i + 1] == "waitPeriod"
        pose, speed, acceleration, time_s, lookahead_s, gain = robot.calls[i][1]
        np.testing.assert_allclose(pose, target)
        assert (speed, acceleration, time_s, lookahead_s, gain) == (0.01, 0.5, 1 / 125, 0.06, 100)


def test_every_exit_path_stops_servo_and_script(robot):
    arm = UR10Arm(UR10Config(host="ur10.test"))
    with pytest.raises(KeyError), arm:
        arm.servo(np.array(START_POSE))
        raise KeyError("a failure inside the session")
    names = robot.names()
    assert names[-4:] == ["servoStop", "stopScript", "control.disconnect", "receive.disconnect"]
    assert not arm.is_connected


def _assert_stopped_after_the_fault(robot: FakeRobot, last_motion: str = "servoL") -> None:
    names = robot.names()
    assert "servoStop" in names[names.index(last_motion):]
    after_stop = names[len(names) - names[::-1].index("servoStop"):]
    assert "servoL" not in after_stop and "moveL" not in after_stop


@pytest.mark.parametrize(("fault", "reason"), [
    ("protective_stopped", "protective stop"),
    ("program_running", r"the control script stopped \(program stop\)"),
    ("connected", "connection lost"),
])
def test_a_controller_fault_stops_the_arm_and_is_named(robot, fault, reason):
    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        arm.servo(np.array(START_POSE))
        setattr(robot, fault, not getattr(robot, fault))
        with pytest.raises(DeviceFault, match=f"UR controller at ur10.test: {reason}"):
            arm.servo(np.array(START_POSE))
        if fault == "connected":  # nothing can reach it: ur_rtde would only retry the link
            assert "servoStop" not in robot.names()[robot.names().index("servoL"):]
        else:
            _assert_stopped_after_the_fault(robot)
        robot.connected = True  # let the session close


def test_a_refused_servol_is_a_fault_even_when_the_state_shows_none(robot, monkeypatch):
    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        monkeypatch.setattr(FakeControl, "servoL", lambda self, *args: False)
        with pytest.raises(DeviceFault, match="servoL refused"):
            arm.servo(np.array(START_POSE))
        assert robot.names()[-1] == "servoStop"


def test_an_sdk_error_mid_session_is_a_fault_named_by_the_state(robot, monkeypatch):
    """ur_rtde throws ("Operation canceled") when the link drops under a call."""
    def dropped(self, *args):
        robot.connected = False
        raise RuntimeError("Operation canceled")

    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        monkeypatch.setattr(FakeControl, "servoL", dropped)
        with pytest.raises(DeviceFault, match="connection lost; servoL failed: Operation canc"):
            arm.servo(np.array(START_POSE))
        robot.connected = True  # ur_rtde reconnected by itself: still nothing more is sent
        arm.stop()
    assert robot.names()[-3:] == ["initPeriod", "control.disconnect", "receive.disconnect"]


def test_late_robot_state_is_a_fault(robot):
    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        arm.tcp_pose()
        robot.state_late_s = 0.2
        with pytest.raises(DeviceFault, match=r"robot state \d+ ms late \(limit 100 ms\)"):
            arm.tcp_pose()
        assert robot.names()[-1] == "servoStop"


def test_a_frozen_tcp_reading_is_a_fault_a_still_arm_is_not(robot):
    target = np.array(START_POSE)
    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        for _ in range(40):  # holding still: the reading may stay put
            arm.servo(target)
        robot.frozen = True
        with pytest.raises(DeviceFault, match="frozen TCP reading"):
            for step in range(1, 40):
                arm.servo(target + np.array([0.0005 * step, 0, 0, 0, 0, 0]))
        assert step > 10  # after FROZEN_TCP_S of robot time, not at the first still reading
        _assert_stopped_after_the_fault(robot)


def test_move_to_stops_servoing_first(robot):
    with UR10Arm(UR10Config(host="ur10.test")) as arm:
        arm.servo(np.array(START_POSE))
        arm.move_to(np.array(START_POSE), 0.01)
    names = robot.names()
    assert names.index("moveL") > names.index("servoStop") > names.index("servoL")


def test_config_requires_a_host_and_valid_servo_settings():
    with pytest.raises(ValueError, match="host"):
        UR10Config(host="")
    with pytest.raises(ValueError, match="servo_lookahead_s"):
        UR10Config(host="x", servo_lookahead_s=0.5)
    with pytest.raises(ValueError, match="tcp_offset"):
        UR10Config(host="x", tcp_offset=(0.0, 0.0, float("nan"), 0.0, 0.0, 0.0))


class SessionThatCrashesInServo:
    """A healthy controller's session whose ur_rtde dies natively in servoL, as 1.6.5 did when
    its link dropped (module-level: the child imports it by name)."""

    def __init__(self, host: str) -> None:
        self.timestamp = 0.0

    def timestamp_s(self) -> float:
        self.timestamp += 0.008
        return self.timestamp

    def set_tcp(self, offset) -> bool:
        return True

    def is_connected(self) -> bool:
        return True

    def state(self) -> RobotState:
        return RobotState(True, False, False, True, self.timestamp_s(), tuple(START_POSE))

    def servo(self, *args) -> bool:
        os.kill(os.getpid(), signal.SIGSEGV)

    def servo_stop(self) -> bool:
        return True

    def stop_script(self) -> None:
        pass

    def disconnect(self) -> None:
        pass


def test_ur_rtde_crashing_in_its_process_is_a_lost_link_not_our_end(caplog):
    arm = ur10.UR10Arm(UR10Config(host="ur10.test"), open_session=partial(
        IsolatedObject, SessionThatCrashesInServo, what="ur_rtde (ur10.test)",
        start_timeout_s=30.0, call_timeout_s=2.0))
    with arm:
        with pytest.raises(DeviceFault, match=r"^UR controller at ur10.test: connection lost \("
                           r"ur_rtde \(ur10.test\) crashed during servo: killed by SIGSEGV\)"):
            arm.servo(np.array(START_POSE))
        arm.stop()  # nothing can be sent: logged, not raised
    assert not arm.is_connected
    assert "servoStop not sent" in caplog.text


def _port_in_use(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.skipif(_port_in_use(30004), reason="something listens on the RTDE port here")
def test_unreachable_host_is_one_clear_connection_error():
    arm = ur10.UR10Arm(UR10Config(host="127.0.0.1"))  # ur_rtde for real, in its child process
    start = time.perf_counter()
    with pytest.raises(ConnectionError, match=r"cannot reach the UR controller at 127\.0\.0\.1"):
        arm.connect()
    assert time.perf_counter() - start < 5.0
    assert not arm.is_connected


def test_config_from_the_command_line():
    parser = argparse.ArgumentParser()
    add_device_arguments(parser)
    args = parser.parse_args(
        ["--robot-host", "10.0.0.7", "--tcp-offset", "0", "0", "0.2", "0", "0", "0"]
    )
    expected = UR10Config(host="10.0.0.7", tcp_offset=(0, 0, 0.2, 0, 0, 0))
    assert ur10_config_from_args(args) == expected
    with pytest.raises(ValueError, match="--robot-host"):
        ur10_config_from_args(parser.parse_args([]))


@pytest.mark.hardware
def test_reads_the_pose_of_a_real_ur10():
    """Opt-in (-m hardware) with ESTAC_UR_HOST set; connects and reads, never moves."""
    host = os.environ.get("ESTAC_UR_HOST")
    if not host:
        pytest.skip("set ESTAC_UR_HOST to the robot's address")
    with UR10Arm(UR10Config(host=host)) as arm:
        pose = arm.tcp_pose()
    assert pose.shape == (6,) and np.all(np.isfinite(pose))
