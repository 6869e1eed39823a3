"""The trial report: every gait segment checked against the paper's criteria (Sec. IV-A).

Amplitudes and rolling-base angles within +-tolerance_deg of the command, temporal and spatial frequency as
commanded, no phase drift over the cycles, and in twisting each base's speed as coded. Only observable
samples count; a joint seen too little is "not_checkable", never passed. The format is in docs/trials.md.
States with ground truth (a physics backend's ``world``) also get the same checks on the true angles, with
their own ``truth_verdict``, and the locomotion metrics (``server.trials.truth``); the verdict stays the
encoders'.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

import kinematics as kin
from kinematics.analysis import estimate_frequency, fit_sinusoid, fit_spatial_frequency, phase_drift
from server.trials import truth as gt
from server.trials.series import SETTLE_CYCLES, FloatArray, Segment, TrialSeries, WorldSeries
from server.trials.series import json_number as _num

PASS, FAIL, NOT_CHECKABLE = "pass", "fail", "not_checkable"


@dataclass(frozen=True)
class Tolerances:
    """What each check allows (the keyword arguments of :func:`build_report`)."""

    tolerance_deg: float = 5.0
    min_observable_share: float = 0.8
    frequency_tolerance: float = 0.02
    xi_tolerance: float = 0.05
    drift_tolerance_deg: float = 1.0
    phase_tolerance_deg: float = 10.0
    speed_tolerance: float = 0.05
    min_speed_tolerance_deg_s: float = 0.1
    min_cycles: float = 1.0
    settle_cycles: float = SETTLE_CYCLES

    def check(self) -> None:
        for name, value in vars(self).items():
            if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
                    and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.min_observable_share > 1:
            raise ValueError(f"min_observable_share must be <= 1, got {self.min_observable_share!r}")


def _fmt(x: float | None, digits: int) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _check(check: str, joint: int | None, commanded: float | None, measured: float | None, unit: str,
           tolerance: float, *, label: str, digits: int = 1, reason: str | None = None,
           **extra: Any) -> dict[str, Any]:
    """One check; ``reason`` given means not checkable, else pass or fail by |measured - commanded|."""
    if reason is None and (measured is None or not math.isfinite(measured)):
        reason = f"{label} could not be measured"
    if reason is not None:
        result = NOT_CHECKABLE
    elif commanded is not None and measured is not None and abs(measured - commanded) <= tolerance + 1e-9:
        result = PASS
    else:
        result = FAIL
        who = f"joint {joint} " if joint is not None else ""
        u = f" {unit}" if unit else ""
        reason = (f"{who}{label} {_fmt(measured, digits)}{u}, commanded {_fmt(commanded, digits)} "
                  f"+- {_fmt(tolerance, digits)}{u}")
    return {"check": check, "joint": joint, "commanded": _num(commanded), "measured": _num(measured),
            "unit": unit, "tolerance": _num(tolerance), "result": result, "reason": reason, **extra}


@dataclass(frozen=True)
class _Source:
    """Where the checks read the body's angles: the encoders (the verdict) or the physics twin's truth."""

    alpha: FloatArray
    """Bend per tick and joint, rad; NaN where it does not count."""
    beta: FloatArray
    """Absolute plane per tick and joint, rad; NaN where it does not count."""
    unseen: Callable[[slice, int, float, float, float], str]
    """Why a joint counts in too little of a window: (window, joint, share, needed share, max G)."""
    read: str
    """How a plane reading is got, for the reasons: "read" (encoders) or "known" (ground truth)."""


def _encoder_source(series: TrialSeries) -> _Source:
    return _Source(series.alpha_observed(), series.beta_observed(), partial(_unseen_reason, series), "read")


def _truth_source(world: WorldSeries) -> _Source:
    def unseen(w: slice, joint: int, share: float, need: float, G: float) -> str:
        return (f"joint {joint} has ground truth in {_pct(share)} % of the segment (needs "
                f"{100 * need:g} %)")

    return _Source(world.alpha_true, world.beta_true, unseen, "known")


def _unseen_reason(series: TrialSeries, w: slice, joint: int, share: float, need: float, G: float) -> str:
    fresh = series.measured_fresh[w]
    stale = float(np.mean(~fresh)) if fresh.size else 1.0
    hidden = float(np.mean(fresh & ~series.observable[w, joint])) if fresh.size else 0.0
    if hidden >= stale:
        why = f"both cables slack at G = {G:g}" if G > 0 else "both cables slack or the cable torque off"
    else:
        why = "the reads failed (stale measurements)"
    return (f"joint {joint} observable in {_pct(share)} % of the segment (needs {100 * need:g} %): "
            f"{why}")


def _share(x: float) -> float:
    """A share for the report, rounded down to 3 digits: one just short of the bound (0.7996) must not read
    as the bound itself (0.8) beside a "not checkable"."""
    return math.floor(float(x) * 1000 + 1e-9) / 1000 + 0.0


def _pct(x: float) -> str:
    """A share in percent to 0.1, rounded down like :func:`_share`."""
    return f"{100 * _share(x):g}"


def _max_G(params: kin.GaitParams) -> float:
    return float(max(params.G)) if isinstance(params.G, tuple) else float(params.G)


def _wave_checks(series: TrialSeries, seg: Segment, tol: Tolerances, src: _Source,
                 out: dict[str, Any]) -> list[dict]:
    """Amplitude per joint, temporal and spatial frequency, phase drift (Eqs. 4, 6, 7)."""
    p, w = seg.params, slice(seg.settled, seg.stop)
    t, cmd, meas = series.t[w], series.alpha_cmd[w], src.alpha[w]
    n = series.n_joints
    share = np.mean(np.isfinite(meas), axis=0) if len(t) else np.zeros(n)
    seen = [j for j in range(n) if share[j] >= tol.min_observable_share and share[j] > 0]
    out["observable_share"] = [_share(s) for s in share]
    f_cmd = abs(p.omega)
    cycles = (t[-1] - t[0]) * f_cmd if len(t) > 1 else 0.0
    short = None
    if cycles < max(tol.min_cycles, 1e-9) or len(t) < 8:
        short = f"the segment holds {cycles:.2f} cycles after settling (needs {tol.min_cycles:g})"
    joint_reason = {j: src.unseen(w, j, float(share[j]), tol.min_observable_share, _max_G(p))
                    for j in range(n) if j not in seen}
    wave_reason = short or (None if seen else "no joint is observable enough: "
                            + "; ".join(joint_reason.values()))
    checks: list[dict] = []
    f_meas, direction = math.nan, 0
    freq_reason = wave_reason
    if wave_reason is None:
        try:
            f_meas = estimate_frequency(t, meas[:, seen], window_cycles=min(1.0, cycles / 2)).frequency_hz
        except ValueError as exc:
            # The joints are seen but hold no wave (e.g. a slack band wider than the wave at a high G): no
            # frequency to name; the amplitudes, fitted at the commanded one, show how little they follow.
            freq_reason = f"no wave in the measured joints to take a frequency from ({exc})"
    f_fit = f_meas if math.isfinite(f_meas) else f_cmd
    amp_deg = math.degrees
    for j in range(n):
        a_cmd = math.nan
        if len(t) >= 4 and f_cmd:
            a_cmd = fit_sinusoid(t, cmd[:, j], frequency_hz=f_cmd).amplitude
        reason = short or joint_reason.get(j)
        a_meas = math.nan
        if reason is None:
            a_meas = fit_sinusoid(t, meas[:, j], frequency_hz=f_fit).amplitude
        checks.append(_check("amplitude", j, amp_deg(a_cmd), amp_deg(a_meas), "deg", tol.tolerance_deg,
                             label="amplitude", reason=reason, observable_share=_share(share[j])))
    xi_reason = wave_reason or (None if len(seen) >= 2 else f"spatial frequency needs 2 observable joints, "
                                f"got {len(seen)}")
    xi = math.nan
    if xi_reason is None:
        phases = np.full(n, np.nan)
        for j in seen:
            phases[j] = fit_sinusoid(t, meas[:, j], frequency_hz=f_fit).phase
        try:
            spatial = fit_spatial_frequency(phases, p.name, xi_hint=p.xi,
                                            flip_compensation=p.flip_compensation)
            xi, direction = spatial.xi, spatial.direction
        except ValueError as exc:
            xi_reason = f"no travelling wave in the measured joints ({exc})"
    checks.append(_check("spatial_frequency", None, p.xi, xi, "", tol.xi_tolerance,
                         label="spatial frequency xi", digits=2, reason=xi_reason))
    signed = f_meas * (direction or (1 if p.omega >= 0 else -1))
    checks.append(_check("temporal_frequency", None, p.omega, signed, "Hz",
                         tol.frequency_tolerance * abs(p.omega), label="temporal frequency", digits=3,
                         reason=freq_reason, direction_known=bool(direction)))
    drift_reason = wave_reason
    slope = worst = math.nan
    if drift_reason is None:
        d = phase_drift(t, meas[:, seen], cmd[:, seen], frequency_hz=f_cmd)
        slope, worst = math.degrees(d.slope), math.degrees(d.max_deviation)
        out["drift"] = {"cycle_start_s": [_num(c) for c in d.cycle_start],
                        "lag_deg": [_num(math.degrees(v), 3) for v in d.lag],
                        "mean_lag_deg": _num(math.degrees(d.mean_lag), 3),
                        "slope_deg_per_cycle": _num(slope, 3), "max_deviation_deg": _num(worst, 3)}
        if not math.isfinite(d.slope):
            drift_reason = f"phase drift needs 2 whole cycles, the segment holds {cycles:.2f}"
    checks.append(_check("phase_drift", None, 0.0, slope, "deg/cycle", tol.drift_tolerance_deg,
                         label="phase drift", digits=2, reason=drift_reason))
    checks.append(_check("phase_deviation", None, 0.0, worst, "deg", tol.phase_tolerance_deg,
                         label="phase deviation from the mean lag", reason=wave_reason))
    out["frequency_hz"] = _num(f_meas, 5)
    out["cycles"] = _num(cycles, 3)
    return checks


def _beta_checks(series: TrialSeries, seg: Segment, tol: Tolerances, src: _Source) -> list[dict]:
    """Each rolling-base angle against the morphology (worst error over the segment, wrapped)."""
    w = slice(seg.settled, seg.stop)
    beta = src.beta[w]
    checks = []
    for j in range(series.n_joints):
        col = beta[:, j]
        share = float(np.mean(np.isfinite(col))) if col.size else 0.0
        cmd = float(seg.morphology["beta_deg"][j])
        reason, measured = None, math.nan
        if share < tol.min_observable_share or share == 0:
            reason = (f"joint {j} rolling base {src.read} in {_pct(share)} % of the segment "
                      f"(needs {100 * tol.min_observable_share:g} %)")
        else:
            err = (np.degrees(col[np.isfinite(col)]) - cmd + 180.0) % 360.0 - 180.0
            measured = cmd + float(err[np.argmax(np.abs(err))])
        checks.append(_check("beta", j, cmd, measured, "deg", tol.tolerance_deg, label="beta", reason=reason,
                             observable_share=_share(share)))
    return checks


def _bend_checks(series: TrialSeries, seg: Segment, tol: Tolerances, src: _Source) -> list[dict]:
    """With no wave (twisting, omega = 0): each bend stays within the tolerance of the command."""
    w = slice(seg.settled, seg.stop)
    meas, cmd = src.alpha[w], series.alpha_cmd[w]
    checks = []
    for j in range(series.n_joints):
        ok = np.isfinite(meas[:, j])
        share = float(np.mean(ok)) if ok.size else 0.0
        reason, worst, ref = None, math.nan, math.nan
        if share < tol.min_observable_share or share == 0:
            reason = src.unseen(w, j, share, tol.min_observable_share, _max_G(seg.params))
        else:
            err = np.degrees(meas[ok, j] - cmd[ok, j])
            k = int(np.argmax(np.abs(err)))
            ref = math.degrees(float(cmd[ok, j][k]))
            worst = ref + float(err[k])
        checks.append(_check("bend", j, ref, worst, "deg", tol.tolerance_deg, label="bend", reason=reason,
                             observable_share=_share(share)))
    return checks


def _speed_checks(series: TrialSeries, seg: Segment, tol: Tolerances, src: _Source,
                  out: dict[str, Any]) -> list[dict]:
    """Twisting (Eq. 9): each base's speed relative to its predecessor against roll_speed."""
    w = slice(seg.settled, seg.stop)
    t, beta = series.t[w], src.beta[w]
    cmd = math.degrees(seg.params.roll_speed)
    fresh = np.all(np.isfinite(beta), axis=1)
    share = float(np.mean(fresh)) if fresh.size else 0.0
    reason = None
    if share < tol.min_observable_share or np.count_nonzero(fresh) < 4:
        reason = (f"rolling bases {src.read} in {_pct(share)} % of the segment "
                  f"(needs {100 * tol.min_observable_share:g} %)")
    speeds = np.full(series.n_joints, np.nan)
    if reason is None:
        speeds = np.degrees(kin.fit_roll_speeds(t[fresh], kin.relative_roll(beta[fresh])))
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    out["cycles"] = _num(duration * abs(cmd) / 360.0, 3)
    limit = max(tol.speed_tolerance * abs(cmd), tol.min_speed_tolerance_deg_s)
    return [_check("roll_speed", j, cmd, float(speeds[j]), "deg/s", limit, label="roll speed", digits=2,
                   reason=reason) for j in range(series.n_joints)]


