"""The trial report's ground-truth blocks, for states that carry ``world`` (a physics backend): each
segment's locomotion (``kinematics.locomotion``) and how well the encoder-only bend matched the true one.

The criteria themselves are checked against the truth by ``server.trials.report`` (the same checks, on
``alpha_true`` and ``beta_true``); this module holds what is new: the metrics, the constants they need
(body length, mass, the lattice) and their lines in the text table. Format in docs/trials.md.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

import kinematics as kin
from hardware.arenas import Arena
from kinematics.locomotion import MIN_SPEED_M_S
from server.trials.series import FloatArray, TrialSeries
from server.trials.series import json_number as _num

POWER_MODEL = ("the physics twin's motor_power_w: the positive mechanical power of all motors, per spool "
               "max(0, cable tension x reel-in speed) plus per rolling base max(0, torque x speed); no "
               "electrical, gear or driver losses, power given back counts 0. Cost of transport = time-mean "
               "power / (mass x g x mean speed), mean speed = net CoM displacement in the ground plane / "
               "duration")
VERDICT_BASIS = ("the verdict is the encoder-only criteria; truth_verdict checks the same criteria against "
                 "the physics twin's ground truth (alpha_true, beta_true) and does not change it")


@dataclass(frozen=True)
class TruthContext:
    """What the ground-truth blocks need besides the series."""

    body_length_m: float
    """Body length for body lengths per cycle, metres."""
    mass_kg: float
    """Moving mass for the cost of transport, kg."""
    body_length_source: str
    """Where the body length came from (given, the recorded geometry or the default)."""
    mass_source: str
    """Where the mass came from."""
    interval_tolerance_deg: float
    """How far outside the cable interval the truth may lie and still count as inside, deg."""
    lattice_end_m: float | None
    """x past which the body is through the arena's lattice; None without posts."""

    def model(self, arena: Mapping[str, Any] | None) -> dict[str, Any]:
        """The report's ``locomotion_model``: the power model and the constants, stated."""
        return {"power_model": POWER_MODEL, "g_m_s2": kin.GRAVITY_M_S2, "mass_kg": _num(self.mass_kg),
                "mass_source": self.mass_source, "body_length_m": _num(self.body_length_m),
                "body_length_source": self.body_length_source, "min_speed_m_s": MIN_SPEED_M_S,
                "lattice_end_m": _num(self.lattice_end_m), "arena": None if arena is None else dict(arena)}


