"""Pure pieces of the core (no hardware, no thread): deadline skipping, loop statistics, the taut-cable
estimate, the lease book on an injected clock, feasibility messages, and the withdrawal of a command
nobody waited for."""

from __future__ import annotations

import math
from concurrent.futures import Future
from dataclasses import replace

import numpy as np
import pytest

import kinematics as kin
from server.core import Controller, Rejected, Reset
from server.core.bounds import default_gait
from server.core.feasibility import feasibility_problem, max_speeds
from server.core.safety import LeaseBook
from server.core.timing import LoopStats, next_tick, tick_lateness

pytestmark = pytest.mark.unit

DEG = math.pi / 180


def _est(*args: object, **kw: object) -> tuple[np.ndarray, tuple[str, ...]]:
    e = kin.estimate_alpha(*args, **kw)  # type: ignore[arg-type]
    return e.alpha, e.taut_side


def _msg(gait: kin.GaitParams, *, geometry: kin.RobotGeometry, margin: float) -> str | None:
    problem = feasibility_problem(gait, geometry=geometry, margin=margin)
    return None if problem is None else problem[1]


def test_next_tick_skips_missed_periods_instead_of_bunching() -> None:
    assert next_tick(5, t0=0.0, period=0.01, now=0.055) == (6, 0)
    # Tick 5 ran until 0.0831: deadlines 6, 7, 8 are past; next is 9, three skipped.
    assert next_tick(5, t0=0.0, period=0.01, now=0.0831) == (9, 3)


def test_loop_stats_rate_and_percentiles() -> None:
    stats = LoopStats(nominal_rate_hz=100.0, window=100)
    for k in range(300):
        stats.record(start=k * 0.01, lateness=0.001 if k % 100 else 0.005, skipped=0)
    rate, p50, p99, recent_max = stats.summary()
    assert rate == pytest.approx(100.0)
    assert recent_max == pytest.approx(0.005)  # tick 200's, inside the last 100
    assert p50 == pytest.approx(0.001)
    assert 0.001 < p99 <= 0.005
    assert stats.lateness_max_s == pytest.approx(0.005)
    for k in range(300, 400):  # a window with no late tick: the recent max forgets the old one
        stats.record(start=k * 0.01, lateness=0.001, skipped=0)
    assert stats.summary()[3] == pytest.approx(0.001) and stats.lateness_max_s == pytest.approx(0.005)


def test_measured_alpha_uses_the_taut_cable() -> None:
    g = kin.RobotGeometry()
    alpha = np.array([0.3, -0.2, 0.1, 0.0, 0.5])
    left, right = kin.cable_lengths(alpha, g)
    # Both taut: both readings agree -> the true angle.
    a, sides = _est(left, right, np.zeros(5), np.zeros(5), np.zeros(5), geometry=g)
    assert np.allclose(a, alpha, atol=1e-9) and set(sides) == {"both"}
    # Left cable slack by 5 mm, right one pulling: the right cable's reading is the angle.
    a, sides = _est(left + 0.005, right, np.zeros(5), np.full(5, 20.0), np.zeros(5), geometry=g)
    assert np.allclose(a, alpha, atol=1e-9) and set(sides) == {"right"}
    # Right slack, left pulling.
    a, sides = _est(left, right + 0.005, np.full(5, 20.0), np.zeros(5), np.zeros(5), geometry=g)
    assert np.allclose(a, alpha, atol=1e-9) and set(sides) == {"left"}
    # No tension either side: not observable. The command never stands in for a measurement; only the
    # interval the two readings allow is known.
    cmd = alpha + 0.01
    est = kin.estimate_alpha(left + 0.005, right, np.zeros(5), np.zeros(5), cmd, geometry=g)
    assert np.isnan(est.alpha).all() and not est.observable.any() and set(est.taut_side) == {"none"}
    assert np.allclose(est.hi, kin.alpha_from_cable(left + 0.005, "left", g))
    assert np.allclose(est.lo, alpha) and np.all(est.lo <= alpha + 1e-12)