def _verdict(checks: list[dict]) -> str:
    results = {c["result"] for c in checks}
    if FAIL in results:
        return FAIL
    return PASS if PASS in results else NOT_CHECKABLE


CheckFamily = Callable[[TrialSeries, Segment, Tolerances, _Source, dict[str, Any]], list[dict]]
"""One family of checks on a segment: (series, segment, tolerances, source of angles, the segment's report
block, which it may annotate, e.g. ``cycles``) -> the check dicts (:func:`make_check`)."""

Source = _Source
"""Where a check family reads the body's angles (``alpha``, ``beta`` per tick and joint, NaN where they do
not count; ``unseen`` says why a joint counts too little)."""

make_check = _check
"""Build one check dict: ``make_check(check, joint, commanded, measured, unit, tolerance, label=...,
reason=None)``; pass or fail by |measured - commanded| <= tolerance, not checkable when ``reason`` is set."""

_CHECKS: dict[str, CheckFamily] = {
    # The paper's criteria (Sec. IV-A); a gait names the ones that judge it (Gait.report_checks).
    "wave": _wave_checks,
    "beta": lambda series, seg, tol, src, out: _beta_checks(series, seg, tol, src),
    "bend": lambda series, seg, tol, src, out: _bend_checks(series, seg, tol, src),
    "roll_speed": _speed_checks,
}


