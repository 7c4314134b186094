"""The base of every device interface: the tactile sensor, the arm and the RGB-D camera.

It lives in ``estac.core``, the bottom layer, so that the device interfaces of every package
build on it without importing one another.
"""

from __future__ import annotations

import abc
from typing import Self


class DeviceNotConnectedError(ConnectionError):
    """A device method that needs a connection was called before ``connect()``."""


class DeviceFault(RuntimeError):
    """A connected device failed during a run (a protective stop, a lost connection, stale or
    frozen readings). Whoever raises it has stopped what it commands; the message names the
    fault in one line."""


class Device(abc.ABC):
    """``connect()`` / ``disconnect()``, ``is_connected``, and ``with device: ...``."""

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the device; raise ``ConnectionError`` with one clear line when it cannot."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Release the device; safe to call twice."""

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.disconnect()
