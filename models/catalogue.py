"""The object catalogue: insertion objects by id (AutoMate assemblies, locks, user files).

Frames: every object has one "assembled" frame (the AutoMate convention: metres, z up, the
target's base at z = 0, the held part inserted along -z). Both meshes are given in it, in the
assembled pose. ``T_target_opening`` places the opening frame in that frame: origin at the
centre of the opening's mouth, +z pointing out of the hole (so insertion moves along -z of
the opening frame), x and y in the face plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from numpy.typing import NDArray


@dataclass(frozen=True)
class Symmetry:
    """Rotational symmetry of the target about the opening's z axis, for pose metrics.

    ``order``: 1 = none, n >= 2 = n-fold, 0 = continuous (any angle).
    """

    order: int = 1


@dataclass(frozen=True)
class InsertionObject:
    object_id: str
    name: str
    held_mesh: trimesh.Trimesh  # plug / key, assembled frame, metres
    target_mesh: trimesh.Trimesh  # socket / lock, assembled frame, metres
    T_target_opening: NDArray  # (4, 4), see module docstring
    depth_m: float  # how far the held part travels from the mouth to fully inserted
    geometry_source: str  # e.g. "automate:/path/00015", "stand-in (parametric)", "parametric"
    chamfer_mm: float = 0.0
    symmetry: Symmetry = field(default_factory=Symmetry)
    kind: str = "automate"  # "automate", "lock", "user", "parametric"
