"""The package as users install it: a wheel built from the source, installed into a fresh venv with its
declared dependencies (from the package index, as ``pip install morphing-milr`` would), ``milr serve``
started from there, in a folder far from this checkout, and the console page loaded from it.

A dependency the code imports but the package does not declare, or a page file left out of the wheel,
fails here and nowhere else: every other test runs from the checkout's editable install.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.serve_process import ROOT, free_port, start_milr_serve, wait_served

# One worker builds the wheel once for every test here (a module fixture on two xdist workers is built
# twice: 30 s of CPU each).
pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("wheel")]

# What this checkout may hold beside its source (its venv, caches, build and run outputs): at any depth,
# and at the top only (``server/trials`` is source).
_ANYWHERE = shutil.ignore_patterns(".git", "__pycache__", "*.pyc", ".pytest_cache", ".ruff_cache",
                                   ".hypothesis", "*.egg-info", "node_modules")
_AT_THE_TOP = {".venv", "build", "dist", "test-artifacts", "trials", "sweeps"}


def _not_source(folder: str, names: list[str]) -> set[str]:
    top = {n for n in names if n in _AT_THE_TOP} if Path(folder) == ROOT else set()
    return top | set(_ANYWHERE(folder, names))
_ASSET = re.compile(r'(?:src|href)="([\w./-]+\.(?:js|css))"')


def _run(cmd: list[str], *, cwd: Path, timeout_s: float) -> str:
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout_s, check=False)
    assert done.returncode == 0, f"{' '.join(cmd)} exited {done.returncode}:\n{done.stdout[-3000:]}\n" \
                                 f"{done.stderr[-3000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A fresh venv with the wheel of this source installed; its bin folder."""
    root = tmp_path_factory.mktemp("wheel")
    source = root / "source"
    shutil.copytree(ROOT, source, ignore=_not_source, symlinks=True)
    # build isolates the build (setuptools from the index, as pip would) and writes into source only.
    _run([sys.executable, "-m", "build", "--wheel", "--outdir", str(root / "dist"), str(source)],
         cwd=root, timeout_s=600)
    wheels = sorted((root / "dist").glob("morphing_milr-*.whl"))
    assert len(wheels) == 1, wheels
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], cwd=root, timeout_s=300)
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
          str(wheels[0])], cwd=root, timeout_s=900)
    yield venv / "bin"


def test_the_wheel_carries_the_console_page(installed: Path) -> None:
    find = "import importlib.util; print(importlib.util.find_spec('web').submodule_search_locations[0])"
    where = _run([str(installed / "python"), "-c", find], cwd=installed, timeout_s=60).strip()
    page = Path(where)
    assert page.is_relative_to(installed.parent), f"the page came from {page}, not from the venv"
    shipped = sorted(p.name for p in page.iterdir() if p.suffix in {".html", ".js", ".css"})
    ours = sorted(p.name for p in (ROOT / "web").iterdir() if p.suffix in {".html", ".js", ".css"})
    assert shipped == ours


def test_milr_serve_from_the_wheel_serves_the_page(installed: Path, tmp_path: Path) -> None:
    port = free_port()
    # Its own environment: nothing of this checkout on the path, and no MILR_WEB_DIR.
    env = {"PATH": f"{installed}:/usr/bin:/bin", "HOME": str(tmp_path)}
    served = start_milr_serve(["--port", str(port), "--headless", "--data-dir", str(tmp_path / "trials")],
                              config=None, milr=[str(installed / "milr")], cwd=tmp_path, env=env)
    try:
        base = wait_served(served, port, timeout_s=120)
        page = httpx.get(f"{base}/", timeout=10)
        assert page.status_code == 200
        assert page.text == (ROOT / "web" / "index.html").read_text(encoding="utf-8")
        assets = _ASSET.findall(page.text)
        assert "console.js" in [Path(a).name for a in assets]
        for asset in assets:
            answer = httpx.get(f"{base}/{asset.lstrip('./')}", timeout=10)
            assert answer.status_code == 200, asset
            assert answer.content == (ROOT / "web" / asset.lstrip("./")).read_bytes()
        assert httpx.get(f"{base}/api/health", timeout=10).json()["status"] == "ok"
    finally:
        code = served.stop()
    assert code == 0, "\n".join(served.output[-30:])


def test_milr_serve_without_its_page_refuses_to_start_and_says_where_it_looked(tmp_path: Path) -> None:
    empty = tmp_path / "no-page"
    empty.mkdir()
    served = start_milr_serve(["--port", str(free_port()), "--headless"], config=None,
                              env={**os.environ, "MILR_WEB_DIR": str(empty)}, cwd=tmp_path)
    code = served.proc.wait(timeout=60)
    served.stop()
    out = "\n".join(served.output)
    assert code == 2, out
    assert f"no index.html in {empty}" in out
    assert "milr: open" not in out  # it stopped before the robot was connected
