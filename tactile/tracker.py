"""Homography tracking of the gel patch: inverse-compositional Lucas-Kanade.

Each frame is registered to the template (the first frame) with the inverse-compositional
algorithm of Baker & Matthews (2004), parameterised by the displacements of the patch's four
corners (Baker, Datta & Kanade 2006), warm-started from the previous frame's estimate and run
coarse to fine on an image pyramid so that inter-frame corner motions of several pixels are
recovered.

Why it is fast: everything that depends only on the template is computed once per pyramid
level in ``reset``: the steepest-descent images times the inverse Gauss-Newton Hessian, with
the solve rows made zero-mean (so the frame's bias drops out) and stacked with the centred
template (so the same product measures the frame's gain). An iteration is then one
``cv2.warpPerspective`` of the patch region and one single-threaded (9 x N) float32 product;
LED gain and bias drift are thus removed at every iteration at no extra cost. Each level
keeps its own estimate and passes only the inter-frame motion down, and an update stops as
soon as the next correction is predicted below the tolerance: about 2 iterations per level.
While the patch moves slowly (the usual case: under a pixel a frame), a frame is registered at
full resolution alone, from the previous estimate, and the pyramid runs only when that frame
moved more than a little or did not converge.

OpenCV parallelises the warp on its own thread pool; a caller that wants one thread (the
benchmark, a busy control computer) calls ``cv2.setNumThreads(1)``.

Convention: the state ``H`` maps template pixel coordinates to frame pixel coordinates (a
template point ``p`` appears at ``H p`` in the frame); the corners reported are ``H`` applied
to ``corners0``, in the order top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

_EYE3 = np.eye(3)
SKIP_LEVEL_BELOW_PX = 1.0  # inter-frame motion (full-resolution px) below which only the
# coarsest and the finest level run
FINE_ONLY_BELOW_PX = 1.0  # after a frame that moved less (full-resolution px), the next one
# is tried at full resolution alone
FINE_ONLY_MAX_PX = 2.0  # ... and kept only if it moved less than this: else the pyramid runs
COARSE_TOLERANCE_PX = 0.2  # full-resolution px; a coarse level only seeds the next


class TrackingLost(RuntimeError):
    """The frame can no longer be registered to the template (divergence or lost contact)."""


def patch_corners(shape: tuple[int, ...], margin: float = 0.1) -> NDArray[np.float64]:
    """(4, 2) corners (x, y) px of the frame minus ``margin`` on each side: TL, TR, BR, BL."""
    rows, cols = shape[:2]
    x0, y0 = margin * cols, margin * rows
    x1, y1 = cols - x0, rows - y0
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def apply_homography(H: NDArray, points: NDArray) -> NDArray[np.float64]:
    """Map (N, 2) points (x, y) through the 3x3 homography ``H``."""
    points = np.asarray(points, dtype=np.float64)
    x, y = points[:, 0], points[:, 1]
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    return np.stack(
        [(H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w],
        axis=1,
    )


def homography_from_corners(corners0: NDArray, corners: NDArray) -> NDArray[np.float64]:
    """The homography taking the four points ``corners0`` to ``corners`` ((4, 2) px each).

    Solved in float64 (``cv2.getPerspectiveTransform`` works in float32, too coarse for
    thousandth-of-a-pixel ground truth).
    """
    src = np.asarray(corners0, dtype=np.float64)
    dst = np.asarray(corners, dtype=np.float64)
    A = np.zeros((8, 8))
    for i, ((x, y), (u, v)) in enumerate(zip(src, dst, strict=True)):
        A[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]
        A[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]
    h = np.linalg.solve(A, dst.ravel())
    return np.append(h, 1.0).reshape(3, 3)


def _inverse3(m: NDArray) -> NDArray[np.float64]:
    """Inverse of a 3x3 matrix by its adjugate (np.linalg.inv costs ~10x more at this size)."""
    a, b, c, d, e, f, g, h, i = m.ravel().tolist()
    cof_a, cof_b, cof_c = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * cof_a + b * cof_b + c * cof_c
    adjugate = [
        [cof_a, c * h - b * i, b * f - c * e],
        [cof_b, a * i - c * g, c * d - a * f],
        [cof_c, b * g - a * h, a * e - b * d],
    ]
    return np.array(adjugate) / det


def corner_jacobian(
    points: NDArray, corners: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Derivatives at the identity of the 4-corner homography parameterisation.

    Returns ``(J, B)``: ``J`` (N, 2, 8) is d(warped point)/d(corner displacements) for each of
    the (N, 2) ``points``; ``B`` (8, 8) maps corner displacements (x0, y0, ..., x3, y3) to the
    first-order change of the homography's first eight entries (row-major, H[2, 2] fixed).
    """

    def dwarp_dh(p: NDArray) -> NDArray:  # (N, 2, 8): d(H p)/d(h) at H = I
        x, y = p[:, 0], p[:, 1]
        one, zero = np.ones_like(x), np.zeros_like(x)
        row_x = np.stack([x, y, one, zero, zero, zero, -x * x, -x * y], axis=1)
        row_y = np.stack([zero, zero, zero, x, y, one, -x * y, -y * y], axis=1)
        return np.stack([row_x, row_y], axis=1)

    A = dwarp_dh(np.asarray(corners, dtype=np.float64)).reshape(8, 8)
    B = np.linalg.inv(A)
    J = dwarp_dh(np.asarray(points, dtype=np.float64)) @ B
    return J, B


