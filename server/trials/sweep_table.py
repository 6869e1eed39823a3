"""Sweeps: one row per run, the CSV and the printed summary (the format is in docs/sweeps.md).

A row is the point's parameters, the run's status, the report's verdict and its metrics (per segment: the
checks, and the ``locomotion`` and ``truth`` blocks when the report has them, flattened to dotted column
names), the wall time and the error. The header is the union of the rows' columns.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.trials.sweep import Grid, Point, cell, plain

STATUSES = ("done", "error", "interrupted", "cancelled")
"""A row's ``status``: the run finished its script (its verdict is data), or did not, and why."""
HEAD_COLUMNS = ("status", "verdict", "error", "wall_s", "trial_time_s", "ticks", "segments", "trial_dir")
"""The CSV's columns after ``point_id`` and the axes; the metric columns follow (docs/sweeps.md)."""


def base_row(point: Point) -> dict[str, Any]:
    """The row of a point before it ran: its id and parameters."""
    return {"point_id": point.point_id, **dict(point.params)}


def row_from_trial(report: Mapping[str, Any] | None, info: Any) -> dict[str, Any]:
    """The report's part of a row: the verdict, the trial's length and each segment's metrics, flattened
    as ``seg<i>.<name>`` (its locomotion block as ``seg<i>.locomotion.<key>``, the truth block's verdict and
    encoder-estimate error as ``seg<i>.truth.<key>``). A block the report lacks is simply absent."""
    report = report or {}
    out: dict[str, Any] = {
        "verdict": report.get("verdict"),
        "trial_time_s": _round(getattr(info, "duration_s", None)),
        "ticks": getattr(info, "ticks", None),
    }
    if "truth_verdict" in report:
        out["truth_verdict"] = report["truth_verdict"]
    segments = [s for s in report.get("segments") or () if isinstance(s, Mapping)]
    out["segments"] = len(segments)
    for n, seg in enumerate(segments):
        i = seg.get("index", n)
        gait = seg.get("gait")
        out[f"seg{i}.gait"] = gait.get("name") if isinstance(gait, Mapping) else None
        out.update(_criteria(seg, f"seg{i}."))
        if isinstance(seg.get("locomotion"), Mapping):
            out.update(_scalars(seg["locomotion"], f"seg{i}.locomotion."))
        truth = seg.get("truth")
        if isinstance(truth, Mapping):
            out.update(_criteria(truth, f"seg{i}.truth.", lengths=False))
            estimate = truth.get("estimate")
            if isinstance(estimate, Mapping):  # the pooled figures (its per-joint list stays in the report)
                out.update(_scalars({k: v for k, v in estimate.items() if k != "joints"},
                                    f"seg{i}.truth.estimate."))
    if isinstance(report.get("locomotion"), Mapping):  # the whole trial's motion
        out.update(_scalars(report["locomotion"], "locomotion."))
    return out


def _criteria(block: Mapping[str, Any], prefix: str, *, lengths: bool = True) -> dict[str, Any]:
    """A segment's (or its truth block's) verdict and check counts, and its cycles and frequency."""
    checks = [c for c in block.get("checks") or () if isinstance(c, Mapping)]
    out: dict[str, Any] = {f"{prefix}verdict": block.get("verdict")}
    if lengths:
        out[f"{prefix}cycles"] = _round(block.get("cycles"))
        out[f"{prefix}frequency_hz"] = _round(block.get("frequency_hz"))
    out[f"{prefix}checks_failed"] = sum(c.get("result") == "fail" for c in checks)
    out[f"{prefix}checks_not_checkable"] = sum(c.get("result") == "not_checkable" for c in checks)
    return out


def _round(x: Any) -> Any:
    """A float to 6 digits (NaN and inf: None); anything else as it is."""
    if isinstance(x, float):
        return round(x, 6) + 0.0 if math.isfinite(x) else None
    return x


