"""The homography tracker against exact synthetic ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from estac.tactile.synthetic import make_gel_texture, press_and_wiggle_sequence, render_gel_frame
from estac.tactile.tracker import (
    HomographyTracker,
    TrackingLost,
    apply_homography,
    homography_from_corners,
    patch_corners,
)

SHAPE = (240, 320)


@pytest.fixture(scope="module")
def texture() -> np.ndarray:
    return make_gel_texture(seed=3)


@pytest.fixture(scope="module")
def template(texture: np.ndarray) -> np.ndarray:
    return render_gel_frame(texture, np.eye(3), rng=np.random.default_rng(0))


def shift(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def shifted_corners(dx: float, dy: float) -> np.ndarray:
    return patch_corners(SHAPE) + np.array([dx, dy])


def corner_rmse_px(corners: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((corners - truth) ** 2, axis=1))))


def test_patch_is_the_frame_minus_ten_percent_margins(template: np.ndarray) -> None:
    tracker = HomographyTracker(template)
    expected = [[32, 24], [288, 24], [288, 216], [32, 216]]
    np.testing.assert_allclose(tracker.corners0, expected)
    np.testing.assert_allclose(tracker.update(template), expected, atol=1e-6)


def test_homography_from_corners_maps_the_corners() -> None:
    c0 = patch_corners(SHAPE)
    c1 = c0 + np.array([[1.5, -2.0], [0.3, 0.7], [-4.0, 2.2], [0.0, 1.0]])
    np.testing.assert_allclose(apply_homography(homography_from_corners(c0, c1), c0), c1)


@pytest.mark.parametrize("dx, dy", [(0.37, -0.21), (2.5, 1.25), (-5.0, 3.0)])
def test_pure_shift_is_recovered_clean(texture: np.ndarray, dx: float, dy: float) -> None:
    template = render_gel_frame(texture, np.eye(3), noise_sigma=0, jpeg_quality=None)
    frame = render_gel_frame(texture, shift(dx, dy), noise_sigma=0, jpeg_quality=None)
    corners = HomographyTracker(template).update(frame)
    truth = shifted_corners(dx, dy)
    assert np.abs(corners - truth).max() < 0.03


@pytest.mark.parametrize(
    ("noise_sigma", "jpeg_quality", "median_limit_px"), [(0.0, None, 0.01), (2.0, 90, 0.02)]
)
def test_press_and_wiggle_accuracy(
    noise_sigma: float, jpeg_quality: int | None, median_limit_px: float
) -> None:
    frames = list(
        press_and_wiggle_sequence(40, seed=5, noise_sigma=noise_sigma, jpeg_quality=jpeg_quality)
    )
    tracker = HomographyTracker(frames[0].image)
    errors = [corner_rmse_px(tracker.update(f.image), f.corners_px) for f in frames[1:]]
    assert np.median(errors) <= median_limit_px
    assert np.max(errors) < 3 * median_limit_px


_TEXTURE = make_gel_texture(seed=21)
_TEMPLATE = render_gel_frame(_TEXTURE, np.eye(3), noise_sigma=0, jpeg_quality=None)


@settings(max_examples=12, deadline=None)
@given(
    arrays(np.float64, (4, 2), elements=st.floats(-5.5, 5.5)),
    st.floats(0.85, 1.15),
    st.floats(-15, 15),
)
def test_any_corner_motion_within_range_is_recovered(
    motion: np.ndarray, gain: float, bias: float
) -> None:
    """Random corner displacements (each up to ~7.8 px) under random LED gain and bias."""
    c0 = patch_corners(SHAPE)
    H = homography_from_corners(c0, c0 + motion)
    frame = render_gel_frame(_TEXTURE, H, gain=gain, bias=bias, rng=np.random.default_rng(0))
    corners = HomographyTracker(_TEMPLATE).update(frame)
    assert np.abs(corners - (c0 + motion)).max() < 0.06


@pytest.mark.parametrize("trial", range(4))
def test_eight_px_inter_frame_corner_motion(
    texture: np.ndarray, template: np.ndarray, trial: int
) -> None:
    """One jump, each corner 8 px in its own direction (shift, rotation and perspective)."""
    rng = np.random.default_rng(trial)
    directions = rng.normal(size=(4, 2)) if trial % 2 else np.tile(rng.normal(size=2), (4, 1))
    motion = 8.0 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    c0 = patch_corners(SHAPE)
    frame = render_gel_frame(texture, homography_from_corners(c0, c0 + motion), rng=rng)
    corners = HomographyTracker(template).update(frame)
    assert np.abs(corners - (c0 + motion)).max() < 0.06


def test_pyramid_extends_the_range_beyond_one_level(
    texture: np.ndarray, template: np.ndarray
) -> None:
    """A 14 px jump: three levels recover it, one level does not (so the pyramid matters)."""
    frame = render_gel_frame(texture, shift(12.0, -7.2), rng=np.random.default_rng(1))
    corners = HomographyTracker(template, levels=3).update(frame)
    assert np.abs(corners - shifted_corners(12.0, -7.2)).max() < 0.06
    with pytest.raises(TrackingLost):
        HomographyTracker(template, levels=1).update(frame)


@pytest.mark.parametrize("jump_px", [(8.0, 0.0), (12.0, -7.2)])
def test_a_jump_after_slow_frames_is_recovered(
    texture: np.ndarray, template: np.ndarray, jump_px: tuple[float, float]
) -> None:
    """Slow frames are registered at full resolution alone; a sudden jump beyond that
    level's reach afterwards must still be found (the pyramid takes over)."""
    rng = np.random.default_rng(4)
    tracker = HomographyTracker(template)
    for k in range(1, 6):  # 0.3 px a frame: the full resolution alone
        corners = tracker.update(render_gel_frame(texture, shift(0.3 * k, 0.0), rng=rng))
        assert np.abs(corners - shifted_corners(0.3 * k, 0.0)).max() < 0.06
    dx, dy = 1.5 + jump_px[0], jump_px[1]
    corners = tracker.update(render_gel_frame(texture, shift(dx, dy), rng=rng))
    assert np.abs(corners - shifted_corners(dx, dy)).max() < 0.06
    corners = tracker.update(render_gel_frame(texture, shift(dx + 0.3, dy), rng=rng))
    assert np.abs(corners - shifted_corners(dx + 0.3, dy)).max() < 0.06


