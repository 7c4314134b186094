"""The insertion loop: tactile frame -> strain -> tip -> objective -> ESC -> safety -> servo.

Paced by the tactile sensor: each iteration reads the NEWEST frame (never a queued old one),
so the loop runs at the strain rate (9-16 Hz on the GelSight Mini) and on simulated time in
the MuJoCo twin, where ``read()`` advances the simulation to the next frame. Time is the
sensor's clock, relative to the first frame: the ESC's dither starts at sin(0) = 0, so the
first command is the start pose itself.

Pairing: the command for frame k (``esc.command(t_k)``) is judged by the objective measured
at frame k + 1, which is fed as ``esc.update(t_k, L_{k+1})``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from estac.control.adaptive import AdaptiveConfig, ContactAdaptation, SeatTest
from estac.control.arm import Arm
from estac.control.esc import EscConfig, ExtremumSeekingController
from estac.control.objective import SUCCESS_TOLERANCE_M, insertion_error_m, is_inserted, objective
from estac.control.safety import GuardedArm, SafetyConfig, SafetyEnvelope, StopReason
from estac.control.search import SearchConfig, SpiralSearch
from estac.core.frames import TaskFrame
from estac.core.strain_limits import PAPER_STRAIN_LIMITS, StrainLimits
from estac.tactile.sensor import SensorTimeout, TactileSensor

log = logging.getLogger(__name__)

_Y = 1


class StrainReadingLike(Protocol):
    strain_px: float


class StrainEstimatorLike(Protocol):
    def update(self, image: NDArray) -> StrainReadingLike: ...


StrainFactory = Callable[[NDArray], StrainEstimatorLike]  # first frame's image -> estimator


@dataclass(frozen=True)
class InsertionConfig:
    """One insertion: the ESC, the safety limits and the stopping rules."""

    depth_m: float  # d: how far the tip travels from the start to full insertion
    esc: EscConfig = field(default_factory=EscConfig.paper)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    success_tolerance_m: float = SUCCESS_TOLERANCE_M  # success: L_insertion below this
    timeout_s: float = 600.0  # give up after this long, sensor clock
    read_timeout_s: float = 0.5  # no tactile frame within this: sensor lost
    strain_margin: float = 0.1  # tracked patch margin, fraction of the frame
    strain_deadband_px: float = PAPER_STRAIN_LIMITS.deadband_px  # strain below this reads as 0
    back_off_m: float = 0.003  # retreat along -y after an abort (0: stay)
    search: SearchConfig | None = None  # the spiral search on a stall (None: the paper's ESC)
    adaptive: AdaptiveConfig | None = None  # feed while free, back off when wedged (None: paper)
    depth_uncertainty_m: float = 0.0  # full depth may lie this far either side of depth_m (a
    # vision start's error; 0: the start was placed on the true opening); the paper's ESC
    # counts d from the start regardless, esc-adaptive seeks the seat (``sought_depth_m``)

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, float) and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{item.name} must be finite and >= 0, got {value}")
        for name in ("depth_m", "success_tolerance_m", "timeout_s", "read_timeout_s"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.safety.insertion_max_m < self.sought_depth_m:
            raise ValueError(
                f"the arena ends {self.safety.insertion_max_m * 1e3:.2f} mm along the axis, "
                f"before full depth ({self.sought_depth_m * 1e3:.2f} mm): no run could succeed "
                "(SafetyConfig.for_depth)"
            )

    @property
    def sought_depth_m(self) -> float:
        """The travel the objective and the success test count: d for the paper's ESC (its
        test), d + u with the adaptation, which ends on the seat it finds short of that."""
        return self.depth_m + (self.depth_uncertainty_m if self.adaptive is not None else 0.0)

    @property
    def seat_from_m(self) -> float:
        """The least travel at which a seat counts (``estac.control.adaptive.SeatTest``)."""
        return self.depth_m - self.depth_uncertainty_m

    def is_success(self, insertion_error_m: float, lateral_m: float) -> bool:
        """The controllers' success test: L_insertion below ``success_tolerance_m`` with the
        measured tip's ``lateral_m`` (``Observation.lateral_m``) within the arena's lateral
        bound. Depth along the axis alone is not enough: a tip that reaches it beside the
        hole (a TCP reading off to the side, a part that slipped) would pass."""
        return bool(
            is_inserted(insertion_error_m, self.success_tolerance_m)
            and lateral_m <= self.safety.lateral_limit_m
        )

    def strain_factory(self) -> StrainFactory:
        """A ``StrainEstimator`` (``estac.tactile.strain``) with this config's margin and limits."""
        from estac.tactile.strain import StrainEstimator

        limits = StrainLimits(self.strain_deadband_px, self.safety.strain_limit_px)

        def build(template: NDArray) -> StrainEstimatorLike:
            return StrainEstimator(
                template,
                margin=self.strain_margin,
                limits=limits,
            )

        return build


