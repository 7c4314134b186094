"""A UR controller twin that the unmodified ur_rtde client connects to and drives.

Why: ``UR10Arm`` (``estac.control.ur10``) talks to a real controller through ur_rtde. The
twin serves the same ports on a loopback address, so that driver, ur_rtde and the control
script protocol between them run for real against a simulated tool instead of being
patched out:

- RTDE on 30004 (``estac.models.rtde_protocol``): version negotiation, controller version,
  output and input recipes, start and pause, data packages at the clock rate (125 Hz, a CB3);
- the dashboard server on 29999: the line commands ur_rtde sends (``PolyscopeVersion``,
  ``programState``, ``stop``, ``unlock protective stop`` ...);
- the script ports 30001-30003: URScript arrives as text. ur_rtde's control script
  (``def rtde_control():``) is not interpreted: ``EmulatedControlScript``
  (``estac.models.ur_control_script``) does what its main loop does with the RTDE
  registers (command id in ``input_int_register_0``, arguments in the double and int
  registers, ready/done in ``output_int_register_0``), for the commands the project uses.
  Any other program is logged and ends at once.

The twin's own clock thread runs the emulated script, steps the tool (a ``ToolMotion``,
``estac.models.ur_tool``) and publishes the state, once per period, in real time.
Everything is bound to the one 127.x.y.z address given, so tests run twins side by side
(the client's ports are fixed).

The ur_rtde client must run in ANOTHER process than the twin: its Python constructors
(``RTDEReceiveInterface(host)``, ``RTDEControlInterface(host)``) block in C++ without
releasing the GIL until the controller has answered, so the twin's Python threads cannot
answer; the receive interface then waits forever. Its other methods release the GIL.

Example::

    with URControllerTwin(KinematicTool(pose), host="127.0.0.2") as twin:
        ...  # another process: rtde_control.RTDEControlInterface("127.0.0.2").moveL(...)
        twin.protective_stop()
"""

from __future__ import annotations

import enum
import ipaddress
import logging
import math
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import NDArray

from estac.models import rtde_protocol as rtde
from estac.models.ur_control_script import (
    EmulatedControlScript,
    command_name,
    is_rtde_control_script,
    register_offset_of,
    split_programs,
)
from estac.models.ur_tool import ToolMotion

log = logging.getLogger(__name__)

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORTS = (30001, 30002, 30003)  # primary, secondary, real-time: each takes URScript
CB3_VERSION = (3, 15, 8, 106339)  # a UR10 CB3 on its last software: ur_rtde runs it at 125 Hz
CB3_CLOCK_HZ = 125.0
E_SERIES_CLOCK_HZ = 500.0
JOIN_TIMEOUT_S = 2.0

ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
_ROBOT_MODE_NAMES = {
    ROBOT_MODE_POWER_OFF: "POWER_OFF",
    ROBOT_MODE_IDLE: "IDLE",
    ROBOT_MODE_RUNNING: "RUNNING",
}
JOINT_MODE_RUNNING = 253
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE_STOPPED = 1 << 2
SAFETY_BIT_STOPPED_DUE_TO_SAFETY = 1 << 10
ROBOT_BIT_POWER_ON = 1 << 0
ROBOT_BIT_PROGRAM_RUNNING = 1 << 1


class RuntimeState(enum.IntEnum):
    """RTDE ``runtime_state``: ur_rtde's ``isProgramRunning()`` is ``== PLAYING``."""

    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


# ---------------------------------------------------------------- the servers


class Command(NamedTuple):
    """A command a client wrote into the command register: when (twin clock), which, values.

    ``args`` are the other registers of the same input package, in recipe order (for servoL:
    the pose, speed, acceleration, time, lookahead, gain).
    """

    t_s: float
    name: str
    args: tuple[Any, ...]


@dataclass
class _OutputStream:
    recipe: rtde.Recipe
    frequency_hz: float
    phase: float = 0.0


