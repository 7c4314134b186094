"""The UR controller twin against the real, unmodified ur_rtde client, and its pure parts.

ur_rtde's constructors hold the GIL while they wait for the controller, so every ur_rtde
client here runs in a child process (``ClientProcess``) and the twin in the test process.
Each test serves its own 127.x.y.z address, waits only with timeouts, and checks that no
twin thread, socket or listener is left over.
"""

from __future__ import annotations

import importlib
import itertools
import multiprocessing
import os
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from estac.control.ur10 import UR10Config
from estac.core.frames import matrix_to_ur_pose, ur_pose_to_matrix
from estac.models import rtde_protocol as rtde
from estac.models.ur_control_script import (
    SCRIPT_DONE,
    SCRIPT_READY,
    EmulatedControlScript,
    register_offset_of,
    split_programs,
)
from estac.models.ur_controller_twin import (
    DASHBOARD_PORT,
    RTDE_PORT,
    SAFETY_MODE_PROTECTIVE_STOP,
    SCRIPT_PORTS,
    RuntimeState,
    URControllerTwin,
)
from estac.models.ur_tool import KinematicTool

START_POSE = np.array([0.45, -0.2, 0.3, 0.0, 3.14, 0.0])
TCP_OFFSET = (0.0, 0.0, 0.21, 0.0, 0.0, 0.0)
PORTS = (DASHBOARD_PORT, *SCRIPT_PORTS, RTDE_PORT)
MOTION = {"servoL", "moveL", "servoStop", "speedL", "servoJ", "moveJ", "stopScript"}
SCENARIO_BUDGET_S = 60.0

# ---------------------------------------------------------------- helpers

_counter = itertools.count()


def _host_candidates() -> Iterator[str]:
    """127.a.b.c unique to this process and test (never 127.0.0.1, which other tests probe)."""
    rng = random.Random(os.getpid() * 1000 + next(_counter))
    while True:
        yield f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"


@contextmanager
def _twin(tool: KinematicTool, **kwargs: Any) -> Iterator[URControllerTwin]:
    for attempt, host in enumerate(_host_candidates()):
        twin = URControllerTwin(tool, host=host, **kwargs)
        try:
            twin.start()
            break
        except OSError:
            if attempt == 4:
                raise
    try:
        yield twin
    finally:
        twin.close()


def _wait_until(condition: Callable[[], Any], timeout_s: float = 3.0, what: str = "") -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value or time.monotonic() > deadline:
            assert value, f"not within {timeout_s} s: {what or condition}"
            return value
        time.sleep(0.005)


def _socket_fds() -> set[str]:
    """The socket inodes this process holds open."""
    found = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            found.add(target[8:-1])
    return found


def _tcp_table() -> list[tuple[str, int, str, str]]:
    """(local ip, local port, state hex, inode) of every IPv4 TCP socket on the machine."""
    rows = []
    with open("/proc/net/tcp") as table:
        next(table)
        for line in table:
            fields = line.split()
            ip_hex, port_hex = fields[1].split(":")
            ip = ".".join(str(int(ip_hex[i : i + 2], 16)) for i in (6, 4, 2, 0))
            rows.append((ip, int(port_hex, 16), fields[3], fields[9]))
    return rows


TCP_LISTEN, TCP_ESTABLISHED = "0A", "01"


def _assert_nothing_left(host: str, sockets_before: set[str]) -> None:
    assert [t.name for t in threading.enumerate() if t.name.endswith(f"@{host}")] == []
    assert _socket_fds() <= sockets_before
    open_on_host = [
        row for row in _tcp_table() if row[0] == host and row[2] in (TCP_LISTEN, TCP_ESTABLISHED)
    ]
    assert open_on_host == []


def _client_worker(conn: Any) -> None:
    """A child process's loop: build objects, call their methods, send back the results."""
    objects: dict[str, Any] = {}
    while True:
        request = conn.recv()
        if request[0] == "quit":
            break
        try:
            if request[0] == "make":
                _, name, factory, args = request
                module_name, _, attribute = factory.partition(":")
                objects[name] = getattr(importlib.import_module(module_name), attribute)(*args)
                result = None
            else:
                _, name, method, args = request
                result = getattr(objects[name], method)(*args)
            conn.send(("ok", result))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    objects.clear()
    conn.send(("ok", None))
    conn.close()


