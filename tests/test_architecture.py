"""The package graph stays acyclic: each package imports only the packages below it.

Layers, bottom to top (docs/architecture.md): core < tactile < control < models < perception
< pipeline. Every ``import`` and ``from ... import`` in the source counts, lazy ones inside
functions included; a failure names the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("core", "tactile", "control", "models", "perception", "pipeline")


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _estac_imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported estac package) of every import of an ``estac.*`` module in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] in LAYERS:
                found.append((node.lineno, f"top-level '{parts[0]}' (use estac.{parts[0]})"))
            elif parts[0] == "estac" and len(parts) > 1:
                found.append((node.lineno, parts[1]))
    return found


def layer_violations(package: str) -> list[str]:
    allowed = set(LAYERS[: LAYERS.index(package) + 1])
    problems = []
    for path in _sources(package):
        for line, imported in _estac_imports(path):
            if imported not in allowed:
                below = ", ".join(LAYERS[: LAYERS.index(package)]) or "nothing"
                problems.append(
                    f"{path.relative_to(ROOT)}:{line}: imports {imported}; "
                    f"{package} may import only {below}"
                )
    return problems


@pytest.mark.parametrize("package", LAYERS)
def test_each_package_imports_only_layers_below(package: str) -> None:
    assert layer_violations(package) == []


def test_the_check_names_the_file_and_line_of_a_wrong_import(tmp_path, monkeypatch) -> None:
    fake_root = tmp_path
    for layer in LAYERS:
        (fake_root / layer).mkdir()
    (fake_root / "control" / "bad.py").write_text(
        "import numpy\n\ndef f():\n    from estac.pipeline.trial import run_trial\n"
    )
    (fake_root / "tactile" / "old.py").write_text("from control.esc import EscConfig\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", fake_root)
    assert layer_violations("control") == [
        "control/bad.py:4: imports pipeline; control may import only core, tactile"
    ]
    assert layer_violations("tactile") == [
        "tactile/old.py:1: imports top-level 'control' (use estac.control); "
        "tactile may import only core"
    ]


@pytest.mark.parametrize("package", LAYERS[:-1])
def test_command_line_tools_live_only_in_pipeline(package: str) -> None:
    tools = [
        f"{path.relative_to(ROOT)}:{node.lineno}"
        for path in _sources(package)
        for node in ast.walk(ast.parse(path.read_text()))
        if (isinstance(node, ast.Import) and any(a.name == "argparse" for a in node.names))
        or (isinstance(node, ast.FunctionDef) and node.name == "main")
    ]
    assert tools == []
