"""Strain from tracked corners: the paper's L_strain, deadband and abort flag."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from estac.core.strain_limits import StrainLimits
from estac.tactile.strain import StrainEstimator, StrainReading, strain_px
from estac.tactile.synthetic import make_gel_texture, press_and_wiggle_sequence, render_gel_frame
from estac.tactile.tracker import TrackingLost, patch_corners

C0 = patch_corners((240, 320))


@given(
    st.floats(-50, 50, allow_nan=False, allow_infinity=False),
    st.floats(-50, 50, allow_nan=False, allow_infinity=False),
)
def test_pure_shift_gives_twice_its_length(dx: float, dy: float) -> None:
    assert strain_px(C0 + np.array([dx, dy]), C0) == pytest.approx(2 * np.hypot(dx, dy))


def test_strain_is_the_norm_over_all_corners() -> None:
    corners = C0.copy()
    corners[2] += [3.0, 4.0]
    assert strain_px(corners, C0) == pytest.approx(5.0)


def test_strain_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        strain_px(np.zeros((3, 2)), C0)


@pytest.fixture(scope="module")
def texture() -> np.ndarray:
    return make_gel_texture(seed=11)


def frame_shifted(texture: np.ndarray, dx: float, dy: float, seed: int) -> np.ndarray:
    H = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])
    return render_gel_frame(texture, H, rng=np.random.default_rng(seed))


def test_deadband_and_abort_flag(texture: np.ndarray) -> None:
    estimator = StrainEstimator(frame_shifted(texture, 0, 0, 0))
    small = estimator.update(frame_shifted(texture, 0.6, 0.8, 1))  # raw 2 px
    assert isinstance(small, StrainReading)
    assert small.raw_strain_px == pytest.approx(2.0, abs=0.05)
    assert small.strain_px == 0.0 and not small.over_limit
    medium = estimator.update(frame_shifted(texture, 3.0, 4.0, 2))  # raw 10 px
    assert medium.strain_px == medium.raw_strain_px == pytest.approx(10.0, abs=0.05)
    assert not medium.over_limit
    large = estimator.update(frame_shifted(texture, 6.0, 6.0, 3))  # raw 16.97 px
    assert large.raw_strain_px == pytest.approx(2 * np.hypot(6, 6), abs=0.05)
    assert large.over_limit
    np.testing.assert_allclose(large.corners_px, C0 + 6.0, atol=0.05)
    with pytest.raises(dataclasses.FrozenInstanceError):
        large.strain_px = 0.0  # type: ignore[misc]


def test_strain_follows_ground_truth_through_a_press_and_wiggle() -> None:
    frames = list(press_and_wiggle_sequence(30, seed=8, max_corner_motion_px=11.0))
    estimator = StrainEstimator(frames[0].image)
    truths = []
    for frame in frames[1:]:
        reading = estimator.update(frame.image)
        truth_px = strain_px(frame.corners_px, C0)
        truths.append(truth_px)
        assert reading.raw_strain_px == pytest.approx(truth_px, abs=0.08)
        if truth_px < 2.9:
            assert reading.strain_px == 0.0
        elif truth_px > 3.1:
            assert reading.strain_px == reading.raw_strain_px
        if abs(truth_px - 15.0) > 0.1:
            assert reading.over_limit == (truth_px > 15.0)
    # the sequence crosses the deadband and the abort threshold
    assert min(truths) < 3.0 < 15.0 < max(truths)


def test_custom_thresholds_and_reset(texture: np.ndarray) -> None:
    limits = StrainLimits(deadband_px=1.0, abort_px=3.0)
    estimator = StrainEstimator(frame_shifted(texture, 0, 0, 0), limits=limits)
    moved = frame_shifted(texture, 0.6, 0.8, 1)
    reading = estimator.update(moved)
    assert reading.strain_px == pytest.approx(2.0, abs=0.05) and not reading.over_limit
    estimator.reset(moved)
    assert estimator.update(moved).raw_strain_px < 1e-3


def test_tracking_lost_propagates(texture: np.ndarray) -> None:
    estimator = StrainEstimator(frame_shifted(texture, 0, 0, 0))
    other = render_gel_frame(make_gel_texture(seed=12), np.eye(3), rng=np.random.default_rng(0))
    with pytest.raises(TrackingLost):
        estimator.update(other)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"deadband_px": -1.0}, "deadband_px"), ({"abort_px": 2.0}, "abort_px")],
)
def test_bad_thresholds_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        StrainLimits(**kwargs)
