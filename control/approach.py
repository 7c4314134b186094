"""The last millimetres to a vision start, felt for: the approach stops where the gel touches.

A vision start puts the held tip on the opening the camera estimated, with no stand-off (as
the paper does). A real cell's estimate can be millimetres off along the axis
(docs/simulation.md, the vision error budget): a start estimated too deep would press the tip
into the target's face at the end of a blind move, the strain past the abort before the
controller's first step. So the approach covers its last ``guard_m`` in steps of ``step_m``,
reading the strain after each, and stops at the first step whose strain leaves the tracker's
dead band. It then goes back to the step before, where nothing was felt, and that is where
the insertion starts.

The step bounds the press: the frame read after a step shows the tip where the step left it,
so a contact is felt at most ``step_m`` past the face. Where the tip is pressed already when
the guard starts (an estimate more than ``guard_m`` too deep), the first frame is the
tracker's reference and the press goes unseen: the guard covers errors up to ``guard_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from estac.control.insertion import StrainSource
from estac.control.safety import GuardedArm, StopReason

_Y = 1


@dataclass(frozen=True)
class ContactGuard:
    """How the approach feels its way to the start; metres and seconds, task frame."""

    guard_m: float = 0.005  # felt for over the last 5 mm: the vision error budget along the
    # axis is 1-2 mm (docs/simulation.md), and as much again
    step_m: float = 0.0002  # a contact is felt at most this far past the face
    speed_m_s: float = 0.001  # each step's speed: the free feed of esc-adaptive

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ContactGuard.{item.name} must be finite and > 0, got {value}")
        if self.step_m > self.guard_m:
            raise ValueError("ContactGuard.step_m must not exceed guard_m")


@dataclass(frozen=True)
class FeltApproach:
    """Where the guarded approach ended: ``start_y_m`` along the task axis (0: the planned
    start); ``felt_y_m`` the step where the target was felt (None: nothing was)."""

    start_y_m: float
    felt_y_m: float | None
    strain_px: float  # the strain that stopped it (0 when nothing was felt)
    frames: int  # tactile frames read


class ApproachStopped(RuntimeError):
    """The approach could not go on: a refused move, or the tactile sensor failed."""


def feel_to_start(guarded: GuardedArm, source: StrainSource, guard: ContactGuard,
                  start_y_m: float = 0.0) -> FeltApproach:
    """From the tip held ``guard.guard_m`` before ``start_y_m`` (the caller's move), step to
    it, stopping at the first felt strain and going back one step. The first frame is the
    tracker's reference. ``ApproachStopped`` when a move is refused or no strain can be read
    (the caller's ``finally`` stops the arm)."""
    steps = math.ceil(guard.guard_m / guard.step_m - 1e-9)
    ys = np.minimum(start_y_m - guard.guard_m + guard.guard_m * np.arange(steps + 1) / steps,
                    start_y_m)
    frames = 0
    previous_y_m = float(ys[0])
    for i, y_m in enumerate(ys):
        if i:
            _move(guarded, float(y_m), guard.speed_m_s)
        sample = source.next()
        if isinstance(sample, StopReason):
            guarded.halt(sample)
            raise ApproachStopped(f"approach stopped: {sample.value}")
        frames += 1
        if sample.strain_px > 0.0:
            _move(guarded, previous_y_m, guard.speed_m_s)
            return FeltApproach(previous_y_m, float(y_m), sample.strain_px, frames)
        previous_y_m = float(y_m)
    return FeltApproach(start_y_m, None, 0.0, frames)


def _move(guarded: GuardedArm, y_m: float, speed_m_s: float) -> None:
    verdict = guarded.approach(np.array([0.0, y_m, 0.0, 0.0, 0.0, 0.0]), speed_m_s)
    if not verdict.allowed:
        assert verdict.reason is not None
        raise ApproachStopped(f"approach refused by the safety envelope: {verdict.reason.value}")
