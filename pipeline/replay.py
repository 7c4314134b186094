"""``estac-replay PATH``: re-run the tracker and the pose estimator on recorded frames.

Examples::

    estac-replay out/trial.mcap --json            # a recording of estac-pipeline --record
    estac-replay out/trial.mcap --assets ~/automate   # its AutoMate meshes moved elsewhere
    estac-replay gel.avi --plot strain.png         # a GelSight video file (MJPG)
    estac-replay bop_scene/ --object 00015 --json  # a BOP folder (as estac-pose-eval --replay)

For a recording, the object is rebuilt from the files it was made from (the recording names
them with their sha256; ``--assets`` names another folder of the same AutoMate meshes), the
tactile frames go through a fresh ``StrainEstimator`` with the recording's tracker settings
and the replayed strain is compared with the strain the controller logged; the camera frame
goes through the recording's segmenter and pose estimator (or those named) with the logged
prompt, and the estimate is compared with the logged one. The verdict, ``reproduced``, is
true when the estimate equals the logged one to the bit and the strain is within 0.01 px of
the logged; otherwise ``differences`` says what differs and the exit code is 1. Exactness is
promised for the same code on the same machine (``versions_differ`` lists what changed). A
recording cut short by a crash replays up to the cut (``truncated``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from estac.core.recording import Recording, read_recording
from estac.core.strain_limits import PAPER_STRAIN_LIMITS, StrainLimits
from estac.pipeline.cli import (
    add_common_arguments,
    add_perception_arguments,
    check_output_path,
    package_versions,
    run_tool,
    segmenter_options,
)
from estac.tactile.sensor import SensorTimeout
from estac.tactile.strain import StrainEstimator

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from estac.models.catalogue import InsertionObject
    from estac.perception.pose import PoseEstimator
    from estac.perception.segmentation import Segmenter


STRAIN_TOLERANCE_PX = 0.01  # PNG frames replay to 0; JPEG (q95) twin frames moved 0.005 px


def replay_strain(images: Sequence[NDArray], settings: dict[str, float] | None = None) -> NDArray:
    """Strain (px) of each frame, tracked from the first, as the insertion loop computes it;
    ``settings``: the recording's tracker settings (margin, deadband_px, abort_px)."""
    if not images:
        raise ValueError("no tactile frames to replay")
    settings = settings or {}
    limits = StrainLimits(settings.get("deadband_px", PAPER_STRAIN_LIMITS.deadband_px),
                          settings.get("abort_px", PAPER_STRAIN_LIMITS.abort_px))
    estimator = StrainEstimator(images[0], margin=settings.get("margin", 0.1), limits=limits)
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


def recorded_object(recording: Recording, assets_dir: Path | None) -> InsertionObject:
    """The recording's object, rebuilt from the files it was made from (checked by hash);
    a recording without a definition (estac before 0.1 wrote none) by its catalogue id."""
    from estac.models.catalogue import get_object
    from estac.models.provenance import rebuild_object

    metadata = recording.metadata
    if "object_definition" in metadata:
        return rebuild_object(metadata["object_definition"], assets_dir)
    if "object" not in metadata:
        raise ValueError(f"{recording.path}: no object in the recording's metadata")
    log.warning("%s names no object definition: rebuilding %s from the catalogue",
                recording.path, metadata["object"])
    return get_object(metadata["object"], assets_dir=assets_dir,
                      chamfer_mm=metadata.get("chamfer_mm"))


def _replay_vision(recording: Recording, obj: InsertionObject, estimator: PoseEstimator,
                   segmenter: Segmenter) -> dict[str, object] | None:
    """The recorded camera frame through segmentation and pose estimation, vs the log: the
    largest difference of the 4x4 estimate (0.0 when it reproduces to the bit), and the error
    at the opening, symmetry-aware (an estimate of a twin opening is the same assembly)."""
    from estac.perception.cameras import frames_from_recording
    from estac.perception.metrics import pose_error

    events = [m for _, m in recording.messages.get("/events", []) if m.get("phase") == "vision"]
    logged = [m for m in events if "T_cam_target" in m]
    if not logged or "/camera/rgb" not in recording.messages:
        return None
    frame = frames_from_recording(recording)[0]
    prompt = logged[-1]["prompt_px"]
    mask = segmenter.segment(frame, None if prompt is None else tuple(prompt))
    estimate = estimator.estimate(frame, mask, obj)
    T_logged = np.asarray(logged[-1]["T_cam_target"], dtype=float)
    error = pose_error(estimate.T_cam_obj, T_logged, obj.T_target_opening, obj.symmetry)
    return {"T_cam_target_abs_diff_max": float(np.max(np.abs(estimate.T_cam_obj - T_logged))),
            "te_mm_vs_logged": error.te_m * 1e3, "re_deg_vs_logged": error.re_deg}


def verdict(figures: dict[str, object]) -> tuple[bool, list[str]]:
    """``reproduced``: the estimate equals the logged one to the bit, and the replayed strain is
    within ``STRAIN_TOLERANCE_PX`` of the logged; with the reasons when it is not."""
    reasons = []
    vision = figures.get("vision")
    if isinstance(vision, dict) and vision["T_cam_target_abs_diff_max"] != 0.0:
        reasons.append("the pose estimate differs from the logged one by up to {:.3g} (te "
                       "{:.3g} mm, re {:.3g} deg)".format(vision["T_cam_target_abs_diff_max"],
                                                          vision["te_mm_vs_logged"],
                                                          vision["re_deg_vs_logged"]))
    strain_diff = figures.get("strain_px_abs_diff_max")
    if isinstance(strain_diff, float) and strain_diff > STRAIN_TOLERANCE_PX:
        reasons.append(f"the replayed strain differs from the logged by up to "
                       f"{strain_diff:.3g} px (> {STRAIN_TOLERANCE_PX} px)")
    if vision is None and strain_diff is None:
        reasons.append("nothing to compare: no vision estimate and no logged strain")
    return not reasons, reasons


