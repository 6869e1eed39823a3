"""The trial report as one self-contained HTML page: the verdict table and inline SVG plots drawn here
(commanded against measured bend per joint, the phase drift per cycle, the observability over time; with
ground truth, the truth checks, the encoder estimate's error, the locomotion and the CoM path).

No script, no external file: the page opens from disk or from the server alike. Every string that came
from a user or from the recording is escaped with ``html.escape``.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

import kinematics as kin
from hardware.arenas import Arena
from server.trials.series import TrialSeries

_W, _H = 760, 150
_PAD_L, _PAD_R, _PAD_T, _PAD_B = 52, 12, 10, 24
_MAX_POINTS = 1500

_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222;max-width:64em}
h1{font-size:1.4em} h2{font-size:1.15em;margin-top:1.6em} h3{font-size:1em;margin:1em 0 .2em}
table{border-collapse:collapse;font-size:.85em} td,th{border:1px solid #ccc;padding:2px 6px;text-align:left}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.pass{color:#176b2c}.fail{color:#b00020;font-weight:600}.not_checkable{color:#8a6d00}
.badge{padding:2px 8px;border-radius:4px;border:1px solid currentColor}
svg{display:block;margin:.2em 0}
svg .axis{stroke:#888;stroke-width:1;fill:none} svg text{font-size:10px;fill:#555}
svg .cmd{stroke:#1f5fbf;stroke-width:1.2;fill:none} svg .meas{stroke:#d9480f;stroke-width:1.4;fill:none}
svg .seg{fill:#e8f2ff} svg .gap{fill:#ddd} svg .seen{fill:#63b36b} svg .unseen{fill:#ccc}
svg .dot{fill:#d9480f} svg .zero{stroke:#aaa;stroke-dasharray:3 3}
.legend span{margin-right:1.2em}
"""
_CSS_TRUTH = """svg .true{stroke:#2b8a3e;stroke-width:1.2;fill:none;stroke-dasharray:4 2}
svg .post{fill:#868e96} svg .path{stroke:#adb5bd;stroke-width:1.2;fill:none} svg .start{fill:#1f5fbf}
"""
"""Added only to a page with ground truth (a page without stays as it was)."""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


class _Frame:
    """Maps data coordinates into one plot's pixel box."""

    def __init__(self, x0: float, x1: float, y0: float, y1: float, *, height: int = _H) -> None:
        self.x0, self.x1 = x0, x1 if x1 > x0 else x0 + 1.0
        pad = 0.05 * (y1 - y0) if y1 > y0 else 1.0
        self.y0, self.y1 = y0 - pad, y1 + pad
        self.h = height

    def x(self, v: npt.ArrayLike) -> np.ndarray:
        return _PAD_L + (np.asarray(v, dtype=float) - self.x0) / (self.x1 - self.x0) * (_W - _PAD_L - _PAD_R)

    def y(self, v: npt.ArrayLike) -> np.ndarray:
        inner = self.h - _PAD_T - _PAD_B
        return _PAD_T + (self.y1 - np.asarray(v, dtype=float)) / (self.y1 - self.y0) * inner

    def axes(self, xlabel: str, ylabel: str) -> str:
        b, r = self.h - _PAD_B, _W - _PAD_R
        parts = [f'<path class="axis" d="M{_PAD_L},{_PAD_T} V{b} H{r}"/>']
        for v in _ticks(self.y0, self.y1):
            py = float(self.y(v))
            parts.append(f'<text x="{_PAD_L - 4}" y="{py + 3:.1f}" text-anchor="end">{v:g}</text>')
        for v in _ticks(self.x0, self.x1):
            px = float(self.x(v))
            parts.append(f'<text x="{px:.1f}" y="{b + 13}" text-anchor="middle">{v:g}</text>')
        parts.append(f'<text x="{r}" y="{self.h - 1}" text-anchor="end">{_e(xlabel)}</text>')
        parts.append(f'<text x="2" y="{_PAD_T + 8}">{_e(ylabel)}</text>')
        return "".join(parts)

    def band(self, a: float, b: float, cls: str) -> str:
        xa, xb = float(self.x(a)), float(self.x(b))
        return (f'<rect class="{cls}" x="{xa:.1f}" y="{_PAD_T}" width="{max(xb - xa, 0.5):.1f}" '
                f'height="{self.h - _PAD_T - _PAD_B}"/>')


