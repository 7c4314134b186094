"""The RGB-D camera interface, below the RealSense driver, replay and the simulated camera.

Conventions: ``rgb`` is uint8 (H, W, 3) in RGB order; ``depth_m`` is float32 (H, W) in metres
along the optical axis, 0 where the sensor has no reading; ``K`` is the 3x3 pinhole matrix of
the colour camera, to which depth is aligned. The camera frame is OpenCV's: x right, y down,
z forward. ``t_s`` is on the camera's own clock (monotonic for hardware, simulated seconds in
the twin).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from estac.core.device import Device


@dataclass(frozen=True)
class RgbdFrame:
    t_s: float
    rgb: NDArray
    depth_m: NDArray
    K: NDArray


class RgbdCamera(Device):
    """A colour + aligned depth camera: ``connect()``, ``read()``, ``disconnect()``."""

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> RgbdFrame:
        """The newest frame, waiting up to ``timeout_s`` (``TimeoutError`` otherwise)."""


def backproject(depth_m: NDArray, K: NDArray, mask: NDArray) -> NDArray:
    """Camera-frame points (N, 3) of the masked pixels with valid depth."""
    v, u = np.nonzero(np.asarray(mask, dtype=bool) & (depth_m > 0))
    z = depth_m[v, u].astype(float)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.column_stack([x, y, z])


class CameraNotConnectedError(ConnectionError):
    """``read()`` before ``connect()`` (or after ``disconnect()``)."""


def check_frame(frame: RgbdFrame) -> None:
    """Raise ``ValueError`` when a frame breaks the conventions of this module."""
    rgb, depth = np.asarray(frame.rgb), np.asarray(frame.depth_m)
    if depth.ndim != 2 or rgb.shape != (*depth.shape, 3):
        raise ValueError(f"rgb {rgb.shape} and depth {depth.shape} must be (H, W, 3) and (H, W)")
    if rgb.dtype != np.uint8 or depth.dtype != np.float32:
        raise ValueError(f"rgb must be uint8 and depth float32, got {rgb.dtype}, {depth.dtype}")
    if np.shape(frame.K) != (3, 3):
        raise ValueError(f"K must be 3x3, got {np.shape(frame.K)}")