class RemoteError(RuntimeError):
    """An exception raised in the client process."""


class ClientProcess:
    """ur_rtde objects living in a spawned process, called with a timeout each."""

    def __init__(self) -> None:
        context = multiprocessing.get_context("spawn")
        self._conn, child_conn = context.Pipe()
        self._process = context.Process(target=_client_worker, args=(child_conn,), daemon=True)
        self._process.start()
        child_conn.close()

    def __enter__(self) -> ClientProcess:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _request(self, request: tuple, timeout_s: float) -> Any:
        self._conn.send(request)
        if not self._conn.poll(timeout_s):
            self._process.kill()
            raise TimeoutError(f"client process: no answer to {request[:3]} in {timeout_s} s")
        status, value = self._conn.recv()
        if status == "error":
            raise RemoteError(value)
        return value

    def make(self, name: str, factory: str, *args: Any, timeout_s: float = 20.0) -> None:
        self._request(("make", name, factory, args), timeout_s)

    def call(self, name: str, method: str, *args: Any, timeout_s: float = 10.0) -> Any:
        return self._request(("call", name, method, args), timeout_s)

    def close(self, timeout_s: float = 10.0) -> None:
        if self._process.is_alive():
            try:
                self._request(("quit",), timeout_s)  # the objects' destructors run first
            except (TimeoutError, OSError, EOFError):
                pass
        self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout_s)
        self._conn.close()


