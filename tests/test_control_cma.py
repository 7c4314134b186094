"""The CMA-ES baseline: the search on an analytic objective, and on the fake world's devices."""

from __future__ import annotations

import numpy as np
import pytest
from control_fakes import (
    BesideTheHoleArm,
    DecodingStrain,
    FakeArm,
    FakeTactile,
    HoleWorld,
    task_frame,
)

from estac.control.cma_baseline import CmaConfig, Evaluation, cma_search, run_cma_baseline
from estac.control.insertion import InsertionConfig
from estac.control.safety import StopReason

pytest.importorskip("cma")

TARGET = np.array([0.0004, 0.001, -0.0003, 0.01, -0.01, 0.005])


def lateral_m(theta: np.ndarray) -> float:
    """The candidate's offset across the axis from the start (theta = 0)."""
    return float(np.max(np.abs(theta[[0, 2]])))


def analytic(theta: np.ndarray) -> Evaluation:
    """A tip-to-goal distance in metres (angles weighted 1 cm per rad) as both terms."""
    error_m = float(
        np.linalg.norm(theta[:3] - TARGET[:3]) + 0.01 * np.sum(np.abs(theta[3:] - TARGET[3:]))
    )
    return Evaluation(error_m, error_m, lateral_m(theta))


def config(**kwargs) -> CmaConfig:
    return CmaConfig(InsertionConfig(depth_m=0.002), **kwargs)


def test_search_reaches_the_goal_of_an_analytic_objective():
    start_m = analytic(np.zeros(6)).insertion_error_m
    result = cma_search(analytic, config())
    assert start_m > 0.001
    assert result.reason is StopReason.SUCCESS
    assert result.insertion_error_m[-1] < 0.0005
    assert result.n_iterations >= 1  # it had to learn, not just sample once
    again = cma_search(analytic, config())
    np.testing.assert_array_equal(again.theta, result.theta)  # seeded: reproducible


def test_candidates_respect_the_bounds_and_the_rotation_scale():
    cfg = config(max_evaluations=48)
    seen = []

    def far_goal(theta):
        seen.append(theta)
        # pulls every axis to +1
        return Evaluation(float(np.sum(np.abs(theta - 1.0))), 1.0, lateral_m(theta))

    result = cma_search(far_goal, cfg)
    assert result.reason is StopReason.TIMEOUT and len(result.objective) == 48
    thetas = np.array(seen)
    assert np.all(np.abs(thetas) <= cfg.theta_bounds() + 1e-12)
    # with sigma fixed at 0.3 mm, the angles spread 15x as far as the positions
    spread = thetas[:12].std(axis=0)
    assert 5.0 < spread[3:].mean() / spread[:3].mean() < 45.0


def test_a_stop_from_the_evaluation_ends_the_search():
    calls = []

    def stops_at_fifth(theta):
        calls.append(theta)
        return StopReason.STRAIN_LIMIT if len(calls) == 5 else analytic(theta)

    result = cma_search(stops_at_fifth, config())
    assert result.reason is StopReason.STRAIN_LIMIT
    assert len(result.objective) == 4 and result.n_iterations == 0


def test_full_depth_beside_the_start_is_no_success():
    """Every candidate at full depth, but 49.8 mm beside the start: outside the arena's
    lateral bound that is not the hole, so the search runs out of evaluations."""
    result = cma_search(lambda theta: Evaluation(0.0, 0.0, 0.0498), config(max_evaluations=24))
    assert result.reason is StopReason.TIMEOUT and len(result.objective) == 24


def run(world: HoleWorld, tactile: FakeTactile | None = None, arm: FakeArm | None = None):
    arm = arm or FakeArm(world)
    tactile = tactile or FakeTactile(world)
    cfg = CmaConfig(InsertionConfig(depth_m=world.depth_m, timeout_s=300.0))
    with arm, tactile:
        result = run_cma_baseline(arm, tactile, cfg, task_frame(), strain_factory=DecodingStrain)
    return result, arm


def test_on_the_devices_it_inserts_a_nearly_aligned_peg():
    world = HoleWorld(x_hole_m=0.0002, depth_m=0.002)
    result, arm = run(world)
    assert result.reason is StopReason.SUCCESS
    assert abs(world.theta_tip[1] - world.depth_m) < 0.0005
    assert arm.calls[-1] == "stop"


def test_on_the_devices_full_depth_beside_the_start_is_no_success():
    world = HoleWorld(x_hole_m=0.0002, depth_m=0.002)
    result, arm = run(world, arm=BesideTheHoleArm(world, 0.0498, after=5))
    assert result.reason is StopReason.FOLLOWING_ERROR  # the envelope saw the jump
    assert "move_to" in arm.calls and arm.calls[-1] == "stop"  # backed off, stopped


def test_on_the_devices_strain_above_the_limit_aborts_and_backs_off():
    world = HoleWorld(x_hole_m=0.008, chamfer_m=0.0, gel_px_per_m=60_000.0)
    result, arm = run(world)
    assert result.reason is StopReason.STRAIN_LIMIT
    assert "move_to" in arm.calls and arm.calls[-1] == "stop"


def test_on_the_devices_a_silent_sensor_stops_the_run():
    world = HoleWorld()
    result, arm = run(world, FakeTactile(world, frames_before_silence=15))
    assert result.reason is StopReason.SENSOR_TIMEOUT
    assert arm.calls[-1] == "stop" and "move_to" not in arm.calls


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="sigma0"):
        config(sigma0=0.0)
    with pytest.raises(ValueError, match="popsize"):
        config(popsize=0)
