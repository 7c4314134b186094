"""The paper's CMA-ES baseline: sample poses instead of wiggling (pycma).

Search variables z (6,): theta = z * [1, 1, 1, s, s, s] with the rotation scale s = 15, so one
step size (sigma0 = 0.3 mm) serves both; bounds +-0.05 m and +-15 deg on theta; population
12, diagonal covariance for the first 2 iterations, step-size adaptation OFF (the authors
found it grew the perturbations until the gel was at risk). Each candidate is reached by
small interpolated servo steps through the same ``GuardedArm`` as the ESC (so the same arena
clamps it); a move stops early when the strain passes 9 px, the envelope aborts the run at
15 px; at rest the objective 0.0004 L_strain + L_insertion is read. Success is the ESC's test
(L_insertion < 0.5 mm with the tip inside the arena's lateral bound, measured tip,
``InsertionConfig.is_success``), checked on every frame.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from estac.control.arm import Arm
from estac.control.insertion import (
    BACK_OFF_AFTER,
    InsertionConfig,
    Observation,
    Probe,
    StrainFactory,
    StrainSource,
)
from estac.control.objective import objective
from estac.control.safety import GuardedArm, SafetyEnvelope, StopReason
from estac.core.frames import TaskFrame
from estac.tactile.sensor import TactileSensor

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CmaConfig:
    """CMA-ES settings; depth, safety, timeouts and strain settings come from ``insertion``."""

    insertion: InsertionConfig
    sigma0: float = 0.0003  # initial (and, without adaptation, fixed) step size, search units
    popsize: int = 12
    diagonal_iterations: int = 2  # iterations with a diagonal covariance
    adapt_sigma: bool = False
    translation_bound_m: float = 0.05
    rotation_bound_rad: float = math.radians(15.0)
    rotation_scale: float = 15.0  # theta angle (rad) per search unit
    strain_weight_m_per_px: float = 0.0004  # objective = L_insertion + this * L_strain
    move_strain_limit_px: float = 9.0  # a move toward a candidate stops above this strain
    move_step_m: float = 0.0002  # interpolation step of a move, translation
    move_step_rad: float = 0.005  # interpolation step of a move, rotation
    settle_frames: int = 3  # frames held at the candidate before the objective is read
    max_evaluations: int = 1000
    seed: int = 1

    def __post_init__(self) -> None:
        for name in (
            "sigma0", "translation_bound_m", "rotation_bound_rad", "rotation_scale",
            "move_strain_limit_px", "move_step_m", "move_step_rad",
        ):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("popsize", "settle_frames", "max_evaluations", "seed"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.diagonal_iterations < 0:
            raise ValueError(f"diagonal_iterations must be >= 0, got {self.diagonal_iterations}")
        if not (math.isfinite(self.strain_weight_m_per_px) and self.strain_weight_m_per_px >= 0):
            raise ValueError("strain_weight_m_per_px must be finite and >= 0")

    def scale(self) -> NDArray:
        """theta per search unit (6,)."""
        return np.array([1.0, 1.0, 1.0] + [self.rotation_scale] * 3)

    def theta_bounds(self) -> NDArray:
        """|theta| bound per axis (6,)."""
        return np.array([self.translation_bound_m] * 3 + [self.rotation_bound_rad] * 3)


@dataclass(frozen=True)
class Evaluation:
    """A candidate's objective, read at rest, and where the tip was (for the success test)."""

    objective: float
    insertion_error_m: float
    lateral_m: float  # the measured tip's offset across the axis (``Observation.lateral_m``)


Evaluate = Callable[[NDArray], Evaluation | StopReason]  # theta (6,) -> at-rest reading or stop


@dataclass(frozen=True)
class CmaResult:
    reason: StopReason
    n_iterations: int  # populations told to CMA-ES
    theta: NDArray  # (N, 6) candidates evaluated
    objective: NDArray  # (N,)
    insertion_error_m: NDArray  # (N,)

    @property
    def success(self) -> bool:
        return self.reason.is_success

    @property
    def best_theta(self) -> NDArray | None:
        return None if not len(self.objective) else self.theta[int(np.argmin(self.objective))]


