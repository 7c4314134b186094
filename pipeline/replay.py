"""``estac-replay PATH``: re-run the tracker and the pose estimator on recorded frames.

Examples::

    estac-replay out/trial.mcap --json            # a recording of estac-pipeline --record
    estac-replay gel.avi --plot strain.png         # a GelSight video file (MJPG)
    estac-replay bop_scene/ --object 00015 --json  # a BOP folder (as estac-pose-eval --replay)

For a recording, the tactile frames go through a fresh ``StrainEstimator`` and the replayed
strain is compared with the strain the controller logged; the camera frame goes through the
segmenter and the pose estimator with the logged prompt, and the estimate is compared with
the logged one. A recording cut short by a crash replays up to the cut (``truncated``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from estac.core.camera import RgbdFrame
from estac.core.recording import Recording, read_recording
from estac.pipeline.cli import (
    add_common_arguments,
    add_perception_arguments,
    run_tool,
    segmenter_options,
)
from estac.tactile.sensor import SensorTimeout
from estac.tactile.strain import StrainEstimator

if TYPE_CHECKING:
    from estac.perception.pose import PoseEstimator
    from estac.perception.segmentation import Segmenter


def replay_strain(images: Sequence[NDArray]) -> NDArray:
    """Strain (px) of each frame, tracked from the first, as the insertion loop computes it."""
    if not images:
        raise ValueError("no tactile frames to replay")
    estimator = StrainEstimator(images[0])
    return np.array([estimator.update(image).strain_px for image in images])


def _strain_figures(replayed: NDArray, logged: NDArray) -> dict[str, object]:
    figures: dict[str, object] = {
        "tactile_frames": len(replayed),
        "strain_px_replayed_max": float(np.max(replayed)),
    }
    if len(logged):
        n = min(len(logged), len(replayed))
        difference = np.abs(replayed[:n] - logged[:n])
        figures.update(
            strain_px_logged_max=float(np.max(logged)),
            strain_px_abs_diff_median=float(np.median(difference)),
            strain_px_abs_diff_max=float(np.max(difference)),
        )
    return figures


def _replay_vision(recording: Recording, estimator: PoseEstimator, segmenter: Segmenter,
                   ) -> dict[str, float] | None:
    """The recorded camera frame through segmentation and pose estimation, vs the log.

    Compared at the opening and symmetry-aware (``estac.perception.metrics.pose_error``): an
    estimate of a twin opening (00346's two holes) is the same assembly. Open3D's RANSAC is
    multi-threaded, so a busy machine may draw the other twin from the same frame.
    """
    from estac.models.catalogue import get_object
    from estac.perception.metrics import pose_error

    events = [m for _, m in recording.messages.get("/events", []) if m.get("phase") == "vision"]
    logged = [m for m in events if "T_cam_target" in m]
    if not logged or "/camera/rgb" not in recording.messages:
        return None
    (_, rgb), (_, depth_mm) = recording.images("/camera/rgb")[0], recording.images(
        "/camera/depth_mm"
    )[0]
    K = np.asarray(recording.topic("/camera/info")[0][1]["K"], dtype=float)
    frame = RgbdFrame(0.0, rgb, depth_mm.astype(np.float32) * 1e-3, K)
    metadata = recording.metadata
    obj = get_object(metadata["object"], chamfer_mm=metadata.get("chamfer_mm"))
    prompt = logged[-1]["prompt_px"]
    mask = segmenter.segment(frame, None if prompt is None else tuple(prompt))
    estimate = estimator.estimate(frame, mask, obj)
    T_logged = np.asarray(logged[-1]["T_cam_target"], dtype=float)
    error = pose_error(estimate.T_cam_obj, T_logged, obj.T_target_opening, obj.symmetry)
    return {"te_mm_vs_logged": error.te_m * 1e3, "re_deg_vs_logged": error.re_deg}


def replay_recording(
    path: Path, estimator: PoseEstimator, segmenter: Segmenter
) -> tuple[dict[str, object], NDArray, NDArray]:
    recording = read_recording(path)
    images = [image for _, image in recording.images("/tactile/image")]
    logged = np.array([m["strain_px"] for _, m in recording.messages.get("/insertion", [])])
    replayed = replay_strain(images)
    figures: dict[str, object] = {"kind": "mcap", "path": str(path),
                                  "truncated": recording.truncated,
                                  "object": recording.metadata.get("object")}
    figures.update(_strain_figures(replayed, logged))
    figures["vision"] = _replay_vision(recording, estimator, segmenter)
    results = recording.messages.get("/result", [])
    figures["result"] = results[-1][1] if results else None
    return figures, replayed, logged


def replay_video(path: Path) -> tuple[dict[str, object], NDArray]:
    from estac.tactile.gelsight import GelSightMini, GelSightMiniConfig

    images = []
    with GelSightMini(GelSightMiniConfig(device=str(path))) as sensor:
        while True:
            try:
                images.append(sensor.read(timeout_s=1.0).image)
            except SensorTimeout:  # end of the file
                break
    replayed = replay_strain(images)
    figures: dict[str, object] = {"kind": "tactile-video", "path": str(path)}
    figures.update(_strain_figures(replayed, np.array([])))
    figures["strain_px_median"] = float(np.median(replayed))
    return figures, replayed


def _plot(path: Path, replayed: NDArray, logged: NDArray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(replayed, label="replayed")
    if len(logged):
        ax.plot(logged, "--", label="logged")
    ax.set_xlabel("tactile frame")
    ax.set_ylabel("strain (px)")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="estac-replay", description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2],
    )
    add_common_arguments(parser)
    parser.add_argument("path", type=Path, help="an .mcap recording, a video file or a BOP folder")
    parser.add_argument("--object", help="catalogue id (BOP folders)")
    add_perception_arguments(parser)
    parser.add_argument("--plot", type=Path, help="strain replayed vs logged (PNG)")
    parser.add_argument("--json", action="store_true")
    return parser


def _body(args: argparse.Namespace) -> int:
    path: Path = args.path
    if path.is_dir():
        if not args.object:
            raise ValueError(f"{path} is a folder (BOP): --object is needed")
        from estac.pipeline import pose_eval

        argv = ["--object", args.object, "--replay", str(path), "--estimator", args.estimator,
                "--segmenter", args.segmenter, "--samples", "1000000"]
        if args.sam2_checkpoint is not None:
            argv += ["--sam2-checkpoint", str(args.sam2_checkpoint)]
        if args.sam2_config is not None:
            argv += ["--sam2-config", args.sam2_config]
        return pose_eval.main([*argv, "--json"] if args.json else argv)
    if not path.is_file():
        raise FileNotFoundError(f"nothing to replay at {path}")
    logged = np.array([])
    if path.suffix == ".mcap":
        from estac.perception.pose import make_estimator
        from estac.perception.segmentation import make_segmenter

        estimator = make_estimator(args.estimator)
        segmenter = make_segmenter(args.segmenter, segmenter_options(args))
        figures, replayed, logged = replay_recording(path, estimator, segmenter)
    else:
        figures, replayed = replay_video(path)
    if args.plot is not None:
        _plot(args.plot, replayed, logged)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key}: {value}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-replay", _build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
