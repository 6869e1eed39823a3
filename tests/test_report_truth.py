"""The trial report with ground truth (a physics backend's ``world`` in every state): the locomotion block,
the criteria checked against the true angles with their own verdict, the encoder estimate's accuracy.

The states are the synthetic ones of tests/test_trials_report.py with a ``world`` and an ``arena`` added as
``user_dict(state)`` has them (server.core.state.WorldState, hardware.arenas.Arena); the CoM path, the
heading, the power and the true bend are chosen so that every expected value is worked out here.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np
import pytest

from hardware.arenas import Arena
from server.trials.html import render_html
from server.trials.report import build_report, format_table
from server.trials.series import TrialSeries
from tests.test_trials_report import LU, _gait, _parse, _run

pytestmark = pytest.mark.unit

G = 9.80665
BODY, MASS = 0.70, 6 * 0.25  # the defaults: RobotGeometry's 0.70 m body, six modules of 0.25 kg
Path2 = Callable[[float], tuple[float, float]]
TRUTH_KEYS = {"verdict_basis", "truth_verdict", "truth_reason", "truth_failures", "locomotion_model",
              "locomotion"}


def _exact(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
    return cmd.copy()


def _with_world(states: list[dict[str, Any]], *, com: Path2,
                heading_deg: Callable[[float], float] = lambda t: 0.0, power_w: float = 2.0,
                true_bias_deg: tuple[float, ...] = (0.0,) * 5,
                interval_deg: float = 0.4, arena: Arena | None = None) -> list[dict[str, Any]]:
    """``states`` with the twin's ground truth: the CoM at ``com(t)``, the body axis at ``heading_deg(t)``
    (reported wrapped, as the twin does), the true bend the command plus ``true_bias_deg`` per joint, and
    the cable interval ``interval_deg`` either side of the measured bend (where measured)."""
    out = []
    for s in states:
        t = s["t"]
        x, y = com(t)
        h = heading_deg(t)
        ux, uy = math.cos(math.radians(h)), math.sin(math.radians(h))
        ahead = [BODY / 2 - (i + 0.5) * BODY / 6 for i in range(6)]  # each module centre ahead of the CoM
        modules = [[x + a * ux, y + a * uy, 0.03] for a in ahead]
        joints = dict(s["joints"])
        meas = joints["alpha_meas_deg"]
        joints["alpha_meas_lo_deg"] = [None if a is None else a - interval_deg for a in meas]
        joints["alpha_meas_hi_deg"] = [None if a is None else a + interval_deg for a in meas]
        out.append({**s, "joints": joints, "arena": None if arena is None else asdict(arena), "world": {
            "sim_time_s": t, "com_m": [x, y, 0.03], "modules_m": modules,
            "head_origin_m": [x + BODY / 2 * ux, y + BODY / 2 * uy, 0.03], "head_quat_wxyz": [1.0, 0, 0, 0],
            "heading_deg": (h + 180.0) % 360.0 - 180.0,
            "alpha_true_deg": [a + b for a, b in zip(joints["alpha_cmd_deg"], true_bias_deg, strict=True)],
            "beta_true_deg": list(joints["beta_cmd_deg"]), "motor_power_w": power_w}})
    return out


def _strip(report: dict[str, Any]) -> dict[str, Any]:
    """The report without its ground-truth keys."""
    out = {k: v for k, v in report.items() if k not in TRUTH_KEYS}
    out["segments"] = [{k: v for k, v in s.items() if k not in ("locomotion", "truth")}
                       for s in report["segments"]]
    return out


def test_without_world_the_report_is_exactly_what_it_was() -> None:
    states = _run(LU, 8.0)
    plain = build_report(states)
    # the sim's keys present but null (hardware, the emulator) change nothing
    nulls = build_report([{**s, "world": None, "arena": None} for s in states])
    assert nulls == plain
    assert not TRUTH_KEYS & set(plain) and all("truth" not in s and "locomotion" not in s
                                               for s in plain["segments"])
    assert TrialSeries.from_states(states).world is None
    assert "ground truth" not in format_table(plain)
    page = render_html(plain, TrialSeries.from_states(states), title="t")
    assert "ground truth" not in page and "Locomotion" not in page and "svg .post" not in page
    # with ground truth the encoder part is unchanged: only keys are added
    world = build_report(_with_world(states, com=lambda t: (0.05 * t, 0.0)))
    assert set(world) >= TRUTH_KEYS and _strip(world) == plain


def test_a_straight_path_gives_exact_body_lengths_per_cycle_and_cost_of_transport() -> None:
    v = 0.084  # m/s along the axis; at 0.5 Hz a cycle lasts 2 s: 0.168 m = 0.24 body lengths per cycle
    report = build_report(_with_world(_run(LU, 10.0, measure=_exact), com=lambda t: (v * t - 0.3, 0.0),
                                      power_w=3.0))
    (seg,) = report["segments"]
    loc = seg["locomotion"]
    duration = seg["t_end_s"] - seg["t_settled_s"]  # the settled ticks, as the checks
    assert loc["t_start_s"] == seg["t_settled_s"] and loc["duration_s"] == pytest.approx(duration)
    assert loc["displacement_m"] == pytest.approx(v * duration, abs=1e-5)
    assert loc["cycles"] == pytest.approx(0.5 * duration, abs=1e-3) == seg["cycles"]
    assert loc["body_lengths_per_cycle"] == pytest.approx(v / (BODY * 0.5), abs=1e-5)  # 0.24
    assert loc["body_lengths_per_cycle"] == pytest.approx(0.24, abs=1e-5)
    assert loc["axis_angle_deg"] == 0.0 and loc["heading_change_deg"] == 0.0
    assert loc["along_axis_m"] == pytest.approx(loc["displacement_m"]) and loc["across_axis_m"] == 0.0
    assert loc["mean_speed_m_s"] == pytest.approx(v, abs=1e-6) and loc["mean_power_w"] == 3.0
    assert loc["cost_of_transport"] == pytest.approx(3.0 / (MASS * G * v), abs=1e-4)  # 2.4281
    assert loc["mass_kg"] == MASS and loc["body_length_m"] == BODY and loc["lattice"] is None
    model = report["locomotion_model"]
    assert model["mass_kg"] == MASS and "0.25 kg per module" in model["mass_source"]
    assert "positive mechanical power" in model["power_model"] and model["g_m_s2"] == G
    # the whole trial: every tick with truth, no cycles (it may span several gaits)
    whole = report["locomotion"]
    assert whole["displacement_m"] == pytest.approx(v * (10.0 - 0.02), abs=1e-5)
    assert whole["body_lengths_per_cycle"] is None and whole["body_lengths_per_cycle_reason"]
    json.dumps(report, allow_nan=False)


def test_a_sideways_path_is_90_deg_from_the_axis_whatever_the_world_direction() -> None:
    # the body points along +y (90 deg) and moves toward -x: sideways, to its left
    report = build_report(_with_world(_run(LU, 6.0, measure=_exact), com=lambda t: (-0.03 * t, 0.0),
                                      heading_deg=lambda t: 90.0))
    loc = report["segments"][0]["locomotion"]
    assert loc["axis_angle_deg"] == pytest.approx(90.0, abs=1e-6)
    assert loc["direction_deg"] == pytest.approx(180.0) and loc["mean_heading_deg"] == pytest.approx(90.0)
    assert loc["across_axis_m"] == pytest.approx(loc["displacement_m"]) and loc["along_axis_m"] == 0.0
    # tail-first along the axis is 180
    back = build_report(_with_world(_run(LU, 6.0, measure=_exact), com=lambda t: (-0.03 * t, 0.0)))
    assert back["segments"][0]["locomotion"]["axis_angle_deg"] == pytest.approx(180.0)


def test_a_rotation_in_place_turns_and_goes_nowhere() -> None:
    rate = 36.0  # deg/s to the left, through +-180 several times
    report = build_report(_with_world(_run(LU, 12.0, measure=_exact), com=lambda t: (0.1, -0.2),
                                      heading_deg=lambda t: 170.0 + rate * t))
    seg = report["segments"][0]
    loc = seg["locomotion"]
    assert loc["heading_change_deg"] == pytest.approx(rate * (seg["t_end_s"] - seg["t_settled_s"]), abs=1e-6)
    assert loc["displacement_m"] == 0.0 and loc["path_length_m"] == 0.0
    assert loc["axis_angle_deg"] is None and "too little for a direction" in loc["axis_angle_reason"]
    assert loc["cost_of_transport"] is None and "did not move" in loc["cost_of_transport_reason"]
    assert loc["body_lengths_per_cycle"] == 0.0
    json.dumps(report, allow_nan=False)


def test_the_truth_checks_have_their_own_verdict_and_the_verdict_stays_the_encoders() -> None:
    gait = LU

    def cut(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        return cmd * np.array([1, 1, 1, 0.7, 1])  # joint 3 measures 21 deg of 30

    # the encoders see a cut on joint 3, the truth does not: the verdict fails, the truth verdict passes
    enc_bad = build_report(_with_world(_run(gait, 8.0, measure=cut), com=lambda t: (0.02 * t, 0.0)))
    assert enc_bad["verdict"] == "fail" and enc_bad["truth_verdict"] == "pass"
    assert enc_bad["truth_reason"] is None and enc_bad["truth_failures"] == []
    truth_amps = [c for c in enc_bad["segments"][0]["truth"]["checks"] if c["check"] == "amplitude"]
    assert [c["measured"] for c in truth_amps] == pytest.approx([30.0] * 5, abs=0.01)
    assert all(c["observable_share"] == 1.0 for c in truth_amps)  # every true sample counts
    assert "encoder-only" in enc_bad["verdict_basis"]
    # the other way round: the true joint 3 is 10 deg short (20 deg of 30), the encoders read the command
    states = _with_world(_run(gait, 8.0, measure=_exact), com=lambda t: (0.02 * t, 0.0))
    for s in states:
        s["world"]["alpha_true_deg"] = (np.array(s["joints"]["alpha_cmd_deg"]) * [1, 1, 1, 2 / 3, 1]).tolist()
    truth_bad = build_report(states)
    assert truth_bad["verdict"] == "pass" and truth_bad["truth_verdict"] == "fail"
    seg = truth_bad["segments"][0]
    assert seg["verdict"] == "pass" and seg["truth"]["verdict"] == "fail"
    assert seg["truth"]["failures"] == ["joint 3 amplitude 20.0 deg, commanded 30.0 +- 5.0 deg"]
    assert truth_bad["truth_failures"] == ["segment 0 (lateral_undulation): joint 3 amplitude 20.0 deg, "
                                           "commanded 30.0 +- 5.0 deg"]
    assert truth_bad["truth_reason"] == "1 check(s) failed against the ground truth"
    assert {c["check"] for c in seg["truth"]["checks"]} == {c["check"] for c in seg["checks"]}
    assert seg["truth"]["frequency_hz"] == pytest.approx(0.5, abs=1e-3)
    # the encoder estimate is off the truth on joint 3 by a third of the command: 10 deg at the peaks
    est = seg["truth"]["estimate"]["joints"][3]
    err = np.array([s["joints"]["alpha_cmd_deg"][3] / 3 for s in states if s["t"] >= seg["t_settled_s"]])
    assert est["samples"] == err.size == seg["ticks"]
    assert est["max_deg"] == pytest.approx(np.max(np.abs(err)), abs=1e-3) == pytest.approx(10.0, abs=0.01)
    assert est["rms_deg"] == pytest.approx(np.sqrt(np.mean(err**2)), abs=1e-3)
    assert est["rms_deg"] == pytest.approx(10.0 / math.sqrt(2), abs=0.1)  # about a 10 deg sine's RMS


def test_the_estimate_accuracy_is_exact_per_joint_and_the_interval_tolerance_counts() -> None:
    def hide_joint_1(t: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        out = cmd.copy()
        out[np.arange(t.shape[0]) % 2 == 0, 1] = np.nan  # observable every other tick
        return out

    states = _with_world(_run(LU, 6.0, measure=hide_joint_1), com=lambda t: (0.02 * t, 0.0),
                         true_bias_deg=(0.0, 0.0, -1.0, 0.0, 0.0), interval_deg=0.4)
    for s in states:  # an unobservable joint still has its interval (the cables allow a range)
        j = s["joints"]
        j["alpha_meas_lo_deg"] = [a - 0.4 for a in j["alpha_cmd_deg"]]
        j["alpha_meas_hi_deg"] = [a + 0.4 for a in j["alpha_cmd_deg"]]
    report = build_report(states)
    seg = report["segments"][0]
    est = seg["truth"]["estimate"]
    n = seg["ticks"]
    assert est["interval_tolerance_deg"] == 0.5
    rows = est["joints"]
    assert [r["joint"] for r in rows] == [0, 1, 2, 3, 4]
    assert rows[0]["rms_deg"] == 0.0 and rows[0]["max_deg"] == 0.0 and rows[0]["samples"] == n
    assert rows[2]["rms_deg"] == pytest.approx(1.0, abs=1e-9) and rows[2]["max_deg"] == pytest.approx(1.0)
    # joint 1: half its samples count for the error, all of them for the interval
    assert rows[1]["samples"] in (n // 2, n - n // 2) and rows[1]["interval_samples"] == n
    # the truth of joint 2 is 1 deg below the bend, 0.6 below the interval: outside at +-0.5, inside at +-0.7
    assert rows[2]["interval_share"] == 0.0 and rows[0]["interval_share"] == 1.0
    assert est["interval_share"] == pytest.approx(0.8) and est["samples"] == 4 * n + rows[1]["samples"]
    assert est["rms_deg"] == pytest.approx(math.sqrt(n / est["samples"]), abs=1e-3)
    wider = build_report(states, interval_tolerance_deg=0.7)["segments"][0]["truth"]["estimate"]
    assert wider["joints"][2]["interval_share"] == 1.0 and wider["interval_share"] == 1.0
    with pytest.raises(ValueError, match="interval_tolerance_deg must be a finite number >= 0"):
        build_report(states, interval_tolerance_deg=-1.0)
    # stale reads do not count for the interval (the interval is an older tick's)
    stale = [{**s, "joints": {**s["joints"], "measured_fresh": False}} for s in states]
    assert build_report(stale)["segments"][0]["truth"]["estimate"]["interval_samples"] == 0


def test_mass_and_body_length_come_from_the_recorded_geometry_or_are_given() -> None:
    v = 0.06
    states = _with_world(_run(LU, 6.0, measure=_exact), com=lambda t: (v * t, 0.0), power_w=1.2)
    meta = {"calibration": {"geometry": json.dumps({"n_joints": 5, "module_length_m": 0.1,
                                                    "module_mass_kg": 0.3})}}
    report = build_report(states, metadata=meta)
    loc, model = report["segments"][0]["locomotion"], report["locomotion_model"]
    assert model["body_length_m"] == pytest.approx(0.6) and model["mass_kg"] == pytest.approx(1.8)
    assert "recorded geometry" in model["mass_source"] and "recorded geometry" in model["body_length_source"]
    assert loc["body_lengths_per_cycle"] == pytest.approx(v / (0.6 * 0.5), abs=1e-5)
    assert loc["cost_of_transport"] == pytest.approx(1.2 / (1.8 * G * v), abs=1e-4)
    # a geometry without a module mass: the default mass, the recorded length
    no_mass = {"calibration": {"geometry": json.dumps({"n_joints": 5, "module_length_m": 0.1})}}
    assert build_report(states, metadata=no_mass)["locomotion_model"]["mass_kg"] == MASS
    given = build_report(states, metadata=meta, mass_kg=2.0, body_length_m=1.0)["locomotion_model"]
    assert (given["mass_kg"], given["body_length_m"], given["mass_source"]) == (2.0, 1.0, "given")
    with pytest.raises(ValueError, match="mass_kg must be a finite number > 0"):
        build_report(states, mass_kg=0.0)


def test_the_lattice_traversal_names_when_the_head_and_the_body_got_through() -> None:
    # The lattice ends at 0.15 + 0.35 + 0.025 = 0.525 m.
    arena = Arena(kind="lattice", rows=2, columns=3, spacing_m=0.35, start_m=0.15)
    v = 0.1
    states = _with_world(_run(LU, 14.0, measure=_exact), com=lambda t: (v * t - BODY / 2, 0.0), arena=arena)
    report = build_report(states)
    lat = report["locomotion"]["lattice"]
    assert lat["end_m"] == pytest.approx(arena.lattice_end_m) == pytest.approx(0.525)
    # the head is at v t: past 0.525 m after 5.25 s; the tail module's centre (11/12 BL behind) after 11.67 s
    assert lat["head_through"] and lat["t_head_through_s"] == pytest.approx(0.525 / v, abs=0.021)
    assert lat["body_through"] and lat["t_body_through_s"] == pytest.approx((0.525 + BODY * 11 / 12) / v,
                                                                            abs=0.021)
    assert lat["max_head_x_m"] == pytest.approx(v * 14.0)
    assert report["locomotion_model"]["arena"]["kind"] == "lattice"
    # a flat arena has no lattice block
    flat = build_report(_with_world(_run(LU, 4.0, measure=_exact), com=lambda t: (v * t, 0.0), arena=Arena()))
    assert flat["locomotion"]["lattice"] is None and flat["locomotion_model"]["lattice_end_m"] is None


def test_twisting_with_truth_checks_the_bases_against_the_true_planes_and_has_no_cycles() -> None:
    gait = _gait("twisting", roll_speed_deg_s=10.0)
    states = _with_world(_run(gait, 6.0), com=lambda t: (0.0, 0.01 * t))
    for s in states:  # the true base 2 turns at 8 deg/s relative to base 1
        beta = np.cumsum([10.0, 10.0, 8.0, 10.0, 10.0]) * s["t"]
        s["world"]["beta_true_deg"] = ((beta + 180.0) % 360.0 - 180.0).tolist()
    report = build_report(states)
    seg = report["segments"][0]
    assert seg["verdict"] == "pass" and seg["truth"]["verdict"] == "fail"
    assert seg["truth"]["failures"] == ["joint 2 roll speed 8.00 deg/s, commanded 10.00 +- 0.50 deg/s"]
    loc = seg["locomotion"]
    assert loc["cycles"] is None and loc["body_lengths_per_cycle"] is None
    assert loc["displacement_m"] == pytest.approx(0.01 * (seg["t_end_s"] - seg["t_settled_s"]), abs=1e-5)


def test_the_table_and_the_page_show_the_truth_blocks() -> None:
    arena = Arena(kind="lattice", rows=2, columns=3, spacing_m=0.35, start_m=0.15)
    states = _with_world(_run(LU, 8.0, measure=_exact), com=lambda t: (0.05 * t - 0.3, 0.01 * math.sin(t)),
                         true_bias_deg=(0.0, 0.0, 1.0, 0.0, 0.0), arena=arena)
    report = build_report(states)
    text = format_table(report)
    lines = text.splitlines()
    assert "against the ground truth (physics twin):" in lines
    truth_rows = lines[lines.index("against the ground truth (physics twin):") + 3:]
    assert sum(r.split()[2:3] == ["amplitude"] for r in truth_rows) == 5
    assert "segment 0 lateral_undulation against the ground truth: PASS" in lines
    assert any(r.startswith("  encoder estimate: RMS 0.45 deg, max 1.00 deg") for r in lines)
    assert any(r.startswith("  locomotion: CoM moved ") and "body lengths/cycle" in r and "lattice" in r
               for r in lines)
    assert any(r.startswith("mass 1.5 kg") and "positive mechanical power" in r for r in lines)
    assert "truth verdict: PASS" in lines and lines[-1] == "verdict: PASS"
    page = render_html(report, TrialSeries.from_states(states), title="sim")
    parsed = _parse(page)
    # five joint plots, one drift plot, one observability plot, and the CoM path
    assert parsed.tags.count("svg") == 5 + 1 + 1 + 1
    com = page.split('aria-label="centre of mass path in the ground plane">')[1].split("</svg>")[0]
    assert com.count('class="post"') == 6 and com.count('class="meas"') == 1
    assert page.count('class="true"') == 5  # the true bend in each joint plot
    text_of_page = "".join(parsed.text)
    for needle in ("Against the ground truth", "truth verdict", "Encoder-only estimate", "Locomotion",
                   "positive mechanical power", "1.5 kg", "encoder-only criteria"):
        assert needle in text_of_page
    assert "http" not in page.replace('xmlns="http://www.w3.org/2000/svg"', "")


def test_true_joints_that_hold_no_wave_fail_their_amplitudes_and_name_why_there_is_no_frequency() -> None:
    # At a high G the slack band can swallow the whole wave: the true joints only creep. The encoders'
    # readings are the command here, so only the truth side sees it.
    states = _with_world(_run(LU, 10.0, measure=_exact), com=lambda t: (0.0, 0.0))
    for s in states:
        s["world"]["alpha_true_deg"] = [0.5 * s["t"] + j for j in range(5)]  # a slow drift, no wave
    report = build_report(states)
    (seg,) = report["segments"]
    assert report["verdict"] == "pass" and report["truth_verdict"] == "fail"
    truth = {(c["check"], c["joint"]): c for c in seg["truth"]["checks"]}
    freq = truth[("temporal_frequency", None)]
    assert freq["result"] == "not_checkable" and "no wave in the measured joints" in freq["reason"]
    amplitudes = [c for (kind, _), c in truth.items() if kind == "amplitude"]
    assert len(amplitudes) == 5 and all(c["result"] == "fail" and c["measured"] < 5 for c in amplitudes)
