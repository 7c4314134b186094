"""The felt approach to a vision start (``estac.control.approach``), on the fake flat face."""

from __future__ import annotations

import numpy as np
import pytest
from control_fakes import DecodingStrain, FakeArm, FakeTactile, HoleWorld

from estac.control.approach import ApproachStopped, ContactGuard, feel_to_start
from estac.control.insertion import StrainSource
from estac.control.safety import GuardedArm, SafetyEnvelope
from estac.core.frames import TaskFrame, theta_to_matrix

GUARD = ContactGuard()
STIFF_GEL_PX_PER_M = 30000.0  # a 0.2 mm press reads 6 px, over the 3 px dead band


def _theta_y(y_m: float) -> np.ndarray:
    return np.array([0.0, y_m, 0.0, 0.0, 0.0, 0.0])


def _felt(too_deep_m: float, **tactile_options) -> tuple[object, HoleWorld, FakeArm, FakeTactile]:
    """Approach a start planned ``too_deep_m`` past a flat face (the hole far to the side)."""
    world = HoleWorld(x_hole_m=0.02, gel_px_per_m=STIFF_GEL_PX_PER_M)
    planned = TaskFrame(world.frame.T_base_task @ theta_to_matrix(_theta_y(too_deep_m)),
                        world.frame.T_task_tcp0)
    arm, tactile = FakeArm(world), FakeTactile(world, **tactile_options)
    with arm, tactile:
        guarded = GuardedArm(arm, SafetyEnvelope(), planned)
        guarded.approach(_theta_y(-GUARD.guard_m), 0.005)  # the caller's move to the guard
        source = StrainSource(tactile, DecodingStrain, read_timeout_s=1.0)
        try:
            felt = feel_to_start(guarded, source, GUARD)
        finally:
            arm.stop()
    return felt, world, arm, tactile


def test_a_start_estimated_too_deep_stops_one_step_short_of_the_face() -> None:
    felt, world, arm, tactile = _felt(too_deep_m=0.002)
    assert felt.felt_y_m == pytest.approx(-0.0018, abs=1e-9)  # the first step past the face
    assert felt.start_y_m == pytest.approx(-0.002, abs=1e-9)  # the one before: on the face
    assert felt.strain_px == pytest.approx(6.0, abs=0.1)
    assert max(tactile.strain_px_sent) < 7.0  # never pressed more than one step
    assert world.theta_command[1] == pytest.approx(0.0, abs=1e-9)  # on the face (world y = 0)
    assert felt.frames == tactile.n_frames == 17
    assert arm.calls.count("move_to") == 1 + 16 + 1  # to the guard, 16 steps, one back


def test_a_start_clear_of_the_face_is_reached_unchanged() -> None:
    felt, world, _, tactile = _felt(too_deep_m=-0.001)  # the planned start 1 mm in front
    assert felt.felt_y_m is None and felt.start_y_m == 0.0 and felt.strain_px == 0.0
    assert felt.frames == tactile.n_frames == round(GUARD.guard_m / GUARD.step_m) + 1
    assert world.theta_command[1] == pytest.approx(-0.001, abs=1e-9)
    assert max(tactile.strain_px_sent) == 0.0


def test_a_tactile_sensor_that_stops_sending_stops_the_approach() -> None:
    with pytest.raises(ApproachStopped, match="sensor_timeout"):
        _felt(too_deep_m=0.002, frames_before_silence=3)


@pytest.mark.parametrize(("field", "value"), [
    ("guard_m", 0.0), ("step_m", float("nan")), ("speed_m_s", -1.0), ("step_m", 0.01),
])
def test_guard_validation_names_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        ContactGuard(**{field: value})
