"""`milr sweep`: grid files checked before anything runs, a small sim grid on the local process pool and
the same grid through the Ray path (a local Ray instance), one CSV row per point, a failed run as an error
row."""

from __future__ import annotations

import csv
import re
import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from server.cli.sweep import run_sweep
from server.sweep_exec import RunTask, run_point
from server.trials.sweep import GridError, cell, load_grid
from server.trials.sweep_table import HEAD_COLUMNS

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "examples" / "sweeps" / "smoke.toml"

# Two gait points that run, and two that fault early on the twin (a 0.001 mm tracking tolerance, held for
# 0.05 s of loop time, that no spool keeps: one encoder tick is 15 um of cable): the core accepts the script,
# the robot cannot carry on: an error row.
GRID = """\
name = "sweep test"
[sweep]
backend = "sim"
speed = "max"
cycles = 1.5

[script]
name = "sweep test"
[script.settings]
tracking_hold_s = 0.05
[[script.step]]
gait = "lateral_undulation"
A_deg = 40
xi = 1.1
omega_hz = 0.2
cycles = 9

[grid]
G = [0, 0.5]
settings.tracking_tol_mm = [5.0, 0.001]
"""


def _write(tmp_path: Path, text: str, name: str = "grid.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _rows(out: Path) -> tuple[list[str], list[dict[str, str]]]:
    with (out / "sweep.csv").open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _check_sweep(out: Path, grid_path: Path) -> None:
    """The table of GRID: one row per point in point order, the parameters as expanded, the failing points
    as error rows, the world metrics of the finished ones, and the page."""
    grid = load_grid(grid_path)
    header, rows = _rows(out)
    assert header[: 3 + len(HEAD_COLUMNS)] == ["point_id", "G", "settings.tracking_tol_mm", *HEAD_COLUMNS]
    assert [r["point_id"] for r in rows] == [p.point_id for p in grid.points] == ["p0000", "p0001", "p0002",
                                                                                 "p0003"]
    for row, point in zip(rows, grid.points, strict=True):
        params = dict(point.params)
        assert row["G"] == cell(params["G"]) and row["settings.tracking_tol_mm"] == cell(
            params["settings.tracking_tol_mm"])
        run = out / row["trial_dir"]
        assert (run / "report.json").is_file() and (run.parent / "script.toml").is_file()
        if params["settings.tracking_tol_mm"] == 0.001:
            assert row["status"] == "error"
            assert "not following" in row["error"], row
        else:
            assert row["status"] == "done" and row["error"] == "", row
            assert row["verdict"] in ("pass", "fail", "not_checkable")
            assert float(row["seg0.locomotion.body_lengths_per_cycle"]) == pytest.approx(
                float(row["seg0.locomotion.body_lengths_per_cycle"]))  # a number, not empty
            assert float(row["wall_s"]) > 0 and int(row["ticks"]) > 100
    page = (out / "sweep.html").read_text()
    svgs = re.findall(r"<svg.*?</svg>", page, re.S)
    assert svgs and all(ET.fromstring(s) is not None for s in svgs)  # well-formed inline SVG
    assert "against G" in page and "<script" not in page


def test_the_grid_expands_in_a_stable_order_with_every_value_in_its_script() -> None:
    grid = load_grid(SMOKE)
    assert grid.backend == "sim" and grid.speed == float("inf") and grid.swept == ("G", "seed")
    assert [(p.point_id, p.params) for p in grid.points] == [
        ("p0000", (("G", 0), ("seed", 1))), ("p0001", (("G", 0), ("seed", 2))),
        ("p0002", (("G", 0.5), ("seed", 1))), ("p0003", (("G", 0.5), ("seed", 2)))]
    last = grid.points[-1]
    assert 'G = 0.5' in last.script_toml and "cycles = 2" in last.script_toml
    assert "seconds" not in last.script_toml and 'name = "smoke p0003"' in last.script_toml
    assert dict(last.settings) == {"backend": "sim", "sim.speed": float("inf"), "sim.seed": 2}
    assert load_grid(SMOKE).points == grid.points  # the same file, the same points


def test_a_base_script_by_path_and_an_arena_axis(tmp_path: Path) -> None:
    script = ROOT / "examples" / "trials" / "sidewinding.toml"
    path = _write(tmp_path, f'script = "{script}"\n[sweep.arena]\nkind = "lattice"\n'
                            '[grid]\nA_v_deg = [20, 30]\narena.spacing_m = [0.3, 0.4]\n')
    grid = load_grid(path)
    assert len(grid.points) == 4 and grid.name == "grid"
    p = grid.points[1]
    assert dict(p.params) == {"A_v_deg": 20, "arena.spacing_m": 0.4}
    assert dict(p.overrides()["sim.arena"]) == {"kind": "lattice", "spacing_m": 0.4}
    assert "A_v_deg = 20" in p.script_toml and "A_h_deg = 60" in p.script_toml
    assert p.overrides()["sim.speed"] == float("inf")


BASE = """\
[script]
name = "bad"
[[script.step]]
gait = "lateral_undulation"
A_deg = 60
xi = 1.1
omega_hz = 0.1
cycles = 1
"""


@pytest.mark.parametrize(("text", "needles"), [
    ("[grid]\nfoo = [1]\n" + BASE, ["grid.foo", "unknown axis"]),
    (BASE + "[grid]\nG = 1.5\n", ["grid.G", "1.5", "list"]),
    (BASE + "[grid]\nG = [0, 0]\n", ["grid.G", "0", "twice"]),
    (BASE + "[grid]\nomega_hz = [0.1, 0.3]\nG = [1]\n", ["grid.omega_hz", "p0001", "omega_hz=0.3", "0.151"]),
    (BASE + "[grid]\nA_deg = [60, 80]\n", ["grid.A_deg", "80"]),
    (BASE + "[grid]\nA_h_deg = [30]\n", ["grid.A_h_deg", "no gait step"]),
    (BASE + "[grid]\nseed = [-1]\n", ["grid.seed", "-1"]),
    (BASE + "[grid]\narena.spacing_m = [0.05]\n", ["arena.spacing_m=0.05", "radius_m"]),
    (BASE + "[grid]\narena.walls = [1]\n", ["grid.arena.walls", "unknown arena field"]),
    (BASE + "[grid]\nsettings.speed_margin = [0.5, 7]\n", ["grid.settings.speed_margin", "7"]),
    ('[sweep]\nbackend = "dynamixel"\n' + BASE, ["sweep.backend", "dynamixel"]),
    ("[sweep]\nspeed = 0\n" + BASE, ["sweep.speed", "0"]),
    ('[sweep]\nbackend = "emulator"\nspeed = 2\n' + BASE, ["sweep.speed", "emulator"]),
    ('[sweep]\nbackend = "emulator"\n' + BASE + "[grid]\narena.kind = [\"lattice\"]\n",
     ["grid.arena.kind", "sim"]),
    ("[sweep]\ncycles = -2\n" + BASE, ["sweep.cycles", "-2"]),
    ('[sweep]\nconfig = "missing.toml"\n' + BASE, ["sweep.config", "missing.toml"]),
    ("[grid]\nG = [0]\n", ["script", "missing"]),
    ('script = "nowhere.toml"\n', ["script", "nowhere.toml"]),
    ("[grid\n", ["not valid TOML"]),
])
def test_a_bad_grid_exits_2_naming_the_key_and_the_value_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, needles: list[str]) -> None:
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    assert run_sweep(path, out=out, progress=False) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"milr sweep: {path}") or f"{path}" in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not out.exists()  # nothing was built or recorded