def _offset_pose(pose: np.ndarray, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
    moved = np.array(pose, dtype=float)
    moved[0] += dx
    moved[1] += dy
    return moved


# ---------------------------------------------------------------- (1) the wire format


def _one(data: bytes) -> tuple[int, bytes]:
    packages, rest = rtde.split_packages(data)
    assert len(packages) == 1 and rest == b""
    return packages[0]


def test_every_package_kind_round_trips() -> None:
    P = rtde.PackageType
    kind, payload = _one(rtde.request_protocol_version(2))
    assert kind == P.REQUEST_PROTOCOL_VERSION and rtde.parse_request_protocol_version(payload) == 2
    kind, payload = _one(rtde.accepted_reply(P.CONTROL_PACKAGE_START, True))
    assert kind == P.CONTROL_PACKAGE_START and rtde.parse_accepted(payload) is True
    assert _one(rtde.get_urcontrol_version()) == (P.GET_URCONTROL_VERSION, b"")
    kind, payload = _one(rtde.urcontrol_version_reply((3, 15, 8, 106339)))
    assert rtde.parse_urcontrol_version(payload) == (3, 15, 8, 106339)
    names = ("timestamp", "actual_TCP_pose", "runtime_state")
    kind, payload = _one(rtde.setup_outputs(125.0, names))
    assert kind == P.CONTROL_PACKAGE_SETUP_OUTPUTS
    assert rtde.parse_setup_outputs(payload) == (125.0, names)
    # ur_rtde ends its name list with a comma: that is no extra name
    assert rtde.parse_setup_inputs(b"input_int_register_0,input_double_register_3,") == (
        "input_int_register_0",
        "input_double_register_3",
    )
    kind, payload = _one(rtde.setup_reply(P.CONTROL_PACKAGE_SETUP_INPUTS, 7, ("INT32", "DOUBLE")))
    assert rtde.parse_setup_reply(payload) == (7, ("INT32", "DOUBLE"))
    assert _one(rtde.start()) == (P.CONTROL_PACKAGE_START, b"")
    assert _one(rtde.pause()) == (P.CONTROL_PACKAGE_PAUSE, b"")
    kind, payload = _one(rtde.text_message("hello", "twin", rtde.MessageLevel.WARNING))
    assert rtde.parse_text_message(payload) == ("hello", "twin", rtde.MessageLevel.WARNING)


def test_a_recipe_packs_each_variable_type_big_endian() -> None:
    names = ("timestamp", "actual_TCP_pose", "joint_mode", "runtime_state", "payload_cog")
    types = tuple(rtde.output_field_type(n) for n in names)
    assert types == ("DOUBLE", "VECTOR6D", "VECTOR6INT32", "UINT32", "VECTOR3D")
    recipe = rtde.Recipe(3, names, types)
    values = [1.5, tuple(START_POSE), (253,) * 6, 2, (0.0, 0.1, 0.2)]
    package = rtde.data_package(recipe, values)
    assert package[:3] == bytes([0, len(package), ord("U")])  # uint16 size, uint8 type
    _, payload = _one(package)
    assert rtde.data_recipe_id(payload) == 3
    assert recipe.decode(payload) == dict(zip(names, values, strict=True))
    with pytest.raises(rtde.ProtocolError):
        recipe.decode(payload[:-1])


def test_packages_cut_anywhere_are_rejoined() -> None:
    stream = rtde.start() + rtde.setup_inputs(["input_int_register_0"]) + rtde.pause()
    for cut in range(len(stream) + 1):
        first, rest = rtde.split_packages(stream[:cut])
        second, tail = rtde.split_packages(rest + stream[cut:])
        assert [k for k, _ in first + second] == [ord("S"), ord("I"), ord("P")] and tail == b""


def test_field_tables_answer_registers_and_refuse_unknown_names() -> None:
    assert rtde.input_field_type("input_int_register_47") == "INT32"
    assert rtde.input_field_type("input_int_register_48") is None
    assert rtde.input_field_type("input_bit_register_64") == "BOOL"
    assert rtde.input_field_type("external_force_torque") == "VECTOR6D"
    assert rtde.input_field_type("output_int_register_0") is None  # a client cannot write it
    assert rtde.output_field_type("output_double_register_12") == "DOUBLE"
    assert rtde.output_field_type("input_double_register_0") == "DOUBLE"  # inputs read back
    assert rtde.output_field_type("no_such_variable") is None
    assert rtde.default_value("VECTOR6INT32") == (0,) * 6


# ---------------------------------------------------------------- pure parts of the twin


def _registers(command: int, doubles: Any = (), ints: Any = (), offset: int = 0) -> dict:
    inputs = {f"input_int_register_{offset}": command}
    inputs |= {f"input_double_register_{i + offset}": float(v) for i, v in enumerate(doubles)}
    inputs |= {f"input_int_register_{i + 1 + offset}": int(v) for i, v in enumerate(ints)}
    return inputs


def test_control_script_answers_ready_and_done_as_rtde_control_script_does() -> None:
    tool = KinematicTool(START_POSE)
    outputs: dict[str, Any] = {}
    script = EmulatedControlScript(outputs)
    assert outputs["output_int_register_0"] == SCRIPT_READY
    set_tcp = _registers(29, TCP_OFFSET)
    script.cycle(set_tcp, tool)
    assert outputs["output_int_register_0"] == SCRIPT_DONE
    np.testing.assert_allclose(tool.tcp_offset(), TCP_OFFSET, atol=1e-12)
    script.cycle(set_tcp, tool)  # the id is still there: done once, not again
    assert outputs["output_int_register_0"] == SCRIPT_DONE
    script.cycle(_registers(0), tool)  # the client clears the id: ready for the next
    assert outputs["output_int_register_0"] == SCRIPT_READY

    goal = _offset_pose(tool.tcp_pose(), dx=0.001)
    move = _registers(3, [*goal, 0.01, 0.5], [0])  # moveL 1 mm at 10 mm/s, blocking
    cycles = 0
    while outputs["output_int_register_0"] != SCRIPT_DONE:
        script.cycle(move, tool)
        tool.step(1 / 125)
        cycles += 1
        assert cycles < 100
    assert cycles == pytest.approx(0.1 * 125, abs=2)  # 0.1 s of travel
    np.testing.assert_allclose(tool.tcp_pose(), goal, atol=1e-12)

    script.cycle(_registers(0), tool)
    servo_target = _offset_pose(goal, dy=0.0005)
    script.cycle(_registers(24, [*servo_target, 0.01, 0.5, 0.008, 0.06, 100]), tool)
    assert outputs["output_int_register_0"] == SCRIPT_READY  # real-time: never "done"
    tool.step(1 / 125)
    np.testing.assert_allclose(tool.tcp_pose(), servo_target, atol=1e-12)

    script.cycle(_registers(255), tool)
    assert not script.running and script.error is None


def test_control_script_stops_on_a_command_it_does_not_emulate() -> None:
    tool = KinematicTool(START_POSE)
    script = EmulatedControlScript({}, register_offset=24)
    script.cycle(_registers(1, offset=24), tool)  # moveJ: no joints in the twin
    assert not script.running and "moveJ" in (script.error or "")


def test_programs_are_cut_from_the_script_stream() -> None:
    text = (
        "def rtde_control():\n    global reg_offset_int = # int register offset\n24    x = 1\n"
        "    if x:\n        y = 2\n    end\nend\n"
        "textmsg(1)\n"
        "def half():\n    z = 1\n"
    )
    programs, rest = split_programs(text)
    assert [name for name, _ in programs] == ["rtde_control", "textmsg(1)"]
    assert rest == "def half():\n    z = 1\n"
    assert register_offset_of(programs[0][1]) == 24


def test_kinematic_tool_moves_at_the_given_speed_and_keeps_the_flange_on_set_tcp() -> None:
    tool = KinematicTool(START_POSE)
    T_base_flange = ur_pose_to_matrix(START_POSE)
    tool.set_tcp(np.array(TCP_OFFSET))
    expected = matrix_to_ur_pose(T_base_flange @ ur_pose_to_matrix(np.array(TCP_OFFSET)))
    np.testing.assert_allclose(tool.tcp_pose(), expected, atol=1e-12)
    goal = _offset_pose(expected, dx=0.01)
    tool.move_to(goal, 0.05)
    tool.step(0.1)
    np.testing.assert_allclose(tool.tcp_pose()[0], expected[0] + 0.005, atol=1e-12)
    assert tool.is_moving()
    tool.step(0.1)
    assert not tool.is_moving()
    np.testing.assert_allclose(tool.tcp_pose(), goal, atol=1e-12)


# ---------------------------------------------------------------- the servers, in Python


def _read_package(sock: socket.socket) -> tuple[int, bytes]:
    def read(n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = sock.recv(n - len(data))
            assert chunk, "the twin closed the connection"
            data += chunk
        return data

    size, kind = rtde.HEADER.unpack(read(rtde.HEADER.size))
    return kind, read(size - rtde.HEADER.size)


def _reply(sock: socket.socket, request: bytes, kind: int) -> bytes:
    sock.sendall(request)
    while True:
        got, payload = _read_package(sock)
        if got == kind:
            return payload


def test_rtde_outputs_stream_at_125_hz_and_inputs_reach_the_registers() -> None:
    P = rtde.PackageType
    with _twin(KinematicTool(START_POSE)) as twin:
        with socket.create_connection((twin.host, RTDE_PORT), timeout=3.0) as sock:
            assert rtde.parse_accepted(_reply(sock, rtde.request_protocol_version(), ord("V")))
            payload = _reply(sock, rtde.get_urcontrol_version(), P.GET_URCONTROL_VERSION)
            assert rtde.parse_urcontrol_version(payload)[:2] == (3, 15)
            bad = rtde.setup_outputs(125.0, ["timestamp", "no_such_variable"])
            payload = _reply(sock, bad, P.CONTROL_PACKAGE_SETUP_OUTPUTS)
            assert rtde.parse_setup_reply(payload) == (0, ("DOUBLE", rtde.NOT_FOUND))
            names = ["timestamp", "actual_TCP_pose", "runtime_state", "output_int_register_0"]
            payload = _reply(
                sock, rtde.setup_outputs(125.0, names), P.CONTROL_PACKAGE_SETUP_OUTPUTS
            )
            recipe_id, types = rtde.parse_setup_reply(payload)
            outputs = rtde.Recipe(recipe_id, tuple(names), types)
            inputs_names = ["input_int_register_0", "input_double_register_0"]
            payload = _reply(sock, rtde.setup_inputs(inputs_names), P.CONTROL_PACKAGE_SETUP_INPUTS)
            input_id, input_types = rtde.parse_setup_reply(payload)
            assert input_types == ("INT32", "DOUBLE")
            inputs = rtde.Recipe(input_id, tuple(inputs_names), input_types)
            assert rtde.parse_accepted(_reply(sock, rtde.start(), P.CONTROL_PACKAGE_START))

            states = []
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                kind, payload = _read_package(sock)
                assert kind == P.DATA_PACKAGE
                states.append(outputs.decode(payload))
            period_s = np.diff([s["timestamp"] for s in states])
            assert np.mean(period_s) == pytest.approx(1 / 125, rel=0.05)
            assert len(states) >= 100
            assert states[-1]["actual_TCP_pose"] == pytest.approx(tuple(START_POSE))
            assert states[-1]["runtime_state"] == RuntimeState.STOPPED

            sock.sendall(rtde.data_package(inputs, [16, 2.5]))  # servoStop(2.5)
            _wait_until(lambda: twin.commands, what="the command to be logged")
            assert [(c.name, c.args) for c in twin.commands] == [("servoStop", (2.5,))]
            assert rtde.parse_accepted(_reply(sock, rtde.pause(), P.CONTROL_PACKAGE_PAUSE))


DASHBOARD_COMMANDS = (
    "PolyscopeVersion", "robotmode", "safetystatus", "programState", "running",
    "is in remote control", "stop", "play", "nonsense",
)  # fmt: skip


def test_dashboard_answers_line_by_line() -> None:
    with _twin(KinematicTool(START_POSE)) as twin:
        with socket.create_connection((twin.host, DASHBOARD_PORT), timeout=3.0) as sock:
            lines = sock.makefile("rw", newline="\n")
            assert lines.readline().startswith("Connected: Universal Robots Dashboard Server")
            answers = {}
            for command in DASHBOARD_COMMANDS:
                lines.write(command + "\n")
                lines.flush()
                answers[command] = lines.readline().strip()
    assert answers["PolyscopeVersion"].startswith("URSoftware 3.15.8.106339")
    assert answers["robotmode"] == "Robotmode: RUNNING"
    assert answers["safetystatus"] == "Safetystatus: NORMAL"
    assert answers["programState"].startswith("STOPPED")
    assert answers["running"] == "Program running: false"
    assert answers["is in remote control"] == "true"
    assert answers["stop"] == "Stopped"
    assert answers["play"] == "Failed to execute: play"
    assert answers["nonsense"] == "could not understand: 'nonsense'"


def test_twin_binds_only_the_loopback_address_it_is_given() -> None:
    sockets_before = _socket_fds()
    with _twin(KinematicTool(START_POSE)) as twin:
        octets = twin.host.split(".")
        neighbour = ".".join([*octets[:3], str(int(octets[3]) % 254 + 1)])
        for port in PORTS:
            with socket.create_connection((twin.host, port), timeout=2.0):
                pass
            with socket.socket() as probe:
                probe.settimeout(2.0)
                assert probe.connect_ex((neighbour, port)) != 0, f"{neighbour}:{port} answers"
        ours = _socket_fds()
        listening = {
            (ip, port) for ip, port, state, inode in _tcp_table() if inode in ours and state == "0A"
        }
        assert listening == {(twin.host, port) for port in PORTS}
        host = twin.host
    _assert_nothing_left(host, sockets_before)
    for not_loopback in ("0.0.0.0", "192.168.1.10", "::1", "localhost"):
        with pytest.raises(ValueError):
            URControllerTwin(KinematicTool(START_POSE), host=not_loopback)


def _rtde_session(host: str, outputs: list[str], inputs: list[str]) -> tuple:
    """A started RTDE connection of our own: (socket, output recipe, input recipe)."""
    P = rtde.PackageType
    sock = socket.create_connection((host, RTDE_PORT), timeout=3.0)
    assert rtde.parse_accepted(_reply(sock, rtde.request_protocol_version(), ord("V")))
    reply = _reply(sock, rtde.setup_outputs(125.0, outputs), P.CONTROL_PACKAGE_SETUP_OUTPUTS)
    output_id, output_types = rtde.parse_setup_reply(reply)
    reply = _reply(sock, rtde.setup_inputs(inputs), P.CONTROL_PACKAGE_SETUP_INPUTS)
    input_id, input_types = rtde.parse_setup_reply(reply)
    assert rtde.parse_accepted(_reply(sock, rtde.start(), P.CONTROL_PACKAGE_START))
    return (
        sock,
        rtde.Recipe(output_id, tuple(outputs), output_types),
        rtde.Recipe(input_id, tuple(inputs), input_types),
    )


def test_script_port_runs_the_control_script_whose_watchdog_stops_it() -> None:
    with _twin(KinematicTool(START_POSE)) as twin:
        with socket.create_connection((twin.host, SCRIPT_PORTS[1]), timeout=3.0) as script_port:
            script_port.sendall(b"def rtde_control():\n    cmd = rtde_cmd()\n")
            script_port.sendall(b"end\ntextmsg(1)\n")  # a program cut in two, then another
            _wait_until(lambda: len(twin.programs) == 2, what="both programs")
        assert [name for _, name in twin.programs] == ["rtde_control", "textmsg(1)"]
        assert twin.runtime_state == RuntimeState.STOPPED  # the one-liner replaced the script
        with socket.create_connection((twin.host, SCRIPT_PORTS[0]), timeout=3.0) as script_port:
            script_port.sendall(b"def rtde_control():\n    cmd = rtde_cmd()\nend\n")
        _wait_until(lambda: twin.runtime_state == RuntimeState.PLAYING, what="the script runs")

        outputs = ["output_int_register_0", "runtime_state"]
        sock, output_recipe, input_recipe = _rtde_session(
            twin.host, outputs, ["input_int_register_0", "input_double_register_0"]
        )
        with sock:

            def script_register() -> int:
                while True:
                    kind, payload = _read_package(sock)
                    if kind == rtde.PackageType.DATA_PACKAGE:
                        return output_recipe.decode(payload)["output_int_register_0"]

            _wait_until(lambda: script_register() == SCRIPT_READY, what="ready")
            sock.sendall(rtde.data_package(input_recipe, [35, 4.0]))  # setWatchdog(4 Hz)
            _wait_until(lambda: script_register() == SCRIPT_DONE, what="done")
            sock.sendall(rtde.data_package(input_recipe, [0, 0.0]))
            _wait_until(lambda: script_register() == SCRIPT_READY, what="ready again")
            assert twin.runtime_state == RuntimeState.PLAYING
            watchdog_stops_it = "the watchdog to stop the script (no input for > 0.25 s)"
            _wait_until(lambda: twin.runtime_state == RuntimeState.STOPPED, what=watchdog_stops_it)


def test_disconnect_clients_closes_every_connection_and_keeps_serving() -> None:
    with _twin(KinematicTool(START_POSE)) as twin:
        clients = [socket.create_connection((twin.host, port), timeout=3.0) for port in PORTS]
        _wait_until(lambda: twin.connection_count == len(PORTS), what="all connected")
        twin.disconnect_clients()
        assert twin.connection_count == 0
        for client in clients:
            with client:
                while client.recv(4096):  # the dashboard's greeting, then the end
                    pass
        with socket.create_connection((twin.host, RTDE_PORT), timeout=3.0):
            pass


def test_during_a_network_outage_reconnects_are_closed_until_it_ends() -> None:
    with _twin(KinematicTool(START_POSE)) as twin:
        twin.disconnect_clients(outage_s=0.5)
        with socket.create_connection((twin.host, RTDE_PORT), timeout=3.0) as refused:
            refused.settimeout(3.0)
            assert refused.recv(4096) == b""  # closed on arrival: the link is still down
        assert twin.connection_count == 0
        time.sleep(0.5)
        with socket.create_connection((twin.host, RTDE_PORT), timeout=3.0):
            _wait_until(lambda: twin.connection_count == 1, what="a client after the outage")


def test_an_outage_must_not_be_negative() -> None:
    with _twin(KinematicTool(START_POSE)) as twin, pytest.raises(ValueError, match="outage_s"):
        twin.disconnect_clients(outage_s=-1.0)


# ---------------------------------------------------------------- (2) the real ur_rtde client


def _servol(client: ClientProcess, pose: np.ndarray) -> bool:
    return client.call("control", "servoL", list(pose), 0.01, 0.5, 1 / 125, 0.06, 100.0)


def test_ur_rtde_drives_the_twin_and_sees_its_protective_and_program_stops() -> None:
    t_start = time.monotonic()
    sockets_before = _socket_fds()
    tool = KinematicTool(START_POSE)
    with (
        _twin(tool, protective_stop_unlock_delay_s=0.0) as twin,
        ClientProcess() as client,
    ):
        host = twin.host
        client.make("receive", "rtde_receive:RTDEReceiveInterface", host)
        received = client.call("receive", "getActualTCPPose")
        np.testing.assert_allclose(received, START_POSE, atol=1e-12)
        client.make("control", "rtde_control:RTDEControlInterface", host)
        assert client.call("control", "isProgramRunning")
        assert [name for _, name in twin.programs] == ["rtde_control"]

        assert client.call("control", "setTcp", list(TCP_OFFSET))
        np.testing.assert_allclose(tool.tcp_offset(), TCP_OFFSET, atol=1e-12)
        pose = tool.tcp_pose()

        def received_pose_is(expected: np.ndarray) -> Callable[[], bool]:
            return lambda: np.allclose(client.call("receive", "getActualTCPPose"), expected)

        _wait_until(received_pose_is(pose), what="the new TCP to be received")

        goal = _offset_pose(pose, dx=0.005)
        assert client.call("control", "moveL", list(goal), 0.05, 0.5)
        np.testing.assert_allclose(tool.tcp_pose(), goal, atol=1e-12)
        _wait_until(received_pose_is(goal), what="the moved TCP to be received")

        target = goal
        for _ in range(10):
            target = _offset_pose(target, dy=0.0002)
            assert _servol(client, target)
            time.sleep(1 / 125)
        assert client.call("control", "servoStop")
        np.testing.assert_allclose(tool.tcp_pose(), target, atol=1e-12)
        names = [c.name for c in twin.commands]
        assert names[:2] == ["setTcp", "moveL"] and names[-1] == "servoStop"
        assert names.count("servoL") >= 10
        servol = next(c for c in twin.commands if c.name == "servoL")
        np.testing.assert_allclose(servol.args[:6], _offset_pose(goal, dy=0.0002), atol=1e-12)

        twin.protective_stop()
        t_stop = twin.time_s()
        _wait_until(lambda: client.call("receive", "isProtectiveStopped"), what="p-stop seen")
        assert client.call("receive", "getSafetyMode") == SAFETY_MODE_PROTECTIVE_STOP
        assert client.call("receive", "isProtectiveStopped")
        # the control interface reads its own stream: it may be a period behind the receive one
        _wait_until(lambda: not client.call("control", "isProgramRunning"), what="paused seen")
        held = tool.tcp_pose()
        assert not _servol(client, _offset_pose(held, dx=0.001))
        assert not client.call("control", "moveL", list(_offset_pose(held, dx=0.001)), 0.05, 0.5)
        time.sleep(0.05)
        np.testing.assert_allclose(tool.tcp_pose(), held, atol=1e-12)
        assert [c for c in twin.commands_since(t_stop) if c.name in MOTION] == []

        client.make("dashboard", "dashboard_client:DashboardClient", host)
        client.call("dashboard", "connect")
        client.call("dashboard", "unlockProtectiveStop")
        _wait_until(lambda: not client.call("receive", "isProtectiveStopped"), what="unlocked")
        assert client.call("control", "reuploadScript")
        _wait_until(lambda: client.call("control", "isProgramRunning"), what="script re-run")
        assert client.call("control", "servoStop")

        twin.program_stop()
        _wait_until(lambda: not client.call("control", "isProgramRunning"), what="stop seen")
        _wait_until(lambda: client.call("receive", "getRuntimeState") == RuntimeState.STOPPED)
        assert not client.call("control", "servoStop")  # refused: no script runs

        for name in ("control", "receive", "dashboard"):
            client.call(name, "disconnect")
        _wait_until(lambda: twin.connection_count == 0, what="every client to hang up")
    _assert_nothing_left(host, sockets_before)
    assert time.monotonic() - t_start < SCENARIO_BUDGET_S


def test_ur10arm_drives_the_twin_unmodified() -> None:
    sockets_before = _socket_fds()
    tool = KinematicTool(START_POSE)
    with _twin(tool) as twin, ClientProcess() as client:
        host = twin.host
        config = UR10Config(host=host, tcp_offset=TCP_OFFSET)
        client.make("arm", "estac.control.ur10:UR10Arm", config)
        client.call("arm", "connect")  # which waits for a state newer than its setTcp
        pose = client.call("arm", "tcp_pose")
        np.testing.assert_allclose(pose, tool.tcp_pose(), atol=1e-9)
        assert pose[2] == pytest.approx(START_POSE[2] - 0.21, abs=1e-3)  # the tip, 21 cm below

        target = pose
        for _ in range(5):
            target = _offset_pose(target, dx=0.0003)
            client.call("arm", "servo", target)
        client.call("arm", "stop")
        np.testing.assert_allclose(tool.tcp_pose(), target, atol=1e-12)

        goal = _offset_pose(target, dy=0.005)
        client.call("arm", "move_to", goal, 0.02)
        np.testing.assert_allclose(tool.tcp_pose(), goal, atol=1e-12)
        # tcp_pose reads the receive interface's stream, which a loaded machine may delay
        _wait_until(lambda: np.allclose(client.call("arm", "tcp_pose"), goal, atol=1e-9))
        client.call("arm", "disconnect")
        assert twin.runtime_state == RuntimeState.STOPPED
        _wait_until(lambda: twin.connection_count == 0, what="the arm to hang up")
        names = [c.name for c in twin.commands]
    assert names[0] == "setTcp"
    assert names.count("servoL") == 5
    assert names.index("moveL") > names.index("servoStop") > names.index("servoL")
    assert names[-2:] == ["servoStop", "stopScript"]
    _assert_nothing_left(host, sockets_before)


def test_ur_rtde_starts_against_an_e_series_twin_at_500_hz() -> None:
    """PolyScope 5.6+: the control interface also asks the dashboard for the serial number
    and remote control, and throws unless the answers are a number and "true"."""
    tool = KinematicTool(START_POSE)
    with _twin(tool, controller_version=(5, 15, 0, 0)) as twin, ClientProcess() as client:
        assert twin.clock_hz == 500.0
        client.make("receive", "rtde_receive:RTDEReceiveInterface", twin.host)
        client.make("control", "rtde_control:RTDEControlInterface", twin.host)
        assert client.call("control", "isProgramRunning")
        goal = _offset_pose(START_POSE, dx=0.002)
        assert client.call("control", "moveL", list(goal), 0.05, 0.5)
        np.testing.assert_allclose(tool.tcp_pose(), goal, atol=1e-12)
        t0 = client.call("receive", "getTimestamp")
        time.sleep(0.5)
        streamed_s = client.call("receive", "getTimestamp") - t0
        assert streamed_s == pytest.approx(0.5, rel=0.2)  # the stream keeps up with the wall clock
        client.call("control", "stopScript")
        for name in ("control", "receive"):
            client.call(name, "disconnect")
