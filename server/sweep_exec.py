"""Running a sweep's points: the checks of each point through the console's settings and core
(:func:`check_grid`), one row per run (:func:`run_point`), on a local process pool or on Ray.

One run is one headless console (``server.app.build(settings, scene=False)``) with the point's settings,
recording the point's script through the console's store and runner exactly as ``milr trial`` does
(:func:`server.trials.scripted.record_script`), into ``OUT/runs/<point_id>/``. Whatever happens, the run ends
as a row: a run that fails is a row with its error, never a crashed sweep. Both executors call the same
:func:`run_point`; :func:`run_local` uses a ``spawn`` process pool, :func:`run_ray` Ray tasks.
"""

from __future__ import annotations

import _thread
import logging
import multiprocessing
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import CancelledError, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.trials.sweep import Grid, GridError, Point
from server.trials.sweep_table import base_row, row_from_trial

CLUSTER_EXTRA = "pip install 'morphing-milr[cluster]'"
"""What to install for ``--ray``."""

OnRow = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run, all picklable and with no path relative to the driver's directory."""

    point: Point
    out_dir: str
    """The sweep's folder (absolute); the run records into ``<out_dir>/runs/<point_id>``."""
    config_toml: str | None
    """The robot TOML's text (shipped, so a cluster node needs no copy of the file), or None."""
    overrides: tuple[tuple[str, Any], ...] = ()
    """Extra settings every run gets (tests: ``pacing``, ``emulator_process``)."""

    @property
    def run_dir(self) -> Path:
        return Path(self.out_dir) / "runs" / self.point.point_id


@dataclass(frozen=True)
class Outcome:
    """What an executor returns: the rows (point order) and whether Ctrl-C cut the sweep short."""

    rows: list[dict[str, Any]]
    interrupted: bool


