"""The tactile sensor interface shared by the GelSight Mini driver and its simulated twin.

Clock convention: ``TactileFrame.t_s`` and ``TactileSensor.clock_s()`` read the same clock,
the sensor's own: ``time.monotonic()`` for hardware, simulated seconds for the twin. The
insertion loop measures frame age (the stale-sensor watchdog) as ``clock_s() - frame.t_s``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

from numpy.typing import NDArray

from estac.core.device import Device


class SensorTimeout(TimeoutError):
    """No new frame arrived within the time asked for."""


@dataclass(frozen=True)
class TactileFrame:
    """One tactile image: grey uint8 (H, W), 240 x 320 by default, taken at ``t_s``."""

    t_s: float
    image: NDArray


class TactileSensor(Device):
    """A tactile camera: ``connect()``, ``read()`` the newest frame, ``disconnect()``."""

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> TactileFrame:
        """The newest frame not returned before, waiting up to ``timeout_s``.

        Never returns a frame older than one already returned; raises ``SensorTimeout``
        when nothing new arrives in time.
        """

    @abc.abstractmethod
    def clock_s(self) -> float:
        """Now, on the clock that stamps the frames."""