@dataclass(frozen=True)
class StrainSample:
    t_s: float  # the frame's time, sensor clock
    strain_px: float
    age_s: float  # how old the frame was once its strain was known


class StrainSource:
    """The newest tactile frame turned into strain; sensor loss and tracking loss as stops."""

    def __init__(self, tactile: TactileSensor, factory: StrainFactory, read_timeout_s: float):
        from estac.tactile.tracker import TrackingLost

        self._tracking_lost = TrackingLost
        self._tactile = tactile
        self._factory = factory
        self._read_timeout_s = read_timeout_s
        self._estimator: StrainEstimatorLike | None = None

    def next(self) -> StrainSample | StopReason:
        try:
            frame = self._tactile.read(self._read_timeout_s)
        except SensorTimeout:
            log.warning("no tactile frame within %.2f s", self._read_timeout_s)
            return StopReason.SENSOR_TIMEOUT
        try:
            if self._estimator is None:
                self._estimator = self._factory(frame.image)
            strain_px = float(self._estimator.update(frame.image).strain_px)
        except self._tracking_lost as exc:
            log.warning("tactile tracking lost: %s", exc)
            return StopReason.TRACKING_LOST
        return StrainSample(frame.t_s, strain_px, self._tactile.clock_s() - frame.t_s)


@dataclass(frozen=True)
class Observation:
    """One frame's strain and the measured tip at that frame."""

    t_s: float  # the frame's time, sensor clock
    strain_px: float
    age_s: float
    theta_measured: NDArray  # (6,) task frame; NaN when the arm's reading was bad
    insertion_error_m: float  # L_insertion, from the first observation's y

    @property
    def lateral_m(self) -> float:
        """The measured tip's offset across the axis from the start pose: the larger of
        |x| and |z| (the arena is a box in them)."""
        return float(max(abs(self.theta_measured[0]), abs(self.theta_measured[2])))


class Probe:
    """Observes the newest frame and the measured tip; L_insertion is relative to the first."""

    def __init__(self, source: StrainSource, guarded: GuardedArm, depth_m: float) -> None:
        self._source = source
        self._guarded = guarded
        self._depth_m = depth_m
        self._y_start_m: float | None = None

    def observe(self) -> Observation | StopReason:
        sample = self._source.next()
        if isinstance(sample, StopReason):
            return sample
        theta = self._guarded.measure()
        if self._y_start_m is None:
            self._y_start_m = float(theta[_Y])
        error_m = float(insertion_error_m(theta[_Y], self._y_start_m, self._depth_m))
        return Observation(sample.t_s, sample.strain_px, sample.age_s, theta, error_m)


@dataclass(frozen=True)
class IterationSample:
    """What one iteration saw and did (given to the callback, and recorded)."""

    t_s: float  # since the first frame, sensor clock
    strain_px: float
    theta_measured: NDArray  # (6,) measured tip, task frame
    insertion_error_m: float
    objective: float
    theta_hat: NDArray  # (6,)
    theta_command: NDArray  # (6,) command the envelope allowed; NaN when it stopped
    clamped: bool  # the envelope limited the ESC's command (arena or step limit)
    highpass: float  # ESC high-passed objective
    lowpass: NDArray  # (6,) ESC low-passed demodulated objective
    searching: bool = False  # the spiral search was adding its offset (esc-search)


@dataclass(frozen=True)
class InsertionResult:
    """Why the run stopped, and its time series (one row per tactile frame)."""

    reason: StopReason
    backed_off: bool
    t_s: NDArray  # (N,)
    strain_px: NDArray  # (N,)
    theta_measured: NDArray  # (N, 6)
    insertion_error_m: NDArray  # (N,)
    objective: NDArray  # (N,)
    theta_hat: NDArray  # (N, 6)
    theta_command: NDArray  # (N, 6)
    clamped: NDArray  # (N,) bool
    highpass: NDArray  # (N,)
    lowpass: NDArray  # (N, 6)
    searching: NDArray  # (N,) bool

    @property
    def success(self) -> bool:
        return self.reason.is_success

    @property
    def y_measured_m(self) -> NDArray:
        """Measured tip position along the insertion axis (N,)."""
        return self.theta_measured[:, _Y]

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    @classmethod
    def from_samples(
        cls, reason: StopReason, backed_off: bool, samples: list[IterationSample]
    ) -> InsertionResult:
        columns = {
            item.name: np.array([getattr(s, item.name) for s in samples], dtype=float)
            for item in fields(IterationSample)
        }
        for name in ("theta_measured", "theta_hat", "theta_command", "lowpass"):
            columns[name] = columns[name].reshape(-1, 6)
        for name in ("clamped", "searching"):
            columns[name] = columns[name].astype(bool)
        return cls(reason=reason, backed_off=backed_off, **columns)


