"""The synthetic GelSight renderer: exact ground truth, determinism, sensor effects."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from estac.tactile.synthetic import (
    head_mask,
    jpeg_dc_step,
    make_gel_texture,
    make_noise_field,
    press_and_wiggle_sequence,
    render_gel_frame,
    spline_coefficients,
    warp_texture,
)
from estac.tactile.tracker import apply_homography, patch_corners


def test_texture_is_deterministic_and_seeded() -> None:
    a, b, c = make_gel_texture(1), make_gel_texture(1), make_gel_texture(2)
    assert a.dtype == np.float32 and a.shape == (240, 320)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 5.0
    assert 20.0 <= a.min() and a.max() <= 230.0 and a.std() > 15.0


def test_contact_mask_changes_the_texture() -> None:
    pressed = make_gel_texture(1)
    untouched = make_gel_texture(1, contact=np.zeros((240, 320)))
    inside = head_mask() > 0.99
    assert (pressed - untouched)[inside].mean() > 10.0
    with pytest.raises(ValueError, match="contact"):
        make_gel_texture(1, contact=np.zeros((10, 10)))


def test_precomputed_spline_renders_the_same_frame() -> None:
    texture = make_gel_texture(6)
    H = np.array([[1.002, 0.001, 0.7], [-0.001, 0.998, -1.3], [1e-6, 0.0, 1.0]])
    np.testing.assert_array_equal(
        warp_texture(texture, H, spline=spline_coefficients(texture)), warp_texture(texture, H)
    )
    with pytest.raises(ValueError, match="spline"):
        warp_texture(texture, H, spline=np.zeros((4, 4)))


def test_integer_shift_moves_pixels_exactly() -> None:
    texture = make_gel_texture(4)
    H = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 3.0], [0.0, 0.0, 1.0]])
    moved = warp_texture(texture, H)
    np.testing.assert_allclose(moved[3:, 2:], texture[:-3, :-2], atol=1e-4)


def test_subpixel_warp_matches_an_analytic_texture() -> None:
    """A smooth analytic pattern warped by 0.3 px: the spline sampling error is < 1e-4 px."""
    y, x = np.mgrid[0:240, 0:320].astype(np.float64)
    period = 40.0
    texture = 120 + 50 * np.cos(2 * np.pi * x / period) * np.cos(2 * np.pi * y / period)
    H = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, -0.2], [0.0, 0.0, 1.0]])
    expected = 120 + 50 * np.cos(2 * np.pi * (x - 0.3) / period) * np.cos(
        2 * np.pi * (y + 0.2) / period
    )
    inner = np.s_[10:-10, 10:-10]
    # 1e-3 grey levels at a slope of up to 50 * 2 pi / 40 grey levels per px
    assert np.abs(warp_texture(texture, H) - expected)[inner].max() < 1e-3 * 50 * 2 * np.pi / 40


def test_render_applies_gain_bias_noise_and_jpeg() -> None:
    texture = make_gel_texture(5)
    clean = render_gel_frame(texture, np.eye(3), noise_sigma=0, jpeg_quality=None)
    assert clean.dtype == np.uint8
    np.testing.assert_array_equal(clean, np.rint(texture).astype(np.uint8))
    drifted = render_gel_frame(
        texture, np.eye(3), gain=0.8, bias=10.0, noise_sigma=0, jpeg_quality=None
    )
    assert np.abs(drifted.astype(float) - (0.8 * texture + 10.0)).max() <= 0.5
    noisy = render_gel_frame(texture, np.eye(3), rng=np.random.default_rng(0))
    residual = noisy.astype(float) - texture
    assert 1.5 < residual.std() < 3.5  # sigma 2 plus JPEG q90
    with pytest.raises(ValueError, match="rng"):
        render_gel_frame(texture, np.eye(3))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        render_gel_frame(texture, np.eye(2), noise_sigma=0)


@pytest.mark.parametrize("quality", [80, 95])
def test_reduced_jpeg_is_opencvs_eighth_scale_decode(quality: int) -> None:
    """The GelSight Mini's frames are 1/8 decodes of a JPEG eight times their size: each
    pixel is its 8x8 block's mean, quantised; the detail inside the blocks leaves no trace."""
    means = np.random.default_rng(3).integers(40, 216, (30, 40)).astype(np.float32)
    checker = np.where(np.indices((8, 8)).sum(axis=0) % 2 == 0, 24, -24)  # zero mean per block
    full = (np.kron(means, np.ones((8, 8))) + np.tile(checker, (30, 40))).astype(np.uint8)
    ok, encoded = cv2.imencode(".jpg", full, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    decoded = cv2.imdecode(encoded, cv2.IMREAD_REDUCED_GRAYSCALE_8)
    reduced = render_gel_frame(
        means, np.eye(3), noise_sigma=0, jpeg_quality=quality, jpeg_reduced=True, fast=True
    )
    np.testing.assert_array_equal(reduced, decoded)
    # what it stands for: the block means' quantisation step (the DC table entry 16, scaled)
    assert jpeg_dc_step(80) == 0.75 and jpeg_dc_step(50) == 2.0 and jpeg_dc_step(100) == 0.125
    # a JPEG of the frame at its own size is far rougher (8x8 blocks of frame pixels)
    own_size = render_gel_frame(means, np.eye(3), noise_sigma=0, jpeg_quality=quality, fast=True)
    assert np.abs(own_size.astype(int) - decoded).max() > 5


def test_noise_field_gives_fresh_noise_of_the_right_size_each_frame() -> None:
    """The simulated sensor's cheap noise: windows of one field at random offsets."""
    texture = make_gel_texture(5)
    field = make_noise_field(np.random.default_rng(1))
    rng = np.random.default_rng(2)
    frames = [
        render_gel_frame(
            texture, np.eye(3), noise_sigma=2.0, jpeg_quality=None, rng=rng, fast=True,
            noise_field=field,
        ).astype(float)
        for _ in range(3)
    ]  # fmt: skip
    residuals = [frame - np.rint(texture) for frame in frames]
    for residual in residuals:
        assert 1.7 < residual.std() < 2.3
    assert abs(np.corrcoef(residuals[0].ravel(), residuals[1].ravel())[0, 1]) < 0.1
    with pytest.raises(ValueError, match="noise_field"):
        render_gel_frame(
            texture, np.eye(3), rng=rng, fast=True, noise_field=np.zeros((100, 100))
        )


def test_sequence_ground_truth() -> None:
    frames = list(press_and_wiggle_sequence(12, seed=7, max_corner_motion_px=6.0))
    c0 = patch_corners((240, 320))
    np.testing.assert_allclose(frames[0].H, np.eye(3), atol=1e-12)
    motion = np.array([np.linalg.norm(f.corners_px - c0, axis=1).max() for f in frames])
    assert motion.max() == pytest.approx(6.0)
    for f in frames:
        np.testing.assert_allclose(apply_homography(f.H, c0), f.corners_px, atol=1e-9)
        assert f.image.shape == (240, 320) and f.image.dtype == np.uint8
    assert frames[0].gain == 1.0 and frames[0].bias == 0.0
    assert len({round(f.gain, 6) for f in frames}) > 5  # the LEDs drift
    again = list(press_and_wiggle_sequence(12, seed=7, max_corner_motion_px=6.0))
    np.testing.assert_array_equal(frames[5].image, again[5].image)
    with pytest.raises(ValueError, match="n_frames"):
        next(press_and_wiggle_sequence(0, seed=1))


def test_fast_warp_moves_the_texture_where_the_tracker_finds_it() -> None:
    """The simulated sensor's bilinear warp: interpolation blur of under a grey level, and the
    tracker recovers the motion to a few hundredths of a pixel."""
    from estac.tactile.tracker import HomographyTracker, apply_homography

    texture = make_gel_texture(seed=4)
    H = np.array([[1.0, 0.002, 1.3], [-0.001, 1.0, -0.7], [0.0, 0.0, 1.0]])
    exact, fast = warp_texture(texture, H), warp_texture(texture, H, fast=True)
    inner = (slice(10, -10), slice(10, -10))
    assert np.median(np.abs(exact - fast)[inner]) < 1.0
    tracker = HomographyTracker(texture)
    corners = tracker.update(fast.astype(np.float32))
    np.testing.assert_allclose(corners, apply_homography(H, tracker.corners0), atol=0.05)