@dataclass(frozen=True)
class _Level:
    """Everything the tracker precomputes for one pyramid level (level px coordinates)."""

    scale: float  # level px per full-resolution px
    S: NDArray[np.float64]  # 3x3: full-resolution px -> level px
    S_inv: NDArray[np.float64]
    size: tuple[int, int]  # (width, height) of the sampled patch grid
    T_template_grid: NDArray[np.float64]  # 3x3: patch grid (u, v) -> template level px
    projector: NDArray[np.float32]  # (9, N): solve rows (8), centred template
    solve_template: NDArray[np.float64]  # (8,) solve rows applied to the template
    template_energy: float  # sum of the centred template squared
    corner_to_h: NDArray[np.float64]  # (8, 8) corner displacements -> dH (first order)


def _to_grey_float(image: NDArray, expected: tuple[int, int]) -> NDArray[np.float32]:
    """``image`` as float32 grey, after checking it is a grey or BGR image of ``expected``."""
    shape_text = f"{expected}"
    image = np.asarray(image)
    dims_ok = image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)
    if not dims_ok or image.shape[:2] != expected:
        raise ValueError(
            f"expected a {shape_text} grey or {shape_text[:-1]}, 3) BGR frame, got shape "
            f"{image.shape}"
        )
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise ValueError(
            f"expected a {shape_text} frame of dtype uint8, uint16, float32 or float64, "
            f"got {image.dtype}"
        )
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image.astype(np.float32, copy=False)


def _build_level(image: NDArray[np.float32], scale: float, corners0: NDArray) -> _Level:
    """Precompute one pyramid level from the template image at that level."""
    corners0 = corners0 * scale
    x0, y0 = (int(np.ceil(v - 1e-9)) for v in corners0[0])
    x1, y1 = (int(np.floor(v + 1e-9)) for v in corners0[2])
    width, height = x1 - x0, y1 - y0
    T_template_grid = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    template = image[y0:y1, x0:x1].astype(np.float64).ravel()
    gx = cv2.Sobel(image, cv2.CV_64F, 1, 0, ksize=1, scale=0.5)[y0:y1, x0:x1].ravel()
    gy = cv2.Sobel(image, cv2.CV_64F, 0, 1, ksize=1, scale=0.5)[y0:y1, x0:x1].ravel()
    v, u = np.mgrid[y0:y1, x0:x1]
    points = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    J, corner_to_h = corner_jacobian(points, corners0)
    steepest = gx[:, None] * J[:, 0, :] + gy[:, None] * J[:, 1, :]  # (N, 8)
    hessian = steepest.T @ steepest
    if np.linalg.cond(hessian) > 1e12:
        raise ValueError("template has too little texture to track (singular Hessian)")
    solve = np.linalg.solve(hessian, steepest.T)  # (8, N)
    # Zero-mean rows make the update blind to the frame's bias (mean level).
    solve -= solve.mean(axis=1, keepdims=True)
    centred = template - template.mean()
    projector = np.vstack([solve, centred]).astype(np.float32)
    return _Level(
        scale=scale,
        S=np.diag([scale, scale, 1.0]),
        S_inv=np.diag([1.0 / scale, 1.0 / scale, 1.0]),
        size=(width, height),
        T_template_grid=T_template_grid,
        projector=np.ascontiguousarray(projector),
        solve_template=solve @ template,
        template_energy=float(centred @ centred),
        corner_to_h=corner_to_h,
    )