def test_lease_book_conflicts_name_the_holder() -> None:
    now = [0.0]
    book = LeaseBook(clock=lambda: now[0])
    grant = book.acquire("alice")
    with pytest.raises(Rejected) as e:
        book.acquire("bob")
    assert e.value.kind == "conflict" and "alice" in e.value.message
    with pytest.raises(Rejected) as e:
        book.check(None, action="Run")
    assert "alice" in e.value.message
    with pytest.raises(Rejected):
        book.check("not-the-id", action="Run")
    assert book.check(grant.lease_id, action="Run") == "alice"
    now[0] = 0.4
    book.heartbeat(grant.lease_id)
    now[0] = 0.8
    assert book.expire(0.5) is None  # heartbeat 0.4 s ago
    now[0] = 1.0
    assert book.expire(0.5) == "alice"
    with pytest.raises(Rejected) as e:
        book.check(grant.lease_id, action="Run")
    assert "nobody" in e.value.message


def test_feasibility_refuses_the_papers_4_hz_and_names_the_bound() -> None:
    g = kin.RobotGeometry()
    gait = kin.GaitParams(name="rolling", A=60 * DEG, xi=1.2, omega=4.0, G=0.0, A_h=0.0, A_v=0.0,
                          roll_speed=0.0)
    msg = _msg(gait, geometry=g, margin=0.5)
    assert msg is not None and msg.startswith("omega_hz must be <= ") and msg.endswith("got 4")
    bound = float(msg.split("<= ")[1].split(" ")[0])
    # The bound it names is feasible and a little more is not.
    assert _msg(replace(gait, omega=bound), geometry=g, margin=0.5) is None
    assert _msg(replace(gait, omega=bound * 1.05), geometry=g, margin=0.5) is not None
    cable_max, _ = max_speeds(0.5)
    peak, _ = kin.peak_motor_speeds("rolling", kin.GaitParams(A=60 * DEG, xi=1.2, omega=bound), g)
    assert peak <= cable_max * (1 + 1e-6)


def test_feasibility_refuses_too_fast_twisting() -> None:
    g = kin.RobotGeometry()
    gait = replace(default_gait(), name="twisting", roll_speed=60 * DEG)
    msg = _msg(gait, geometry=g, margin=0.5)
    assert msg is not None and msg.startswith("roll_speed_deg_s must be <= ") and "got 60" in msg


def test_wait_done_withdraws_a_command_not_started_in_time() -> None:
    controller = Controller(None, geometry=kin.RobotGeometry())  # type: ignore[arg-type]  # never started
    reset = Reset()
    with pytest.raises(Rejected, match="withdrawn") as err:
        controller.wait_done(reset, timeout_s=0.01)
    assert err.value.kind == "timeout" and reset.done.cancelled()
    done = Reset()
    done.done.set_result("idle")
    assert controller.wait_done(done, timeout_s=0.01) == "idle"
    assert isinstance(done.done, Future)


def test_a_stalled_tick_shows_in_the_lateness_not_only_as_skipped_periods() -> None:
    period = 0.01
    # Tick 5 was due at 0.05, started on time and then stalled for a second.
    _, skipped = next_tick(5, t0=0.0, period=period, now=1.0501)
    assert skipped == 100
    late = tick_lateness(start=0.05, end=1.0501, deadline=0.05, period=period, skipped=skipped)
    assert late == pytest.approx(0.9901)
    stats = LoopStats(nominal_rate_hz=100.0)
    stats.record(start=0.05, lateness=late, skipped=skipped)
    assert stats.lateness_max_s == pytest.approx(0.9901) and stats.overruns == 100
    on_time = tick_lateness(start=0.0502, end=0.051, deadline=0.05, period=period, skipped=0)
    assert on_time == pytest.approx(2e-4)


def test_the_measurement_thresholds_come_from_the_settings() -> None:
    from server.core import ControllerConfig

    cfg = ControllerConfig(band_tol_deg=1.5, taut_load_pct=3.0, load_margin_pct=0.5)
    controller = Controller(None, geometry=kin.RobotGeometry(), config=cfg)  # type: ignore[arg-type]
    assert controller.loop.thresholds == kin.MeasurementThresholds(band_tol_deg=1.5, taut_load_pct=3.0,
                                                                   load_margin_pct=0.5)
    with pytest.raises(ValueError, match=r"taut_load_pct must be in \[0, 100\] %"):
        ControllerConfig(taut_load_pct=-1.0)