BACK_OFF_AFTER = frozenset(  # aborts that leave the object pressed
    {StopReason.STRAIN_LIMIT, StopReason.FOLLOWING_ERROR, StopReason.TRACKING_LOST}
)


def run_insertion(
    arm: Arm,
    tactile: TactileSensor,
    config: InsertionConfig,
    task_frame: TaskFrame,
    *,
    strain_factory: StrainFactory | None = None,
    callback: Callable[[IterationSample], bool | None] | None = None,
) -> InsertionResult:
    """Wiggle the held object into the hole; the arm is stopped however this returns.

    ``task_frame`` has theta = 0 at the start pose and +y along the insertion. ``callback``
    sees every iteration and stops the run by returning False. Aborts that leave the object
    pressed (strain, following error, lost tracking) back off ``config.back_off_m``.
    With ``config.search``, a stalled ESC's command gets the spiral's lateral offset, and
    the lateral travel of both is bounded (``estac.control.search``). With
    ``config.adaptive``, the ESC's estimate is fed along the axis while nothing is felt and
    backed off when wedged (``estac.control.adaptive``).
    """
    guarded = GuardedArm(arm, SafetyEnvelope(config.safety), task_frame)
    esc = ExtremumSeekingController(config.esc)
    search = None if config.search is None else SpiralSearch(config.search)
    adaptation = (None if config.adaptive is None
                  else ContactAdaptation(config.adaptive, config.sought_depth_m))
    seat = (None if config.adaptive is None else
            SeatTest(config.adaptive, config.seat_from_m, config.depth_uncertainty_m))
    source = StrainSource(tactile, strain_factory or config.strain_factory(), config.read_timeout_s)
    probe = Probe(source, guarded, config.sought_depth_m)
    samples: list[IterationSample] = []
    reason: StopReason | None = None
    backed_off = False
    t0_s: float | None = None
    t_pending_s: float | None = None  # time of the command the next objective judges
    try:
        while reason is None:
            seen = probe.observe()
            if isinstance(seen, StopReason):
                reason = guarded.halt(seen).reason
                break
            t0_s = seen.t_s if t0_s is None else t0_s
            t_s = seen.t_s - t0_s
            value = float(
                objective(seen.insertion_error_m, seen.strain_px, config.esc.strain_weight_m_per_px)
            )
            command, clamped = np.full(6, np.nan), False
            if not math.isfinite(value):
                reason = guarded.halt(StopReason.NON_FINITE).reason
            elif config.is_success(seen.insertion_error_m, seen.lateral_m):
                reason = guarded.halt(StopReason.SUCCESS).reason
            elif (seat is not None and seen.lateral_m <= config.safety.lateral_limit_m
                  and seat.seated(t_s, seen.strain_px, float(seen.theta_measured[_Y]),
                                  adaptation is not None and adaptation.backing_off)):
                reason = guarded.halt(StopReason.SEATED).reason
            elif t_s > config.timeout_s:
                reason = guarded.halt(StopReason.TIMEOUT).reason
            else:
                if t_pending_s is not None:
                    esc.update(t_pending_s, value)
                if adaptation is not None:
                    esc.shift(adaptation.shift(t_s, seen.strain_px, esc.theta_hat,
                                               seen.theta_measured))
                if search is None:
                    desired = esc.command(t_s)
                else:
                    offset = search.offset(t_s, esc.theta_hat, seen.strain_px,
                                           float(seen.theta_measured[1]),
                                           adaptation is None or adaptation.engaged)
                    esc.clip(*search.estimate_bounds(offset))
                    desired = esc.command(t_s) + offset
                verdict = guarded.servo(desired, seen.strain_px, seen.age_s)
                if verdict.allowed:
                    command, clamped = verdict.theta, verdict.clamped
                    t_pending_s = t_s
                else:
                    reason = verdict.reason
            state = esc.state
            record = IterationSample(
                t_s, seen.strain_px, seen.theta_measured, seen.insertion_error_m, value,
                state.theta_hat, command, clamped, state.highpass, state.lowpass,
                search is not None and search.searching,
            )  # fmt: skip
            samples.append(record)
            if callback is not None and callback(record) is False and reason is None:
                reason = guarded.halt(StopReason.CALLBACK).reason
        if reason in BACK_OFF_AFTER and config.back_off_m > 0.0:
            backed_off = guarded.retreat(config.back_off_m)
    finally:
        arm.stop()
    assert reason is not None
    log.info("insertion stopped: %s after %d frames", reason.value, len(samples))
    return InsertionResult.from_samples(reason, backed_off, samples)
