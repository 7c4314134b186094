"""The controllers a trial can run, registered by name (``--controller NAME``).

- ``esc``: the paper's extremum seeking controller (``estac.control.insertion``);
- ``esc-search``: the same ESC with the spiral search on a stall (``estac.control.search``),
  beyond the paper;
- ``esc-adaptive``: esc-search with the feed while nothing is felt, the back-off when
  wedged or strained, rotation gains 6x the paper's, a faster search that holds where no
  face is felt and, from a start of uncertain depth, the seat test in place of the travel
  counted from the start (``estac.control.adaptive``), beyond the paper;
- ``cma``: the paper's CMA-ES baseline (``estac.control.cma_baseline``).

Each entry runs one insertion on an arm and a tactile sensor from the start pose of
``task_frame`` and returns why it stopped with the signals it logged; the arm is stopped
however it returns (each controller's own ``finally``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from numpy.typing import NDArray

from estac.control.adaptive import SEARCH, AdaptiveConfig, adaptive_esc
from estac.control.arm import Arm
from estac.control.cma_baseline import CmaConfig, run_cma_baseline
from estac.control.insertion import InsertionConfig, IterationSample, run_insertion
from estac.control.safety import StopReason
from estac.control.search import SearchConfig
from estac.core.frames import TaskFrame
from estac.core.registry import Registry
from estac.tactile.sensor import TactileSensor

SampleCallback = Callable[[IterationSample], bool | None]

ESC_SERIES = (
    "t_s", "strain_px", "theta_measured", "insertion_error_m", "objective", "theta_hat",
    "theta_command", "clamped", "highpass", "lowpass", "searching",
)


@dataclass(frozen=True)
class ControllerRun:
    reason: StopReason
    series: dict[str, NDArray]  # the logged signals, one entry per iteration


Controller = Callable[
    [Arm, TactileSensor, InsertionConfig, TaskFrame, SampleCallback], ControllerRun
]
CONTROLLERS: Registry[Controller] = Registry("controller")


@CONTROLLERS.register("esc")
def run_esc(
    arm: Arm, tactile: TactileSensor, config: InsertionConfig, task_frame: TaskFrame,
    callback: SampleCallback,
) -> ControllerRun:
    result = run_insertion(arm, tactile, config, task_frame, callback=callback)
    return ControllerRun(result.reason, {name: getattr(result, name) for name in ESC_SERIES})


@CONTROLLERS.register("esc-search")
def run_esc_search(
    arm: Arm, tactile: TactileSensor, config: InsertionConfig, task_frame: TaskFrame,
    callback: SampleCallback,
) -> ControllerRun:
    searching = dataclasses.replace(config, search=SearchConfig())
    return run_esc(arm, tactile, searching, task_frame, callback)


@CONTROLLERS.register("esc-adaptive")
def run_esc_adaptive(
    arm: Arm, tactile: TactileSensor, config: InsertionConfig, task_frame: TaskFrame,
    callback: SampleCallback,
) -> ControllerRun:
    adaptation = AdaptiveConfig()
    sought_m = config.depth_m + config.depth_uncertainty_m  # InsertionConfig.sought_depth_m
    adaptive = dataclasses.replace(config, esc=adaptive_esc(config.esc, adaptation),
                                   search=SEARCH, adaptive=adaptation,
                                   safety=config.safety.reaching(sought_m))
    return run_esc(arm, tactile, adaptive, task_frame, callback)


@CONTROLLERS.register("cma")
def run_cma(
    arm: Arm, tactile: TactileSensor, config: InsertionConfig, task_frame: TaskFrame,
    callback: SampleCallback,
) -> ControllerRun:
    """The CMA-ES baseline; it reports per candidate, not per tactile frame (no callback)."""
    cma_config = CmaConfig(config)
    cma = run_cma_baseline(arm, tactile, cma_config, task_frame)
    strain_px = (cma.objective - cma.insertion_error_m) / cma_config.strain_weight_m_per_px
    series = {"theta": cma.theta, "objective": cma.objective,
              "insertion_error_m": cma.insertion_error_m, "strain_px": strain_px}
    return ControllerRun(cma.reason, series)
