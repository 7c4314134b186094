"""The safety envelope: properties over arbitrary inputs, each stop reason, the guarded arm."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estac.control.safety import (
    ARENA_PAST_DEPTH_M,
    GuardedArm,
    SafetyConfig,
    SafetyEnvelope,
    StopReason,
)
from estac.core.frames import TaskFrame

CONFIG = SafetyConfig()
LOWER, UPPER = CONFIG.arena()
STEP = CONFIG.step_limit()

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
wild = st.one_of(st.floats(-1.0, 1.0), any_float)
vec6 = st.lists(wild, min_size=6, max_size=6).map(np.array)
near6 = st.lists(st.floats(-0.02, 0.02), min_size=6, max_size=6).map(np.array)
strain = st.one_of(st.floats(0.0, 20.0), any_float)
age = st.one_of(st.floats(0.0, 1.0), any_float)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(vec6, st.one_of(near6, vec6), strain, age), min_size=1, max_size=12))
def test_no_allowed_command_leaves_the_arena_or_the_step_limit(steps):
    envelope = SafetyEnvelope(CONFIG)
    previous = None
    for command, measured, strain_px, age_s in steps:
        verdict = envelope.check(command, measured, strain_px, age_s)
        if not verdict.allowed:
            assert verdict.theta is None
            assert envelope.check(np.zeros(6), np.zeros(6), 0.0, 0.0).reason is verdict.reason
            return
        theta = verdict.theta
        assert np.all(np.isfinite(theta))
        assert np.all(theta >= LOWER) and np.all(theta <= UPPER)
        reference = measured if previous is None else previous
        if np.all((reference >= LOWER) & (reference <= UPPER)):
            assert np.all(np.abs(theta - reference) <= STEP + 1e-12)
        previous = theta


@settings(max_examples=200, deadline=None)
@given(vec6, vec6, strain, age)
def test_non_finite_input_never_allows_a_command(command, measured, strain_px, age_s):
    values = np.concatenate([command, measured, [strain_px, age_s]])
    verdict = SafetyEnvelope(CONFIG).check(command, measured, strain_px, age_s)
    if not np.all(np.isfinite(values)):
        assert verdict.reason is StopReason.NON_FINITE


@pytest.mark.parametrize(
    ("measured_mm", "strain_px", "age_s", "reason"),
    [
        (0.0, 15.5, 0.1, StopReason.STRAIN_LIMIT),
        (0.0, 2.0, 0.6, StopReason.STALE_SENSOR),
        (5.5, 2.0, 0.1, StopReason.FOLLOWING_ERROR),
        (0.0, math.nan, 0.1, StopReason.NON_FINITE),
    ],
)
def test_each_limit_stops(measured_mm, strain_px, age_s, reason):
    envelope = SafetyEnvelope(CONFIG)
    assert envelope.check(np.zeros(6), np.zeros(6), 0.0, 0.0).allowed
    measured = np.array([measured_mm * 1e-3, 0, 0, 0, 0, 0])
    assert envelope.check(np.zeros(6), measured, strain_px, age_s).reason is reason
    assert envelope.stop_reason is reason


def test_within_limits_passes_unchanged_and_clamps_otherwise():
    envelope = SafetyEnvelope(CONFIG)
    command = np.array([0.0005, 0.0008, -0.0003, 0.01, -0.01, 0.0])
    verdict = envelope.check(command, np.zeros(6), 14.9, 0.49)
    assert verdict.allowed and not verdict.clamped
    np.testing.assert_array_equal(verdict.theta, command)
    far = np.array([0.5, 0.5, 0.5, 1.0, 1.0, 1.0])
    verdict = envelope.check(far, command, 0.0, 0.0)
    assert verdict.clamped
    np.testing.assert_allclose(verdict.theta, command + STEP)


@pytest.mark.parametrize(
    ("field", "value"),
    [("strain_limit_px", 0.0), ("insertion_min_m", 0.01), ("max_step_m", math.inf)],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        SafetyConfig(**{field: value})


def test_the_arena_for_a_depth_keeps_the_authors_and_reaches_past_deeper_parts():
    assert SafetyConfig.for_depth(0.020) == SafetyConfig()  # 25 mm reach 20 mm and more
    deep = SafetyConfig.for_depth(0.02575)  # L1 (24 mm) from a 1.75 mm stand-off
    assert deep.insertion_max_m == pytest.approx(0.02575 + ARENA_PAST_DEPTH_M)
    assert replace(deep, insertion_max_m=SafetyConfig().insertion_max_m) == SafetyConfig()
    assert SafetyConfig.for_depth(0.03, strain_limit_px=9.0).strain_limit_px == 9.0


class RecordingArm:
    """Just enough of an arm to see what the guard sends."""

    def __init__(self, pose=None):
        self.pose = np.array([0.4, 0.1, 0.3, 0.0, 3.1, 0.0]) if pose is None else pose
        self.calls: list[tuple[str, object]] = []

    def tcp_pose(self):
        return self.pose.copy()

    def servo(self, pose):
        self.calls.append(("servo", pose))

    def stop(self):
        self.calls.append(("stop", None))

    def move_to(self, pose, speed_m_s):
        self.calls.append(("move_to", (pose, speed_m_s)))


def _guarded(arm):
    frame = TaskFrame.from_start_pose(arm.tcp_pose(), np.array([0.0, 0.0, -1.0]))
    return GuardedArm(arm, SafetyEnvelope(CONFIG), frame)


def test_guarded_arm_servos_only_allowed_commands():
    arm = RecordingArm()
    guarded = _guarded(arm)
    np.testing.assert_allclose(guarded.measure(), np.zeros(6), atol=1e-12)
    verdict = guarded.servo(np.array([0.0, 0.0005, 0, 0, 0, 0]), 0.0, 0.0)
    assert verdict.allowed
    kind, pose = arm.calls[-1]
    assert kind == "servo"
    np.testing.assert_allclose(pose[:3], arm.pose[:3] + np.array([0.0, 0.0, -0.0005]), atol=1e-12)
    with pytest.raises(RuntimeError, match="measure"):
        guarded.servo(np.zeros(6), 0.0, 0.0)  # no fresh measurement: refused
    guarded.measure()
    assert guarded.servo(np.zeros(6), 16.0, 0.0).reason is StopReason.STRAIN_LIMIT
    assert arm.calls[-1] == ("stop", None)
    guarded.measure()
    assert not guarded.servo(np.zeros(6), 0.0, 0.0).allowed  # latched
    assert [kind for kind, _ in arm.calls].count("servo") == 1


def test_retreat_moves_back_along_insertion_and_refuses_bad_measurements():
    arm = RecordingArm()
    guarded = _guarded(arm)
    assert guarded.retreat(0.003)
    kind, (pose, speed_m_s) = arm.calls[-1]
    assert kind == "move_to" and speed_m_s == CONFIG.retreat_speed_m_s
    np.testing.assert_allclose(pose[:3], arm.pose[:3] + np.array([0.0, 0.0, 0.003]), atol=1e-12)
    arm.pose = np.full(6, np.nan)
    assert not guarded.retreat(0.003)
    assert arm.calls[-1] == ("stop", None)


def test_approach_moves_only_within_the_corridor_above_the_start():
    arm = RecordingArm()
    guarded = _guarded(arm)
    above = np.array([0.0, -0.05, 0.0, 0.0, 0.0, 0.0])  # 50 mm back along the axis
    assert guarded.approach(above, 0.02).allowed
    kind, (pose, speed_m_s) = arm.calls[-1]
    assert kind == "move_to" and speed_m_s == 0.02
    np.testing.assert_allclose(pose[:3], arm.pose[:3] + np.array([0.0, 0.0, 0.05]), atol=1e-12)
    assert guarded.approach(np.zeros(6), 0.01).allowed


@pytest.mark.parametrize(
    ("target", "speed_m_s", "reason"),
    [
        ([0.0, 0.001, 0, 0, 0, 0], 0.01, StopReason.APPROACH_REFUSED),  # deeper than the start
        ([0.0, -0.3, 0, 0, 0, 0], 0.01, StopReason.APPROACH_REFUSED),  # too far back
        ([0.02, -0.05, 0, 0, 0, 0], 0.01, StopReason.APPROACH_REFUSED),  # off the axis
        ([0.0, -0.05, 0, 0, 0, 0], 0.5, StopReason.APPROACH_REFUSED),  # too fast
        ([0.0, math.nan, 0, 0, 0, 0], 0.01, StopReason.NON_FINITE),
    ],
)
def test_approach_refusals_stop_the_arm_and_latch(target, speed_m_s, reason):
    arm = RecordingArm()
    guarded = _guarded(arm)
    assert guarded.approach(np.array(target, dtype=float), speed_m_s).reason is reason
    assert arm.calls[-1] == ("stop", None)
    assert not guarded.approach(np.zeros(6), 0.01).allowed
    assert not any(kind == "move_to" for kind, _ in arm.calls)
