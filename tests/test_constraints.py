"""scripts/constraints.txt, the versions results were measured with, agrees with pyproject.toml:
each line is an exact pin, and a pin of a declared dependency satisfies its declared range."""

from __future__ import annotations

import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _pins() -> dict[str, Requirement]:
    lines = (ROOT / "scripts" / "constraints.txt").read_text().splitlines()
    pins = [Requirement(line) for line in lines if line.strip() and not line.startswith("#")]
    return {canonicalize_name(pin.name): pin for pin in pins}


def _declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = [item for group in project["optional-dependencies"].values() for item in group]
    return [Requirement(item) for item in project["dependencies"] + extras]


def test_every_constraint_is_an_exact_pin() -> None:
    for name, requirement in _pins().items():
        (specifier,) = requirement.specifier
        assert specifier.operator == "==" and "*" not in specifier.version, name


def test_each_pin_satisfies_the_declared_range() -> None:
    pins = _pins()
    checked = 0
    for declared in _declared():
        pin = pins.get(canonicalize_name(declared.name))
        if pin is None:
            continue
        (specifier,) = pin.specifier
        assert declared.specifier.contains(specifier.version, prereleases=True), (
            f"{declared.name}: pinned {specifier.version}, declared {declared.specifier}")
        checked += 1
    assert checked >= 8  # the engines and the test tools are all declared
