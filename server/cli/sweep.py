"""``milr sweep GRID.toml``: a grid of scripted trials, one table (CSV and an HTML page with plots).

The whole grid is checked first (exit 2 naming the file, the key and the value; every point's script
through the core), then each point runs as its own headless console, recorded like ``milr trial`` into
``OUT/runs/<point_id>/``: on a local process pool with a progress bar, or with ``--ray ADDRESS`` as Ray
tasks on an existing cluster (the ``cluster`` extra). Exit 0 when every run finished (verdicts are data),
1 when any run errored, 2 for a bad grid or flag, 130 after Ctrl-C (pending runs cancelled, running ones
stopped in a controlled way, the partial table written). The format is in docs/sweeps.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_ERRORS, EXIT_BAD, EXIT_INTERRUPTED = 0, 1, 2, 130
DEFAULT_ROOT = Path("sweeps")
"""Where ``OUT`` goes when ``--out`` is not given: ``sweeps/<grid stem>-<UTC time>``."""
LOCAL_ADVICE_POINTS = 200
"""Above this many runs a local sweep says it is a cluster job (``--ray``)."""
RAY_LOCAL = "local"
"""``--ray local``: start a Ray instance on this machine (the cluster path, tried on a laptop)."""


def _err(message: str) -> None:
    print(f"milr sweep: {message}", file=sys.stderr, flush=True)


def _out_dir(out: Path | None, grid_path: Path) -> Path:
    if out is not None:
        return Path(out)
    return DEFAULT_ROOT / f"{grid_path.stem}-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"


def run_sweep(grid_path: Path, *, out: Path | None = None, workers: int | None = None,
              ray_address: str | None = None, use_ray: bool = False, config_path: Path | None = None,
              progress: bool = True, overrides: Mapping[str, Any] | None = None) -> int:
    """``milr sweep``. ``use_ray`` runs on Ray at ``ray_address`` (None: a local Ray instance, or the one
    already initialised); ``overrides`` are extra settings for every run (tests: ``pacing``)."""
    from server.sweep_exec import RunTask, check_grid, import_ray, probe
    from server.trials.sweep import GridError, cell, load_grid

    workers = workers or os.cpu_count() or 1
    if workers < 1:
        _err(f"--workers must be >= 1, got {workers}")
        return EXIT_BAD
    try:
        grid = load_grid(grid_path, config_path=config_path)
        check_grid(grid, overrides=overrides)
    except GridError as exc:
        _err(str(exc))
        return EXIT_BAD
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    if use_ray:
        try:
            import_ray()
            if ray_address is not None:
                probe(ray_address)  # before anything is written: a head that is not there fails at once
        except ImportError as exc:
            _err(str(exc))
            return EXIT_BAD
        except ConnectionError as exc:
            _err(f"cannot connect to Ray at {ray_address}: {exc}")
            return EXIT_BAD
    out_dir = _out_dir(out, grid_path).resolve()
    runs = out_dir / "runs"
    if runs.is_dir() and any(runs.iterdir()):
        _err(f"{out_dir} already holds a sweep ({runs}); give another --out")
        return EXIT_BAD
    from hardware.config import read_toml_text

    path = Path(grid_path)
    try:  # read again to copy them (size-bounded like the first read: a file may have changed since)
        grid_toml = read_toml_text(path)
        path = grid.config_path or path
        config_toml = read_toml_text(grid.config_path) if grid.config_path else None
    except (OSError, ValueError) as exc:  # TomlTooLargeError and UnicodeDecodeError are ValueErrors
        _err(f"{path}: cannot read it again to copy it: {getattr(exc, 'strerror', None) or exc}")
        return EXIT_BAD
    try:
        runs.mkdir(parents=True, exist_ok=True)
        (out_dir / "grid.toml").write_text(grid_toml, encoding="utf-8")
    except OSError as exc:
        _err(f"cannot write {out_dir}: {exc.strerror or exc}")
        return EXIT_BAD
    tasks = [RunTask(point=p, out_dir=str(out_dir), config_toml=config_toml,
                     overrides=tuple((overrides or {}).items())) for p in grid.points]
    where = (f"Ray at {ray_address}" if use_ray and ray_address else "a local Ray instance" if use_ray
             else f"a local pool of {min(workers, len(tasks))} workers")
    speed = "" if grid.speed is None else f" at sim speed {cell(grid.speed)}"
    axes = ", ".join(f"{a.key} ({len(a.values)})" for a in grid.axes) or "no axes"
    print(f"milr sweep: {grid.name}: {len(tasks)} runs ({axes}), backend {grid.backend}{speed}, on {where}; "
          f"into {out_dir}", flush=True)
    if not use_ray and len(tasks) > LOCAL_ADVICE_POINTS:
        print(f"milr sweep: {len(tasks)} runs is a cluster job: milr sweep {grid_path} --ray ADDRESS",
              flush=True)
    started = time.monotonic()
    outcome = _execute(tasks, workers=workers, use_ray=use_ray, ray_address=ray_address, progress=progress)
    if outcome is None:
        return EXIT_BAD
    wall = time.monotonic() - started
    executor = "ray" if use_ray else f"local pool ({min(workers, len(tasks))} workers)"
    return _finish(grid, outcome.rows, out_dir, interrupted=outcome.interrupted,
                   facts={"executor": executor, "wall time": f"{wall:.1f} s"})


def _execute(tasks: list[Any], *, workers: int, use_ray: bool, ray_address: str | None,
             progress: bool) -> Any:
    from server.sweep_exec import run_local, run_ray

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="sweep", unit="run", file=sys.stderr, mininterval=0.5)
    tally = {"done": 0, "error": 0, "pass": 0, "fail": 0}

    def on_row(row: dict[str, Any]) -> None:
        if row.get("status") in ("done", "error"):
            tally[row["status"]] += 1
        if row.get("status") == "done" and row.get("verdict") in ("pass", "fail"):
            tally[row["verdict"]] += 1
        if bar is not None:
            bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in tally.items()), refresh=False)
            bar.update(1)

    try:
        if use_ray:
            return run_ray(tasks, address=ray_address, workers=workers, on_row=on_row)
        return run_local(tasks, workers=workers, on_row=on_row)
    except ConnectionError as exc:  # Ray could not be started or reached
        _err(f"cannot connect to Ray at {ray_address or 'a local instance'}: {exc}")
        return None
    finally:
        if bar is not None:
            bar.close()


def _finish(grid: Any, rows: list[dict[str, Any]], out_dir: Path, *, interrupted: bool,
            facts: dict[str, Any]) -> int:
    from server.trials.sweep_html import render_sweep_html
    from server.trials.sweep_table import default_metrics, summary_table, write_csv

    csv_path, html_path = out_dir / "sweep.csv", out_dir / "sweep.html"
    try:
        header = write_csv(grid, rows, csv_path)
        metrics = default_metrics(grid, header, rows)
        html_path.write_text(render_sweep_html(grid, rows, header=header, metrics=metrics, facts=facts),
                             encoding="utf-8")
    except OSError as exc:
        _err(f"cannot write the table into {out_dir}: {exc.strerror or exc}")
        return EXIT_ERRORS
    print(summary_table(grid, rows, metrics), end="", flush=True)
    failed = [r for r in rows if r.get("status") != "done"]
    for row in failed[:10]:
        print(f"  {row['point_id']} {row.get('status')}: {row.get('error')}", flush=True)
    if len(failed) > 10:
        print(f"  ... {len(failed) - 10} more runs did not finish (sweep.csv, column error)", flush=True)
    done = len(rows) - len(failed)
    print(f"milr sweep: {done} of {len(rows)} runs finished; {facts.get('wall time', '')}", flush=True)
    print(f"  csv:  {csv_path}\n  html: {html_path}\n  runs: {out_dir / 'runs'}", flush=True)
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_ERRORS if failed else EXIT_OK


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_parser(subparsers: Any) -> None:
    """Register ``milr sweep`` on the ``milr`` subparsers."""
    sweep = subparsers.add_parser("sweep", help="run a grid of scripted trials; one table (CSV, HTML)")
    sweep.add_argument("grid", type=Path, help="grid file (TOML; see docs/sweeps.md)")
    sweep.add_argument("--out", type=Path, default=None,
                       help=f"the sweep's folder (default ./{DEFAULT_ROOT}/<grid>-<UTC time>)")
    sweep.add_argument("--workers", type=_workers, default=None,
                       help="local runs at a time (default: the number of CPUs)")
    sweep.add_argument("--ray", metavar="ADDRESS", default=None,
                       help="run on the Ray cluster at ADDRESS (host:port, ray://..., auto), or 'local' for "
                            "a Ray instance on this machine; needs pip install 'morphing-milr[cluster]'")
    sweep.add_argument("--config", type=Path, default=None, help="robot config TOML for every run")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar")
    sweep.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """``milr sweep`` from parsed arguments."""
    address = None if args.ray in (None, RAY_LOCAL) else args.ray
    return run_sweep(args.grid, out=args.out, workers=args.workers, use_ray=args.ray is not None,
                     ray_address=address, config_path=args.config, progress=not args.no_progress)