class HomographyTracker:
    """Track the patch of ``template`` (frame minus ``margin`` per side) in later frames.

    ``template`` is a 2-D grey image (uint8 or float) or a BGR image; frames must have the
    same height and width. ``update(frame)`` returns the (4, 2) corner positions in px.

    Keyword options: ``levels`` pyramid levels (3: inter-frame motion up to ~8 px),
    ``blur_sigma_px`` Gaussian pre-blur of template and frames, ``tolerance_px`` stop when
    no corner moves more than this in an update (or the next update, extrapolated from the
    contraction of the last two, would not; the default 0.02 px is below the error that a
    frame's noise alone leaves, ~0.015 px RMS, and the last update's remainder is a small
    fraction of it), ``max_iterations`` per level,
    ``min_correlation`` the normalised correlation below which tracking counts as lost.
    """

    def __init__(
        self,
        template: NDArray,
        margin: float = 0.1,
        *,
        levels: int = 3,
        blur_sigma_px: float = 0.0,
        tolerance_px: float = 0.02,
        max_iterations: int = 30,
        min_correlation: float = 0.8,
    ) -> None:
        if not 0.0 < margin < 0.5:
            raise ValueError(f"margin must be in (0, 0.5), got {margin}")
        if levels < 1:
            raise ValueError(f"levels must be >= 1, got {levels}")
        if blur_sigma_px < 0:
            raise ValueError(f"blur_sigma_px must be >= 0, got {blur_sigma_px}")
        if tolerance_px <= 0:
            raise ValueError(f"tolerance_px must be > 0, got {tolerance_px}")
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
        if not 0.0 <= min_correlation < 1.0:
            raise ValueError(f"min_correlation must be in [0, 1), got {min_correlation}")
        self.margin = margin
        self.levels = levels
        self.blur_sigma_px = blur_sigma_px
        self.tolerance_px = tolerance_px
        self.max_iterations = max_iterations
        self.min_correlation = min_correlation
        self.reset(template)

    # -- public API ---------------------------------------------------------------------

    @property
    def corners0(self) -> NDArray[np.float64]:
        """(4, 2) patch corners in the template, px (TL, TR, BR, BL)."""
        return self._corners0.copy()

    @property
    def homography(self) -> NDArray[np.float64]:
        """Current estimate H (3x3): template px -> frame px."""
        return self._H_levels[0].copy()

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) every frame must have."""
        return self._shape

    def reset(self, template: NDArray) -> None:
        """Start over with a new template (the identity warp)."""
        if np.ndim(template) not in (2, 3):
            raise ValueError(
                f"template must be a (H, W) grey or (H, W, 3) BGR image, got shape "
                f"{np.shape(template)}"
            )
        shape = (int(np.shape(template)[0]), int(np.shape(template)[1]))
        min_side = 16 * 2 ** (self.levels - 1)
        if min(shape) < min_side:
            raise ValueError(
                f"template must be at least {min_side} px a side for "
                f"{self.levels} levels, got {shape}"
            )
        corners0 = patch_corners(shape, self.margin)
        pyramid = self._pyramid(self._grey(template, shape))
        levels = [_build_level(img, 0.5**k, corners0) for k, img in enumerate(pyramid)]
        # assigned last: a template that fails leaves the tracker as it was
        self._shape, self._corners0, self._levels = shape, corners0, levels
        self._H_levels = [np.eye(3)] * self.levels
        self._last_motion_px = math.inf  # the first frame may have moved any amount

    def update(self, frame: NDArray) -> NDArray[np.float64]:
        """Register ``frame`` to the template; return the (4, 2) corners px (TL, TR, BR, BL).

        Raises ``TrackingLost`` (state unchanged) when the registration diverges or the
        frame no longer matches the template; ``ValueError`` for a frame of the wrong
        shape or dtype.
        """
        grey = self._grey(frame, self._shape)
        estimates = None
        if self.levels > 1 and self._last_motion_px < FINE_ONLY_BELOW_PX:
            estimates = self._register_fine_only(grey)
        if estimates is None:
            estimates = self._register_pyramid(grey)
        corners = apply_homography(estimates[0], self._corners0)
        self._check_plausible(corners)
        self._last_motion_px = self._motion_px(estimates[0] @ _inverse3(self._H_levels[0]))
        self._H_levels = estimates
        return corners

    # -- internals ----------------------------------------------------------------------

    def _grey(self, image: NDArray, shape: tuple[int, int]) -> NDArray[np.float32]:
        grey = _to_grey_float(image, shape)
        if self.blur_sigma_px > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), self.blur_sigma_px)
        return grey

    def _pyramid(self, grey: NDArray[np.float32]) -> list[NDArray[np.float32]]:
        pyramid = [grey]
        for _ in range(self.levels - 1):
            pyramid.append(cv2.pyrDown(pyramid[-1]))
        return pyramid

    def _register_fine_only(self, grey: NDArray[np.float32]) -> list[NDArray] | None:
        """Every level's estimate from a full-resolution registration alone, or None when
        that frame moved too far for it to be trusted (or did not converge): the coarse
        levels take over the motion it saw, as skipped levels do in the pyramid."""
        try:
            fine = self._register_level(self._levels[0], grey, self._H_levels[0], final=True)
        except TrackingLost:
            return None
        motion = fine @ _inverse3(self._H_levels[0])
        if not self._motion_px(motion) < FINE_ONLY_MAX_PX:
            return None
        return [fine, *(motion @ H for H in self._H_levels[1:])]

    def _register_pyramid(self, grey: NDArray[np.float32]) -> list[NDArray]:
        """Every level's estimate, coarse to fine.

        Each level keeps its own last estimate: a coarse level's fixed point is biased by
        aliasing (up to ~0.2 px), so it passes down only the inter-frame motion it saw, not its
        absolute estimate -- the finer level then starts a few 0.01 px off. Intermediate levels
        are skipped when the coarsest one saw little motion: the full resolution converges from
        there on its own (it does from ~10 px on a gel texture)."""
        pyramid = self._pyramid(grey)
        estimates = list(self._H_levels)
        motion = np.eye(3)
        for k in range(self.levels - 1, -1, -1):
            start = motion @ self._H_levels[k]
            if 0 < k < self.levels - 1 and self._motion_px(motion) < SKIP_LEVEL_BELOW_PX:
                estimates[k] = start
                continue
            estimates[k] = self._register_level(self._levels[k], pyramid[k], start, final=k == 0)
            motion = estimates[k] @ _inverse3(self._H_levels[k])
        return estimates

    def _register_level(
        self, level: _Level, image: NDArray[np.float32], H0: NDArray, *, final: bool
    ) -> NDArray[np.float64]:
        """Iterate IC-LK at one level from the full-resolution estimate ``H0``."""
        H = level.S @ H0 @ level.S_inv
        # Coarse levels only need to land in the next level's basin of convergence.
        tolerance = (self.tolerance_px if final else COARSE_TOLERANCE_PX) * level.scale
        diverged = 4.0 * max(self._shape) * level.scale
        step = 0.0  # no previous update: the first one cannot predict convergence
        for _ in range(self.max_iterations):
            warped = cv2.warpPerspective(
                image,
                H @ level.T_template_grid,
                level.size,
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_REPLICATE,
            )
            # a float32 BLAS matrix-vector product: 2-3x faster than np.vecdot, whose loop
            # does not vectorise across the nine rows
            sums = (level.projector @ warped.ravel()).astype(np.float64)
            gain = float(sums[8]) / level.template_energy
            if not gain > 1e-3:  # also catches NaN
                raise TrackingLost(f"tracking lost: no match with the template (gain {gain:.3g})")
            dp = sums[:8] / gain - level.solve_template
            previous, step = step, math.sqrt(float(np.max(dp[0::2] ** 2 + dp[1::2] ** 2)))
            if not step < diverged:  # also catches NaN
                raise TrackingLost(
                    f"tracking lost: the update diverged ({step / level.scale:.3g} px)"
                )
            # Compose with the inverse of the incremental warp I + D. A truncated series
            # (I - D + D^2) has the same fixed point (D = 0) and saves a 3x3 inversion.
            D = np.zeros(9)
            D[:8] = level.corner_to_h @ dp
            D = D.reshape(3, 3)
            H = H @ (_EYE3 - D + D @ D)
            # Converged when this update, or the next one predicted from the contraction
            # seen so far (linear convergence: next ~ step * step / previous), is small.
            if step < tolerance or step * step < tolerance * previous:
                break
        if final:
            if step > 0.1:
                raise TrackingLost(
                    f"tracking lost: no convergence in {self.max_iterations} iterations "
                    f"(last update {step:.3g} px)"
                )
            self._check_correlation(level, warped, sums)
        return level.S_inv @ H @ level.S

    def _check_correlation(self, level: _Level, warped: NDArray, sums: NDArray) -> None:
        """Normalised cross-correlation of the last warped patch with the template.

        ``sums[8]`` (the centred template against this patch) is the covariance already.
        """
        flat = warped.ravel()
        total = float(flat.sum())
        # float32 product: a float64 dot of this length runs multi-threaded in OpenBLAS
        variance = float(np.vecdot(flat, flat)) - total * total / flat.size
        correlation = sums[8] / math.sqrt(max(variance, 1e-12) * level.template_energy)
        if not correlation >= self.min_correlation:
            raise TrackingLost(
                f"tracking lost: correlation with the template {correlation:.2f} < "
                f"{self.min_correlation}"
            )

    def _motion_px(self, motion: NDArray) -> float:
        """Largest coordinate change of a patch corner under the 3x3 ``motion``, px."""
        h = motion.ravel().tolist()
        largest = 0.0
        for x, y in self._corners0.tolist():
            w = h[6] * x + h[7] * y + h[8]
            dx = (h[0] * x + h[1] * y + h[2]) / w - x
            dy = (h[3] * x + h[4] * y + h[5]) / w - y
            largest = max(largest, abs(dx), abs(dy))
        return largest

    def _check_plausible(self, corners: NDArray) -> None:
        """Raise ``TrackingLost`` for corners that are not finite, far outside the image or
        no longer a convex quadrilateral in TL, TR, BR, BL order (plain floats: 4 points)."""
        rows, cols = self._shape
        slack_x, slack_y = (0.5 * v for v in self._corners0[0].tolist())
        points = corners.tolist()
        for x, y in points:
            if not (math.isfinite(x) and math.isfinite(y)):
                raise TrackingLost("tracking lost: non-finite corners")
            if not (-slack_x <= x <= cols + slack_x and -slack_y <= y <= rows + slack_y):
                raise TrackingLost("tracking lost: the patch left the image")
        for i in range(4):
            (x0, y0), (x1, y1), (x2, y2) = points[i], points[(i + 1) % 4], points[(i + 2) % 4]
            if (x1 - x0) * (y2 - y1) - (y1 - y0) * (x2 - x1) <= 0:
                raise TrackingLost("tracking lost: the patch folded over")
