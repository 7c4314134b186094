"""The one gate every arm command of the controllers passes: ``SafetyEnvelope`` + ``GuardedArm``.

The envelope judges a command in the task frame (``estac.core.frames``) and returns a
``Verdict``: the command actually allowed (clamped to an arena around the start pose and to a
per-step motion limit) or a stop with a ``StopReason``. It latches: after one stop, every
later verdict is that stop. ``GuardedArm`` is the only way the controllers move an arm: its
``servo`` takes the desired theta, asks the envelope with the latest measurement and servos
only what the envelope allowed; a stop verdict stops the arm at once.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from estac.control.arm import Arm
from estac.core.frames import TaskFrame
from estac.core.strain_limits import PAPER_STRAIN_LIMITS

log = logging.getLogger(__name__)

_TRANSLATION = slice(0, 3)
_ROTATION = slice(3, 6)
_Y = 1  # insertion axis of theta


class StopReason(enum.Enum):
    """Why a controller stopped the arm."""

    SUCCESS = "success"  # L_insertion below the tolerance
    SEATED = "seated"  # esc-adaptive: the tip seated within the start's depth uncertainty
    TIMEOUT = "timeout"  # the run's time budget (sensor clock) is spent
    SENSOR_TIMEOUT = "sensor_timeout"  # no tactile frame arrived within the read timeout
    STALE_SENSOR = "stale_sensor"  # the newest tactile frame is too old
    TRACKING_LOST = "tracking_lost"  # the tactile tracker lost the patch
    STRAIN_LIMIT = "strain_limit"  # strain above the abort limit
    FOLLOWING_ERROR = "following_error"  # |measured - commanded| above the limit
    NON_FINITE = "non_finite"  # NaN or inf in a command, a measurement or the strain
    CALLBACK = "callback"  # the caller's per-iteration callback asked to stop
    APPROACH_REFUSED = "approach_refused"  # an approach target outside the allowed corridor

    @property
    def is_success(self) -> bool:
        return self in (StopReason.SUCCESS, StopReason.SEATED)

    @property
    def is_device_fault(self) -> bool:
        """A sensor failed (no frame, or only stale ones): a fault, not an outcome."""
        return self in (StopReason.SENSOR_TIMEOUT, StopReason.STALE_SENSOR)


ARENA_PAST_DEPTH_M = 0.001  # headroom for the dithered command (0.5 mm) past full depth


@dataclass(frozen=True)
class SafetyConfig:
    """Limits in the task frame, relative to the start pose (theta = 0); y is the insertion."""

    lateral_limit_m: float = 0.010  # |x|, |z| of the command
    insertion_min_m: float = -0.010  # y of the command, backwards
    insertion_max_m: float = 0.025  # y of the command, forwards
    angle_limit_rad: float = 0.5  # |alpha|, |beta|, |gamma| of the command
    max_step_m: float = 0.001  # per command and axis, from the previous allowed command
    max_step_rad: float = 0.02  # per command and angle
    max_following_error_m: float = 0.005  # |measured - commanded| on any translation axis
    max_following_error_rad: float = 0.1  # |measured - commanded| on any angle
    strain_limit_px: float = PAPER_STRAIN_LIMITS.abort_px  # abort above this strain
    max_frame_age_s: float = 0.5  # stop when the newest tactile frame is older
    retreat_speed_m_s: float = 0.005  # speed of the back-off move after an abort
    approach_distance_m: float = 0.2  # approach targets lie at most this far back along -y
    max_approach_speed_m_s: float = 0.05  # approach moves refuse faster speeds

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
            if name != "insertion_min_m" and value <= 0.0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.insertion_min_m > 0.0:
            raise ValueError(f"insertion_min_m must be <= 0, got {self.insertion_min_m}")

    @classmethod
    def for_depth(cls, depth_m: float, **overrides: float) -> SafetyConfig:
        """These limits with the arena reaching ``ARENA_PAST_DEPTH_M`` past ``depth_m`` along
        the axis where the authors' +25 mm ends sooner: from a stand-off, a deep part needs
        more (L1, 24 mm deep, from 1.75 mm: 25.75 mm; AutoMate 00015 is 25.4 mm deep)."""
        return cls(**overrides).reaching(depth_m)

    def reaching(self, depth_m: float) -> SafetyConfig:
        """These limits, the arena lengthened (never shortened) to ``ARENA_PAST_DEPTH_M`` past
        ``depth_m`` along the axis."""
        reach_m = depth_m + ARENA_PAST_DEPTH_M
        return self if self.insertion_max_m >= reach_m else replace(self, insertion_max_m=reach_m)

    def arena(self) -> tuple[NDArray, NDArray]:
        """Lower and upper bounds (6,) of an allowed command."""
        upper = np.array(
            [self.lateral_limit_m, self.insertion_max_m, self.lateral_limit_m]
            + [self.angle_limit_rad] * 3
        )
        lower = -upper
        lower[_Y] = self.insertion_min_m
        return lower, upper

    def step_limit(self) -> NDArray:
        """Largest change (6,) of the command from one step to the next."""
        return np.array([self.max_step_m] * 3 + [self.max_step_rad] * 3)


@dataclass(frozen=True)
class Verdict:
    """The envelope's answer: ``theta`` allowed (when ``reason`` is None) or a stop."""

    theta: NDArray | None  # (6,) allowed command, task frame
    reason: StopReason | None = None
    clamped: bool = False  # the command was moved to respect the arena or the step limit

    @property
    def allowed(self) -> bool:
        return self.reason is None


