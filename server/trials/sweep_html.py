"""A sweep as one self-contained HTML page: what ran, the summary by parameter combination, a plot of each
metric against each swept axis (one series per combination of the other axes, seeds pooled: the mean as a
line, every run as a dot), and the whole table with a link to each run's report page.

No script, no external file (the plots are inline SVG drawn with the trial report's helpers); every string
from the grid or the runs is escaped.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from server.trials.html import _CSS, _W, _e, _Frame, _path, _svg, _ticks
from server.trials.sweep import Grid, cell
from server.trials.sweep_table import STATUSES, numeric, summary_table

_H = 220
_PAD_L, _PAD_T, _PAD_B = 52, 10, 24
_COLORS = ("#1f5fbf", "#d9480f", "#2b8a3e", "#862e9c", "#c92a2a", "#0b7285", "#e67700", "#495057")
_SWEEP_CSS = "".join(f"svg .s{k}{{stroke:{c};stroke-width:1.6;fill:none}} svg .d{k}{{fill:{c};opacity:.7}}"
                     for k, c in enumerate(_COLORS)) + "td.error{color:#b00020} .done{color:#176b2c}"


def _num(x: Any) -> float:
    value = numeric(x)
    return math.nan if value is None else value


def _axes_svg(frame: _Frame, ticks: Sequence[tuple[float, str]], xlabel: str) -> str:
    """The axes, y ticks and x ticks at the swept values (the metric's name is the plot's heading)."""
    b, r = _H - _PAD_B, _W - 12
    parts = [f'<path class="axis" d="M{_PAD_L},{_PAD_T} V{b} H{r}"/>']
    for v in _ticks(frame.y0, frame.y1):
        py = float(frame.y(v))
        parts.append(f'<text x="{_PAD_L - 4}" y="{py + 3:.1f}" text-anchor="end">{v:g}</text>')
    for pos, label in ticks:
        px = float(frame.x(pos))
        parts.append(f'<text x="{px:.1f}" y="{b + 13}" text-anchor="middle">{_e(label)}</text>')
    parts.append(f'<text x="{r}" y="{_H - 1}" text-anchor="end">{_e(xlabel)}</text>')
    return "".join(parts)


def metric_plot(grid: Grid, rows: Sequence[Mapping[str, Any]], metric: str, axis: str) -> str:
    """``metric`` against the swept ``axis``: one series per combination of the other axes (seeds pooled)."""
    values = next(a.values for a in grid.axes if a.key == axis)
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    pos = {v: (float(v) if numeric else float(i)) for i, v in enumerate(values)}
    others = [k for k in grid.swept if k not in (axis, "seed")]
    series: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        series.setdefault(tuple(_key(row.get(k)) for k in others), []).append(row)
    ys = [_num(r.get(metric)) for r in rows if r.get("status") == "done"]
    finite = [y for y in ys if math.isfinite(y)]
    if not finite:
        return f"<p>{_e(metric)} against {_e(axis)}: no finished run has a value</p>"
    xs = sorted(pos.values())
    span = (xs[-1] - xs[0]) or 1.0
    frame = _Frame(xs[0] - 0.06 * span, xs[-1] + 0.06 * span, min(finite), max(finite), height=_H)
    body = [_axes_svg(frame, [(pos[v], cell(v)) for v in values], axis)]
    legend = []
    for k, (combo, members) in enumerate(series.items()):
        color = k % len(_COLORS)
        by_x: dict[float, list[float]] = {}
        for r in members:
            y = _num(r.get(metric)) if r.get("status") == "done" else math.nan
            if math.isfinite(y) and _key(r.get(axis)) in pos:
                by_x.setdefault(pos[_key(r.get(axis))], []).append(y)
        line_x = np.array(xs)
        line_y = np.array([sum(by_x[x]) / len(by_x[x]) if x in by_x else math.nan for x in xs])
        body.append(_path(frame, line_x, line_y, f"s{color}"))
        for x, ys_at in by_x.items():
            for y in ys_at:
                body.append(f'<circle class="d{color}" cx="{float(frame.x(x)):.1f}" '
                            f'cy="{float(frame.y(y)):.1f}" r="2.5"/>')
        label = ", ".join(f"{k2}={cell(v)}" for k2, v in zip(others, combo, strict=True)) or "all points"
        legend.append(f'<span style="color:{_COLORS[color]}">&#9632; {_e(label)}</span>')
    return (f"<h3>{_e(metric)} against {_e(axis)}</h3>" + _svg(frame, body, f"{metric} against {axis}")
            + f'<p class="legend">{"".join(legend)}</p>')


def _key(value: Any) -> Any:
    return tuple(_key(v) for v in value) if isinstance(value, list | tuple) else value


def _table(header: Sequence[str], rows: Sequence[Mapping[str, Any]], shown: Sequence[str]) -> str:
    cols = [c for c in header if c in shown]
    head = "".join(f"<th>{_e(c)}</th>" for c in cols) + "<th>report</th>"
    out = [f"<table><tr>{head}</tr>"]
    for row in rows:
        cells = []
        for c in cols:
            v = row.get(c)
            cls = ' class="num"' if isinstance(v, int | float) and not isinstance(v, bool) else ""
            if c == "status":
                cls = f' class="{_e(v)}"'
            if c == "error" and v:
                cls = ' class="error"'
            cells.append(f"<td{cls}>{_e(cell(v))}</td>")
        link = row.get("trial_dir")
        cells.append(f'<td><a href="{_e(link)}/report.html">report</a></td>' if link else "<td></td>")
        out.append(f"<tr>{''.join(cells)}</tr>")
    out.append("</table>")
    return "".join(out)


def render_sweep_html(grid: Grid, rows: Sequence[Mapping[str, Any]], *, header: Sequence[str],
                      metrics: Sequence[str], facts: Mapping[str, Any]) -> str:
    """The page; ``facts`` are shown as they are (executor, wall time ...)."""
    counts = {s: sum(r.get("status") == s for r in rows) for s in STATUSES}
    verdicts = {v: sum(r.get("verdict") == v for r in rows) for v in ("pass", "fail", "not_checkable")}
    fact_text = "; ".join(f"{_e(k)} {_e(v)}" for k, v in facts.items())
    swept = [a for a in grid.axes if a.key != "seed" and len(a.values) > 1]
    parts = [
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">",
        f"<title>{_e(grid.name)}: sweep</title><style>{_CSS}{_SWEEP_CSS}</style></head><body>",
        f"<h1>{_e(grid.name)}</h1>",
        f"<p>{_e(grid.notes)}</p>" if grid.notes else "",
        f"<p>{len(rows)} runs of {_e(grid.script_name or 'the base script')} ({_e(grid.path.name)}): "
        + ", ".join(f"{n} {_e(s)}" for s, n in counts.items() if n)
        + "; verdicts " + ", ".join(f"{n} {_e(v)}" for v, n in verdicts.items()) + "</p>",
        f"<p>backend {_e(grid.backend)}"
        + (f", sim speed {_e(cell(grid.speed))}" if grid.speed is not None else "")
        + (f", {grid.cycles:g} cycles per gait step" if grid.cycles is not None else "")
        + "; axes " + (", ".join(f"{_e(a.key)} ({len(a.values)})" for a in grid.axes) or "none")
        + (f"; {fact_text}" if fact_text else "") + "</p>",
        "<h2>Summary (seeds pooled; means over the finished runs)</h2>",
        f"<pre>{_e(summary_table(grid, rows, metrics, max_lines=500))}</pre>",
    ]
    if swept:
        parts.append("<h2>Metrics against the swept axes</h2><p>line: the mean over seeds; dots: each "
                     "finished run</p>")
        for metric in metrics:
            if metric not in header:
                parts.append(f"<p>{_e(metric)}: no such column in this sweep</p>")
                continue
            parts.extend(metric_plot(grid, rows, metric, a.key) for a in swept)
    shown = ["point_id", *grid.swept, "status", "verdict", *metrics, "wall_s", "error"]
    parts += ["<h2>Runs</h2>", _table(header, rows, shown),
              "</body></html>"]
    return "".join(parts)