@dataclass
class _Session:
    """One client connection. ``lock`` orders the clock thread's data after setup replies."""

    sock: socket.socket
    kind: str  # "rtde", "dashboard" or "script"
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    lock: threading.Lock = field(default_factory=threading.Lock)
    events: int = selectors.EVENT_READ
    close_when_flushed: bool = False
    outputs: list[_OutputStream] = field(default_factory=list)
    inputs: dict[int, rtde.Recipe] = field(default_factory=dict)
    started: bool = False
    script_text: str = ""


class URControllerTwin:
    """The controller: servers, the emulated control script, the clock that moves the tool.

    Use as a context manager; entering binds every port on ``host`` and starts two threads
    (socket I/O and the clock), leaving closes every socket and joins them, within seconds.
    """

    def __init__(
        self,
        tool: ToolMotion,
        host: str = "127.0.0.1",
        *,
        controller_version: tuple[int, int, int, int] = CB3_VERSION,
        clock_hz: float | None = None,
        robot_model: str = "UR10",
        serial_number: str = "20185500001",
        protective_stop_unlock_delay_s: float = 5.0,
        command_log_size: int = 100_000,
    ) -> None:
        address = ipaddress.ip_address(host)
        if address.version != 4 or not address.is_loopback:
            raise ValueError(f"the twin serves only a 127.x.y.z address, got {host!r}")
        self.tool = tool
        self.host = host
        self.controller_version = tuple(controller_version)
        default_hz = CB3_CLOCK_HZ if controller_version[0] <= 3 else E_SERIES_CLOCK_HZ
        self.clock_hz = float(clock_hz or default_hz)
        self.robot_model = robot_model
        self.serial_number = serial_number
        self.protective_stop_unlock_delay_s = protective_stop_unlock_delay_s

        self._lock = threading.RLock()  # controller state: registers, script, modes
        self._inputs: dict[str, Any] = {}
        self._input_times: dict[str, float] = {}
        self._outputs: dict[str, Any] = {}
        self._script: EmulatedControlScript | None = None
        self._program_name = "<unnamed>"
        self._runtime_state = RuntimeState.STOPPED
        self._pending_program: tuple[str, str] | None = None
        self._loaded_program: str | None = None
        self._robot_mode = ROBOT_MODE_RUNNING
        self._protective_stop_t_s: float | None = None
        self._last_pose: NDArray | None = None
        self._tool_error_logged = False
        self._commands: deque[Command] = deque(maxlen=command_log_size)
        self._first_command_s: dict[str, float] = {}
        self._frozen_pose: NDArray | None = None  # fault: the reported TCP stops updating
        self._state_latency_s = 0.0  # fault: every state package leaves this much later
        self._delayed_states: deque[tuple[float, dict[str, Any]]] = deque()
        self._programs: list[tuple[float, str]] = []

        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._selector: selectors.BaseSelector | None = None
        self._listeners: list[socket.socket] = []
        self._sessions: dict[socket.socket, _Session] = {}
        self._sessions_lock = threading.Lock()
        self._link_down_until_s = -math.inf  # a network loss: no client gets through until then
        self._requests: deque[Callable[[], None]] = deque()
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------ life cycle

    def __enter__(self) -> URControllerTwin:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def start(self) -> None:
        """Bind 29999, 30001-30004 on ``host`` and start the I/O and clock threads."""
        if self._threads:
            raise RuntimeError("the twin is already running")
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, "wake")
        kinds = {RTDE_PORT: "rtde", DASHBOARD_PORT: "dashboard"} | dict.fromkeys(
            SCRIPT_PORTS, "script"
        )
        try:
            for port, kind in kinds.items():
                listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._listeners.append(listener)
                listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                listener.bind((self.host, port))
                listener.listen(8)
                listener.setblocking(False)
                self._selector.register(listener, selectors.EVENT_READ, kind)
        except OSError as exc:
            self._close_sockets()
            raise OSError(exc.errno, f"UR twin cannot serve {self.host}:{port}: {exc}") from None
        self._t0 = time.monotonic()
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._io_loop, name=f"ur-twin-io@{self.host}", daemon=True),
            threading.Thread(
                target=self._clock_loop, name=f"ur-twin-clock@{self.host}", daemon=True
            ),
        ]
        for thread in self._threads:
            thread.start()
        log.info("UR controller twin serving %s at %.0f Hz", self.host, self.clock_hz)

    def close(self) -> None:
        """Stop both threads and close every socket (idempotent)."""
        self._stop.set()
        self._wake()
        for thread in self._threads:
            thread.join(JOIN_TIMEOUT_S)
            if thread.is_alive():
                log.error("UR twin thread %s did not stop in %.0f s", thread.name, JOIN_TIMEOUT_S)
        self._threads = []
        self._close_sockets()

    def _close_sockets(self) -> None:
        with self._sessions_lock:
            sessions, self._sessions = list(self._sessions.values()), {}
        for session in sessions:
            session.sock.close()
        for sock in [*self._listeners, self._wake_r, self._wake_w]:
            if sock is not None:
                sock.close()
        self._listeners = []
        self._wake_r = self._wake_w = None
        if self._selector is not None:
            self._selector.close()
            self._selector = None

    # ------------------------------------------------------------ what tests and twins use

    def time_s(self) -> float:
        """The twin's clock: seconds since start, the time base of ``commands``."""
        return time.monotonic() - self._t0

    @property
    def commands(self) -> list[Command]:
        """Every command received (oldest first, the last ``command_log_size``)."""
        with self._lock:
            return list(self._commands)

    def commands_since(self, t_s: float) -> list[Command]:
        return [c for c in self.commands if c.t_s >= t_s]

    def first_command_s(self, name: str) -> float | None:
        """When the first ``name`` command (``servoL`` ...) arrived, twin clock; None: not yet."""
        with self._lock:
            return self._first_command_s.get(name)

    @property
    def programs(self) -> list[tuple[float, str]]:
        """(t_s, name) of every program that arrived on the script ports."""
        with self._lock:
            return list(self._programs)

    @property
    def runtime_state(self) -> RuntimeState:
        with self._lock:
            return self._runtime_state

    @property
    def is_protective_stopped(self) -> bool:
        with self._lock:
            return self._protective_stop_t_s is not None

    @property
    def connection_count(self) -> int:
        with self._sessions_lock:
            return len(self._sessions)

    def protective_stop(self) -> None:
        """As a collision would: the robot stops, safety reports a protective stop, the
        program pauses (``isProgramRunning()`` false), commands are refused until the stop is
        unlocked (dashboard ``unlock protective stop``) and the program played or re-sent."""
        with self._lock:
            self._protective_stop_locked()

    def unlock_protective_stop(self) -> None:
        with self._lock:
            self._protective_stop_t_s = None

    def program_stop(self) -> None:
        """The running program stops (as the pendant's stop button): the robot stops,
        ``runtime_state`` becomes STOPPED, so ``isProgramRunning()`` turns false."""
        with self._lock:
            self._end_program("program_stop()")

    def freeze_tcp(self) -> None:
        """The reported TCP pose (actual and target, speeds zero) stays what it is now while
        the tool goes on moving: a stale or failed encoder reading, as a client sees it."""
        with self._lock:
            self._frozen_pose = self._last_pose

    def set_state_latency(self, latency_s: float) -> None:
        """Every robot-state package from now on leaves ``latency_s`` after its cycle (its
        timestamp unchanged), as a congested network delivers them; commands are not delayed."""
        if not (np.isfinite(latency_s) and latency_s >= 0.0):
            raise ValueError(f"latency_s must be finite and >= 0, got {latency_s}")
        with self._lock:
            self._state_latency_s = float(latency_s)

    def disconnect_clients(self, outage_s: float = 0.0,
                           timeout_s: float = JOIN_TIMEOUT_S) -> None:
        """Close every client connection, as a network loss would, and for ``outage_s``
        (``math.inf``: for good) close each new one as soon as it arrives, so that a client's
        automatic reconnect finds the link still down. The listeners stay."""
        if not outage_s >= 0.0:
            raise ValueError(f"outage_s must be >= 0, got {outage_s}")
        done = threading.Event()

        def close_all() -> None:
            self._link_down_until_s = self.time_s() + outage_s
            with self._sessions_lock:
                sessions = list(self._sessions.values())
            for session in sessions:
                self._drop(session)
            done.set()

        self._requests.append(close_all)
        self._wake()
        if not done.wait(timeout_s):
            raise TimeoutError("the UR twin did not close its client connections")

    # ------------------------------------------------------------ controller state

    def _protective_stop_locked(self) -> None:
        self._protective_stop_t_s = self.time_s()
        self.tool.stop()
        if self._runtime_state == RuntimeState.PLAYING:
            self._runtime_state = RuntimeState.PAUSED
        log.info("UR twin: protective stop")

    def _end_program(self, reason: str) -> None:
        if self._runtime_state != RuntimeState.STOPPED:
            log.info("UR twin: program %s stopped (%s)", self._program_name, reason)
        self._script = None
        self._runtime_state = RuntimeState.STOPPED
        self.tool.stop()

    def _program_arrived(self, name: str, source: str) -> None:
        with self._lock:
            self._programs.append((self.time_s(), name))
            self._pending_program = (name, source)

    def _start_pending_program(self) -> None:
        """A program sent on a script port replaces the running one, a cycle later."""
        if self._pending_program is None:
            return
        name, source = self._pending_program
        self._pending_program = None
        if self._protective_stop_t_s is not None or self._robot_mode != ROBOT_MODE_RUNNING:
            log.warning("UR twin: program %s refused: the robot cannot run programs now", name)
            return
        self._end_program(f"replaced by {name}")
        if not is_rtde_control_script(name, source):
            log.info("UR twin: program %s is not emulated; it ends at once", name)
            return
        self._script = EmulatedControlScript(self._outputs, register_offset_of(source))
        self._program_name = name
        self._runtime_state = RuntimeState.PLAYING

    def _check_watchdog(self) -> None:
        script = self._script
        if script is None or not script.watchdog_min_hz:
            return
        last = self._input_times.get(script.command_register)
        if last is not None and self.time_s() - last > 1.0 / script.watchdog_min_hz:
            self._end_program("RTDE watchdog: inputs stopped")

    def _safety_values(self) -> dict[str, Any]:
        stopped = self._protective_stop_t_s is not None
        mode = SAFETY_MODE_PROTECTIVE_STOP if stopped else SAFETY_MODE_NORMAL
        bits = (
            SAFETY_BIT_PROTECTIVE_STOPPED | SAFETY_BIT_STOPPED_DUE_TO_SAFETY
            if stopped
            else SAFETY_BIT_NORMAL
        )
        robot_bits = ROBOT_BIT_POWER_ON if self._robot_mode != ROBOT_MODE_POWER_OFF else 0
        if self._runtime_state == RuntimeState.PLAYING:
            robot_bits |= ROBOT_BIT_PROGRAM_RUNNING
        return {
            "safety_mode": mode,
            "safety_status": mode,
            "safety_status_bits": bits,
            "robot_status_bits": robot_bits,
            "robot_mode": self._robot_mode,
            "runtime_state": int(self._runtime_state),
            "speed_scaling": 0.0 if stopped else 1.0,
        }

    # ------------------------------------------------------------ the clock

    def _clock_loop(self) -> None:
        period_s = 1.0 / self.clock_hz
        next_s = time.monotonic()
        while not self._stop.is_set():
            next_s += period_s
            try:
                state = self._tick(period_s)
                with self._lock:
                    self._delayed_states.append((time.monotonic() + self._state_latency_s, state))
                while self._delayed_states and self._delayed_states[0][0] <= time.monotonic():
                    self._publish(self._delayed_states.popleft()[1])
            except Exception:
                log.exception("UR twin clock tick failed")
            delay_s = next_s - time.monotonic()
            if delay_s > 0.0:
                self._stop.wait(delay_s)
            elif delay_s < -0.1:  # far behind (a stalled machine): skip the missed periods
                next_s = time.monotonic()

    def _tick(self, dt_s: float) -> dict[str, Any]:
        """One controller cycle: script, tool, then the state every client will read."""
        with self._lock:
            self._start_pending_program()
            try:
                if self._runtime_state == RuntimeState.PLAYING:
                    self._check_watchdog()
                script = self._script
                if script is not None and self._runtime_state == RuntimeState.PLAYING:
                    script.cycle(self._inputs, self.tool)
                    if script.protective_stop_requested:
                        script.protective_stop_requested = False
                        self._protective_stop_locked()
                    elif not script.running:
                        self._end_program(script.error or "stopScript")
                self.tool.step(dt_s)
                pose = np.asarray(self.tool.tcp_pose(), dtype=float)
            except Exception:
                if not self._tool_error_logged:
                    log.exception("UR twin: the tool failed; the program stops")
                    self._tool_error_logged = True
                self._end_program("tool error")
                pose = self._last_pose if self._last_pose is not None else np.zeros(6)
            last = pose if self._last_pose is None else self._last_pose
            speed = (pose - last) / dt_s  # rotation: rotvec difference, fine for small steps
            self._last_pose = pose
            if self._frozen_pose is not None:
                pose, speed = self._frozen_pose, np.zeros(6)
            state = {**self._inputs, **self._outputs, **self._safety_values()}
        state.update(
            timestamp=time.monotonic() - self._t0,
            actual_TCP_pose=tuple(pose),
            target_TCP_pose=tuple(pose),
            actual_TCP_speed=tuple(speed),
            target_TCP_speed=tuple(speed),
            joint_mode=(JOINT_MODE_RUNNING,) * 6,
            target_speed_fraction=1.0,
            actual_main_voltage=48.0,
            actual_robot_voltage=48.0,
        )
        return state

    def _publish(self, state: dict[str, Any]) -> None:
        with self._sessions_lock:
            sessions = [s for s in self._sessions.values() if s.kind == "rtde"]
        for session in sessions:
            with session.lock:
                if not session.started:
                    continue
                for stream in session.outputs:
                    stream.phase += stream.frequency_hz / self.clock_hz
                    if stream.phase < 1.0 - 1e-9:
                        continue
                    stream.phase -= 1.0
                    recipe = stream.recipe
                    values = [
                        state.get(name, rtde.default_value(type_name))
                        for name, type_name in zip(recipe.names, recipe.types, strict=True)
                    ]
                    self._send_locked(session, rtde.data_package(recipe, values))

    # ------------------------------------------------------------ socket I/O

    def _wake(self) -> None:
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"!")
            except (BlockingIOError, OSError):
                pass  # already awake, or closing

    def _send(self, session: _Session, data: bytes) -> None:
        with session.lock:
            self._send_locked(session, data)

    def _send_locked(self, session: _Session, data: bytes) -> None:
        """Send now if nothing waits; queue the rest for the I/O thread (never block)."""
        if len(session.outbuf) > 1 << 20:  # a client that stopped reading: drop, as the
            return  # controller skips packages it cannot send
        if not session.outbuf:
            try:
                sent = session.sock.send(data)
            except BlockingIOError:
                sent = 0
            except OSError:
                return  # closed; the I/O thread drops the session
            data = data[sent:]
        if data:
            session.outbuf += data
            self._wake()

    def _io_loop(self) -> None:
        selector = self._selector
        assert selector is not None
        try:
            while not self._stop.is_set():
                for key, mask in selector.select(timeout=0.1):
                    if isinstance(key.data, _Session):
                        self._service(key.data, mask)
                    elif key.data == "wake":
                        self._drain_wake()
                    else:  # a listener; its data names the kind of server
                        self._accept(cast(socket.socket, key.fileobj), key.data)
                while self._requests:
                    self._requests.popleft()()
                self._update_interest(selector)
        except Exception:
            log.exception("UR twin I/O thread failed")
        finally:
            with self._sessions_lock:
                sessions = list(self._sessions.values())
            for session in sessions:
                self._drop(session)

    def _drain_wake(self) -> None:
        try:
            while self._wake_r is not None and self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def _accept(self, listener: socket.socket, kind: str) -> None:
        try:
            sock, _ = listener.accept()
        except (BlockingIOError, OSError):
            return
        if self.time_s() < self._link_down_until_s:
            log.debug("UR twin: %s client refused on %s (network loss)", kind, self.host)
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        session = _Session(sock, kind)
        log.debug("UR twin: %s client connected on %s", kind, self.host)
        with self._sessions_lock:
            self._sessions[sock] = session
        assert self._selector is not None
        self._selector.register(sock, selectors.EVENT_READ, session)
        if kind == "dashboard":
            self._send(session, b"Connected: Universal Robots Dashboard Server\n")

    def _update_interest(self, selector: selectors.BaseSelector) -> None:
        with self._sessions_lock:
            sessions = list(self._sessions.values())
        for session in sessions:
            with session.lock:
                wanted = selectors.EVENT_READ | (selectors.EVENT_WRITE if session.outbuf else 0)
                if session.close_when_flushed and not session.outbuf:
                    wanted = 0
            if wanted == 0:
                self._drop(session)
            elif wanted != session.events:
                session.events = wanted
                selector.modify(session.sock, wanted, session)

    def _drop(self, session: _Session) -> None:
        with self._sessions_lock:
            if self._sessions.pop(session.sock, None) is None:
                return
        if self._selector is not None:
            try:
                self._selector.unregister(session.sock)
            except (KeyError, ValueError):
                pass
        with session.lock:
            session.started = False
            session.sock.close()

    def _service(self, session: _Session, mask: int) -> None:
        if mask & selectors.EVENT_WRITE:
            with session.lock:
                try:
                    sent = session.sock.send(session.outbuf)
                    del session.outbuf[:sent]
                except BlockingIOError:
                    pass
                except OSError:
                    session.outbuf.clear()
                    session.close_when_flushed = True
        if not mask & selectors.EVENT_READ:
            return
        try:
            data = session.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(session)
            return
        session.inbuf += data
        try:
            if session.kind == "rtde":
                self._rtde_received(session)
            elif session.kind == "dashboard":
                self._dashboard_received(session)
            else:
                self._script_received(session)
        except rtde.ProtocolError as exc:
            log.warning("UR twin: dropping an RTDE client: %s", exc)
            self._drop(session)

    # ------------------------------------------------------------ RTDE

    def _rtde_received(self, session: _Session) -> None:
        packages, rest = rtde.split_packages(session.inbuf)
        session.inbuf = bytearray(rest)
        for package_type, payload in packages:
            self._rtde_package(session, package_type, payload)

    def _rtde_package(self, session: _Session, package_type: int, payload: bytes) -> None:
        P = rtde.PackageType
        if package_type == P.REQUEST_PROTOCOL_VERSION:
            accepted = rtde.parse_request_protocol_version(payload) == rtde.PROTOCOL_VERSION
            self._send(session, rtde.accepted_reply(package_type, accepted))
        elif package_type == P.GET_URCONTROL_VERSION:
            self._send(session, rtde.urcontrol_version_reply(self.controller_version))
        elif package_type == P.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(session, payload)
        elif package_type == P.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(session, payload)
        elif package_type in (P.CONTROL_PACKAGE_START, P.CONTROL_PACKAGE_PAUSE):
            with session.lock:  # the reply goes out before any data package
                session.started = package_type == P.CONTROL_PACKAGE_START
                self._send_locked(session, rtde.accepted_reply(package_type, True))
        elif package_type == P.DATA_PACKAGE:
            self._input_data(session, payload)
        elif package_type == P.TEXT_MESSAGE:
            message, source, level = rtde.parse_text_message(payload)
            log.info("UR twin: RTDE client says (%s, %s): %s", source, level.name, message)
        else:
            log.warning("UR twin: unknown RTDE package type %d ignored", package_type)

    def _setup_outputs(self, session: _Session, payload: bytes) -> None:
        frequency_hz, names = rtde.parse_setup_outputs(payload)
        types = tuple(rtde.output_field_type(n) or rtde.NOT_FOUND for n in names)
        recipe_id = 0
        if names and rtde.NOT_FOUND not in types and not session.started:
            if not 0.0 < frequency_hz <= self.clock_hz:
                log.warning(
                    "UR twin: %.1f Hz outputs served at %.0f Hz", frequency_hz, self.clock_hz
                )
                frequency_hz = self.clock_hz
            recipe_id = len(session.outputs) + 1
            stream = _OutputStream(rtde.Recipe(recipe_id, names, types), frequency_hz)
            with session.lock:
                session.outputs.append(stream)
        reply_type = rtde.PackageType.CONTROL_PACKAGE_SETUP_OUTPUTS
        self._send(session, rtde.setup_reply(reply_type, recipe_id, types))

    def _setup_inputs(self, session: _Session, payload: bytes) -> None:
        names = rtde.parse_setup_inputs(payload)
        types = tuple(rtde.input_field_type(n) or rtde.NOT_FOUND for n in names)
        recipe_id = 0
        if names and rtde.NOT_FOUND not in types and len(session.inputs) < 255:
            recipe_id = len(session.inputs) + 1
            session.inputs[recipe_id] = rtde.Recipe(recipe_id, names, types)
        reply_type = rtde.PackageType.CONTROL_PACKAGE_SETUP_INPUTS
        self._send(session, rtde.setup_reply(reply_type, recipe_id, types))

    def _input_data(self, session: _Session, payload: bytes) -> None:
        recipe = session.inputs.get(rtde.data_recipe_id(payload))
        if recipe is None:
            log.warning("UR twin: data for unknown input recipe %d ignored", payload[0])
            return
        values = recipe.decode(payload)
        with self._lock:
            t_s = self.time_s()
            self._inputs.update(values)
            self._input_times.update(dict.fromkeys(values, t_s))
            offset = self._script.offset if self._script is not None else 0
            register = f"input_int_register_{offset}"
            command = values.get(register, 0)
            if command:
                args = tuple(v for n, v in values.items() if n != register)
                name = command_name(command)
                self._commands.append(Command(t_s, name, args))
                self._first_command_s.setdefault(name, t_s)

    # ------------------------------------------------------------ dashboard

    def _dashboard_received(self, session: _Session) -> None:
        *lines, rest = session.inbuf.split(b"\n")
        session.inbuf = bytearray(rest)
        for raw in lines:
            line = raw.decode("utf-8", errors="replace").strip()
            if not line:
                continue
            with self._lock:
                reply = self._dashboard_reply(line)
            log.debug("UR twin dashboard: %r -> %r", line, reply)
            self._send(session, reply.encode("utf-8") + b"\n")
            if line == "quit":
                with session.lock:
                    session.close_when_flushed = True

    def _dashboard_reply(self, line: str) -> str:
        """The answer of a UR dashboard server (CB3 / e-Series wording) to one command."""
        command, _, argument = line.partition(" ")
        state = self._runtime_state
        if line == "PolyscopeVersion":
            return "URSoftware {}.{}.{}.{} (Jan 01 2024)".format(*self.controller_version)
        if line == "robotmode":
            return f"Robotmode: {_ROBOT_MODE_NAMES.get(self._robot_mode, 'RUNNING')}"
        if line in ("safetymode", "safetystatus"):
            name = "PROTECTIVE_STOP" if self._protective_stop_t_s is not None else "NORMAL"
            return f"{line.capitalize()}: {name}"
        if line == "programState":
            shown = (
                state.name if state in (RuntimeState.PLAYING, RuntimeState.PAUSED) else "STOPPED"
            )
            return f"{shown} {self._program_name}"
        if line == "running":
            return f"Program running: {str(state == RuntimeState.PLAYING).lower()}"
        if line == "stop":
            self._end_program("dashboard stop")
            return "Stopped"
        if line == "pause":
            if state != RuntimeState.PLAYING:
                return "Failed to execute: pause"
            self.tool.stop()
            self._runtime_state = RuntimeState.PAUSED
            return "Pausing program"
        if line == "play":
            return self._dashboard_play()
        if command == "load":
            self._loaded_program = argument
            return f"Loading program: {argument}"
        if line == "get loaded program":
            loaded = self._loaded_program
            return f"Loaded program: {loaded}" if loaded else "No program loaded"
        if line == "is in remote control":
            return "true"
        if line == "get serial number":
            return self.serial_number
        if line == "get robot model":
            return self.robot_model
        if line == "unlock protective stop":
            return self._dashboard_unlock()
        if line == "power on":
            self._robot_mode = ROBOT_MODE_IDLE
            return "Powering on"
        if line == "power off":
            self._end_program("power off")
            self._robot_mode = ROBOT_MODE_POWER_OFF
            return "Powering off"
        if line == "brake release":
            self._robot_mode = ROBOT_MODE_RUNNING
            return "Brake releasing"
        simple = {
            "close safety popup": "closing safety popup",
            "close popup": "closing popup",
            "isProgramSaved": "True",
            "restart safety": "Restarting safety",
            "shutdown": "Shutting down",
            "quit": "Disconnected",
            "popup": "showing popup",
            "addToLog": "Added log message",
            "setUserRole": f"Setting user role: {argument}",
        }
        return simple.get(line) or simple.get(command) or f"could not understand: '{line}'"

    def _dashboard_play(self) -> str:
        if self._protective_stop_t_s is not None or self._robot_mode != ROBOT_MODE_RUNNING:
            return "Failed to execute: play"
        if self._runtime_state == RuntimeState.PAUSED:
            self._runtime_state = RuntimeState.PLAYING
            return "Starting program"
        if self._loaded_program:
            self._end_program(f"play {self._loaded_program}")
            self._program_name = self._loaded_program
            self._runtime_state = RuntimeState.PLAYING  # an idle program: no register protocol
            return "Starting program"
        return "Failed to execute: play"

    def _dashboard_unlock(self) -> str:
        t_stop = self._protective_stop_t_s
        if t_stop is not None and self.time_s() - t_stop < self.protective_stop_unlock_delay_s:
            return (
                "Cannot unlock protective stop until 5s after occurrence. "
                "Always inspect cause of protective stop before unlocking"
            )
        self._protective_stop_t_s = None
        return "Protective stop releasing"

    # ------------------------------------------------------------ script ports

    def _script_received(self, session: _Session) -> None:
        session.script_text += session.inbuf.decode("utf-8", errors="replace")
        session.inbuf.clear()
        programs, session.script_text = split_programs(session.script_text)
        for name, source in programs:
            log.info("UR twin: program %s received (%d bytes)", name, len(source))
            self._program_arrived(name, source)
