"""Synthetic GelSight-like images with exact ground-truth homographies.

A gel texture (fine gel grain, mid-scale shading, a grid of dark markers and the imprint of a
pressed flat head) is warped by a known homography ``H`` that maps template pixel coordinates
to frame pixel coordinates: a template point ``p`` appears at ``H p`` in the frame. Frames are
sampled with a cubic spline at float64 coordinates, so the ground truth holds to far below a
thousandth of a pixel; sensor effects (LED gain/bias drift, noise, JPEG) are applied after.

JPEG comes two ways. A frame passed through an encode/decode at its own size shows 8x8 blocks
of its own pixels: a harsh test of a tracker. The GelSight Mini's 3280x2464 stream, decoded at
1/8 scale as ``estac.tactile.gelsight`` does, shows none: that decode keeps only each block's DC
coefficient, so a pixel is its block's mean, quantised (:func:`jpeg_dc_step`).

Everything here is a pure function of its arguments (randomness comes from the ``seed`` or the
``rng`` passed in); the MuJoCo tactile twin reuses :func:`make_gel_texture` and
:func:`render_gel_frame`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from estac.tactile.tracker import homography_from_corners, patch_corners

GEL_SHAPE: tuple[int, int] = (240, 320)  # (rows, cols) of a tactile frame
_MARKER_SPACING_PX = 26.0  # marker grid pitch at 320x240 (GelSight Mini: ~1.6 mm)
_MARKER_SIGMA_PX = 2.2  # marker blob radius (Gaussian sigma)


def head_mask(
    shape: tuple[int, int] = GEL_SHAPE,
    *,
    half_size_frac: tuple[float, float] = (0.28, 0.22),
    edge_px: float = 4.0,
) -> NDArray[np.float32]:
    """Soft mask (0..1) of a flat rectangular head pressed into the middle of the gel."""
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    dx = np.abs(x - (cols - 1) / 2) - half_size_frac[0] * cols
    dy = np.abs(y - (rows - 1) / 2) - half_size_frac[1] * rows
    outside = np.maximum(dx, dy)
    return (1.0 / (1.0 + np.exp(outside / (edge_px / 4)))).astype(np.float32)


def make_gel_texture(
    seed: int, shape: tuple[int, int] = GEL_SHAPE, contact: NDArray | None = None
) -> NDArray[np.float32]:
    """A GelSight-like grey texture in grey levels (float32, about 20..230).

    ``contact`` is a 0..1 mask of where a head presses the gel (default: a centred flat head,
    :func:`head_mask`); pass zeros for an untouched gel. The texture is band-limited (every
    feature is at least ~1 px smooth) so that it can be resampled at sub-pixel positions
    without aliasing, and it has structure at every scale the tracker's pyramid uses.
    """
    rows, cols = shape
    rng = np.random.default_rng(seed)
    if contact is None:
        contact = head_mask(shape)
    if contact.shape != shape:
        raise ValueError(f"contact mask must have shape {shape}, got {contact.shape}")
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    # LED illumination: a smooth gradient across the gel
    phase = rng.uniform(0, 2 * np.pi)
    led = 125.0 + 20.0 * np.cos(2 * np.pi * x / (2.2 * cols) + phase) * np.cos(
        2 * np.pi * y / (2.6 * rows)
    )
    grain = ndimage.gaussian_filter(rng.normal(0.0, 1.0, shape), 1.0) * 24.0
    mottle = ndimage.gaussian_filter(rng.normal(0.0, 1.0, shape), 5.0) * 60.0
    markers = np.zeros(shape)
    jitter = rng.uniform(-2.0, 2.0, (2, 64, 64))
    offset = rng.uniform(0, _MARKER_SPACING_PX, 2)
    for i, cy in enumerate(np.arange(offset[1] - _MARKER_SPACING_PX, rows + 8, _MARKER_SPACING_PX)):
        for j, cx in enumerate(
            np.arange(offset[0] - _MARKER_SPACING_PX, cols + 8, _MARKER_SPACING_PX)
        ):
            mx, my = cx + jitter[0, i, j], cy + jitter[1, i, j]
            markers += np.exp(-((x - mx) ** 2 + (y - my) ** 2) / (2 * _MARKER_SIGMA_PX**2))
    contact_f = ndimage.gaussian_filter(contact.astype(np.float64), 1.0)
    edge = np.hypot(*np.gradient(contact_f))  # bright rim where the head edge shears the gel
    texture = led + grain + mottle - 70.0 * markers + 25.0 * contact_f + 180.0 * edge
    return np.clip(texture, 20.0, 230.0).astype(np.float32)


def spline_coefficients(texture: NDArray) -> NDArray[np.float64]:
    """Cubic-spline coefficients of ``texture``: pass them as ``spline=`` to render many frames
    of one texture without refiltering it every time."""
    return ndimage.spline_filter(np.asarray(texture, dtype=np.float64), order=3, mode="nearest")


def warp_texture(
    texture: NDArray, H: NDArray, *, spline: NDArray | None = None, fast: bool = False
) -> NDArray[np.float64]:
    """The texture moved by ``H`` (template px -> frame px), float64, no sensor effects.

    Pixel ``q`` takes the cubic-spline value of ``texture`` at ``H^-1 q`` (float64
    coordinates, so sub-pixel motion is exact up to the spline model). ``spline``: the
    texture's :func:`spline_coefficients`, if already computed.

    ``fast``: bilinear ``cv2.warpPerspective`` instead, about 20x faster but with OpenCV's
    1/32 px coordinate quantisation: for the simulated sensor, whose strain is read in whole
    pixels, not for ground-truth accuracy tests.
    """
    texture, H = _checked_warp_inputs(texture, H)
    rows, cols = texture.shape
    if fast:
        return _warp_bilinear(texture, H).astype(np.float64)
    if spline is None:
        spline = spline_coefficients(texture)
    elif spline.shape != texture.shape:
        raise ValueError(f"spline must have the texture's shape {texture.shape}")
    x = np.arange(cols, dtype=np.float64)[None, :]
    y = np.arange(rows, dtype=np.float64)[:, None]
    G = np.linalg.inv(H)  # frame px -> template px
    w = G[2, 0] * x + G[2, 1] * y + G[2, 2]
    source_x = (G[0, 0] * x + G[0, 1] * y + G[0, 2]) / w
    source_y = (G[1, 0] * x + G[1, 1] * y + G[1, 2]) / w
    return ndimage.map_coordinates(
        spline, [source_y, source_x], order=3, mode="nearest", prefilter=False
    )


def _checked_warp_inputs(texture: NDArray, H: NDArray) -> tuple[NDArray, NDArray]:
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3) or not np.all(np.isfinite(H)):
        raise ValueError(f"H must be a finite (3, 3) homography, got shape {H.shape}")
    texture = np.asarray(texture)
    if texture.ndim != 2:
        raise ValueError(f"texture must be a 2-D grey image, got shape {texture.shape}")
    return texture, H


def _warp_bilinear(texture: NDArray, H: NDArray) -> NDArray[np.float32]:
    rows, cols = texture.shape
    return cv2.warpPerspective(
        texture.astype(np.float32, copy=False), H, (cols, rows),
        flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE,
    )  # fmt: skip


def make_noise_field(
    rng: np.random.Generator, shape: tuple[int, int] = GEL_SHAPE, pad_px: int = 64
) -> NDArray[np.float32]:
    """A standard-normal field ``pad_px`` larger than ``shape`` each way, for
    :func:`render_gel_frame`'s ``noise_field``: a fresh 320 x 240 normal draw costs more than
    the rest of a fast frame, a window of this field at a random offset almost nothing."""
    if pad_px < 1:
        raise ValueError(f"pad_px must be >= 1, got {pad_px}")
    return rng.standard_normal((shape[0] + pad_px, shape[1] + pad_px), dtype=np.float32)


def _frame_noise(
    shape: tuple[int, int], rng: np.random.Generator, field: NDArray | None
) -> NDArray:
    if field is None:
        return rng.normal(0.0, 1.0, shape)
    if field.ndim != 2 or field.shape[0] < shape[0] or field.shape[1] < shape[1]:
        raise ValueError(f"noise_field {field.shape} must be a 2-D field at least {shape}")
    # two scalar draws: the same stream as one draw of both, at a third of its cost
    dy = int(rng.integers(0, field.shape[0] - shape[0] + 1))
    dx = int(rng.integers(0, field.shape[1] - shape[1] + 1))
    return field[dy : dy + shape[0], dx : dx + shape[1]]


def jpeg_dc_step(quality: int) -> float:
    """The grey-level step of a block mean in a baseline JPEG of ``quality`` (1..100).

    The standard luminance table's DC entry (16) is scaled as libjpeg scales it for
    ``quality``; the DC coefficient of an 8x8 block is 8 times its mean (level-shifted by 128).
    """
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be 1..100, got {quality}")
    scale = 5000 // quality if quality < 50 else 200 - 2 * quality
    return min(max((16 * scale + 50) // 100, 1), 255) / 8.0


def render_gel_frame(
    texture: NDArray,
    H: NDArray,
    *,
    gain: float = 1.0,
    bias: float = 0.0,
    noise_sigma: float = 2.0,
    jpeg_quality: int | None = 90,
    jpeg_reduced: bool = False,
    rng: np.random.Generator | None = None,
    spline: NDArray | None = None,
    fast: bool = False,
    noise_field: NDArray | None = None,
) -> NDArray[np.uint8]:
    """The texture as the sensor sees it after the gel moved by ``H`` (template -> frame px).

    Pixel ``q`` of the frame shows ``gain * texture(H^-1 q) + bias`` plus Gaussian noise of
    ``noise_sigma`` grey levels, rounded to uint8. Unless ``jpeg_quality`` is None, JPEG at that
    quality follows: an encode/decode of the frame itself, or with ``jpeg_reduced`` the frame
    as the 1/8 decode of a JPEG eight times its size delivers it (block means quantised to
    :func:`jpeg_dc_step`). ``rng`` is required when there is noise. ``spline``: the texture's
    :func:`spline_coefficients`, to skip refiltering it; ``fast``: see :func:`warp_texture` (it
    also keeps the frame in float32); ``noise_field``: a :func:`make_noise_field` to take the
    noise from.
    """
    if noise_sigma > 0 and rng is None:
        raise ValueError("rng is required when noise_sigma > 0")
    if fast:
        values = _warp_bilinear(*_checked_warp_inputs(texture, H))
    else:
        values = warp_texture(texture, H, spline=spline)
    # The 1/8 decode leaves each pixel its block mean quantised to the DC step: the frame is
    # computed in units of that step, about JPEG's level shift of 128. One fused OpenCV pass
    # applies gain, bias and noise; these full-frame passes cost more than the warp did.
    reduced = jpeg_quality is not None and jpeg_reduced
    step = jpeg_dc_step(jpeg_quality) if reduced and jpeg_quality is not None else 1.0
    shift = 128.0 if reduced else 0.0
    if noise_sigma > 0:
        assert rng is not None
        noise = np.asarray(_frame_noise(values.shape, rng, noise_field), dtype=values.dtype)
        values = cv2.addWeighted(
            values, gain / step, noise, noise_sigma / step, (bias - shift) / step
        )
    else:
        values = values * (gain / step) + (bias - shift) / step
    if reduced:
        np.rint(values, out=values)  # libjpeg rounds ties away from zero; noisy frames have none
        # scaled back, saturated to 0..255 and rounded to the nearest (ties to even) in one
        # pass; the floor keeps convertScaleAbs's absolute value from folding negatives back
        np.maximum(values, -shift / step, out=values)
        return cv2.convertScaleAbs(values, alpha=step, beta=shift)
    np.clip(values, 0, 255, out=values)
    frame = np.rint(values, out=values).astype(np.uint8)
    if jpeg_quality is not None and not jpeg_reduced:
        ok, encoded = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        frame = cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)
    return frame


@dataclass(frozen=True)
class SyntheticFrame:
    """One rendered frame with its ground truth."""

    index: int
    t_s: float
    image: NDArray[np.uint8]
    H: NDArray[np.float64]  # template px -> frame px
    corners_px: NDArray[np.float64]  # (4, 2) true patch corners (TL, TR, BR, BL), margin 0.1
    gain: float
    bias: float


def press_and_wiggle_sequence(
    n_frames: int,
    seed: int,
    *,
    max_corner_motion_px: float = 8.0,
    noise_sigma: float = 2.0,
    jpeg_quality: int | None = 90,
    gain_drift: float = 0.08,
    bias_drift: float = 6.0,
    frame_rate_hz: float = 15.0,
    margin: float = 0.1,
) -> Iterator[SyntheticFrame]:
    """A smooth press-then-wiggle sequence; frame 0 is the undeformed template.

    The patch corners follow a press (a slow shear and dilation over the first quarter)
    followed by a wiggle (a few incommensurate sinusoids of shift, rotation, scale and
    perspective); the largest corner displacement from the template over the sequence is
    exactly ``max_corner_motion_px``. LED gain and bias drift slowly by up to ``gain_drift``
    (relative) and ``bias_drift`` (grey levels).
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    rng = np.random.default_rng(seed)
    texture = make_gel_texture(seed)
    spline = spline_coefficients(texture)
    corners0 = patch_corners(texture.shape, margin)
    displacements = _press_and_wiggle_displacements(n_frames, corners0, rng)
    peak = np.max(np.linalg.norm(displacements, axis=2))
    if peak > 0:
        displacements *= max_corner_motion_px / peak
    phase = np.linspace(0.0, 1.0, n_frames)
    gains = 1.0 + gain_drift * np.sin(2 * np.pi * 0.7 * phase + rng.uniform(0, 1))
    biases = bias_drift * np.sin(2 * np.pi * 0.5 * phase + rng.uniform(0, 1))
    gains, biases = gains - gains[0] + 1.0, biases - biases[0]  # the template is undrifted
    for k in range(n_frames):
        corners = corners0 + displacements[k]
        H = homography_from_corners(corners0, corners)
        image = render_gel_frame(
            texture,
            H,
            gain=float(gains[k]),
            bias=float(biases[k]),
            noise_sigma=noise_sigma,
            jpeg_quality=jpeg_quality,
            rng=rng,
            spline=spline,
        )
        yield SyntheticFrame(
            k, k / frame_rate_hz, image, H, corners, float(gains[k]), float(biases[k])
        )