def _ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    span = hi - lo
    if not (math.isfinite(span) and span > 0):
        return [lo]
    raw = span / count
    step = 10 ** math.floor(math.log10(raw))
    step *= next(m for m in (1, 2, 5, 10) if m * step >= raw)
    first = math.ceil(lo / step) * step
    return [round(first + k * step, 10) for k in range(int((hi - first) / step) + 1)]


def _path(frame: _Frame, x: np.ndarray, y: np.ndarray, cls: str) -> str:
    """One polyline, broken wherever y is NaN (a gap is drawn as a gap, never bridged)."""
    if x.shape[0] > _MAX_POINTS:
        step = math.ceil(x.shape[0] / _MAX_POINTS)
        x, y = x[::step], y[::step]
    px, py = frame.x(x), frame.y(y)
    d: list[str] = []
    pen_down = False
    for a, b, finite in zip(px, py, np.isfinite(y), strict=True):
        if not finite:
            pen_down = False
            continue
        d.append(f"{'L' if pen_down else 'M'}{a:.1f},{b:.1f}")
        pen_down = True
    return f'<path class="{cls}" d="{" ".join(d)}"/>' if d else ""


def _svg(frame: _Frame, body: Sequence[str], label: str) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{_W}" height="{frame.h}" '
            f'viewBox="0 0 {_W} {frame.h}" role="img" aria-label="{_e(label)}">{"".join(body)}</svg>')


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _span(t: np.ndarray, a: int, b: int) -> tuple[float, float]:
    """Time span of ticks [a, b), widened by half a tick each side so single ticks show."""
    dt = float(np.median(np.diff(t))) if t.shape[0] > 1 else 0.01
    return float(t[a]) - dt / 2, float(t[b - 1]) + dt / 2


def _joint_plots(report: Mapping[str, Any], series: TrialSeries, cmd: np.ndarray, meas: np.ndarray,
                 what: str, true: np.ndarray | None = None) -> str:
    t = series.t
    out = []
    for j in range(series.n_joints):
        values = np.concatenate([np.degrees(cmd[:, j]), np.degrees(meas[:, j])]
                                + ([] if true is None else [np.degrees(true[:, j])]))
        values = values[np.isfinite(values)]
        lo, hi = (float(values.min()), float(values.max())) if values.size else (-1.0, 1.0)
        frame = _Frame(float(t[0]), float(t[-1]), lo, hi)
        body = [frame.band(s["t_start_s"], s["t_end_s"], "seg") for s in report.get("segments", [])]
        body += [frame.band(*_span(t, a, b), "gap") for a, b in _runs(~np.isfinite(meas[:, j]))]
        body += [frame.axes("t (s)", "deg"), _path(frame, t, np.degrees(cmd[:, j]), "cmd"),
                 _path(frame, t, np.degrees(meas[:, j]), "meas")]
        if true is not None:
            body.append(_path(frame, t, np.degrees(true[:, j]), "true"))
        out.append(f"<h3>joint {j}: {what}</h3>" + _svg(frame, body, f"joint {j} {what}"))
    return "".join(out)


