"""The import direction of runtime's subpackages (docs/architecture.md, "Layers")."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

RUNTIME = Path(__file__).resolve().parents[2] / "runtime"

# What each subpackage may import from runtime, besides itself.
ALLOWED = {
    "planning": set(),
    "control": set(),
    "bus": {"planning", "control"},
    "recording": {"planning", "control", "bus"},
    "nodes": {"planning", "control", "bus", "recording"},
    "launch": {"planning", "control", "bus"},
    "cli": {"planning", "control", "bus", "recording", "nodes", "launch"},
}


def _runtime_imports(path: Path) -> set[str]:
    """The runtime subpackages a module imports (top-level or inside functions)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "runtime" and len(parts) > 1:
                found.add(parts[1])
    return found


def test_every_subpackage_is_declared() -> None:
    packages = {p.name for p in RUNTIME.iterdir() if (p / "__init__.py").exists()}
    assert packages == set(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_go_one_way(package: str) -> None:
    bad = {}
    for path in sorted((RUNTIME / package).rglob("*.py")):
        wrong = _runtime_imports(path) - ALLOWED[package] - {package}
        if wrong:
            bad[str(path.relative_to(RUNTIME))] = sorted(wrong)
    assert not bad, f"imports against the layering: {bad}"


def test_runtime_never_imports_plugins_or_sim() -> None:
    bad = []
    for path in sorted(RUNTIME.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            mod = node.module if isinstance(node, ast.ImportFrom) else None
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [mod]
            bad += [
                f"{path.name}: {n}" for n in names if n and n.split(".")[0] in {"sim", "plugins"}
            ]
    assert not bad
