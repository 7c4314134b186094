"""The twin's physical parameters by name, changed for one run: sensitivity and identification.

``estac-experiment --twin grasp.finger_stiffness_n_m=5000`` runs a preset on a twin whose
fingers are stiffer. Each name is a field of the scene's settings (``ContactConfig``,
``GraspCompliance``), of the simulated GelSight's timing and noise (``SimGelSightConfig``) or
of every spring pin of a lock (``SpringPin``); docs/simulation.md
gives each one's value, source and effect. The controllers' settings are not among them:
they keep the paper's values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace

from estac.models.catalogue import InsertionObject
from estac.models.scene import ContactConfig, GraspCompliance, SceneConfig
from estac.models.sim_gelsight import SimGelSightConfig

PIN_SECTION = "pins"
CONTACT_FIELDS = ("friction", "solref_timeconst_s", "solref_dampratio")
GELSIGHT_FIELDS = ("frame_rate_hz", "frame_jitter_s", "latency_s", "noise_sigma")
PIN_FIELDS = ("preload_n", "stiffness_n_per_m")
MAY_BE_ZERO = ("contact.friction", "gelsight.frame_jitter_s", "gelsight.latency_s",
               "gelsight.noise_sigma")
PARAMETER_NAMES = (
    *(f"contact.{name}" for name in CONTACT_FIELDS),
    *(f"grasp.{f.name}" for f in fields(GraspCompliance)),
    *(f"gelsight.{name}" for name in GELSIGHT_FIELDS),
    *(f"{PIN_SECTION}.{name}" for name in PIN_FIELDS),
)


@dataclass(frozen=True)
class TwinParameters:
    """Changes to the twin's defaults, as (name, value) pairs in the order given."""

    changes: tuple[tuple[str, float], ...] = ()

    @classmethod
    def parse(cls, texts: Sequence[str], option: str = "--twin") -> TwinParameters:
        """``["grasp.tilt_stiffness_nm_rad=1.0", ...]`` (a name given twice: the last value);
        a ``ValueError`` naming ``option`` for an unknown name, a value that is no finite
        positive number, or a value the twin refuses."""
        changes: dict[str, float] = {}
        for text in texts:
            name, sep, value = text.partition("=")
            if not sep:
                raise ValueError(f"{option} {text!r}: expected NAME=VALUE")
            if name not in PARAMETER_NAMES:
                raise ValueError(f"{option}: unknown twin parameter {name!r}; known: "
                                 f"{', '.join(PARAMETER_NAMES)}")
            try:
                number = float(value)
            except ValueError:
                number = math.nan
            if not math.isfinite(number):
                raise ValueError(f"{option} {name}: {value!r} is not a finite number")
            may_be_zero = name in MAY_BE_ZERO
            if number < 0 or (number == 0 and not may_be_zero):
                raise ValueError(f"{option} {name}: must be {'>=' if may_be_zero else '>'} 0, "
                                 f"got {value}")
            changes[name] = number
        parameters = cls(tuple(changes.items()))
        try:
            parameters.scene_config()  # the twin's own checks (a contact softer than stable)
            parameters.gelsight_config(seed=0)
        except ValueError as exc:
            raise ValueError(f"{option}: {exc}") from exc
        return parameters

    def __str__(self) -> str:
        """``name=value`` pairs, exact (the ``twin`` column of a trials CSV); empty: none."""
        return " ".join(f"{name}={value!r}" for name, value in self.changes)

    def _section(self, section: str) -> dict[str, float]:
        return {name.split(".", 1)[1]: value for name, value in self.changes
                if name.split(".", 1)[0] == section}

    def scene_config(self) -> SceneConfig:
        """The scene's settings with these changes (MuJoCo's contact and the grasp)."""
        return SceneConfig(contact=replace(ContactConfig(), **self._section("contact")),
                           compliance=replace(GraspCompliance(), **self._section("grasp")))

    def gelsight_config(self, seed: int) -> SimGelSightConfig:
        """The simulated GelSight's settings with these changes, its noise seeded by ``seed``."""
        return SimGelSightConfig(seed=seed, **self._section("gelsight"))

    def object(self, obj: InsertionObject) -> InsertionObject:
        """``obj`` with its spring pins changed (a lock), else itself."""
        pins = self._section(PIN_SECTION)
        if not pins or not obj.spring_pins:
            return obj
        return replace(obj, spring_pins=tuple(replace(p, **pins) for p in obj.spring_pins))
