"""The trial report: synthetic recorded states with known answers, and one real run on the emulator.

The synthetic states have exactly the keys of ``user_dict(state)`` that the report reads (docs/trials.md);
the commanded wave comes from the paper's templates (``kinematics.joint_angles``) and the "measured" one is
built from it with a known defect, so every expected value is computed, not copied.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from html.parser import HTMLParser
from typing import Any

import numpy as np
import pytest

import kinematics as kin
from server.core.bounds import gait_to_user
from server.trials.html import render_html
from server.trials.report import build_report, format_table
from server.trials.series import TrialSeries, gait_from_user
from tests.conftest import emulator_controller, wait_until

pytestmark = pytest.mark.integration

D = math.pi / 180
RATE = 50.0
SIDEWINDING_BETA = [90.0, 0.0, -90.0, 0.0, 90.0]

Measure = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _gait(name: str = "lateral_undulation", **user: Any) -> dict[str, Any]:
    return {**gait_to_user(kin.GaitParams(name=name)), **user}


def _run(gait: dict[str, Any], seconds: float, *, t0: float = 0.0, measure: Measure | None = None,
         morphology: tuple[str, list[float]] = ("planar", [0.0] * 5), beta_meas: Measure | None = None,
         effective: dict[str, Any] | None = None, motion: str = "running", envelope: float = 1.0,
         transition: bool = False) -> list[dict[str, Any]]:
    """States of ``seconds`` at RATE of one gait, as the controller would record them (user units).

    ``measure(t, alpha_cmd_deg)`` gives the measured bend in degrees, NaN where not observable (default: the
    command delayed by 40 ms, with 0.3 deg of noise); ``beta_meas(t, beta_cmd_deg)`` the planes."""
    p = gait_from_user(gait)
    t = t0 + np.arange(1, round(seconds * RATE) + 1) / RATE
    beta0 = np.radians(morphology[1])
    alpha, beta = kin.joint_angles(p.name, t, p, beta0=beta0)
    cmd, bcmd = np.degrees(alpha) * envelope, np.degrees(beta)
    if measure is None:
        late, _ = kin.joint_angles(p.name, t - 0.04, p, beta0=beta0)
        meas = np.degrees(late) * envelope + np.random.default_rng(int(t0 * 10)).normal(0, 0.3, late.shape)
    else:
        meas = measure(t, cmd)
    bmeas = bcmd if beta_meas is None else beta_meas(t, bcmd)
    out = []
    for k in range(t.shape[0]):
        out.append({
            "t": float(t[k]), "tick": round(float(t[k]) * RATE), "motion": motion, "safety": "ok",
            "gait": gait, "gait_effective": effective or gait, "envelope": envelope,
            "phase_rad": 0.0, "roll_angle_rad": 0.0,
            "morphology": {"name": morphology[0], "beta_deg": list(morphology[1])},
            "transition": {"phase": "roll"} if transition else None,
            "joints": {
                "alpha_cmd_deg": cmd[k].tolist(),
                "alpha_meas_deg": [None if math.isnan(v) else float(v) for v in meas[k]],
                "observable": [not math.isnan(v) for v in meas[k]],
                "beta_cmd_deg": bcmd[k].tolist(), "beta_meas_deg": bmeas[k].tolist(),
                "measured_fresh": True,
            },
        })
    return out


def _checks(report: dict[str, Any], check: str, segment: int = 0) -> list[dict[str, Any]]:
    return [c for c in report["segments"][segment]["checks"] if c["check"] == check]


LU = _gait(A_deg=30.0, xi=1.2, omega_hz=0.5)


def test_a_perfect_wave_passes_every_check() -> None:
    report = build_report(_run(LU, 10.0))
    json.dumps(report, allow_nan=False)  # plain JSON, no NaN
    assert report["verdict"] == "pass", report["failures"]
    (seg,) = report["segments"]
    assert seg["verdict"] == "pass" and seg["failures"] == [] and seg["not_checkable"] == []
    kinds = {c["check"] for c in seg["checks"]}
    assert kinds == {"amplitude", "beta", "temporal_frequency", "spatial_frequency", "phase_drift",
                     "phase_deviation"}
    assert all(c["result"] == "pass" for c in seg["checks"])
    for c in _checks(report, "amplitude"):
        assert c["commanded"] == pytest.approx(30.0, abs=1e-3)
        assert c["measured"] == pytest.approx(30.0, abs=0.2)
    (freq,) = _checks(report, "temporal_frequency")
    assert freq["measured"] == pytest.approx(0.5, abs=1e-3)
    (xi,) = _checks(report, "spatial_frequency")
    assert xi["measured"] == pytest.approx(1.2, abs=0.01)
    # the 40 ms delay is a steady lag of 2 pi x 0.5 Hz x 0.04 s = 7.2 deg, not a drift
    assert seg["drift"]["mean_lag_deg"] == pytest.approx(7.2, abs=0.3)
    assert abs(seg["drift"]["slope_deg_per_cycle"]) < 0.2
    # the first quarter cycle after the change is left out (the body still answers the ramp)
    assert seg["t_settled_s"] == pytest.approx(seg["t_start_s"] + 0.5, abs=1 / RATE)
    assert seg["cycles"] == pytest.approx((seg["t_end_s"] - seg["t_settled_s"]) * 0.5, abs=0.01)


def test_sidewinding_amplitudes_are_commanded_per_joint_from_the_commanded_alpha() -> None:
    gait = _gait("sidewinding", A_h_deg=60.0, A_v_deg=30.0, xi=1.2, omega_hz=0.25)
    report = build_report(_run(gait, 12.0, morphology=("sidewinding", SIDEWINDING_BETA)))
    assert report["verdict"] == "pass", report["failures"]
    commanded = [c["commanded"] for c in _checks(report, "amplitude")]
    assert commanded == pytest.approx([30, 60, 30, 60, 30], abs=0.01)
    assert [c["commanded"] for c in _checks(report, "beta")] == SIDEWINDING_BETA


def test_an_amplitude_cut_on_one_joint_fails_that_joint_with_the_reason() -> None:
    def cut(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        out = cmd.copy()
        out[:, 3] *= 0.7  # 21 deg of 30
        return out

    report = build_report(_run(LU, 8.0, measure=cut))
    assert report["verdict"] == "fail"
    seg = report["segments"][0]
    assert seg["failures"] == ["joint 3 amplitude 21.0 deg, commanded 30.0 +- 5.0 deg"]
    span = f"{seg['t_start_s']:g}-{seg['t_end_s']:g} s"
    assert report["failures"] == [f"segment 0 (lateral_undulation, {span}): "
                                  "joint 3 amplitude 21.0 deg, commanded 30.0 +- 5.0 deg"]
    assert [c["result"] for c in _checks(report, "amplitude")] == ["pass", "pass", "pass", "fail", "pass"]
    # a looser tolerance passes it
    assert build_report(_run(LU, 8.0, measure=cut), tolerance_deg=10.0)["verdict"] == "pass"


def test_joints_unobservable_at_G_1_are_not_checkable_never_passed() -> None:
    gait = {**LU, "G": 1.0}

    def slack(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        out = cmd.copy()
        hidden = (np.arange(t.shape[0]) % 25) >= 3  # seen 3 ticks in 25: 12 %
        out[hidden, 1] = np.nan
        out[:, 2] = np.where(np.arange(t.shape[0]) % 10 < 7, cmd[:, 2], np.nan)  # 70 %
        return out

    report = build_report(_run(gait, 8.0, measure=slack))
    amps = _checks(report, "amplitude")
    assert [c["result"] for c in amps] == ["pass", "not_checkable", "not_checkable", "pass", "pass"]
    assert amps[1]["reason"] == ("joint 1 observable in 12 % of the segment (needs 80 %): both cables slack "
                                 "at G = 1")
    assert amps[2]["reason"].startswith("joint 2 observable in 69.6 % of the segment (needs 80 %)")
    assert amps[1]["measured"] is None and amps[1]["observable_share"] == pytest.approx(0.12, abs=0.01)
    # the other joints still carry the wave checks, and pass
    assert report["segments"][0]["verdict"] == "pass" and report["verdict"] == "pass"
    assert len(report["segments"][0]["not_checkable"]) == 2
    # with a lower required share joint 2 counts (and passes); joint 1 still does not
    lower = build_report(_run(gait, 8.0, measure=slack), min_observable_share=0.6)
    assert [c["result"] for c in _checks(lower, "amplitude")][1:3] == ["not_checkable", "pass"]
    # the observability summary for the plots: shares and the gaps of joint 1
    obs = report["observability"]
    assert obs["share"][1] == pytest.approx(0.12, abs=0.01) and obs["share"][0] == 1.0
    assert len(obs["gaps_s"][1]) > 10 and obs["gaps_s"][0] == []


def test_a_share_just_short_of_the_bound_never_reads_as_the_bound() -> None:
    def almost(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        out = cmd.copy()
        out[::499, 3] = np.nan  # joint 3 hidden in 1 tick of 499
        return out

    report = build_report(_run({**LU, "G": 1.0}, 30.0, measure=almost), min_observable_share=0.998)
    seg = report["segments"][0]
    true_share = 1 - math.ceil(seg["ticks"] / 499) / seg["ticks"]  # 3 of 1475 hidden: 0.99797
    assert 0.9975 < true_share < 0.998  # rounded to 3 digits this would read as the bound
    amp = _checks(report, "amplitude")[3]
    assert amp["result"] == "not_checkable", amp
    assert amp["observable_share"] == seg["observable_share"][3] == 0.997
    assert amp["reason"] == ("joint 3 observable in 99.7 % of the segment (needs 99.8 %): both cables "
                             "slack at G = 1")
    assert _checks(report, "amplitude")[0]["observable_share"] == 1.0


def test_nothing_observable_and_nothing_read_is_not_checkable() -> None:
    states = _run({**LU, "G": 1.0}, 6.0, measure=lambda t, cmd: np.full(cmd.shape, np.nan),
                  beta_meas=lambda t, b: np.full(b.shape, np.nan))
    report = build_report(states)
    assert report["verdict"] == "not_checkable"
    assert all(c["result"] == "not_checkable" for c in report["segments"][0]["checks"])
    assert "joint 0 observable in 0 %" in report["reason"]
    idle = build_report(_run(LU, 3.0, motion="idle", envelope=0.0))
    assert idle["verdict"] == "not_checkable" and idle["segments"] == []
    assert "no gait segment" in idle["reason"]
    empty = build_report([])
    assert empty["verdict"] == "not_checkable" and empty["reason"] == "nothing was recorded"
    page = render_html(empty, TrialSeries.from_states([]), title="empty <1>")
    assert "nothing was recorded" in page and "empty &lt;1&gt;" in page and "<svg" not in page


def test_a_gait_change_makes_two_segments_and_a_slew_is_left_out() -> None:
    rolling = _gait("rolling", A_deg=40.0, xi=1.2, omega_hz=0.3)
    sw = ("sidewinding", SIDEWINDING_BETA)
    states = (
        _run(LU, 6.0)
        + _run(LU, 1.0, t0=6.0, motion="transitioning", envelope=0.0, transition=True, morphology=sw)
        + _run(rolling, 8.0, t0=7.0, morphology=sw)
        # an omega change: while the slew runs the effective gait differs from the target
        + _run({**rolling, "omega_hz": 0.25}, 1.0, t0=15.0, morphology=sw, effective=rolling)
        + _run({**rolling, "omega_hz": 0.25}, 9.0, t0=16.0, morphology=sw)
    )
    report = build_report(states)
    assert [s["gait"]["name"] for s in report["segments"]] == ["lateral_undulation", "rolling", "rolling"]
    assert [s["gait"]["omega_hz"] for s in report["segments"]] == [0.5, 0.3, 0.25]
    spans = [(s["t_start_s"], s["t_end_s"]) for s in report["segments"]]
    assert spans == [(0.02, 6.0), (7.02, 15.0), (16.02, 25.0)]
    assert report["segments"][1]["morphology"] == {"name": "sidewinding", "beta_deg": SIDEWINDING_BETA}
    assert report["verdict"] == "pass", report["failures"]
    series = TrialSeries.from_states(states)
    assert [(s.start, s.stop) for s in series.segments()] == [(0, 300), (350, 750), (800, 1250)]


def test_a_frequency_mismatch_fails() -> None:
    fast = {**LU, "omega_hz": 0.55}

    def wrong(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        alpha, _ = kin.joint_angles("lateral_undulation", t, gait_from_user(fast))
        return np.degrees(alpha)

    report = build_report(_run(LU, 10.0, measure=wrong))
    assert report["verdict"] == "fail"
    (freq,) = _checks(report, "temporal_frequency")
    assert freq["result"] == "fail" and freq["measured"] == pytest.approx(0.55, abs=1e-3)
    assert freq["reason"] == "temporal frequency 0.550 Hz, commanded 0.500 +- 0.010 Hz"
    # 10 % fast gains 36 deg of phase per cycle on the command
    (drift,) = _checks(report, "phase_drift")
    assert drift["result"] == "fail" and drift["measured"] == pytest.approx(-36.0, abs=1.0)


def test_a_drifting_phase_fails_the_drift_check_inside_the_frequency_tolerance() -> None:
    per_cycle = 3.0  # deg of wave phase lost per cycle: 0.83 % slow, inside the 2 % frequency tolerance
    slow = {**LU, "omega_hz": 0.5 * (1 - per_cycle / 360)}

    def drifting(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        alpha, _ = kin.joint_angles("lateral_undulation", t, gait_from_user(slow))
        return np.degrees(alpha)

    report = build_report(_run(LU, 12.0, measure=drifting))
    assert report["verdict"] == "fail"
    assert _checks(report, "temporal_frequency")[0]["result"] == "pass"
    (drift,) = _checks(report, "phase_drift")
    assert drift["result"] == "fail" and drift["measured"] == pytest.approx(per_cycle, abs=0.1)
    assert drift["reason"].startswith("phase drift 3.0") and drift["reason"].endswith("+- 1.00 deg/cycle")
    lags = report["segments"][0]["drift"]["lag_deg"]
    assert np.diff(lags) == pytest.approx(per_cycle, abs=0.1)


def test_twisting_checks_each_base_speed() -> None:
    gait = _gait("twisting", roll_speed_deg_s=10.0)
    beta0 = [0.0, 0.0, 0.0, 0.0, 0.0]

    def joint_2_slow(t: np.ndarray, bcmd: np.ndarray) -> np.ndarray:
        rel = np.full(5, 10.0)
        rel[2] = 8.0  # base 2 turns at 8 deg/s relative to base 1
        b = np.asarray(beta0) + np.cumsum(rel) * t[:, None]
        return (b + 180.0) % 360.0 - 180.0  # encoders wrap

    ok = build_report(_run(gait, 6.0, morphology=("planar", beta0)))
    assert ok["verdict"] == "pass", ok["failures"]
    speeds = _checks(ok, "roll_speed")
    assert [c["measured"] for c in speeds] == pytest.approx([10.0] * 5, abs=1e-6)
    assert {c["check"] for c in ok["segments"][0]["checks"]} == {"roll_speed", "bend"}
    bad = build_report(_run(gait, 6.0, morphology=("planar", beta0), beta_meas=joint_2_slow))
    assert bad["verdict"] == "fail"
    assert bad["segments"][0]["failures"] == ["joint 2 roll speed 8.00 deg/s, commanded 10.00 +- 0.50 deg/s"]


def test_bad_tolerances_and_malformed_states_are_named() -> None:
    states = _run(LU, 3.0)
    with pytest.raises(ValueError, match=r"tolerance_deg must be a finite number >= 0, got -1"):
        build_report(states, tolerance_deg=-1)
    with pytest.raises(ValueError, match=r"min_observable_share must be <= 1, got 1\.5"):
        build_report(states, min_observable_share=1.5)
    broken = [dict(s) for s in states]
    del broken[7]["envelope"]
    with pytest.raises(ValueError, match=f"tick {broken[7]['tick']}: the state has no field 'envelope'"):
        build_report(broken)


def test_format_table_aligns_one_row_per_check_and_ends_with_the_verdict() -> None:
    def cut(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        return cmd * np.array([1, 1, 1, 0.7, 1])

    report = build_report(_run(LU, 8.0, measure=cut))
    text = format_table(report)
    lines = text.splitlines()
    assert lines[0].split() == ["seg", "gait", "check", "joint", "commanded", "measured", "tolerance", "unit",
                                "result"]
    rows = lines[2 : 2 + len(report["segments"][0]["checks"])]
    column = lines[0].index("result")
    assert all(r[column:].strip() in ("pass", "fail") for r in rows)  # aligned under its header
    assert any(r.split()[2:4] == ["amplitude", "3"] and r.endswith("fail") for r in rows)
    assert "  fail: joint 3 amplitude 21.0 deg, commanded 30.0 +- 5.0 deg" in lines
    assert lines[-1] == "verdict: FAIL (1 check(s) failed)"


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(page: str) -> _Page:
    parser = _Page()
    parser.feed(page)
    parser.close()
    return parser


def test_html_draws_the_plots_and_escapes_the_name() -> None:
    gait = {**LU, "G": 1.0}

    def slack(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        out = cmd.copy()
        out[(t > 3) & (t < 4), 1] = np.nan
        return out

    states = _run(gait, 8.0, measure=slack)
    name = '<script>alert("x")</script> & co'
    page = render_html(build_report(states), TrialSeries.from_states(states), title=name, notes="<b>n</b>")
    parsed = _parse(page)
    assert "script" not in parsed.tags and "b" not in parsed.tags  # escaped, not markup
    assert name in "".join(parsed.text) and "&lt;script&gt;" in page
    # five joint plots, one drift plot, one observability plot
    assert parsed.tags.count("svg") == 5 + 1 + 1
    assert "http" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")  # self-contained
    # joint 1's measured line is broken over its gap: its plot's measured path has two pieces
    joint1 = page.split("<h3>joint 1: bend alpha</h3>")[1].split("</svg>")[0]
    measured = joint1.split('class="meas" d="')[1].split('"')[0]
    assert measured.count("M") == 2


def test_a_real_run_on_the_emulator_passes_and_renders() -> None:
    """Lateral undulation at G = 0 on the real controller and emulator; the report of what it recorded."""
    from server.core.commands import Run, SetGait, Stop
    from server.core.state import user_dict

    states: list[dict[str, Any]] = []
    gait = kin.GaitParams(name="lateral_undulation", A=30 * D, xi=1.2, omega=0.5, G=0.0)
    # Lockstep: the report judges the body's motion; on a loaded machine the wall-clock loop skips ticks,
    # and the phase it drifts by then is the machine's, not the gait's (test_realtime owns that path).
    with emulator_controller(lockstep=True) as (controller, _app):
        lease = controller.acquire_lease("report test").lease_id
        unsubscribe = controller.subscribe(lambda s: states.append(user_dict(s)))
        controller.submit(SetGait(gait), source="test", lease_id=lease)
        controller.submit(Run(), source="test", lease_id=lease)
        steady = wait_until(lambda: (s := controller.snapshot()).envelope >= 1.0 and s.gait_effective == gait
                            and s, what="full amplitude at the commanded gait")
        start = steady.t
        wait_until(lambda: controller.snapshot().t > start + 5.0, timeout_s=30.0, what="2.5 cycles")
        controller.submit(Stop(), source="test")
        wait_until(lambda: controller.snapshot().motion == "idle", what="idle")
        unsubscribe()
    report = build_report(states)
    assert report["verdict"] == "pass", format_table(report)
    (seg,) = report["segments"]
    assert seg["cycles"] >= 2.0
    assert all(c["result"] == "pass" for c in seg["checks"])
    assert _checks(report, "temporal_frequency")[0]["measured"] == pytest.approx(0.5, abs=0.01)
    page = render_html(report, TrialSeries.from_states(states), title="emulator <run> & co")
    parsed = _parse(page)
    assert parsed.tags.count("svg") == 7 and "emulator <run> & co" in "".join(parsed.text)
    assert "emulator &lt;run&gt; &amp; co" in page
