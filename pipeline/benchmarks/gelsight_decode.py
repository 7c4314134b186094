"""GelSight Mini frame decode: full vs reduced JPEG decode of a 3280x2464 MJPEG frame.

Baseline (the paper's pipeline): full colour decode, grey conversion, resize to 320x240.
Ours: ``IMREAD_REDUCED_GRAYSCALE_8`` decode (410x308 grey) and a small resize, through the
same ``decode_frame`` the driver uses. Also timed: a reduced decode followed by a strain
update (frame to strain), and the raw-buffer path through ``GelSightMini`` on a short MJPG
video written to a temporary directory (so the FFMPEG ``CAP_PROP_FORMAT = -1`` path is
exercised end to end). One thread.

Example::

    estac-bench gelsight-decode --json
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from estac.pipeline.benchmarks.timing import median_ms
from estac.tactile.gelsight import GelSightMini, GelSightMiniConfig, decode_frame, reduction_factor
from estac.tactile.strain import StrainEstimator
from estac.tactile.synthetic import make_gel_texture

SOURCE_SIZE = (3280, 2464)  # (w, h) of the Mini's MJPG stream
OUTPUT_SIZE = (320, 240)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=30, help="timed decodes per method")
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality of the frame")
    parser.add_argument("--video-frames", type=int, default=5, help="frames in the test video")


def _mini_frame(seed: int, rng: np.random.Generator) -> NDArray[np.uint8]:
    """A 3280x2464 BGR frame: the gel texture upscaled, with sensor noise, slightly tinted."""
    grey = cv2.resize(make_gel_texture(seed), SOURCE_SIZE, interpolation=cv2.INTER_CUBIC)
    noise = rng.normal(0.0, 2.0, grey.shape).astype(np.float32)
    bgr = cv2.merge([grey * 1.0 + noise, grey * 0.95 + noise, grey * 1.05 + noise])
    return np.clip(bgr, 0, 255).astype(np.uint8)


def _full_decode(jpeg: NDArray) -> NDArray:
    return decode_frame(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), OUTPUT_SIZE)


def _video_read_ms(frames: list[NDArray], fps: float = 25.0) -> tuple[float, bool, int]:
    """Median ms per ``GelSightMini.read()`` on an MJPG video of ``frames``."""
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "mini.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, SOURCE_SIZE)
        if not writer.isOpened():
            raise RuntimeError("cannot write an MJPG video (OpenCV built without a writer?)")
        for frame in frames:
            writer.write(frame)
        writer.release()
        times = []
        with GelSightMini(GelSightMiniConfig(device=str(path))) as sensor:
            for _ in frames:
                start = time.perf_counter()
                sensor.read()
                times.append(time.perf_counter() - start)
            return 1e3 * float(np.median(times)), sensor.raw_buffers, sensor.reduction


def run(args: argparse.Namespace) -> dict[str, object]:
    if args.repeats < 1 or args.video_frames < 1:
        raise ValueError("--repeats and --video-frames must be >= 1")
    if not 1 <= args.quality <= 100:
        raise ValueError(f"--quality must be in 1..100, got {args.quality}")
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    image = _mini_frame(1, rng)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, args.quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    factor = reduction_factor(SOURCE_SIZE, OUTPUT_SIZE)
    full = _full_decode(jpeg)
    reduced = decode_frame(jpeg, OUTPUT_SIZE, factor)
    estimator = StrainEstimator(reduced)
    video_ms, raw_buffers, video_reduction = _video_read_ms([image] * args.video_frames)
    full_ms = median_ms(lambda: _full_decode(jpeg), args.repeats)
    reduced_ms = median_ms(lambda: decode_frame(jpeg, OUTPUT_SIZE, factor), args.repeats)
    to_strain_ms = median_ms(
        lambda: estimator.update(decode_frame(jpeg, OUTPUT_SIZE, factor)), args.repeats
    )
    return {
        "jpeg_kib": round(jpeg.size / 1024, 1),
        "reduction": factor,
        "full_ms_median": full_ms,
        "reduced_ms_median": reduced_ms,
        "speedup": full_ms / reduced_ms,
        "reduced_vs_full_mean_abs_grey": float(np.abs(reduced.astype(float) - full).mean()),
        "reduced_to_strain_ms_median": to_strain_ms,
        "video_read_ms_median": video_ms,
        "video_raw_buffers": raw_buffers,
        "video_reduction": video_reduction,
    }