def _drift_plots(report: Mapping[str, Any]) -> str:
    out = []
    for s in report.get("segments", []):
        d = s.get("drift")
        head = f"<h3>segment {s['index']} ({_e(s['gait']['name'])})</h3>"
        if not d:
            out.append(head + "<p>no phase drift measured in this segment</p>")
            continue
        lag = np.array([np.nan if v is None else v for v in d["lag_deg"]], dtype=float)
        k = np.arange(lag.shape[0], dtype=float)
        finite = lag[np.isfinite(lag)]
        lo, hi = (min(float(finite.min()), 0.0), max(float(finite.max()), 0.0)) if finite.size else (-1, 1)
        frame = _Frame(-0.5, max(lag.shape[0] - 0.5, 0.5), lo, hi, height=120)
        body = [frame.axes("cycle", "lag deg")]
        zero = float(frame.y(0.0))
        body.append(f'<path class="zero" d="M{_PAD_L},{zero:.1f} H{_W - _PAD_R}"/>')
        body.append(_path(frame, k, lag, "meas"))
        body += [f'<circle class="dot" cx="{float(frame.x(a)):.1f}" cy="{float(frame.y(b)):.1f}" r="2.5"/>'
                 for a, b in zip(k, lag, strict=True) if math.isfinite(b)]
        note = (f"<p>slope {_e(d['slope_deg_per_cycle'])} deg/cycle, worst deviation "
                f"{_e(d['max_deviation_deg'])} deg from the mean lag {_e(d['mean_lag_deg'])} deg</p>")
        out.append(head + _svg(frame, body, f"phase drift of segment {s['index']}") + note)
    return "".join(out)


def _observability_plot(report: Mapping[str, Any], series: TrialSeries, meas: np.ndarray) -> str:
    t, n = series.t, series.n_joints
    row, height = 16, 16 * n + _PAD_T + _PAD_B
    frame = _Frame(float(t[0]), float(t[-1]), 0.0, 1.0, height=height)
    body = [frame.band(s["t_start_s"], s["t_end_s"], "seg") for s in report.get("segments", [])]
    for j in range(n):
        y = _PAD_T + j * row + 2
        body.append(f'<text x="{_PAD_L - 4}" y="{y + 10}" text-anchor="end">joint {j}</text>')
        seen = np.isfinite(meas[:, j])
        for mask, cls in ((seen, "seen"), (~seen, "unseen")):
            for a, b in _runs(mask):
                xa, xb = (float(frame.x(v)) for v in _span(t, a, b))
                body.append(f'<rect class="{cls}" x="{xa:.1f}" y="{y}" width="{max(xb - xa, 0.5):.1f}" '
                            f'height="{row - 4}"/>')
    b = height - _PAD_B
    body += [f'<text x="{float(frame.x(v)):.1f}" y="{b + 13}" text-anchor="middle">{v:g}</text>'
             for v in _ticks(frame.x0, frame.x1)]
    body.append(f'<text x="{_W - _PAD_R}" y="{height - 1}" text-anchor="end">t (s)</text>')
    return _svg(frame, body, "observability over time")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    return f"{value:.4g}" if isinstance(value, float) else _e(value)


def _table(report: Mapping[str, Any], key: str | None = None) -> str:
    """The checks of every segment (``key``: of that block of each segment that has one)."""
    rows = []
    for s in report.get("segments", []):
        if key is not None and key not in s:
            continue
        b = s if key is None else s[key]
        span = f"{s['t_start_s']:g}-{s['t_end_s']:g} s"
        rows.append(f'<tr><th colspan="8">segment {s["index"]}: {_e(s["gait"]["name"])} in '
                    f'{_e(s["morphology"]["name"])}, {_e(span)}, {_cell(b["cycles"])} cycles: '
                    f'<span class="{_e(b["verdict"])}">{_e(b["verdict"])}</span></th></tr>')
        for c in b["checks"]:
            joint = "" if c["joint"] is None else _e(c["joint"])
            tol = "" if c["tolerance"] is None else f"+- {_cell(c['tolerance'])}"
            rows.append(
                f'<tr><td>{_e(c["check"])}</td><td class="num">{joint}</td><td class="num">'
                f'{_cell(c["commanded"])}</td><td class="num">{_cell(c["measured"])}</td>'
                f'<td class="num">{tol}</td><td>{_e(c["unit"])}</td>'
                f'<td class="{_e(c["result"])}">{_e(c["result"])}</td>'
                f'<td>{_e(c["reason"] or "")}</td></tr>')
    head = ("<tr><th>check</th><th>joint</th><th>commanded</th><th>measured</th><th>tolerance</th>"
            "<th>unit</th><th>result</th><th>reason</th></tr>")
    return f"<table>{head}{''.join(rows)}</table>" if rows else "<p>no gait segment to check</p>"


