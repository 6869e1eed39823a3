"""Imports only flow down the layers of DESIGN.md: kinematics <- hardware <- server."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "kinematics": {"hardware", "server"},
    "hardware": {"server"},
}
# kinematics holds the paper's maths only: no I/O, threads or clocks.
KINEMATICS_BANNED = {"threading", "time", "socket", "serial", "os", "io", "asyncio", "subprocess"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_flow_down(layer: str) -> None:
    files = sorted((ROOT / layer).rglob("*.py"))
    assert files, f"{layer}/ has no Python files"
    bad = {
        str(f.relative_to(ROOT)): sorted(_imports(f) & FORBIDDEN[layer])
        for f in files
        if _imports(f) & FORBIDDEN[layer]
    }
    assert not bad, f"upward imports: {bad}"


def test_kinematics_does_no_io_threads_or_clocks() -> None:
    bad = {
        str(f.relative_to(ROOT)): sorted(_imports(f) & KINEMATICS_BANNED)
        for f in sorted((ROOT / "kinematics").rglob("*.py"))
        if _imports(f) & KINEMATICS_BANNED
    }
    assert not bad, f"kinematics imports I/O, threads or clocks: {bad}"