def _versions_differ(recorded: dict[str, str]) -> list[str]:
    """``"numpy 2.1.0 -> 2.2.1"`` for each package whose version is not the recording's: an
    exact replay is promised only with the same code on the same machine."""
    now = package_versions()
    return [f"{name} {recorded[name]} -> {now.get(name, 'unknown')}"
            for name in sorted(recorded) if recorded[name] != now.get(name, "unknown")]


def replay_recording(
    path: Path, estimator: PoseEstimator | None, segmenter: Segmenter | None,
    assets_dir: Path | None = None,
) -> tuple[dict[str, object], NDArray, NDArray]:
    """Replay a recording with its own object, tracker settings and (unless given) segmenter
    and estimator; the figures include the verdict (``reproduced``, ``differences``)."""
    recording = read_recording(path)
    metadata = recording.metadata
    spec = metadata.get("spec", {})
    images = [image for _, image in recording.images("/tactile/image")] \
        if "/tactile/image" in recording.messages else []
    felt_for = sum(int(m.get("tactile_frames", 0)) for _, m in recording.messages.get("/events", [])
                   if m.get("phase") == "approached")
    images = images[felt_for:]  # the approach's frames: its own reference, not the insertion's
    logged = np.array([m["strain_px"] for _, m in recording.messages.get("/insertion", [])])
    figures: dict[str, object] = {"kind": "mcap", "path": str(path),
                                  "truncated": recording.truncated,
                                  "object": metadata.get("object")}
    replayed = replay_strain(images, metadata.get("tracker")) if images else np.array([])
    if images:
        figures.update(_strain_figures(replayed, logged))
    figures["vision"] = None
    if spec.get("init", "vision") == "vision":
        obj = recorded_object(recording, assets_dir)
        figures["vision"] = _replay_vision(
            recording, obj, estimator or _recorded_estimator(spec),
            segmenter or _recorded_segmenter(spec))
    results = recording.messages.get("/result", [])
    figures["result"] = results[-1][1] if results else None
    figures["reproduced"], figures["differences"] = verdict(figures)
    figures["versions_differ"] = _versions_differ(metadata.get("versions", {}))
    return figures, replayed, logged


def _recorded_estimator(spec: dict[str, object]) -> PoseEstimator:
    from estac.perception.pose import make_estimator

    return make_estimator(str(spec.get("estimator", "icp")))


def _recorded_segmenter(spec: dict[str, object]) -> Segmenter:
    from estac.perception.segmentation import SegmenterOptions, make_segmenter

    checkpoint = spec.get("sam2_checkpoint")
    options = SegmenterOptions(sam2_checkpoint=None if checkpoint is None else Path(checkpoint),
                               sam2_config=spec.get("sam2_config"))
    return make_segmenter(str(spec.get("segmenter", "depth")), options)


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
    parser.add_argument("--assets", type=Path,
                        help="folder of the AutoMate meshes (default: the recording's)")
    add_perception_arguments(parser)
    parser.set_defaults(estimator=None, segmenter=None)  # a recording's own, unless given
    parser.add_argument("--plot", type=Path, help="strain replayed vs logged (PNG)")
    parser.add_argument("--json", action="store_true")
    return parser


def _replay_bop(args: argparse.Namespace) -> int:
    if not args.object:
        raise ValueError(f"{args.path} is a folder (BOP): --object is needed")
    from estac.pipeline import pose_eval

    argv = ["--object", args.object, "--replay", str(args.path),
            "--estimator", args.estimator or "icp", "--segmenter", args.segmenter or "depth",
            "--samples", "1000000"]
    if args.sam2_checkpoint is not None:
        argv += ["--sam2-checkpoint", str(args.sam2_checkpoint)]
    if args.sam2_config is not None:
        argv += ["--sam2-config", args.sam2_config]
    return pose_eval.main([*argv, "--json"] if args.json else argv, prog="estac-replay")


def _body(args: argparse.Namespace) -> int:
    path: Path = args.path
    if args.plot is not None:
        check_output_path("--plot", args.plot, ".png")
    if path.is_dir():
        return _replay_bop(args)
    if not path.is_file():
        raise FileNotFoundError(f"nothing to replay at {path}")
    logged = np.array([])
    status = 0
    if path.suffix == ".mcap":
        from estac.perception.pose import make_estimator
        from estac.perception.segmentation import make_segmenter

        estimator = None if args.estimator is None else make_estimator(args.estimator)
        segmenter = None if args.segmenter is None else make_segmenter(
            args.segmenter, segmenter_options(args))
        figures, replayed, logged = replay_recording(path, estimator, segmenter, args.assets)
        status = 0 if figures["reproduced"] else 1
    else:
        figures, replayed = replay_video(path)
    if args.plot is not None:
        _plot(args.plot, replayed, logged)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key}: {value}")
    return status


def main(argv: Sequence[str] | None = None) -> int:
    return run_tool("estac-replay", _build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