def render_html(report: Mapping[str, Any], series: TrialSeries, *, title: str, notes: str = "") -> str:
    """The whole report page for ``report`` (from :func:`server.trials.report.build_report`) of ``series``.

    ``title`` (the trial's name) and ``notes`` are escaped. The bend plots shade each gait segment in blue
    and, per joint, the ticks whose measurement does not count (not observable or stale) in grey; the
    measured line is broken there."""
    if len(series) == 0:
        return (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{_e(title)}: trial "
                f"report</title><style>{_CSS}</style></head><body><h1>{_e(title)}</h1>"
                + (f"<p>{_e(notes)}</p>" if notes else "") + "<p>nothing was recorded</p></body></html>")
    meas = series.alpha_observed()
    verdict = str(report.get("verdict", "not_checkable"))
    reason = report.get("reason")
    tol = report.get("tolerances", {})
    tol_text = ", ".join(f"{_e(k)} {_e(v)}" for k, v in tol.items())
    parts = [
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">",
        f"<title>{_e(title)}: trial report</title><style>{_CSS}{'' if series.world is None else _CSS_TRUTH}"
        "</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        f'<p>verdict: <span class="badge {_e(verdict)}">{_e(verdict)}</span>'
        + (f" ({_e(reason)})" if reason else "") + "</p>",
        f"<p>{_e(notes)}</p>" if notes else "",
        f"<p>{len(series)} ticks, {series.t[0]:g}-{series.t[-1]:g} s; tolerance "
        f"+-{_e(report.get('tolerance_deg'))} deg, joints must be observable in "
        f"{_e(report.get('min_observable_share'))} of a segment; "
        f"{tol_text}</p>",
        "<h2>Verdicts</h2>", _table(report),
    ]
    world = series.world
    if world is not None and "truth_verdict" in report:
        parts += _truth_section(report, series)
    parts += [
        "<h2>Bend, commanded against measured</h2>",
        '<p class="legend"><span style="color:#1f5fbf">blue: commanded</span>'
        '<span style="color:#d9480f">orange: measured</span><span>blue band: gait segment</span>'
        "<span>grey: not observable</span>"
        + ('<span style="color:#2b8a3e">green dashed: ground truth</span>' if world is not None else "")
        + "</p>",
        _joint_plots(report, series, series.alpha_cmd, meas, "bend alpha",
                     None if world is None else world.alpha_true),
    ]
    # Plot the planes when a gait turns the bases (Gait.rolls; an old recording's gait may be unregistered).
    if any(getattr(kin.find_gait(s["gait"]["name"]), "rolls", False) for s in report.get("segments", [])):
        parts += ["<h2>Bending planes, commanded against measured</h2>",
                  _joint_plots(report, series, np.unwrap(series.beta_cmd, axis=0),
                               _unwrap_nan(series.beta_observed()), "plane beta")]
    parts += ["<h2>Phase drift per cycle</h2>", _drift_plots(report),
              "<h2>Observability over time</h2>", "<p>green: the joint's bend is measured; grey: it is not "
              "(both cables slack, or a failed read)</p>", _observability_plot(report, series, meas),
              "</body></html>"]
    return "".join(parts)


def _unwrap_nan(values: np.ndarray) -> np.ndarray:
    out = np.array(values, dtype=float)
    for j in range(out.shape[1]):
        m = np.isfinite(out[:, j])
        out[m, j] = np.unwrap(out[m, j])
    return out


def _posts(arena: Mapping[str, Any] | None) -> tuple[list[tuple[float, float]], float, float | None]:
    """The arena's post centres, their radius and the lattice end (none on flat ground or a bad arena)."""
    if not arena:
        return [], 0.0, None
    try:
        a = Arena(**{k: v for k, v in arena.items() if k in Arena.__dataclass_fields__})
    except (TypeError, ValueError):
        return [], 0.0, None
    return list(a.posts_xy()), a.radius_m, (a.lattice_end_m if a.has_posts else None)