def _error_text(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_point(task: RunTask) -> dict[str, Any]:
    """Run one point and return its row (never raises for a failed run; see docs/sweeps.md)."""
    from hardware.errors import HardwareError
    from server.app import build
    from server.trials.scripted import record_script

    point, run_dir = task.point, task.run_dir
    row = base_row(point)
    row.update(status="error", verdict=None, error=None)
    started = time.monotonic()
    handler: logging.Handler | None = None
    console = None
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        # The run's own log: the console's warnings and errors, apart from the sweep's progress bar.
        handler = logging.FileHandler(run_dir / "run.log", encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logging.getLogger().addHandler(handler)
        script_path = run_dir / "script.toml"
        script_path.write_text(point.script_toml, encoding="utf-8")
        config_path = None
        if task.config_toml is not None:
            config_path = run_dir / "robot.toml"
            config_path.write_text(task.config_toml, encoding="utf-8")
        settings, script = point_settings(point, config_path=config_path, data_dir=run_dir,
                                          overrides=dict(task.overrides), path=script_path)
        console = build(settings, scene=False, page=False)
        console.start()
        done = record_script(console, script, progress=False)
        store = console.store
        assert store is not None  # build() always gives the console its store
        report = store.report(done.info.id)
        row.update(row_from_trial(report, done.info))
        row["trial_dir"] = str(store.mcap_path(done.info.id).parent.relative_to(task.out_dir))
        if done.interrupted:
            row.update(status="interrupted", error=f"interrupted at step {done.step}")
        elif done.problem is not None:
            row["error"] = done.problem  # the robot could not carry on: the script did not finish
        elif done.info.error or done.info.report_error:
            row["error"] = done.info.error or f"no report: {done.info.report_error}"
        else:
            row["status"] = "done"
    except KeyboardInterrupt:
        row.update(status="interrupted", error="interrupted before the script ran")
    except (ValueError, HardwareError, OSError) as exc:  # the settings, the robot, the disk
        row["error"] = _error_text(exc)
    except Exception as exc:  # a bug must not end the sweep: the row says where it was
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        row["error"] = f"{_error_text(exc)} (at {Path(frame.filename).name}:{frame.lineno})"
    finally:
        if console is not None:
            try:
                console.stop()
            except Exception as exc:  # the row is still worth having
                row["error"] = row.get("error") or f"the console did not stop cleanly: {_error_text(exc)}"
                row["status"] = "error"
        if handler is not None:
            logging.getLogger().removeHandler(handler)
            handler.close()
    row["wall_s"] = round(time.monotonic() - started, 3)
    return row


def failed_row(point: Point, status: str, error: str) -> dict[str, Any]:
    """The row of a point that never produced one (cancelled, or its worker died)."""
    return {**base_row(point), "status": status, "verdict": None, "error": error, "wall_s": None}


# ---------------------------------------------------------------------------------------------- checks


def check_grid(grid: Grid, *, overrides: Mapping[str, Any] | None = None) -> None:
    """The grid through the console's own checks before anything runs: the sim speed, then every point's
    settings and script (:func:`point_settings`). GridError names the first refused point and how many."""
    from server.settings import parse_sim_speed

    if grid.speed is not None:
        try:
            parse_sim_speed(grid.speed)
        except ValueError as exc:
            raise GridError(grid.path, "sweep.speed", str(exc).removeprefix("sim.speed ")) from None
    _check_points(grid.points, path=grid.path, config=grid.config_path, overrides=overrides or {})


def _check_points(points: Sequence[Point], *, path: Path, config: Path | None,
                  overrides: Mapping[str, Any]) -> None:
    """Every point's settings and script through the console's own checks (``load_settings``, then
    ``parse_script`` at the point's geometry and speed margin); the first bad point, and how many."""
    first: GridError | None = None
    bad = 0
    for point in points:
        try:
            point_settings(point, config_path=config, data_dir=Path("."), overrides=overrides, path=path)
        except GridError as exc:
            bad += 1
            first = first or exc
    if first is not None:
        more = f" ({bad} of {len(points)} points are refused)" if bad > 1 else ""
        raise GridError(first.path, first.key, first.message + more)


def point_settings(point: Point, *, config_path: Path | None, data_dir: Path,
                   overrides: Mapping[str, Any] | None = None, path: Path | None = None) -> tuple[Any, Any]:
    """(Settings, TrialScript) of one point, recording into ``data_dir``: the checks of ``milr trial``
    (the script's ``[settings]`` over the point's). Raises GridError naming the point and the value."""
    import tomllib

    from server.settings import load_settings
    from server.trials.script import ScriptError, parse_script, parse_settings

    where = path or Path(f"{point.point_id}/script.toml")
    raw = tomllib.loads(point.script_toml)
    prefix = f"point {point.point_id} ({point.label()})"
    try:
        script_settings = parse_settings(raw.get("settings", {}), path=where)
        settings = load_settings(config_path=config_path, overrides={
            "server.data_dir": data_dir, **point.overrides(), **(overrides or {}), **script_settings})
        script = parse_script(raw, path=where, geometry=settings.robot.geometry,
                              speed_margin=settings.controller.speed_margin)
    except ScriptError as exc:
        step = f"step {exc.step}: " if exc.step is not None else ""
        raise GridError(where, _axis_of(exc.field, point), f"{prefix}: {step}{exc.message}") from None
    except ValueError as exc:  # ConfigError and the settings' own checks
        raise GridError(where, _axis_in(str(exc), point), f"{prefix}: {exc}") from None
    return settings, script


def _axis_of(field: str | None, point: Point) -> str:
    """The grid key behind a refused script field: its axis when swept, else the script's field."""
    if field is None:
        return "script"
    for key, _ in point.params:
        if field in (key, f"settings.{key.removeprefix('settings.')}") or key == f"settings.{field}":
            return f"grid.{key}"
    return f"script.{field}"


def _axis_in(message: str, point: Point) -> str:
    """The grid key a settings error is about: the first swept setting it names, else the settings."""
    for key, _ in point.params:
        name = {"seed": "sim.seed"}.get(key, key.removeprefix("settings."))
        if name in message:
            return f"grid.{key}"
    return "settings"


# ---------------------------------------------------------------------------------------------- local pool

_cancel: Any = None
"""The pool's cancel event, in a worker (set by the driver on Ctrl-C)."""
_interruptible = True
"""Whether Ctrl-C stops a run here: as in the driver (a driver started with SIGINT ignored, in the
background of a script, keeps its workers deaf to it too)."""
_running = threading.Event()
"""Set while this worker runs a point."""


def _pool_init(cancel: Any, interruptible: bool) -> None:
    global _cancel, _interruptible
    _cancel, _interruptible = cancel, interruptible
    # Idle, a worker ignores Ctrl-C (the driver decides); while it runs a point, the first one makes a
    # controlled stop (see _pool_run). The driver's cancel event reaches a worker the terminal's Ctrl-C
    # did not (a SIGINT to the driver alone).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_cancel, name="sweep-cancel", daemon=True).start()


def _watch_cancel() -> None:
    _cancel.wait()
    if _running.is_set():
        # Through the run's SIGINT handler; a no-op where SIGINT is ignored (after the first, or deaf).
        _thread.interrupt_main(signal.SIGINT)


def _interrupt_once(signum: int, frame: Any) -> None:
    # The controlled stop and the recording's finish that follow must not be cut short by a second one.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _pool_run(task: RunTask) -> dict[str, Any]:
    if _cancel is not None and _cancel.is_set():
        return failed_row(task.point, "cancelled", "cancelled before it started (Ctrl-C)")
    if _interruptible:
        signal.signal(signal.SIGINT, _interrupt_once)
    _running.set()
    try:
        return run_point(task)
    finally:
        _running.clear()
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pool_result(future: Future, task: RunTask) -> dict[str, Any]:
    try:
        return future.result()
    except CancelledError:
        return failed_row(task.point, "cancelled", "cancelled before it started (Ctrl-C)")
    except Exception as exc:  # BrokenProcessPool: the worker died (a crash in native code, killed)
        return failed_row(task.point, "error", f"the worker process died: {_error_text(exc)}")


def run_local(tasks: Sequence[RunTask], *, workers: int, on_row: OnRow | None = None) -> Outcome:
    """Every task on a pool of ``workers`` processes (``spawn``: a fresh interpreter, no inherited threads
    or robot). Ctrl-C cancels the runs not started and makes a controlled stop in the running ones."""
    ctx = multiprocessing.get_context("spawn")
    cancel = ctx.Event()
    rows: dict[str, dict[str, Any]] = {}
    interrupted = False
    pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))), mp_context=ctx,
                               initializer=_pool_init,
                               initargs=(cancel, signal.getsignal(signal.SIGINT) is not signal.SIG_IGN))
    futures: dict[Future, RunTask] = {}

    def take(future: Future) -> None:
        task = futures[future]
        rows[task.point.point_id] = row = _pool_result(future, task)
        if on_row is not None:
            on_row(row)

    try:
        futures.update({pool.submit(_pool_run, t): t for t in tasks})
        for future in as_completed(futures):
            take(future)
    except KeyboardInterrupt:
        interrupted = True
        cancel.set()
        for future in futures:
            future.cancel()
        try:  # the running points stop in a controlled way and still send their rows
            for future in as_completed([f for f in futures if futures[f].point.point_id not in rows]):
                take(future)
        except KeyboardInterrupt:
            pass  # a second Ctrl-C: stop waiting (the workers still finish their stops)
    finally:
        pool.shutdown(wait=not interrupted, cancel_futures=True)
    return Outcome(_in_order(tasks, rows, interrupted), interrupted)