def cma_search(evaluate: Evaluate, config: CmaConfig) -> CmaResult:
    """Ask-evaluate-tell until success, a stop from ``evaluate`` or the evaluation budget.

    Pure apart from ``evaluate``: deterministic for a given seed and objective.
    """
    import cma

    scale = config.scale()
    bound_z = config.theta_bounds() / scale
    options = {
        "popsize": config.popsize,
        "AdaptSigma": config.adapt_sigma,
        "CMA_diagonal": config.diagonal_iterations,
        "bounds": [list(-bound_z), list(bound_z)],
        "seed": config.seed,
        "verbose": -9,
    }
    strategy = cma.CMAEvolutionStrategy(np.zeros(6), config.sigma0, options)
    thetas: list[NDArray] = []
    values: list[float] = []
    errors: list[float] = []
    reason: StopReason | None = None
    iterations = 0
    while reason is None:
        candidates = strategy.ask()
        population: list[float] = []
        for z in candidates:
            if len(values) >= config.max_evaluations:
                reason = StopReason.TIMEOUT
                break
            theta = np.asarray(z) * scale
            outcome = evaluate(theta)
            if isinstance(outcome, StopReason):
                reason = outcome
                break
            thetas.append(theta)
            values.append(outcome.objective)
            errors.append(outcome.insertion_error_m)
            population.append(outcome.objective)
            if config.insertion.is_success(outcome.insertion_error_m, outcome.lateral_m):
                reason = StopReason.SUCCESS
                break
        if reason is None:
            strategy.tell(candidates, population)
            iterations += 1
    return CmaResult(
        reason, iterations, np.reshape(thetas, (-1, 6)), np.array(values), np.array(errors)
    )


@dataclass
class _CandidateMover:
    """Reaches candidates through the guarded arm and reads the objective there at rest."""

    guarded: GuardedArm
    probe: Probe
    config: CmaConfig
    t0_s: float | None = None
    command: NDArray = field(default_factory=lambda: np.zeros(6))

    def __call__(self, theta_target: NDArray) -> Evaluation | StopReason:
        start = self.command
        delta = theta_target - start
        n_steps = max(
            1,
            math.ceil(np.max(np.abs(delta[:3])) / self.config.move_step_m),
            math.ceil(np.max(np.abs(delta[3:])) / self.config.move_step_rad),
        )
        seen: Observation | StopReason = StopReason.NON_FINITE
        for i in range(1, n_steps + 1):
            seen = self._step(start + delta * (i / n_steps))
            if isinstance(seen, StopReason):
                return seen
            if seen.strain_px > self.config.move_strain_limit_px:
                log.debug("move stopped at %.1f px", seen.strain_px)
                break
        for _ in range(self.config.settle_frames):
            seen = self._step(self.command)
            if isinstance(seen, StopReason):
                return seen
        value = float(
            objective(seen.insertion_error_m, seen.strain_px, self.config.strain_weight_m_per_px)
        )
        return Evaluation(value, seen.insertion_error_m, seen.lateral_m)

    def _step(self, theta_command: NDArray) -> Observation | StopReason:
        """One frame: observe, stop on success or time out, else servo toward the command."""
        seen = self.probe.observe()
        if isinstance(seen, StopReason):
            return self.guarded.halt(seen).reason
        self.t0_s = seen.t_s if self.t0_s is None else self.t0_s
        if self.config.insertion.is_success(seen.insertion_error_m, seen.lateral_m):
            return self.guarded.halt(StopReason.SUCCESS).reason
        if seen.t_s - self.t0_s > self.config.insertion.timeout_s:
            return self.guarded.halt(StopReason.TIMEOUT).reason
        verdict = self.guarded.servo(theta_command, seen.strain_px, seen.age_s)
        if not verdict.allowed:
            return verdict.reason
        self.command = verdict.theta
        return seen


def run_cma_baseline(
    arm: Arm,
    tactile: TactileSensor,
    config: CmaConfig,
    task_frame: TaskFrame,
    *,
    strain_factory: StrainFactory | None = None,
) -> CmaResult:
    """The CMA-ES baseline on the devices; the arm is stopped however this returns."""
    loop = config.insertion
    guarded = GuardedArm(arm, SafetyEnvelope(loop.safety), task_frame)
    source = StrainSource(tactile, strain_factory or loop.strain_factory(), loop.read_timeout_s)
    mover = _CandidateMover(guarded, Probe(source, guarded, loop.depth_m), config)
    try:
        result = cma_search(mover, config)
        if result.reason in BACK_OFF_AFTER and loop.back_off_m > 0.0:
            guarded.retreat(loop.back_off_m)
    finally:
        arm.stop()
    log.info("CMA-ES stopped: %s after %d candidates", result.reason.value, len(result.objective))
    return result