class SafetyEnvelope:
    """Judges commands; stateful only in the last allowed command and the latched stop."""

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config or SafetyConfig()
        self._lower, self._upper = self.config.arena()
        self._step = self.config.step_limit()
        self._last_allowed: NDArray | None = None
        self._stop: StopReason | None = None

    @property
    def last_allowed(self) -> NDArray | None:
        return None if self._last_allowed is None else self._last_allowed.copy()

    @property
    def stop_reason(self) -> StopReason | None:
        return self._stop

    def stop(self, reason: StopReason) -> Verdict:
        """Latch a stop decided outside the envelope (success, timeout, sensor loss)."""
        if self._stop is None:
            self._stop = reason
        return Verdict(None, self._stop)

    def check(
        self, theta_command: NDArray, theta_measured: NDArray, strain_px: float, frame_age_s: float
    ) -> Verdict:
        """Judge ``theta_command`` (6,) given the measured tip, the strain and the frame age."""
        if self._stop is not None:
            return Verdict(None, self._stop)
        reason = self._violation(theta_command, theta_measured, strain_px, frame_age_s)
        if reason is not None:
            log.warning("safety stop: %s", reason.value)
            return self.stop(reason)
        command = np.asarray(theta_command, dtype=float)
        reference = self._last_allowed if self._last_allowed is not None else theta_measured
        # np.minimum/np.maximum rather than np.clip (the same values): on 6 numbers np.clip's
        # overhead is several times theirs, and this runs every tactile frame
        allowed = np.minimum(np.maximum(command, self._lower), self._upper)
        allowed = np.minimum(np.maximum(allowed, reference - self._step), reference + self._step)
        # the reference may lie outside the arena (a measured start): stay inside regardless
        allowed = np.minimum(np.maximum(allowed, self._lower), self._upper)
        self._last_allowed = allowed
        return Verdict(allowed.copy(), None, bool(np.any(allowed != command)))

    def _violation(
        self, theta_command: NDArray, theta_measured: NDArray, strain_px: float, frame_age_s: float
    ) -> StopReason | None:
        command = np.asarray(theta_command, dtype=float)
        measured = np.asarray(theta_measured, dtype=float)
        if command.shape != (6,) or measured.shape != (6,):
            raise ValueError("theta_command and theta_measured must have shape (6,)")
        values = np.concatenate([command, measured, [strain_px, frame_age_s]])
        if not np.all(np.isfinite(values)):
            return StopReason.NON_FINITE
        if frame_age_s > self.config.max_frame_age_s:
            return StopReason.STALE_SENSOR
        if strain_px > self.config.strain_limit_px:
            return StopReason.STRAIN_LIMIT
        if self._last_allowed is not None:
            error = np.abs(measured - self._last_allowed)
            if np.any(error[_TRANSLATION] > self.config.max_following_error_m) or np.any(
                error[_ROTATION] > self.config.max_following_error_rad
            ):
                return StopReason.FOLLOWING_ERROR
        return None

    def check_approach(self, theta_target: NDArray, speed_m_s: float) -> Verdict:
        """Judge a linear approach move to ``theta_target`` (6,) before the insertion starts.

        Allowed: a finite target on the arena's lateral and angular limits, between
        ``approach_distance_m`` back along the axis and the start (never deeper), at a speed
        up to ``max_approach_speed_m_s``. A refusal latches like any stop.
        """
        if self._stop is not None:
            return Verdict(None, self._stop)
        target = np.asarray(theta_target, dtype=float)
        if target.shape != (6,):
            raise ValueError("theta_target must have shape (6,)")
        if not (np.all(np.isfinite(target)) and math.isfinite(speed_m_s)):
            return self.stop(StopReason.NON_FINITE)
        lower, upper = self._lower.copy(), self._upper.copy()
        lower[_Y], upper[_Y] = -self.config.approach_distance_m, 0.0
        inside = bool(np.all(target >= lower) and np.all(target <= upper))
        if not inside or not 0.0 < speed_m_s <= self.config.max_approach_speed_m_s:
            log.warning("approach refused: target %s at %.3f m/s", np.round(target, 4), speed_m_s)
            return self.stop(StopReason.APPROACH_REFUSED)
        return Verdict(target.copy())

    def retreat_target(self, theta_measured: NDArray, distance_m: float) -> NDArray | None:
        """Back-off target: the measured tip moved ``distance_m`` against the insertion.

        Kept inside the arena; None when the measurement is not finite (no motion then).
        """
        measured = np.asarray(theta_measured, dtype=float)
        if measured.shape != (6,) or not np.all(np.isfinite(measured)):
            return None
        if not (math.isfinite(distance_m) and distance_m >= 0.0):
            raise ValueError(f"distance_m must be finite and >= 0, got {distance_m}")
        target = measured.copy()
        target[_Y] -= distance_m
        return np.clip(target, self._lower, self._upper)