def test_milr_sweep_is_a_subcommand_and_refuses_a_bad_grid(tmp_path: Path) -> None:
    path = _write(tmp_path, BASE + "[grid]\nxi = [1.1, 9]\n")
    argv = [sys.executable, "-m", "server.cli", "sweep", str(path), "--out", str(tmp_path / "o")]
    run = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "grid.xi" in run.stderr and "xi=9" in run.stderr


def test_an_out_dir_that_holds_a_sweep_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "out" / "runs" / "p0000").mkdir(parents=True)
    assert run_sweep(SMOKE, out=tmp_path / "out", progress=False) == 2
    assert "already holds a sweep" in capsys.readouterr().err


def test_the_ray_path_names_the_extra_when_ray_is_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    assert run_sweep(SMOKE, out=tmp_path / "out", use_ray=True, progress=False) == 2
    assert "pip install 'morphing-milr[cluster]'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_ray_address_where_nothing_listens_exits_2_at_once(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"127.0.0.1:{port}"
    assert run_sweep(SMOKE, out=tmp_path / "out", use_ray=True, ray_address=address, progress=False) == 2
    assert f"cannot connect to Ray at {address}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_run_that_raises_is_an_error_row_not_a_crash(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("injected: the console could not be built")

    monkeypatch.setattr("server.app.build", broken)
    point = load_grid(SMOKE).points[0]
    row = run_point(RunTask(point=point, out_dir=str(tmp_path), config_toml=None))
    assert row["status"] == "error" and row["point_id"] == "p0000" and row["G"] == 0
    assert row["error"].startswith("RuntimeError: injected") and "sweep_exec.py" not in row["error"]
    assert (tmp_path / "runs" / "p0000" / "script.toml").read_text() == point.script_toml


@pytest.mark.lockstep  # speed = "max": the twin in lockstep in each pool process
def test_a_small_grid_on_the_local_pool(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, GRID)
    out = tmp_path / "out"
    code = run_sweep(path, out=out, workers=2, progress=False)
    printed = capsys.readouterr().out
    assert code == 1, printed  # two runs errored (verdicts alone would be 0)
    _check_sweep(out, path)
    assert "2 of 4 runs finished" in printed and "p0001 error" in printed
    # the summary, one line per combination: G 0.5 at the failing tolerance is 1 run, 0 verdicts, 1 error
    assert re.search(r"^0\.5\s+0\.001\s+1\s+0\s+0\s+0\s+1\b", printed, re.M), printed


def test_the_same_grid_through_the_ray_path(tmp_path: Path) -> None:
    import ray  # never skipped: make test installs the cluster extra, and a missing ray is a failure

    path = _write(tmp_path, GRID)
    out = tmp_path / "out"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        code = run_sweep(path, out=out, use_ray=True, ray_address=None, progress=False)
    finally:
        ray.shutdown()
    assert code == 1
    _check_sweep(out, path)


def test_grid_error_text_names_file_key_and_message() -> None:
    exc = GridError(Path("g.toml"), "grid.G", "must be a list, got 1")
    assert str(exc) == "g.toml: grid.G: must be a list, got 1"
