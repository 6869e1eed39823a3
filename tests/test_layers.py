"""The layout holds: imports flow down the layers, the core imports no web or 3D library, the API and
the 3D scene never import each other, and no import cycles. (Files are split along what they own, not to
meet a line count: there is no line rule.)

Layers, bottom up: kinematics <- hardware <- server.core <- server.trials <- server.api | server.scene <-
server (top: settings, app, cli); ``server.compat_viser`` sits beside them and imports none. See
docs/architecture.md."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("kinematics", "hardware", "server")

FORBIDDEN: dict[str, set[str]] = {
    "kinematics": {"hardware", "server"},
    "hardware": {"server"},
    "server.core": {"server.api", "server.scene", "server.trials", "server.settings", "server.app",
                    "server.cli", "fastapi", "starlette", "pydantic", "viser", "uvicorn", "websockets"},
    "server.trials": {"server.api", "server.scene", "server.settings", "server.app", "server.cli",
                      "fastapi", "starlette", "pydantic", "viser", "uvicorn", "websockets"},
    # The viser proxy serves viser's bundled client files, so the api may import viser (not the scene).
    "server.api": {"server.scene", "server.settings", "server.app", "server.cli"},
    "server.scene": {"server.api", "server.settings", "server.app", "server.cli", "fastapi", "starlette",
                     "uvicorn"},
    # viser's internals, for the api and the scene alike: beside the layers, so it imports none of them.
    "server.compat_viser": {"kinematics", "hardware", "server.core", "server.trials", "server.api",
                            "server.scene", "server.settings", "server.app", "server.cli", "fastapi",
                            "starlette", "uvicorn"},
}
"""Module prefix -> prefixes it must never import."""

# kinematics holds the paper's maths only: no I/O, threads or clocks.
KINEMATICS_BANNED = {"threading", "time", "socket", "serial", "os", "io", "asyncio", "subprocess"}


def _module(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _files() -> list[Path]:
    return sorted(p for top in SOURCES for p in (ROOT / top).rglob("*.py"))


def _type_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (annotations only, never run)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            out.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return out


def _imports(path: Path, *, type_checking: bool = False) -> set[str]:
    """Absolute module names imported by ``path`` at run time (relative imports resolved); with
    ``type_checking``, those under ``if TYPE_CHECKING:`` too."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _module(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    return _names(tree, package, type_checking=type_checking)


def _names(tree: ast.AST, package: list[str], *, type_checking: bool) -> set[str]:
    skip = set() if type_checking else _type_only(tree)
    names: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)
    return names


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_imports_flow_down(layer: str) -> None:
    files = [f for f in _files() if _under(_module(f), layer)]
    assert files, f"{layer} has no Python files"
    bad = {
        str(f.relative_to(ROOT)): sorted(
            n for n in _imports(f) if any(_under(n, b) for b in FORBIDDEN[layer])
        )
        for f in files
    }
    assert not {k: v for k, v in bad.items() if v}, "imports against the layers"


def test_kinematics_does_no_io_threads_or_clocks() -> None:
    bad = {
        str(f.relative_to(ROOT)): sorted({n.split(".")[0] for n in _imports(f)} & KINEMATICS_BANNED)
        for f in _files() if _under(_module(f), "kinematics")
    }
    assert not {k: v for k, v in bad.items() if v}, f"kinematics imports I/O, threads or clocks: {bad}"


def test_no_import_cycles() -> None:
    """Not even through ``if TYPE_CHECKING:``: a module that needs another's type to describe its own
    input is one half of a pair that cannot be read, tested or moved apart."""
    modules = {_module(f): f for f in _files()}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for imp in _imports(path, type_checking=True):
            # "from server.core import loop" names the module server.core.loop if it exists.
            target = imp if imp in modules else imp.rsplit(".", 1)[0]
            if target in modules and target != name and not _under(name, target):
                deps.add(target)
        graph[name] = deps
    seen: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        seen[node] = 1
        stack.append(node)
        for nxt in graph[node]:
            if seen.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt):], nxt]
                pytest.fail(f"import cycle: {' -> '.join(cycle)}")
            if nxt not in seen:
                visit(nxt)
        stack.pop()
        seen[node] = 2

    for node in sorted(graph):
        if node not in seen:
            visit(node)


def test_the_checker_sees_a_violation() -> None:
    """The import parser resolves what the layer tests rely on (a checker that sees nothing passes all)."""
    core = _imports(ROOT / "server" / "core" / "controller.py")
    assert "server.core.validate" in core and "kinematics" in core
    # An import for annotations only: seen by the cycle test, not by the layer tests.
    typed = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .loop import GaitLoop\n")
    assert "server.core.loop" in _names(typed, ["server", "core"], type_checking=True)
    assert "server.core.loop" not in _names(typed, ["server", "core"], type_checking=False)