def context(series: TrialSeries, metadata: Mapping[str, Mapping[str, Any]] | None, *,
            body_length_m: float | None, mass_kg: float | None,
            interval_tolerance_deg: float) -> TruthContext:
    """Body length and mass as given, else from the recorded geometry (``calibration.geometry``: its
    ``module_length_m``, and a ``module_mass_kg`` if it has one), else the defaults (RobotGeometry's module
    length, the paper's 0.25 kg per module), times the recorded body's N+1 modules."""
    raw = (metadata or {}).get("calibration", {}).get("geometry")
    try:
        geo = dict(json.loads(raw) if isinstance(raw, str) else raw or {})
    except (TypeError, ValueError):
        geo = {}

    def recorded(key: str) -> float | None:
        try:
            v = float(geo[key])
        except (KeyError, TypeError, ValueError):
            return None
        return v if math.isfinite(v) and v > 0 else None

    modules = series.n_joints + 1
    got: dict[str, tuple[float, str]] = {}
    for name, given, key, default, note in (
            ("body_length_m", body_length_m, "module_length_m", kin.RobotGeometry().module_length_m,
             "m per module (kinematics.RobotGeometry)"),
            ("mass_kg", mass_kg, "module_mass_kg", kin.MODULE_MASS_KG, "kg per module (the paper's)")):
        if given is not None:
            if isinstance(given, bool) or not (isinstance(given, int | float) and math.isfinite(given)
                                               and given > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {given!r}")
            got[name] = (float(given), "given")
        elif (per := recorded(key)) is not None:
            got[name] = (per * modules, f"recorded geometry: {key} {per:g} x {modules} modules")
        else:
            got[name] = (default * modules, f"default: {default:g} {note} x {modules} modules")
    return TruthContext(body_length_m=got["body_length_m"][0], mass_kg=got["mass_kg"][0],
                        body_length_source=got["body_length_m"][1], mass_source=got["mass_kg"][1],
                        interval_tolerance_deg=float(interval_tolerance_deg),
                        lattice_end_m=lattice_end(series.arena))


def lattice_end(arena: Mapping[str, Any] | None) -> float | None:
    """x of the arena's lattice end, or None on flat ground (or an arena this version cannot read)."""
    if not arena:
        return None
    try:
        a = Arena(**{k: v for k, v in arena.items() if k in Arena.__dataclass_fields__})
    except (TypeError, ValueError):
        return None
    return a.lattice_end_m if a.has_posts else None


def locomotion_block(series: TrialSeries, w: slice, ctx: TruthContext, *,
                     omega_hz: float | None) -> dict[str, Any]:
    """The locomotion metrics over the ticks of ``w`` that carry ground truth; cycles from the commanded
    ``omega_hz`` over that time (None: no wave, nothing per cycle)."""
    world = series.world
    if world is None:
        raise ValueError("the series carries no ground truth")
    idx = np.flatnonzero(world.present[w]) + (w.start or 0)
    if idx.size < 2:
        return {"samples": int(idx.size), "reason": "fewer than 2 ticks carry ground truth"}
    t = series.t[idx]
    cycles = float(t[-1] - t[0]) * abs(omega_hz) if omega_hz else None
    m = kin.locomotion_metrics(t, world.com[idx], world.heading[idx], world.motor_power[idx],
                               body_length_m=ctx.body_length_m, mass_kg=ctx.mass_kg, cycles=cycles,
                               head_x=world.head_origin[idx, 0], modules_x=world.modules[idx, :, 0],
                               lattice_end_m=ctx.lattice_end_m)
    d, c, deg = m.displacement, m.cost_of_transport, math.degrees
    out: dict[str, Any] = {
        "t_start_s": _num(float(t[0])), "t_end_s": _num(float(t[-1])), "duration_s": _num(m.duration_s),
        "samples": int(idx.size), "displacement_m": _num(d.distance_m, 5),
        "displacement_xy_m": [_num(d.dx_m, 5), _num(d.dy_m, 5)], "direction_deg": _num(deg(d.direction), 2),
        "mean_heading_deg": _num(deg(d.mean_heading), 2), "axis_angle_deg": _num(deg(d.axis_angle), 2),
        "axis_angle_reason": None if math.isfinite(d.axis_angle) else
        f"the CoM moved {1000 * d.distance_m:.2f} mm: too little for a direction",
        "along_axis_m": _num(d.along_m, 5), "across_axis_m": _num(d.across_m, 5),
        "path_length_m": _num(m.path_length_m, 5), "mean_speed_m_s": _num(m.mean_speed_m_s, 6),
        "heading_change_deg": _num(deg(m.heading_change), 2), "cycles": _num(cycles, 3),
        "body_length_m": _num(m.body_length_m), "body_lengths_per_cycle": _num(m.body_lengths_per_cycle, 5),
        "body_lengths_per_cycle_reason": None if cycles else "no wave cycles (twisting, omega 0, or a span "
                                                             "of several gaits)",
        # power and cost to 6 decimals: the twin's powers can be milliwatts
        "mean_power_w": _num(m.mean_power_w, 6), "mass_kg": _num(ctx.mass_kg),
        "cost_of_transport": _num(c.value, 6), "cost_of_transport_reason": c.reason, "lattice": None,
    }
    if (lat := m.lattice) is not None:
        out["lattice"] = {"end_m": _num(lat.end_m), "max_head_x_m": _num(lat.max_head_x_m),
                          "head_through": lat.head_through, "t_head_through_s": _num(lat.t_head_through_s),
                          "body_through": lat.body_through, "t_body_through_s": _num(lat.t_body_through_s)}
    return out


def estimate_block(series: TrialSeries, w: slice, alpha_observed: FloatArray, ctx: TruthContext) -> dict:
    """The encoder-only bend against the truth: the error over the observable samples, and how often the
    truth lies inside the interval the two cables allow (fresh reads only: a stale interval is an older
    tick's), per joint and pooled."""
    if series.world is None:
        raise ValueError("the series carries no ground truth")
    meas, true = alpha_observed[w], series.world.alpha_true[w]
    fresh = series.measured_fresh[w][:, None]
    lo, hi = (np.where(fresh, a[w], np.nan) for a in (series.alpha_meas_lo, series.alpha_meas_hi))
    tol = math.radians(ctx.interval_tolerance_deg)

    def row(e: kin.EstimateError) -> dict[str, Any]:
        return {"samples": e.samples, "rms_deg": _num(math.degrees(e.rms), 3),
                "max_deg": _num(math.degrees(e.max_abs), 3), "interval_samples": e.interval_samples,
                "interval_share": _num(e.interval_share)}

    joints = [{"joint": j, **row(kin.estimate_error(meas[:, j], true[:, j], lo[:, j], hi[:, j],
                                                    tolerance=tol))} for j in range(series.n_joints)]
    return {"interval_tolerance_deg": ctx.interval_tolerance_deg,
            **row(kin.estimate_error(meas, true, lo, hi, tolerance=tol)), "joints": joints}


def _f(x: float | None, digits: int, unit: str = "") -> str:
    return "n/a" if x is None else f"{x:.{digits}f}{unit}"


def _g(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def locomotion_line(loc: Mapping[str, Any]) -> str:
    """One line of text for a locomotion block."""
    if "reason" in loc:
        return f"locomotion: {loc['reason']}"
    angle = (f"at {_f(loc['axis_angle_deg'], 1)} deg to the body axis" if loc["axis_angle_deg"] is not None
             else f"({loc['axis_angle_reason']})")
    per = (f"{_f(loc['body_lengths_per_cycle'], 3)} body lengths/cycle over {_f(loc['cycles'], 2)} cycles"
           if loc["body_lengths_per_cycle"] is not None else "no body lengths per cycle")
    cot = "inf (did not move)" if loc["cost_of_transport"] is None else f"{loc['cost_of_transport']:.3g}"
    text = (f"locomotion: CoM moved {_f(loc['displacement_m'], 3)} m {angle}, {per}; heading change "
            f"{_f(loc['heading_change_deg'], 1)} deg; path {_f(loc['path_length_m'], 3)} m, mean speed "
            f"{_f(loc['mean_speed_m_s'], 4)} m/s; mean power {_g(loc['mean_power_w'])} W, cost of "
            f"transport {cot}")
    if (lat := loc.get("lattice")) is not None:
        head = f"at {lat['t_head_through_s']:g} s" if lat["head_through"] else "no"
        body = ("unknown" if lat["body_through"] is None else
                f"at {lat['t_body_through_s']:g} s" if lat["body_through"] else "no")
        text += (f"; lattice (end x {_f(lat['end_m'], 3)} m): head through {head}, whole body through "
                 f"{body}, head reached x {_f(lat['max_head_x_m'], 3)} m")
    return text


def summary_lines(report: Mapping[str, Any]) -> list[str]:
    """The text table's ground-truth lines after the truth checks: per segment the truth verdict, the
    encoder estimate's error and the locomotion; the whole trial's motion; the model."""
    lines: list[str] = []
    for s in report.get("segments", []):
        if "truth" not in s:
            continue
        b, e = s["truth"], s["truth"]["estimate"]
        lines.append(f"segment {s['index']} {s['gait']['name']} against the ground truth: "
                     f"{b['verdict'].upper()}")
        lines.extend(f"  fail: {r}" for r in b["failures"])
        lines.extend(f"  not checkable: {r}" for r in b["not_checkable"])
        share = "n/a" if e["interval_share"] is None else f"{100 * e['interval_share']:.1f} %"
        lines.append(f"  encoder estimate: RMS {_f(e['rms_deg'], 2)} deg, max {_f(e['max_deg'], 2)} deg "
                     f"off the truth over {e['samples']} observable samples; truth inside the cable interval "
                     f"(+-{e['interval_tolerance_deg']:g} deg) in {share} of {e['interval_samples']}")
        lines.append("  " + locomotion_line(s["locomotion"]))
    if report.get("locomotion"):
        lines.append("whole trial " + locomotion_line(report["locomotion"]))
    if (m := report.get("locomotion_model")) is not None:
        lines.append(f"mass {m['mass_kg']:g} kg ({m['mass_source']}), body length {m['body_length_m']:g} m "
                     f"({m['body_length_source']}); power: {m['power_model']}")
    tail = f"truth verdict: {str(report.get('truth_verdict')).upper()}"
    if report.get("truth_reason"):
        tail += f" ({report['truth_reason']})"
    return [*lines, tail, f"note: {report.get('verdict_basis')}"]
