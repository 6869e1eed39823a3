"""The trials' bulk work, run in a child process of the pool (``python -m server.trials.summary``): a
trial's report (``report.json``, ``report.html``, its segments and verdict) and its CSV export.

The child reads one JSON job on stdin (``{"job": "report", "folder", "title", "tolerance_deg"}`` or
``{"job": "csv", "folder"}``), so no name or path ever reaches its arguments (a trial named ``-x`` is
not an option), and prints one JSON line. It lowers its own priority first: the robot comes first.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from collections.abc import Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import kinematics as kin
from server.trials import mcapio, safefs
from server.trials.info import CSV_NAME, HTML_NAME, MCAP_NAME, REPORT_NAME, Segments
from server.trials.pool import ChildPool, PoolBusyError, PoolClosedError

log = logging.getLogger(__name__)

FINISH_TIMEOUT_S = 600.0
"""How long the child that computes a trial's report may take, s (a 30-minute trial takes about 30 s)."""
CSV_TIMEOUT_S = 600.0
"""How long a CSV export may take, s (a 10-minute trial: about 30 s on a small machine)."""
QUEUE_WAIT_S = 600.0
"""How long a report or an export may wait for a place in the pool, s."""
CHILD_NICE = 10
"""The niceness a report or export child runs at (or lower priority)."""

DEFAULT_POOL = ChildPool()
"""The pool of :func:`summarize_in_child` when none is given."""


def summarize(folder: Path, *, title: str, tolerance_deg: float | None = None) -> dict[str, Any]:
    """Read ``folder``'s MCAP, write ``report.json`` and ``report.html``, and return the JSON summary
    ``{segments, duration_s, ticks, verdict, report_error}``. A file that cannot be read has no report,
    and ``report_error`` says why."""
    segs = Segments()
    states: list[dict[str, Any]] = []
    problem: str | None = None
    path = folder / MCAP_NAME
    try:
        safefs.check_real_dir(folder)
        for _, state in mcapio.read_states(path, follow=False):
            segs.add(state)
            states.append(state)
    except mcapio.UnreadableError as exc:
        problem = f"the recording is not readable: {exc.reason}"
    except (OSError, KeyError, TypeError, ValueError) as exc:
        problem = f"the recording is not readable: {exc}"[:300]
    verdict: str | None = None
    if problem is None and not states:
        problem = "no state was recorded"
    elif problem is None:
        try:
            metadata = mcapio.read_metadata(path, follow=False)
            report, html = compute_report(states, title=title, tolerance_deg=tolerance_deg, metadata=metadata)
        except Exception as exc:  # the recording stays good; the report's failure is shown, not hidden
            log.exception("trials: no report for %s", folder.name)
            problem = f"the report could not be computed: {exc!r}"
        else:
            safefs.write_atomic(folder / REPORT_NAME, json.dumps(report, indent=1, allow_nan=False).encode())
            safefs.write_atomic(folder / HTML_NAME, html.encode("utf-8"))
            verdict = report.get("verdict") if isinstance(report.get("verdict"), str) else None
    return {"segments": [asdict(seg) for seg in segs.segments()], "duration_s": segs.duration_s,
            "ticks": len(states), "verdict": verdict, "report_error": problem}


def export_csv(folder: Path) -> dict[str, Any]:
    """Write ``folder``'s ``trial.csv`` from its MCAP; ``{"rows": n}``."""
    safefs.check_real_dir(folder)
    rows = mcapio.write_csv(mcapio.read_states(folder / MCAP_NAME, follow=False), folder / CSV_NAME)
    return {"rows": rows}


def compute_report(states: Iterable[Mapping[str, Any]], *, title: str, tolerance_deg: float | None = None,
                   metadata: Mapping[str, Mapping[str, Any]] | None = None) -> tuple[dict[str, Any], str]:
    """The report JSON and its HTML page for recorded states (``server.trials.report`` and ``html``);
    ``metadata`` (the recording's) gives the body length and mass of the locomotion metrics."""
    from server.trials.html import render_html
    from server.trials.report import build_report
    from server.trials.series import TrialSeries

    states = list(states)
    options: dict[str, Any] = {} if tolerance_deg is None else {"tolerance_deg": tolerance_deg}
    report = build_report(states, metadata=metadata, **options)
    return report, render_html(report, TrialSeries.from_states(states), title=title)


