"""RGB-D camera interface shared by the RealSense driver, replay and the simulated camera.

Conventions: ``rgb`` is uint8 (H, W, 3) in RGB order; ``depth_m`` is float32 (H, W) in metres
along the optical axis, 0 where the sensor has no reading; ``K`` is the 3x3 pinhole matrix of
the colour camera, to which depth is aligned. The camera frame is OpenCV's: x right, y down,
z forward. ``t_s`` is on the camera's own clock (monotonic for hardware, simulated seconds in
the twin).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from types import TracebackType

from numpy.typing import NDArray


@dataclass(frozen=True)
class RgbdFrame:
    t_s: float
    rgb: NDArray
    depth_m: NDArray
    K: NDArray


class RgbdCamera(abc.ABC):
    """A colour + aligned depth camera: ``connect()``, ``read()``, ``disconnect()``."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device; raise ``ConnectionError`` with one clear line when it cannot."""

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> RgbdFrame:
        """The newest frame, waiting up to ``timeout_s`` (``TimeoutError`` otherwise)."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Release the device; safe to call twice."""

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    def __enter__(self) -> RgbdCamera:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()
