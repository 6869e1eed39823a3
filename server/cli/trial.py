"""`milr trial`, `milr report` and `milr replay`: trials from the command line, with no browser.

``milr trial SCRIPT.toml`` checks the whole script first (exit 2 naming the file, the step and the field),
builds the console headless (``server.app.build(settings, scene=False)``), takes the lease, records the
trial, plays the steps with a progress bar, makes a controlled stop, finishes the recording (which
computes the report) and prints the verdict table and where the files are: exit 0 when the report
passes, 1 when it fails (or the robot could not carry on), 2 for a bad script or robot, 130 after
Ctrl-C (a controlled stop, the recording finished and its notes marked interrupted).
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

EXIT_PASS, EXIT_FAIL, EXIT_BAD, EXIT_INTERRUPTED = 0, 1, 2, 130
DEFAULT_OUT = Path("trials")
"""Where ``milr trial`` stores the trial when ``--out`` is not given (the same default as ``--data-dir``)."""


def _err(command: str, message: str) -> None:
    print(f"milr {command}: {message}", file=sys.stderr, flush=True)


def _verdict_exit(report: Mapping[str, Any] | None) -> int:
    # not_checkable is not a failure: nothing failed, and the table says what could not be checked.
    return EXIT_FAIL if report is None or report.get("verdict") == "fail" else EXIT_PASS


def _report_with(states: list[dict[str, Any]], tolerance_deg: float | None,
                 metadata: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    from server.trials.report import build_report

    options: dict[str, Any] = {} if tolerance_deg is None else {"tolerance_deg": tolerance_deg}
    return build_report(states, metadata=metadata, **options)


def run_trial(script_path: Path, *, backend: str | None = None, device: str | None = None,
              out: Path | None = None, config_path: Path | None = None, progress: bool = True,
              overrides: Mapping[str, Any] | None = None, sim: Mapping[str, Any] | None = None,
              on_start: Callable[[Any], None] | None = None) -> int:
    """``milr trial``; ``overrides`` are extra settings (tests: ``pacing``, ``emulator_process``), ``sim``
    the ``--sim-speed``/``--sim-seed``/``--arena`` flags by setting name (``{"sim.speed": 4.0}``), and
    ``on_start(console)`` runs once the robot is connected, before the recording (tests inject faults)."""
    from hardware.errors import HardwareError
    from server.app import build
    from server.settings import load_settings
    from server.trials.script import ScriptError, parse_script, parse_settings, read_script, summary

    try:
        raw = read_script(script_path)
        script_settings = parse_settings(raw.get("settings", {}), path=script_path)
    except ScriptError as exc:
        _err("trial", str(exc))
        return EXIT_BAD
    flags = {"backend": backend, "device": device, "config_path": config_path, **(sim or {})}
    # The console's own store and recorder record the trial (with its settings, calibration and software
    # metadata), into --out.
    data_dir = {"server.data_dir": Path(out or DEFAULT_OUT)}
    try:
        settings = load_settings(flags=flags, overrides={**data_dir, **(overrides or {}), **script_settings})
    except ValueError as exc:  # ConfigError is a ValueError
        _err("trial", str(exc))
        return EXIT_BAD
    try:
        script = parse_script(raw, path=script_path, geometry=settings.robot.geometry,
                              speed_margin=settings.controller.speed_margin)
    except ScriptError as exc:
        _err("trial", str(exc))
        return EXIT_BAD
    print(f"milr trial: {script.name} ({script_path}), {len(script.steps)} steps; "
          f"deadman off for the script (no operator heartbeat)", flush=True)
    for line in summary(script):
        print(f"  {line}", flush=True)
    try:
        console = build(settings, scene=False, page=False)
    except (ValueError, HardwareError) as exc:
        _err("trial", str(exc))
        return EXIT_BAD
    try:
        console.start()
        if on_start is not None:
            on_start(console)
        return _record_and_run(console, script, progress=progress)
    finally:
        console.stop()


def _record_and_run(console: Any, script: Any, *, progress: bool) -> int:
    from server.trials.scripted import record_script

    done = record_script(console, script, progress=progress)
    return _print_outcome(console.store, done.info, script, problem=done.problem,
                          interrupted=done.interrupted)


def _print_outcome(store: Any, info: Any, script: Any, *, problem: str | None, interrupted: bool) -> int:
    from server.trials.report import format_table

    report = store.report(info.id)  # computed at the script's tolerance by recorder.stop
    mcap = store.mcap_path(info.id)
    if report is not None:
        print(format_table(report), end="", flush=True)
    else:
        print(f"milr trial: no report ({info.report_error or info.error or 'nothing recorded'})", flush=True)
    print(f"milr trial: {info.id}: {info.ticks} ticks, {info.duration_s:.1f} s, verdict "
          f"{(report or {}).get('verdict', 'none')}", flush=True)
    print(f"  mcap:   {mcap}", flush=True)
    print(f"  report: {mcap.with_name('report.json')}", flush=True)
    html = mcap.with_name("report.html")
    if html.is_file():
        print(f"  html:   {html}", flush=True)
    if problem is not None:
        _err("trial", f"the trial did not finish: {problem}")
        return EXIT_FAIL
    if interrupted:
        return EXIT_INTERRUPTED
    return _verdict_exit(report)


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.resolve() == b.resolve():
            return True
        return b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def run_report(mcap: Path, *, html: Path | None = None, tolerance_deg: float | None = None) -> int:
    """``milr report TRIAL.mcap``: the verdict table (exit 1 on fail), and the HTML page with ``--html``.
    Exit 2 when the file is not a readable recording (not MCAP, damaged, hostile, or without a state;
    read through the bounded reader, ``server.trials.mcapread``) or ``--html`` names the input."""
    from server.trials.channels import STATE_TOPIC
    from server.trials.mcapio import UnreadableError, is_complete, read_metadata, read_states
    from server.trials.report import format_table

    mcap = Path(mcap)
    if tolerance_deg is not None and not (math.isfinite(tolerance_deg) and tolerance_deg > 0):
        _err("report", f"--tolerance-deg must be a number > 0, got {tolerance_deg:g}")
        return EXIT_BAD
    if html is not None and _same_file(mcap, Path(html)):
        _err("report", f"--html {html} is the input recording {mcap}: refusing to write over it")
        return EXIT_BAD
    try:
        states = [s for _, s in read_states(mcap)]
        metadata = read_metadata(mcap)
    except UnreadableError as exc:
        _err("report", f"{mcap}: not a readable recording: {exc.reason}")
        return EXIT_BAD
    except OSError as exc:
        _err("report", f"{mcap}: cannot read the recording: {exc.strerror or exc}")
        return EXIT_BAD
    if not states:
        _err("report", f"{mcap}: not a readable recording: it holds no {STATE_TOPIC} message")
        return EXIT_BAD
    if not is_complete(mcap):
        _err("report", f"{mcap}: cut short (an unfinished recording): reporting on the {len(states)} states "
             f"before the cut")
    try:
        report = _report_with(states, tolerance_deg, metadata)
    except (ValueError, KeyError, TypeError) as exc:  # states of the wrong shape
        _err("report", f"{mcap}: not a readable recording: {exc!r}"[:300])
        return EXIT_BAD
    print(format_table(report), end="", flush=True)
    if html is not None:
        from server.trials.html import render_html
        from server.trials.series import TrialSeries

        page = render_html(report, TrialSeries.from_states(states), title=mcap.name)
        try:
            Path(html).write_text(page, encoding="utf-8")
        except OSError as exc:
            _err("report", f"cannot write {html}: {exc.strerror or exc}")
            return EXIT_BAD
        print(f"milr report: wrote {html}", flush=True)
    return _verdict_exit(report)


def run_replay(mcap: Path, *, port: int | None = None, host: str = "127.0.0.1") -> int:
    """``milr replay TRIAL.mcap``: the recorded trial in the 3D scene (``server.scene.replay``)."""
    from server.api.auth import is_loopback
    from server.scene.replay import DEFAULT_PORT, serve_replay

    if not is_loopback(host):
        # The replay has no token: it touches no robot, but anyone who reaches the port sees the trial.
        print(f"milr replay: serving on {host}: anyone who can reach this port can watch the recording",
              file=sys.stderr, flush=True)
    return serve_replay(Path(mcap), host=host, port=DEFAULT_PORT if port is None else port)


def add_parsers(sub: Any, *, port_type: Any) -> None:
    """Register ``trial``, ``report`` and ``replay`` on the ``milr`` subparsers."""
    import argparse

    def tolerance(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
        return value

    trial = sub.add_parser("trial", help="run a scripted trial headless, record it and check it")
    trial.add_argument("script", type=Path, help="trial script (TOML; see docs/trials.md)")
    from server.cli.flags import add_sim_flags, sim_flags

    trial.add_argument("--backend", choices=("emulator", "dynamixel", "sim"), default=None,
                       help="emulator (default), dynamixel (a U2D2), or sim (the MuJoCo twin)")
    trial.add_argument("--device", default=None, help="serial device of the U2D2 (dynamixel backend)")
    trial.add_argument("--out", type=Path, default=None,
                       help=f"trials directory (default ./{DEFAULT_OUT})")
    trial.add_argument("--config", type=Path, default=None, help="robot config TOML")
    trial.add_argument("--no-progress", action="store_true", help="no progress bar")
    trial.add_argument("--lockstep", action="store_true",
                       help="emulator: run in lockstep with the gait loop, as fast as the machine goes (the "
                            "emulator runs in this process, unpaced); the twin's is --sim-speed max")
    add_sim_flags(trial)
    lockstep = {"lockstep": True, "pacing": False, "emulator_process": False}
    trial.set_defaults(func=lambda a: run_trial(a.script, backend=a.backend, device=a.device, out=a.out,
                                                config_path=a.config, progress=not a.no_progress,
                                                sim=sim_flags(a), overrides=lockstep if a.lockstep else None))

    report = sub.add_parser("report", help="check a recorded trial: the verdict table, optionally HTML")
    report.add_argument("mcap", type=Path, help="a trial's MCAP file")
    report.add_argument("--html", type=Path, default=None, help="also write the report page here")
    report.add_argument("--tolerance-deg", type=tolerance, default=None, help="amplitude tolerance, deg (5)")
    report.set_defaults(func=lambda a: run_report(a.mcap, html=a.html, tolerance_deg=a.tolerance_deg))

    replay = sub.add_parser("replay", help="replay a recorded trial in the 3D scene (the robot untouched)")
    replay.add_argument("mcap", type=Path, help="a trial's MCAP file")
    replay.add_argument("--port", type=port_type, default=None, help="HTTP port of the scene (8090)")
    replay.add_argument("--host", default="127.0.0.1", help="bind address (default loopback; no token)")
    replay.set_defaults(func=lambda a: run_replay(a.mcap, port=a.port, host=a.host))