# ------------------------------------------------------------------ the parent's side

CHILD_CMD = (sys.executable, "-m", "server.trials.summary")


class JobError(RuntimeError):
    """A child job that could not run or did not finish; the message says why. ``busy``: the pool had no
    place or was shutting down (the job itself may be fine)."""

    def __init__(self, message: str, *, busy: bool = False) -> None:
        super().__init__(message)
        self.busy = busy


def run_job(job: Mapping[str, Any], *, pool: ChildPool, timeout_s: float, wait_s: float = QUEUE_WAIT_S
            ) -> dict[str, Any]:
    """The JSON answer of ``job`` run in a child of ``pool``; :class:`JobError` naming why otherwise
    (the pool full or shutting down, the child failed, stopped or too slow)."""
    try:
        done = pool.run(CHILD_CMD, stdin=json.dumps(job), timeout_s=timeout_s, wait_s=wait_s)
    except (PoolBusyError, PoolClosedError) as exc:
        raise JobError(f"the {job['job']} was not computed: {exc}", busy=True) from None
    except subprocess.TimeoutExpired:
        raise JobError(f"the {job['job']} process did not finish within {timeout_s:g} s") from None
    except OSError as exc:
        raise JobError(f"the {job['job']} process could not start: {exc}") from None
    if done.stopped is not None:
        raise JobError(f"the {job['job']} was not computed: {done.stopped}", busy=True)
    lines = done.stdout.strip().splitlines()
    if done.returncode == 0 and lines:
        try:
            answer = json.loads(lines[-1])
        except ValueError:
            answer = None
        if isinstance(answer, dict):
            return answer
    if done.returncode < 0:  # a signal to the whole process group (Ctrl-C, a service manager's stop)
        raise JobError(f"the {job['job']} process was stopped by {_signal_name(-done.returncode)}", busy=True)
    tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
    raise JobError(f"the {job['job']} process failed (exit {done.returncode}): {tail}"[:400])


def _signal_name(signum: int) -> str:
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def summarize_in_child(folder: Path, *, title: str, tolerance_deg: float | None = None,
                       pool: ChildPool | None = None) -> dict[str, Any]:
    """:func:`summarize` in a child of ``pool``; a child that fails gives a summary naming why."""
    job = {"job": "report", "folder": str(folder), "title": title,
           "tolerance_deg": None if tolerance_deg is None else float(tolerance_deg),
           "gaits": list(kin.gaits.loaders())}  # gaits registered at run time, for the child to load
    try:
        return run_job(job, pool=pool or DEFAULT_POOL, timeout_s=FINISH_TIMEOUT_S)
    except JobError as exc:
        why = str(exc)
    log.error("trials: %s: %s", folder.name, why)
    return {"segments": [], "duration_s": 0.0, "ticks": 0, "verdict": None, "report_error": why}


def main() -> int:
    """The child: one JSON job on stdin, one JSON line on stdout."""
    from hardware.os_thread import lower_priority

    lower_priority(CHILD_NICE)  # absolute: the console's own threads may run at a negative niceness
    job = json.loads(sys.stdin.read())
    folder = Path(job["folder"])
    if job["job"] == "report":
        for loader in job.get("gaits", ()):
            kin.gaits.load(loader)  # a gait registered at run time in the parent (kinematics.gaits.register)
        tolerance = job.get("tolerance_deg")
        answer = summarize(folder, title=str(job["title"]),
                           tolerance_deg=None if tolerance is None else float(tolerance))
    elif job["job"] == "csv":
        answer = export_csv(folder)
    else:
        raise SystemExit(f"unknown job {job['job']!r}")
    print(json.dumps(answer, allow_nan=False), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