def check_families() -> tuple[str, ...]:
    """The names a gait's ``report_checks`` may use."""
    return tuple(_CHECKS)


def register_check(name: str, family: CheckFamily) -> None:
    """Add a check family a gait's ``report_checks`` can name; ValueError if the name is taken."""
    if name in _CHECKS:
        raise ValueError(f"report check {name!r} is already registered; known: {', '.join(_CHECKS)}")
    _CHECKS[name] = family


def unregister_check(name: str) -> None:
    """Remove a check family added by :func:`register_check` (the paper's cannot be removed)."""
    if name in ("wave", "beta", "bend", "roll_speed") or name not in _CHECKS:
        raise ValueError(f"report check {name!r} is not a registered extra one; known: {', '.join(_CHECKS)}")
    del _CHECKS[name]


def _criteria(series: TrialSeries, seg: Segment, tol: Tolerances, src: _Source,
              out: dict[str, Any]) -> None:
    """The segment's checks from one source of angles, with their verdict, into ``out``: the families its
    gait names (``Gait.report_checks``)."""
    checks: list[dict] = []
    for name in kin.get_gait(seg.params.name).report_checks(seg.params):
        family = _CHECKS.get(name)
        if family is None:
            raise ValueError(f"gait {seg.params.name} asks for the report check {name!r}; known: "
                             f"{', '.join(_CHECKS)}")
        checks += family(series, seg, tol, src, out)
    out["verdict"] = _verdict(checks)
    out["failures"] = [c["reason"] for c in checks if c["result"] == FAIL]
    out["not_checkable"] = [c["reason"] for c in checks if c["result"] == NOT_CHECKABLE]
    out["checks"] = checks