class _Ground(_Frame):
    """The ground plane at one scale on both axes (a path's shape and the posts' spacing stay true)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, *, max_height: int = 360,
                 min_height: int = 90) -> None:
        inner_w = _W - _PAD_L - _PAD_R
        span = np.maximum(hi - lo, 1e-3)
        self.scale = min(inner_w / span[0], max_height / span[1])
        # widen the shorter extent about its middle so the box is filled at that one scale
        want = np.array([inner_w, max(min_height, span[1] * self.scale)]) / self.scale
        mid = (lo + hi) / 2
        self.x0, self.y0 = mid - want / 2
        self.x1, self.y1 = mid + want / 2
        self.h = round(float(want[1]) * self.scale) + _PAD_T + _PAD_B

    def x(self, v: npt.ArrayLike) -> np.ndarray:
        return _PAD_L + (np.asarray(v, dtype=float) - self.x0) * self.scale

    def y(self, v: npt.ArrayLike) -> np.ndarray:
        return _PAD_T + (self.y1 - np.asarray(v, dtype=float)) * self.scale


def _com_plot(report: Mapping[str, Any], series: TrialSeries) -> str:
    """The CoM's path in the ground plane, grey over the trial and orange in each gait segment, with the
    posts and the lattice end (dashed) when the arena has them; the blue dot is the start."""
    world = series.world
    assert world is not None
    xy = np.where(world.present[:, None], world.com[:, :2], np.nan)
    posts, r, end = _posts(series.arena)
    pts = np.vstack([xy[np.all(np.isfinite(xy), axis=1)], [[0.0, 0.0]],
                     *([np.array(posts)] if posts else [])])
    pad = max(r, 0.02)
    frame = _Ground(pts.min(axis=0) - pad, pts.max(axis=0) + pad)
    body = [frame.axes("x (m)", "y (m)")]
    body += [f'<circle class="post" cx="{float(frame.x(px)):.1f}" cy="{float(frame.y(py)):.1f}" '
             f'r="{max(r * frame.scale, 1.0):.1f}"/>' for px, py in posts]
    if end is not None:
        ex = float(frame.x(end))
        body.append(f'<path class="zero" d="M{ex:.1f},{_PAD_T} V{frame.h - _PAD_B}"/>')
    body.append(_path(frame, xy[:, 0], xy[:, 1], "path"))
    t = series.t
    for s in report.get("segments", []):
        if "locomotion" in s:
            m = (t >= s["t_settled_s"] - 1e-9) & (t <= s["t_end_s"] + 1e-9)
            body.append(_path(frame, xy[m, 0], xy[m, 1], "meas"))
    first = np.flatnonzero(np.all(np.isfinite(xy), axis=1))
    if first.size:
        k = int(first[0])
        body.append(f'<circle class="start" cx="{float(frame.x(xy[k, 0])):.1f}" '
                    f'cy="{float(frame.y(xy[k, 1])):.1f}" r="3"/>')
    return _svg(frame, body, "centre of mass path in the ground plane")


def _v(value: Any, digits: int = 3, none: str = "n/a") -> str:
    return none if value is None else (f"{value:.{digits}f}" if isinstance(value, float) else _e(value))


def _sig(value: float | None, none: str = "n/a") -> str:
    """Three significant digits (a twin's power may be milliwatts)."""
    return none if value is None else f"{value:.3g}"


def _locomotion_row(label: str, loc: Mapping[str, Any]) -> str:
    if "reason" in loc:
        return f'<tr><td>{_e(label)}</td><td colspan="10">{_e(loc["reason"])}</td></tr>'
    lattice = ""
    if (lat := loc.get("lattice")) is not None:
        head = f"through at {_v(lat['t_head_through_s'], 2)} s" if lat["head_through"] else "not through"
        body = ("unknown" if lat["body_through"] is None else
                f"through at {_v(lat['t_body_through_s'], 2)} s" if lat["body_through"] else "not through")
        lattice = (f"end x {_v(lat['end_m'])} m; head {head}, max x {_v(lat['max_head_x_m'])} m; whole body "
                   f"{body}")
    cells = [
        _v(loc["displacement_m"]), _v(loc["axis_angle_deg"], 1, _e(loc["axis_angle_reason"] or "n/a")),
        _v(loc["cycles"], 2, "-"),
        _v(loc["body_lengths_per_cycle"], 3, _e(loc["body_lengths_per_cycle_reason"] or "n/a")),
        _v(loc["heading_change_deg"], 1), _v(loc["path_length_m"]), _v(loc["mean_speed_m_s"], 4),
        _sig(loc["mean_power_w"]),
        _sig(loc["cost_of_transport"], "inf: " + _e(loc["cost_of_transport_reason"] or "")), _e(lattice)]
    return f"<tr><td>{_e(label)}</td>" + "".join(f'<td class="num">{c}</td>' for c in cells) + "</tr>"


def _truth_section(report: Mapping[str, Any], series: TrialSeries) -> list[str]:
    """Against the ground truth: its checks and verdict, the encoder estimate's error, the locomotion."""
    segs = [s for s in report.get("segments", []) if "truth" in s]
    verdict, reason = str(report.get("truth_verdict")), report.get("truth_reason")
    err = []
    for s in segs:
        e = s["truth"]["estimate"]
        for row in [*e["joints"], {**e, "joint": "all"}]:
            share = row["interval_share"]
            err.append(f'<tr><td class="num">{s["index"]}</td><td class="num">{_e(row["joint"])}</td>'
                       f'<td class="num">{row["samples"]}</td><td class="num">{_v(row["rms_deg"], 2)}</td>'
                       f'<td class="num">{_v(row["max_deg"], 2)}</td><td class="num">'
                       f'{"n/a" if share is None else f"{100 * share:.1f} %"} of {row["interval_samples"]}'
                       "</td></tr>")
    tol = segs[0]["truth"]["estimate"]["interval_tolerance_deg"] if segs else None
    loc_rows = [_locomotion_row(f"segment {s['index']} ({s['gait']['name']})", s["locomotion"]) for s in segs]
    if report.get("locomotion"):
        loc_rows.append(_locomotion_row("whole trial", report["locomotion"]))
    m = report.get("locomotion_model") or {}
    return [
        "<h2>Against the ground truth (physics twin)</h2>",
        f'<p>truth verdict: <span class="badge {_e(verdict)}">{_e(verdict)}</span>'
        + (f" ({_e(reason)})" if reason else "") + f". {_e(report.get('verdict_basis', ''))}.</p>",
        _table(report, "truth"),
        "<h3>Encoder-only estimate against the truth</h3>",
        "<p>bend error over the observable samples; the share of fresh reads whose true bend lies inside "
        f"the interval the two cables allow (+-{_e(tol)} deg)</p>",
        "<table><tr><th>segment</th><th>joint</th><th>samples</th><th>RMS deg</th><th>max deg</th>"
        "<th>truth in the interval</th></tr>" + "".join(err) + "</table>",
        "<h2>Locomotion</h2>",
        f"<p>mass {_e(m.get('mass_kg'))} kg ({_e(m.get('mass_source'))}); body length "
        f"{_e(m.get('body_length_m'))} m ({_e(m.get('body_length_source'))}); g {_e(m.get('g_m_s2'))} m/s^2. "
        f"Power model: {_e(m.get('power_model'))}. Angle to the axis: 0 head-first along the body's mean "
        "axis, 90 sideways, 180 tail-first.</p>",
        "<table><tr><th>stretch</th><th>CoM displacement m</th><th>angle to axis deg</th><th>cycles</th>"
        "<th>body lengths/cycle</th><th>heading change deg</th><th>path m</th><th>mean speed m/s</th>"
        "<th>mean power W</th><th>cost of transport</th><th>lattice</th></tr>" + "".join(loc_rows)
        + "</table>",
        "<h3>Centre of mass in the ground plane</h3>",
        "<p>grey: the whole trial; orange: the gait segments; blue dot: the start; grey discs: posts; "
        "dashed: the lattice end</p>", _com_plot(report, series),
    ]