class GuardedArm:
    """An arm that moves only as a ``SafetyEnvelope`` allows, in task-frame coordinates."""

    def __init__(self, arm: Arm, envelope: SafetyEnvelope, task_frame: TaskFrame) -> None:
        self._arm = arm
        self._envelope = envelope
        self._task_frame = task_frame
        self._theta_measured: NDArray | None = None

    def measure(self) -> NDArray:
        """Read the measured TCP; returns the tip's theta (6,), NaN where the pose is bad."""
        pose = np.asarray(self._arm.tcp_pose(), dtype=float)
        if pose.shape == (6,) and np.all(np.isfinite(pose)):
            self._theta_measured = self._task_frame.theta(pose)
        else:
            self._theta_measured = np.full(6, np.nan)
        return self._theta_measured.copy()

    def servo(self, theta_command: NDArray, strain_px: float, frame_age_s: float) -> Verdict:
        """Servo toward ``theta_command`` as far as the envelope allows; stop on a stop verdict.

        Judged against the latest ``measure()``, which must have happened since the last servo.
        """
        if self._theta_measured is None:
            raise RuntimeError("GuardedArm.servo needs a measure() since the last servo")
        verdict = self._envelope.check(theta_command, self._theta_measured, strain_px, frame_age_s)
        self._theta_measured = None
        if verdict.allowed:
            self._arm.servo(self._task_frame.tcp_pose(verdict.theta))
        else:
            self._arm.stop()
        return verdict

    def halt(self, reason: StopReason) -> Verdict:
        """Stop the arm now for ``reason`` and latch it in the envelope."""
        self._arm.stop()
        return self._envelope.stop(reason)

    def approach(self, theta_target: NDArray, speed_m_s: float) -> Verdict:
        """Move linearly to ``theta_target`` (task frame) if the envelope allows the approach."""
        verdict = self._envelope.check_approach(theta_target, speed_m_s)
        if verdict.allowed:
            self._arm.move_to(self._task_frame.tcp_pose(verdict.theta), speed_m_s)
        else:
            self._arm.stop()
        return verdict

    def retreat(self, distance_m: float) -> bool:
        """After a stop: back off along the insertion axis; False when it could not."""
        self._arm.stop()
        target = self._envelope.retreat_target(self.measure(), distance_m)
        if target is None or distance_m == 0.0:
            return False
        log.info("backing off %.1f mm", distance_m * 1e3)
        speed_m_s = self._envelope.config.retreat_speed_m_s
        self._arm.move_to(self._task_frame.tcp_pose(target), speed_m_s)
        return True