def _segment_report(series: TrialSeries, seg: Segment, tol: Tolerances, encoder: _Source,
                    truth: gt.TruthContext | None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "index": seg.index, "gait": dict(seg.gait), "morphology": dict(seg.morphology),
        "t_start_s": _num(float(series.t[seg.start])), "t_end_s": _num(float(series.t[seg.stop - 1])),
        "t_settled_s": _num(float(series.t[min(seg.settled, seg.stop - 1)])),
        "ticks": seg.stop - seg.settled, "cycles": None, "frequency_hz": None, "drift": None,
    }
    _criteria(series, seg, tol, encoder, out)
    w = slice(seg.settled, seg.stop)
    # ground truth (a physics backend): the same criteria on the true angles, apart from the verdict
    if truth is not None and series.world is not None and series.world.present[w].any():
        wave = kin.get_gait(seg.params.name).wave and seg.params.omega != 0
        out["locomotion"] = gt.locomotion_block(series, w, truth, omega_hz=seg.params.omega if wave else None)
        block: dict[str, Any] = {"cycles": None, "frequency_hz": None, "drift": None}
        _criteria(series, seg, tol, _truth_source(series.world), block)
        block["estimate"] = gt.estimate_block(series, w, encoder.alpha, truth)
        out["truth"] = block
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where mask is true."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def observability_summary(series: TrialSeries) -> dict[str, Any]:
    """Per joint, the share of ticks whose bend counts and the time spans where it does not (for plots)."""
    seen = np.isfinite(series.alpha_observed())
    t = series.t
    gaps = []
    for j in range(series.n_joints):
        gaps.append([[_num(float(t[a])), _num(float(t[b - 1]))] for a, b in _runs(~seen[:, j])])
    return {"t_start_s": _num(float(t[0])), "t_end_s": _num(float(t[-1])), "ticks": len(series),
            "share": [_num(float(s), 3) for s in seen.mean(axis=0)], "gaps_s": gaps}