def _in_order(tasks: Sequence[RunTask], rows: Mapping[str, dict[str, Any]],
              interrupted: bool) -> list[dict[str, Any]]:
    why = "cancelled (Ctrl-C)" if interrupted else "no result came back"
    return [rows.get(t.point.point_id) or failed_row(t.point, "cancelled" if interrupted else "error", why)
            for t in tasks]


# ---------------------------------------------------------------------------------------------- Ray


def import_ray() -> Any:
    """The ``ray`` module, or ImportError naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ImportError(f"--ray needs the ray package: {CLUSTER_EXTRA}") from None
    return ray


def probe(address: str, *, timeout_s: float = 5.0) -> None:
    """ConnectionError unless something listens at a ``host:port`` or ``ray://host:port`` address (Ray's
    own connect waits minutes for a head that is not there); ``auto`` and the like are left to Ray."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(f"nothing answers at {host}:{port} ({exc.strerror or exc})") from None


def run_ray(tasks: Sequence[RunTask], *, address: str | None, workers: int | None = None,
            on_row: OnRow | None = None, poll_s: float = 0.5) -> Outcome:
    """Every task as a Ray task (one CPU each) on the cluster at ``address``; ``None`` starts a local Ray
    instance with ``workers`` CPUs (tests). An already initialised Ray is used as it is and left running.
    Ctrl-C cancels the pending tasks (a KeyboardInterrupt in the running ones: a controlled stop).
    Raises ConnectionError when Ray cannot be started or reached."""
    ray = import_ray()
    owned = not ray.is_initialized()
    if owned:
        options: dict[str, Any] = {"log_to_driver": False}  # each run logs into its folder
        if address is None:
            options.update(num_cpus=workers, include_dashboard=False)
        if address is not None:
            probe(address)
        try:
            ray.init(address=address, **options)
        except KeyboardInterrupt:
            return Outcome(_in_order(tasks, {}, True), True)
        except Exception as exc:  # no cluster there, a bad address, a version mismatch
            raise ConnectionError(_error_text(exc)) from exc
    rows: dict[str, dict[str, Any]] = {}
    interrupted = False
    remote = ray.remote(num_cpus=1, max_retries=0)(run_point)  # a failed run is a row, never retried
    refs: dict[Any, RunTask] = {}

    def take(ref: Any) -> None:
        task = refs[ref]
        try:
            row = ray.get(ref)
        except ray.exceptions.TaskCancelledError:
            row = failed_row(task.point, "cancelled", "cancelled (Ctrl-C)")
        except ray.exceptions.RayError as exc:  # the worker died, or the node
            row = failed_row(task.point, "error", f"the Ray task failed: {_error_text(exc)}")
        rows[task.point.point_id] = row
        if on_row is not None:
            on_row(row)

    try:
        refs.update({remote.remote(t): t for t in tasks})
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=poll_s)
                for ref in done:
                    take(ref)
        except KeyboardInterrupt:
            interrupted = True
            for ref in pending:
                ray.cancel(ref)
            try:
                for ref in pending:
                    take(ref)
            except KeyboardInterrupt:
                pass  # a second Ctrl-C: stop waiting
    finally:
        if owned:
            ray.shutdown()
    return Outcome(_in_order(tasks, rows, interrupted), interrupted)