def _scalars(block: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Numbers, strings and booleans of a block (nested blocks dotted; lists of scalars kept as lists)."""
    out: dict[str, Any] = {}
    for key, value in block.items():
        if isinstance(value, Mapping):
            out.update(_scalars(value, f"{prefix}{key}."))
        elif isinstance(value, list | tuple):
            if all(v is None or isinstance(v, int | float | str | bool) for v in value):
                out[f"{prefix}{key}"] = [_round(v) for v in value]
        elif value is None or isinstance(value, int | float | str | bool):
            out[f"{prefix}{key}"] = _round(value)
    return out


def columns(grid: Grid, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The CSV header: ``point_id``, the axes, :data:`HEAD_COLUMNS`, then every metric column any row has
    (in first-seen order, rows in point order)."""
    head = ["point_id", *grid.swept, *HEAD_COLUMNS]
    seen = dict.fromkeys(head)
    for row in rows:
        for key in row:
            seen.setdefault(key)
    return list(seen)


def write_csv(grid: Grid, rows: Sequence[Mapping[str, Any]], path: Path) -> list[str]:
    """One row per point, in point order; returns the header."""
    header = columns(grid, rows)
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            writer.writerow([cell(row.get(k)) for k in header])
    tmp.replace(path)  # never a half-written table beside a finished sweep
    return header


DEFAULT_METRICS = ("locomotion.body_lengths_per_cycle", "locomotion.heading_change_deg",
                   "locomotion.axis_angle_deg", "locomotion.cost_of_transport",
                   "locomotion.lattice.head_through", "locomotion.lattice.max_head_x_m",
                   "truth.estimate.rms_deg")
"""The world metrics plotted by default, per segment (``seg<i>.`` + these), when the rows have them."""


def default_metrics(grid: Grid, header: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The columns to plot: the grid's ``metrics``, else :data:`DEFAULT_METRICS` of every segment the rows
    have values for (metric first, then segment), else the wall time."""
    if grid.metrics:
        return list(grid.metrics)
    found = []
    for metric in DEFAULT_METRICS:
        for column in header:
            seg, _, rest = column.partition(".")
            if rest == metric and seg.startswith("seg") and any(numeric(r.get(column)) for r in rows):
                found.append(column)
    return found or ["wall_s"]


def numeric(x: Any) -> float | None:
    """A plottable number (a boolean counts 0 or 1, so its mean is a share), or None."""
    if isinstance(x, bool):
        return float(x)
    return float(x) if isinstance(x, int | float) and math.isfinite(x) else None


# ---------------------------------------------------------------------------------------------- summary


@dataclass(frozen=True)
class Group:
    """The runs of one parameter combination, seeds pooled (a line of the summary)."""

    params: tuple[tuple[str, Any], ...]
    rows: tuple[Mapping[str, Any], ...]

    def count(self, key: str, value: str) -> int:
        """Rows whose ``key`` is ``value``; verdicts count only the finished runs (an error's is partial)."""
        return sum(r.get(key) == value and (key != "verdict" or r.get("status") == "done") for r in self.rows)

    def mean(self, column: str) -> float | None:
        """Mean over the finished runs (a boolean column: the share that is true)."""
        xs = [x for r in self.rows if r.get("status") == "done" and (x := numeric(r.get(column))) is not None]
        return sum(xs) / len(xs) if xs else None


def groups(grid: Grid, rows: Sequence[Mapping[str, Any]]) -> list[Group]:
    """Rows grouped by every axis but ``seed``, in point order."""
    keys = [k for k in grid.swept if k != "seed"]
    out: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        out.setdefault(tuple(plain(row.get(k)) for k in keys), []).append(row)
    return [Group(tuple(zip(keys, combo, strict=True)), tuple(rs)) for combo, rs in out.items()]


def summary_table(grid: Grid, rows: Sequence[Mapping[str, Any]], metrics: Sequence[str], *,
                  max_lines: int = 60) -> str:
    """The printed summary: one line per parameter combination (seeds pooled) with the run counts and the
    mean of the first metrics over the finished runs."""
    shown = list(metrics[:3])
    head = [k for k in grid.swept if k != "seed"] + ["runs", "pass", "fail", "n/c", "errors"] + shown
    lines = []
    for g in groups(grid, rows):
        errors = len(g.rows) - g.count("status", "done")
        nc = g.count("verdict", "not_checkable")
        values = [cell(v) for _, v in g.params] + [str(len(g.rows)), str(g.count("verdict", "pass")),
                                                   str(g.count("verdict", "fail")), str(nc), str(errors)]
        values += ["" if g.mean(m) is None else f"{g.mean(m):.4g}" for m in shown]
        lines.append(values)
    more = len(lines) - max_lines
    lines = lines[:max_lines]
    widths = [max(len(h), *(len(r[i]) for r in lines)) if lines else len(h) for i, h in enumerate(head)]
    text = ["  ".join(v.ljust(widths[i]) for i, v in enumerate(r)).rstrip() for r in (head, *lines)]
    text.insert(1, "  ".join("-" * w for w in widths))
    if more > 0:
        text.append(f"... {more} more combinations in the CSV")
    return "\n".join(text) + "\n"
