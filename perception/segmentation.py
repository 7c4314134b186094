"""The target's mask in an RGB-D frame: ``Segmenter.segment(frame, prompt) -> mask``.

``prompt`` is a pixel ``(u, v)`` on the target (the click the operator gives SAM2), or
``None`` for "the object nearest the image centre". Masks are boolean (H, W).

``DepthSegmenter`` is the classical fallback: the table is the dominant plane (RANSAC),
what stands above it is clustered (DBSCAN), and the cluster at the prompt (or nearest the
image centre) is the target. ``Sam2Segmenter`` wraps Meta's SAM2 when it is installed.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from perception.cameras import RgbdFrame, backproject
from perception.optional import import_optional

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
    cluster_eps_m: float = 0.004  # DBSCAN neighbourhood
    cluster_min_points: int = 3  # DBSCAN core size, in voxels of cluster_eps_m / 2
    min_cluster_points: int = 50  # smaller clusters are noise
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("plane_tolerance_m", "cluster_eps_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("plane_iterations", "plane_samples", "cluster_min_points",
                     "min_cluster_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def _subset_index(count: int, limit: int, rng: np.random.Generator) -> NDArray:
    return np.arange(count) if count <= limit else np.sort(rng.choice(count, limit, replace=False))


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
    o3d.utility.random.seed(config.seed)
    fit = _subset_index(len(points), config.plane_samples, rng)
    plane, _ = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[fit])).segment_plane(
        config.plane_tolerance_m, 3, config.plane_iterations
    )
    normal, offset = np.asarray(plane[:3]), float(plane[3])
    if offset < 0:  # orient the plane normal towards the camera (at the origin)
        normal, offset = -normal, -offset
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
    mask = np.zeros((height, width), dtype=bool)
    mask[rows[labels == chosen], cols[labels == chosen]] = True
    return mask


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