def build_report(
    states: Iterable[Mapping[str, Any]] | TrialSeries,
    *,
    tolerance_deg: float = 5.0,
    min_observable_share: float = 0.8,
    frequency_tolerance: float = 0.02,
    xi_tolerance: float = 0.05,
    drift_tolerance_deg: float = 1.0,
    phase_tolerance_deg: float = 10.0,
    speed_tolerance: float = 0.05,
    min_cycles: float = 1.0,
    settle_cycles: float = SETTLE_CYCLES,
    interval_tolerance_deg: float = 0.5,
    body_length_m: float | None = None,
    mass_kg: float | None = None,
    metadata: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Check every gait segment of a trial (recorded ``user_dict(state)`` dicts, in order) against the
    paper's criteria. JSON-able; the format and the tolerances are documented in docs/trials.md.

    ``frequency_tolerance`` and ``speed_tolerance`` are relative to the command; ``xi_tolerance`` is in
    waves on the body; ``drift_tolerance_deg`` is wave phase per cycle, ``phase_tolerance_deg`` the worst
    per-cycle phase away from the mean lag. Raises ValueError naming a bad tolerance or a malformed state.

    States that carry ground truth (``world``, a physics backend) add per segment a ``locomotion`` and a
    ``truth`` block, and ``truth_verdict``; the verdict stays the encoders'. ``interval_tolerance_deg``
    widens the cable interval the truth is checked against; ``body_length_m`` and ``mass_kg`` default to
    the recorded geometry in ``metadata`` (the MCAP's records), else the paper's values.
    """
    if not (isinstance(interval_tolerance_deg, int | float) and math.isfinite(interval_tolerance_deg)
            and interval_tolerance_deg >= 0):
        raise ValueError(f"interval_tolerance_deg must be a finite number >= 0, got "
                         f"{interval_tolerance_deg!r}")
    tol = Tolerances(tolerance_deg, min_observable_share, frequency_tolerance, xi_tolerance,
                     drift_tolerance_deg, phase_tolerance_deg, speed_tolerance, 0.1, min_cycles,
                     settle_cycles)
    tol.check()
    report: dict[str, Any] = {
        "verdict": NOT_CHECKABLE, "reason": None, "tolerance_deg": tolerance_deg,
        "min_observable_share": min_observable_share,
        "tolerances": {k: v for k, v in vars(tol).items()
                       if k not in ("tolerance_deg", "min_observable_share")},
        "n_joints": None, "t_start_s": None, "t_end_s": None, "ticks": 0,
        "segments": [], "failures": [], "observability": None,
    }
    series = states if isinstance(states, TrialSeries) else TrialSeries.from_states(states)
    if len(series) == 0:
        report["reason"] = "nothing was recorded"
        return report
    report.update(n_joints=series.n_joints, t_start_s=_num(float(series.t[0])),
                  t_end_s=_num(float(series.t[-1])), ticks=len(series),
                  observability=observability_summary(series))
    encoder, truth = _encoder_source(series), None
    if series.world is not None:
        truth = gt.context(series, metadata, body_length_m=body_length_m, mass_kg=mass_kg,
                           interval_tolerance_deg=interval_tolerance_deg)
    segments = [_segment_report(series, s, tol, encoder, truth)
                for s in series.segments(settle_cycles=settle_cycles)]
    report["segments"] = segments
    report["failures"] = [f"segment {s['index']} ({s['gait']['name']}, {s['t_start_s']:g}-{s['t_end_s']:g} "
                          f"s): {f}" for s in segments for f in s["failures"]]
    verdicts = {s["verdict"] for s in segments}
    if FAIL in verdicts:
        report["verdict"] = FAIL
        report["reason"] = f"{len(report['failures'])} check(s) failed"
    elif PASS in verdicts:
        report["verdict"] = PASS
    elif segments:
        report["reason"] = "no check could be made: " + "; ".join(
            dict.fromkeys(r for s in segments for r in s["not_checkable"]))
    else:
        report["reason"] = ("no gait segment: the body never ran a gait steadily (running, full amplitude, "
                            "slew finished, no transition, safety ok)")
    if truth is not None:
        report.update(verdict_basis=gt.VERDICT_BASIS, **_truth_verdict(segments),
                      locomotion_model=truth.model(series.arena),
                      locomotion=gt.locomotion_block(series, slice(0, len(series)), truth, omega_hz=None))
    return report


def _truth_verdict(segments: list[dict[str, Any]]) -> dict[str, Any]:
    """The trial's verdict against the ground truth, over the segments' truth blocks (as the verdict)."""
    blocks = [(s, s["truth"]) for s in segments if "truth" in s]
    failures = [f"segment {s['index']} ({s['gait']['name']}): {f}" for s, b in blocks for f in b["failures"]]
    verdict = _verdict([{"result": b["verdict"]} for _, b in blocks])
    reason = None
    if verdict == FAIL:
        reason = f"{len(failures)} check(s) failed against the ground truth"
    elif not blocks:
        reason = "no gait segment carries ground truth"
    elif verdict == NOT_CHECKABLE:
        reason = "no check against the ground truth could be made: " + "; ".join(
            dict.fromkeys(r for _, b in blocks for r in b["not_checkable"]))
    return {"truth_verdict": verdict, "truth_reason": reason, "truth_failures": failures}


def _check_rows(segments: Iterable[Mapping[str, Any]], key: str | None = None) -> list[str]:
    """Aligned rows, one per check of each segment (``key``: of that block of the segment instead)."""
    head = ("seg", "gait", "check", "joint", "commanded", "measured", "tolerance", "unit", "result")
    rows: list[tuple[str, ...]] = []
    for s in segments:
        for c in (s if key is None else s[key])["checks"]:
            joint = "" if c["joint"] is None else str(c["joint"])
            rows.append((str(s["index"]), s["gait"]["name"], c["check"], joint,
                         _cell(c["commanded"]), _cell(c["measured"]), _cell(c["tolerance"], "+- "), c["unit"],
                         c["result"]))
    widths = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h) for k, h in enumerate(head)]
    lines = ["  ".join(v.ljust(widths[k]) for k, v in enumerate(r)).rstrip() for r in (head, *rows)]
    lines.insert(1, "  ".join("-" * wd for wd in widths))
    return lines


def format_table(report: Mapping[str, Any]) -> str:
    """The verdict table for a terminal: one row per check, aligned columns, then the verdicts (and, with
    ground truth, the same against the truth, the encoder estimate's error and the locomotion)."""
    lines = _check_rows(report.get("segments", []))
    for s in report.get("segments", []):
        lines.append(f"segment {s['index']} {s['gait']['name']} {s['t_start_s']:g}-{s['t_end_s']:g} s "
                     f"({_cell(s['cycles'])} cycles): {s['verdict'].upper()}")
        lines.extend(f"  fail: {r}" for r in s["failures"])
        lines.extend(f"  not checkable: {r}" for r in s["not_checkable"])
    if "truth_verdict" in report:
        lines += ["", "against the ground truth (physics twin):",
                  *_check_rows([s for s in report["segments"] if "truth" in s], "truth"),
                  *gt.summary_lines(report)]
    tail = f"verdict: {str(report.get('verdict', NOT_CHECKABLE)).upper()}"
    if report.get("reason"):
        tail += f" ({report['reason']})"
    lines.append(tail)
    return "\n".join(lines) + "\n"


def _cell(value: float | None, prefix: str = "") -> str:
    return "" if value is None else f"{prefix}{value:.4g}"
