"""Optional dependencies (pyrealsense2, sam2, FoundationPose): imported only when used."""

from __future__ import annotations

import importlib
from types import ModuleType


class MissingDependencyError(ImportError, RuntimeError):
    """An optional package is not installed.

    An ``ImportError`` for callers that test for one, and a ``RuntimeError`` so entry points
    report it in one line (``estac.pipeline.cli``).
    """


def import_optional(module_name: str, install_hint: str) -> ModuleType:
    """Import ``module_name`` or raise ``MissingDependencyError`` saying how to install it."""
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise MissingDependencyError(
            f"the optional package '{module_name}' is not installed ({exc}); {install_hint}",
            name=module_name,
        ) from exc
