"""The target's mask in an RGB-D frame: ``Segmenter.segment(frame, prompt) -> mask``.

``prompt`` is a pixel ``(u, v)`` on the target (the click the operator gives SAM2), or
``None`` for "the object nearest the image centre". Masks are boolean (H, W).

``DepthSegmenter`` is the classical fallback: the table is a dominant plane (RANSAC),
what stands above it is clustered (DBSCAN), and the cluster at the prompt (or nearest the
image centre) is the target. ``Sam2Segmenter`` wraps Meta's SAM2 when it is installed.
Both are registered by name in ``SEGMENTERS`` (``--segmenter depth|sam2``).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from estac.core.camera import RgbdFrame, backproject
from estac.core.registry import Registry
from estac.perception.optional import import_optional
from estac.perception.reproducible import seeded_open3d

Prompt = tuple[float, float]  # pixel (u, v): column, row


class Segmenter(abc.ABC):
    @abc.abstractmethod
    def segment(self, frame: RgbdFrame, prompt: Prompt | None = None) -> NDArray:
        """Boolean (H, W) mask of the target; ``ValueError`` when nothing is found."""


def _check_prompt(prompt: Prompt | None, shape: tuple[int, int]) -> None:
    if prompt is not None and not (0 <= prompt[0] < shape[1] and 0 <= prompt[1] < shape[0]):
        raise ValueError(f"prompt {prompt} is outside the {shape[1]}x{shape[0]} image")


@dataclass(frozen=True)
class DepthSegmenterConfig:
    plane_tolerance_m: float = 0.002  # points this close to the table plane are table
    plane_iterations: int = 300
    plane_samples: int = 20000  # depth points used to fit the plane (seeded subset)
    max_planes: int = 3  # planes tried as the table, largest first
    min_plane_fraction: float = 0.1  # a smaller plane is not the table
    cluster_eps_m: float = 0.004  # DBSCAN neighbourhood
    cluster_min_points: int = 3  # DBSCAN core size, in voxels of cluster_eps_m / 2
    min_cluster_points: int = 50  # smaller clusters are noise
    merge_gap_px: int = 3  # clusters this close in the image are one object
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("plane_tolerance_m", "cluster_eps_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.min_plane_fraction < 1:
            raise ValueError(f"min_plane_fraction must be in (0, 1), got {self.min_plane_fraction}")
        for name in ("plane_iterations", "plane_samples", "max_planes", "cluster_min_points",
                     "min_cluster_points", "merge_gap_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def _subset_index(count: int, limit: int, rng: np.random.Generator) -> NDArray:
    return np.arange(count) if count <= limit else np.sort(rng.choice(count, limit, replace=False))


def table_plane(points: NDArray, config: DepthSegmenterConfig) -> tuple[NDArray, float]:
    """``(normal, offset)`` of the table, ``normal @ p + offset`` > 0 towards the camera.

    The largest planes are found by RANSAC one after the other; the table is the one with the
    fewest points behind it (a large flat top of the object, seen up close, can hold more
    points than the visible table, but the table shows around and beyond it).
    """
    remaining = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    best: tuple[int, NDArray, float] | None = None
    for _ in range(config.max_planes):
        if len(remaining.points) < max(3, config.min_plane_fraction * len(points)):
            break
        plane, inliers = remaining.segment_plane(config.plane_tolerance_m, 3,
                                                 config.plane_iterations)
        if len(inliers) < config.min_plane_fraction * len(points):
            break
        normal, offset = np.asarray(plane[:3]), float(plane[3])
        if offset < 0:  # orient the normal towards the camera (at the origin)
            normal, offset = -normal, -offset
        behind = int(np.count_nonzero(points @ normal + offset < -config.plane_tolerance_m))
        if best is None or behind < best[0]:
            best = (behind, normal, offset)
        remaining = remaining.select_by_index(inliers, invert=True)
    if best is None:
        raise ValueError("no table plane in the depth image")
    return best[1], best[2]


def segment_above_plane(
    depth_m: NDArray, K: NDArray, prompt: Prompt | None, config: DepthSegmenterConfig
) -> NDArray:
    """The pure core of ``DepthSegmenter`` (see module docstring)."""
    height, width = depth_m.shape
    valid = depth_m > 0
    if np.count_nonzero(valid) < 3:
        raise ValueError("the depth image has no valid pixels")
    rows, cols = np.nonzero(valid)
    points = backproject(depth_m, K, valid)
    rng = np.random.default_rng(config.seed)
    with seeded_open3d(config.seed):
        normal, offset = table_plane(
            points[_subset_index(len(points), config.plane_samples, rng)], config
        )
        above = points @ normal + offset > config.plane_tolerance_m
        if np.count_nonzero(above) < config.min_cluster_points:
            raise ValueError("nothing stands above the table plane")
        rows, cols, points = rows[above], cols[above], points[above]
        # cluster a voxel grid of half the neighbourhood size; pixels take their voxel's label
        voxels = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(
            config.cluster_eps_m / 2.0
        )
        voxel_labels = np.asarray(voxels.cluster_dbscan(config.cluster_eps_m,
                                                        config.cluster_min_points))
    _, nearest = cKDTree(np.asarray(voxels.points)).query(points)
    labels = voxel_labels[nearest]
    ids, sizes = np.unique(labels[labels >= 0], return_counts=True)
    ids = ids[sizes >= config.min_cluster_points]
    if len(ids) == 0:
        raise ValueError("no object cluster above the table plane")
    target_uv = np.array(prompt if prompt is not None else ((width - 1) / 2, (height - 1) / 2))
    pixel_distance = np.hypot(cols - target_uv[0], rows - target_uv[1])
    if prompt is not None:  # the cluster of the pixel nearest the click
        candidates = np.isin(labels, ids)
        chosen = labels[candidates][np.argmin(pixel_distance[candidates])]
    else:  # the cluster whose pixel centroid is nearest the centre
        centres = [np.hypot(cols[labels == i].mean() - target_uv[0],
                            rows[labels == i].mean() - target_uv[1]) for i in ids]
        chosen = ids[int(np.argmin(centres))]
    label_image = np.full((height, width), -1, dtype=np.int64)
    label_image[rows, cols] = labels
    return merge_touching_clusters(label_image, int(chosen), config.merge_gap_px)


def merge_touching_clusters(label_image: NDArray, chosen: int, gap_px: int) -> NDArray:
    """The mask of cluster ``chosen`` grown by every cluster that touches it in the image.

    One part can fall into several 3D clusters where its depth jumps (a post standing on a
    disc: the post's wall is a depth edge, and edges lose their depth); in the image they
    still touch (within ``gap_px``), so they are joined back.
    """
    kernel = np.ones((2 * gap_px + 1, 2 * gap_px + 1), dtype=np.uint8)
    members = {chosen}
    while True:
        mask = np.isin(label_image, list(members))
        grown = cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
        touching = set(np.unique(label_image[grown])) - {-1} - members
        if not touching:
            return mask
        members |= touching


class DepthSegmenter(Segmenter):
    """Table plane by RANSAC, DBSCAN clusters above it, the one at the prompt (module doc)."""

    def __init__(self, config: DepthSegmenterConfig | None = None) -> None:
        self.config = config or DepthSegmenterConfig()

    def segment(self, frame: RgbdFrame, prompt: Prompt | None = None) -> NDArray:
        depth = np.asarray(frame.depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f"depth_m must be (H, W), got {depth.shape}")
        _check_prompt(prompt, depth.shape)
        return segment_above_plane(depth, np.asarray(frame.K, dtype=float), prompt, self.config)


class Sam2Segmenter(Segmenter):
    """Meta's SAM2 image predictor, prompted with one positive click.

    ``checkpoint`` is the ``.pt`` file, ``model_config`` its Hydra config name (e.g.
    ``configs/sam2.1/sam2.1_hiera_s.yaml``), both from the SAM2 release.
    """

    def __init__(self, checkpoint: str | Path, model_config: str, device: str = "cpu") -> None:
        checkpoint = Path(checkpoint)
        if not checkpoint.is_file():
            raise FileNotFoundError(f"SAM2 checkpoint not found: {checkpoint}")
        hint = "install it from github.com/facebookresearch/sam2 (pip install 'estac[learned]')"
        build = import_optional("sam2.build_sam", hint)
        predictor_module = import_optional("sam2.sam2_image_predictor", hint)
        model = build.build_sam2(model_config, str(checkpoint), device=device)
        self._predictor = predictor_module.SAM2ImagePredictor(model)

    def segment(self, frame: RgbdFrame, prompt: Prompt | None = None) -> NDArray:
        height, width = np.shape(frame.depth_m)
        _check_prompt(prompt, (height, width))
        click = prompt if prompt is not None else ((width - 1) / 2, (height - 1) / 2)
        self._predictor.set_image(np.asarray(frame.rgb))
        masks, scores, _ = self._predictor.predict(
            point_coords=np.array([click], dtype=float), point_labels=np.array([1]),
            multimask_output=True,
        )
        mask = np.asarray(masks[int(np.argmax(scores))]) > 0
        if not mask.any():
            raise ValueError(f"SAM2 found no object at {click}")
        return mask


@dataclass(frozen=True)
class SegmenterOptions:
    """What a registered segmenter may need beyond its name (the command-line flags)."""

    sam2_checkpoint: Path | None = None  # --sam2-checkpoint: the SAM2 release's .pt file
    sam2_config: str | None = None  # --sam2-config: its Hydra config name
    device: str = "cpu"  # the torch device SAM2 runs on


SEGMENTERS: Registry[Callable[[SegmenterOptions], Segmenter]] = Registry("segmenter")


@SEGMENTERS.register("depth")
def _depth_segmenter(options: SegmenterOptions) -> Segmenter:
    return DepthSegmenter()


@SEGMENTERS.register("sam2")
def _sam2_segmenter(options: SegmenterOptions) -> Segmenter:
    if options.sam2_checkpoint is None or options.sam2_config is None:
        raise ValueError("--segmenter sam2 needs --sam2-checkpoint PATH and --sam2-config NAME")
    return Sam2Segmenter(options.sam2_checkpoint, options.sam2_config, options.device)


def make_segmenter(name: str, options: SegmenterOptions | None = None) -> Segmenter:
    """A fresh segmenter by registry name; unknown names list the valid ones."""
    return SEGMENTERS[name](options or SegmenterOptions())