def test_slow_frames_skip_the_pyramid(
    texture: np.ndarray, template: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(5)
    tracker = HomographyTracker(template)
    tracker.update(render_gel_frame(texture, shift(0.2, 0.1), rng=rng))  # the first: pyramid
    downsampled = []
    monkeypatch.setattr(cv2, "pyrDown", lambda image: downsampled.append(image) or image[::2, ::2])
    for k in range(2, 6):
        corners = tracker.update(render_gel_frame(texture, shift(0.2 * k, 0.1), rng=rng))
        assert np.abs(corners - shifted_corners(0.2 * k, 0.1)).max() < 0.06
    assert downsampled == []


@pytest.mark.parametrize("dx", [20.0, 24.0, 40.0])
def test_out_of_range_jump_is_lost_or_right_never_garbage(
    texture: np.ndarray, template: np.ndarray, dx: float
) -> None:
    frame = render_gel_frame(texture, shift(dx, -0.6 * dx), rng=np.random.default_rng(2))
    try:
        corners = HomographyTracker(template).update(frame)
    except TrackingLost:
        return
    assert np.abs(corners - shifted_corners(dx, -0.6 * dx)).max() < 0.1


def test_illumination_gain_and_bias_drift(texture: np.ndarray, template: np.ndarray) -> None:
    tracker = HomographyTracker(template)
    rng = np.random.default_rng(2)
    c0 = patch_corners(SHAPE)
    for k, (gain, bias) in enumerate([(0.95, 4.0), (0.88, 9.0), (0.8, 15.0), (1.15, -12.0)]):
        H = shift(0.4 * k, -0.3 * k)
        frame = render_gel_frame(texture, H, gain=gain, bias=bias, rng=rng)
        assert np.abs(tracker.update(frame) - apply_homography(H, c0)).max() < 0.05


def test_pre_blur_option_tracks_too(texture: np.ndarray, template: np.ndarray) -> None:
    frame = render_gel_frame(texture, shift(1.3, -0.4), rng=np.random.default_rng(8))
    corners = HomographyTracker(template, blur_sigma_px=1.0).update(frame)
    assert np.abs(corners - shifted_corners(1.3, -0.4)).max() < 0.05


def test_bgr_template_and_frames_are_converted(texture: np.ndarray, template: np.ndarray) -> None:
    frame = render_gel_frame(texture, shift(1.0, 0.5), rng=np.random.default_rng(4))
    tracker = HomographyTracker(cv2.cvtColor(template, cv2.COLOR_GRAY2BGR))
    corners = tracker.update(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    assert np.abs(corners - shifted_corners(1.0, 0.5)).max() < 0.05


def test_unrelated_frame_raises_tracking_lost_and_keeps_state(
    texture: np.ndarray, template: np.ndarray
) -> None:
    tracker = HomographyTracker(template)
    rng = np.random.default_rng(5)
    good = render_gel_frame(texture, shift(1.0, 0.0), rng=rng)
    first = tracker.update(good)
    other = render_gel_frame(make_gel_texture(seed=99), np.eye(3), rng=rng)
    with pytest.raises(TrackingLost):
        tracker.update(other)
    np.testing.assert_allclose(apply_homography(tracker.homography, tracker.corners0), first)
    assert np.abs(tracker.update(good) - first).max() < 1e-3


@pytest.mark.parametrize("kind", ["nan", "black", "saturated"])
def test_degenerate_frame_raises_tracking_lost_not_nan(template: np.ndarray, kind: str) -> None:
    frame = template.astype(np.float32)
    if kind == "nan":
        frame[100:140, 100:200] = np.nan
    else:
        frame[:] = 0.0 if kind == "black" else 255.0
    with pytest.raises(TrackingLost):
        HomographyTracker(template).update(frame)


def test_reset_starts_over(texture: np.ndarray, template: np.ndarray) -> None:
    tracker = HomographyTracker(template)
    moved = render_gel_frame(texture, shift(3.0, 0.0), rng=np.random.default_rng(6))
    tracker.update(moved)
    tracker.reset(moved)
    np.testing.assert_allclose(tracker.update(moved), patch_corners(SHAPE), atol=1e-6)


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((240, 319), np.uint8),
        np.zeros((120, 160), np.uint8),
        np.zeros((240, 320, 4), np.uint8),
        np.zeros(320, np.uint8),
    ],
)
def test_wrong_frame_shape_names_the_expected_shape(template: np.ndarray, frame) -> None:
    with pytest.raises(ValueError, match=r"\(240, 320\)"):
        HomographyTracker(template).update(frame)


def test_wrong_frame_dtype_is_a_value_error(template: np.ndarray) -> None:
    with pytest.raises(ValueError, match="dtype"):
        HomographyTracker(template).update(template.astype(np.int64))


@pytest.mark.parametrize(
    "kwargs, field",
    [({"margin": 0.6}, "margin"), ({"levels": 0}, "levels"), ({"tolerance_px": 0}, "tolerance")],
)
def test_bad_options_name_the_field(template: np.ndarray, kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        HomographyTracker(template, **kwargs)


def test_textureless_template_is_rejected_and_keeps_the_tracker(template: np.ndarray) -> None:
    with pytest.raises(ValueError, match="texture"):
        HomographyTracker(np.full(SHAPE, 128, np.uint8))
    tracker = HomographyTracker(template)
    with pytest.raises(ValueError, match="texture"):
        tracker.reset(np.full((120, 160), 128, np.uint8))
    np.testing.assert_allclose(tracker.update(template), patch_corners(SHAPE), atol=1e-6)
