"""Homography tracker vs cv2.findTransformECC: ms per 320x240 frame and corner RMSE.

Both register the same synthetic press-and-wiggle sequences (exact ground truth) on one
thread, frame by frame, each warm-started from its own previous estimate; their calls are
interleaved so that load from other processes hits both alike. ECC is the OpenCV baseline
the issue names: MOTION_HOMOGRAPHY with the patch as a template-frame mask
(``findTransformECCWithMask``). Timings come from the noisy sequence (noise sigma 2 grey
levels, JPEG q90); the clean sequence (no noise, no JPEG) reports accuracy only.

Example::

    estac-bench tracker --json
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from numpy.typing import NDArray

from estac.tactile.synthetic import SyntheticFrame, press_and_wiggle_sequence
from estac.tactile.tracker import HomographyTracker, apply_homography

# Tighter ECC criteria (1e-6, 100 iterations) cost ~35% more CPU here for the same RMSE.
_ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-4)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=150, help="frames per sequence")
    parser.add_argument("--seed", type=int, default=1, help="texture and motion seed")
    parser.add_argument(
        "--max-corner-motion-px", type=float, default=8.0, help="largest corner displacement"
    )


class _EccTracker:
    """The baseline: ECC homography registration of each frame to the template."""

    def __init__(self, template: NDArray, corners0: NDArray) -> None:
        self._template = template.astype(np.float32)
        x0, y0 = np.ceil(corners0[0]).astype(int)
        x1, y1 = np.floor(corners0[2]).astype(int)
        self._template_mask = np.zeros(template.shape, np.uint8)
        self._template_mask[y0:y1, x0:x1] = 255
        self._input_mask = np.full(template.shape, 255, np.uint8)
        self._corners0 = corners0
        self._warp = np.eye(3, dtype=np.float32)

    def update(self, frame: NDArray) -> NDArray[np.float64]:
        _, self._warp = cv2.findTransformECCWithMask(
            self._template,
            frame.astype(np.float32),
            self._template_mask,
            self._input_mask,
            self._warp,
            cv2.MOTION_HOMOGRAPHY,
            _ECC_CRITERIA,
            5,
        )
        return apply_homography(self._warp.astype(np.float64), self._corners0)


def _rmse_px(corners: NDArray, truth: NDArray) -> float:
    return float(np.sqrt(np.mean(np.sum((corners - truth) ** 2, axis=1))))


def _race(frames: list[SyntheticFrame]) -> dict[str, NDArray]:
    """Run both trackers over ``frames[1:]``: per-frame wall and CPU seconds, corner RMSE px."""
    ours = HomographyTracker(frames[0].image)
    ecc = _EccTracker(frames[0].image, ours.corners0)
    results: dict[str, list[float]] = {
        f"{name}_{figure}": [] for name in ("ours", "ecc") for figure in ("s", "cpu_s", "px")
    }
    for frame in frames[1:]:
        for name, tracker in (("ours", ours), ("ecc", ecc)):
            start, start_cpu = time.perf_counter(), time.thread_time()
            corners = tracker.update(frame.image)
            results[f"{name}_s"].append(time.perf_counter() - start)
            results[f"{name}_cpu_s"].append(time.thread_time() - start_cpu)
            results[f"{name}_px"].append(_rmse_px(corners, frame.corners_px))
    return {key: np.asarray(values) for key, values in results.items()}


def run(args: argparse.Namespace) -> dict[str, object]:
    if args.frames < 2:
        raise ValueError(f"--frames must be >= 2, got {args.frames}")
    cv2.setNumThreads(1)
    sequence = {
        "noisy": (2.0, 90),
        "clean": (0.0, None),
    }
    races = {}
    for name, (noise_sigma, jpeg_quality) in sequence.items():
        frames = list(
            press_and_wiggle_sequence(
                args.frames,
                args.seed,
                max_corner_motion_px=args.max_corner_motion_px,
                noise_sigma=noise_sigma,
                jpeg_quality=jpeg_quality,
            )
        )
        races[name] = _race(frames)
    corners = np.array([f.corners_px for f in frames])
    noisy, clean = races["noisy"], races["clean"]
    ours_ms, ecc_ms = 1e3 * noisy["ours_s"], 1e3 * noisy["ecc_s"]
    return {
        "frames": args.frames,
        "max_inter_frame_motion_px": float(
            np.max(np.linalg.norm(np.diff(corners, axis=0), axis=2))
        ),
        "ours_ms_median": float(np.median(ours_ms)),
        "ours_ms_p90": float(np.percentile(ours_ms, 90)),
        "ecc_ms_median": float(np.median(ecc_ms)),
        "ecc_ms_p90": float(np.percentile(ecc_ms, 90)),
        "speedup_vs_ecc": float(np.median(ecc_ms) / np.median(ours_ms)),
        # CPU time of the calling thread: what the figures above read on an idle machine
        "ours_cpu_ms_median": 1e3 * float(np.median(noisy["ours_cpu_s"])),
        "ecc_cpu_ms_median": 1e3 * float(np.median(noisy["ecc_cpu_s"])),
        "ours_rmse_px_median": float(np.median(noisy["ours_px"])),
        "ecc_rmse_px_median": float(np.median(noisy["ecc_px"])),
        "ours_rmse_px_max": float(np.max(noisy["ours_px"])),
        "ecc_rmse_px_max": float(np.max(noisy["ecc_px"])),
        "ours_clean_rmse_px_median": float(np.median(clean["ours_px"])),
        "ecc_clean_rmse_px_median": float(np.median(clean["ecc_px"])),
    }