def _press_and_wiggle_displacements(
    n_frames: int, corners0: NDArray, rng: np.random.Generator
) -> NDArray[np.float64]:
    """(n_frames, 4, 2) corner displacements, zero at frame 0, of arbitrary overall scale."""
    t = np.linspace(0.0, 1.0, n_frames)[:, None]
    press = np.clip(t / 0.25, 0.0, 1.0)
    press = press * press * (3 - 2 * press)  # smoothstep
    wiggle = np.clip((t - 0.25) / 0.75, 0.0, 1.0)

    def sines(amplitude: float) -> NDArray:
        freq, phase0 = rng.uniform(1.5, 4.0), rng.uniform(0, 2 * np.pi)
        return amplitude * (np.sin(2 * np.pi * freq * wiggle + phase0) - np.sin(phase0))

    centre = corners0.mean(axis=0)
    rel = (corners0 - centre)[None]  # (1, 4, 2)
    shift = np.concatenate([0.6 * press + sines(0.4), 0.3 * press + sines(0.4)], axis=1)
    angle = (0.004 * press + sines(0.004))[:, :, None]
    scale = (0.004 * press + sines(0.002))[:, :, None]
    rotated = np.stack([-rel[..., 1], rel[..., 0]], axis=-1)
    perspective = (sines(0.15) * 0.01)[:, :, None] * rel * rel[..., :1] / 100.0
    d = shift[:, None, :] + angle * rotated + scale * rel + perspective
    return d - d[:1]
