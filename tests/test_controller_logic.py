"""Pure-logic pieces of the controller (no hardware needed): slew limiter, deadline skipping,
taut-cable selection, the lease book, feasibility messages, config overrides."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import kinematics as kin
from server.commands import GaitSetting, default_gait
from server.config import ServerConfig, server_config_from
from server.controller import measured_alpha, slew_gait
from server.errors import CommandRejected
from server.feasibility import check_feasible, max_speeds
from server.lease import LeaseBook
from server.timing import LoopStats, next_tick

DEG = math.pi / 180


def test_slew_limits_amplitude_and_G_but_not_omega() -> None:
    cfg = ServerConfig(amplitude_slew_deg_s=60.0, G_slew_per_s=2.0)
    cur = replace(default_gait(), A=0.0, G=0.0, omega=0.1)
    target = replace(cur, A=60 * DEG, G=1.0, omega=0.05)
    nxt = slew_gait(cur, target, dt=0.01, config=cfg)
    assert pytest.approx(0.6 * DEG) == nxt.A  # 60 deg/s x 10 ms
    assert pytest.approx(0.02) == nxt.G
    assert nxt.omega == 0.05  # not ramped: the phase accumulator keeps omega changes continuous
    # Reaches the target exactly, never overshoots.
    for _ in range(200):
        nxt = slew_gait(nxt, target, dt=0.01, config=cfg)
    assert nxt.A == target.A and nxt.G == target.G


def test_faster_omega_waits_for_the_amplitude_ramp() -> None:
    cfg = ServerConfig(amplitude_slew_deg_s=60.0)
    cur = replace(default_gait(), A=60 * DEG, omega=0.05)
    target = replace(cur, A=10 * DEG, omega=0.3)  # both ends feasible; (0.3 Hz, 60 deg) would not be
    g = cur
    omegas = []
    for _ in range(200):
        g = slew_gait(g, target, dt=0.01, config=cfg)
        omegas.append((g.A, g.omega))
    assert all(om == 0.05 for a, om in omegas if a > 10 * DEG + 1e-12)
    assert g.omega == 0.3 and g.A == target.A
    # A slower omega applies at once.
    slower = slew_gait(cur, replace(cur, A=30 * DEG, omega=0.01), dt=0.01, config=cfg)
    assert slower.omega == 0.01


def test_slew_G_override_targets_transition_G() -> None:
    cfg = ServerConfig(G_slew_per_s=2.0)
    cur = replace(default_gait(), G=0.0)
    nxt = slew_gait(cur, cur, dt=0.1, config=cfg, G_target=1.0)
    assert pytest.approx(0.2) == nxt.G


def test_next_tick_skips_missed_periods_instead_of_bunching() -> None:
    assert next_tick(5, t0=0.0, period=0.01, now=0.055) == (6, 0)
    # Tick 5 ran until 0.0831: deadlines 6, 7, 8 are past; next is 9, three skipped.
    assert next_tick(5, t0=0.0, period=0.01, now=0.0831) == (9, 3)


def test_loop_stats_rate_and_percentiles() -> None:
    stats = LoopStats(nominal_rate_hz=100.0, window=100)
    for k in range(300):
        stats.record(start=k * 0.01, lateness=0.001 if k % 100 else 0.005, skipped=0)
    rate, p50, p99 = stats.summary()
    assert rate == pytest.approx(100.0)
    assert p50 == pytest.approx(0.001)
    assert 0.001 < p99 <= 0.005
    assert stats.lateness_max_s == pytest.approx(0.005)


def test_measured_alpha_uses_the_taut_cable() -> None:
    g = kin.RobotGeometry()
    alpha = np.array([0.3, -0.2, 0.1, 0.0, 0.5])
    left, right = kin.cable_lengths(alpha, g)
    # Both taut: both readings agree -> the true angle.
    a, sides = measured_alpha(left, right, np.zeros(5), np.zeros(5), np.zeros(5), geometry=g)
    assert np.allclose(a, alpha, atol=1e-9) and set(sides) == {"both"}
    # Left cable slack by 5 mm, right one pulling: the right cable's reading is the angle.
    a, sides = measured_alpha(left + 0.005, right, np.zeros(5), np.full(5, 20.0), np.zeros(5), geometry=g)
    assert np.allclose(a, alpha, atol=1e-9) and set(sides) == {"right"}
    # Right slack, left pulling.
    a, sides = measured_alpha(left, right + 0.005, np.full(5, 20.0), np.zeros(5), np.zeros(5), geometry=g)
    assert np.allclose(a, alpha, atol=1e-9) and set(sides) == {"left"}
    # No tension either side: the command, clipped into the band the two readings allow.
    cmd = alpha + 5.0  # far outside the band -> clipped to the band's upper edge (left reading)
    a, sides = measured_alpha(left + 0.005, right, np.zeros(5), np.zeros(5), cmd, geometry=g)
    assert np.allclose(a, kin.alpha_from_cable(left + 0.005, "left", g)) and set(sides) == {"band"}


def test_lease_book_conflicts_name_the_holder() -> None:
    now = [0.0]
    book = LeaseBook(clock=lambda: now[0])
    grant = book.acquire("alice")
    with pytest.raises(CommandRejected) as e:
        book.acquire("bob")
    assert e.value.status_code == 409 and "alice" in e.value.message
    with pytest.raises(CommandRejected) as e:
        book.check(None, action="Run")
    assert "alice" in e.value.message
    with pytest.raises(CommandRejected):
        book.check("not-the-id", action="Run")
    assert book.check(grant.lease_id, action="Run") == "alice"
    now[0] = 0.4
    book.heartbeat(grant.lease_id)
    now[0] = 0.8
    assert book.expire(0.5) is None  # heartbeat 0.4 s ago
    now[0] = 1.0
    assert book.expire(0.5) == "alice"
    with pytest.raises(CommandRejected) as e:
        book.check(grant.lease_id, action="Run")
    assert "nobody" in e.value.message


def test_feasibility_refuses_the_papers_4_hz_and_names_the_bound() -> None:
    g = kin.RobotGeometry()
    gait = GaitSetting("rolling", A=60 * DEG, xi=1.2, omega=4.0, G=0.0, A_h=0.0, A_v=0.0, roll_speed=0.0)
    msg = check_feasible(gait, geometry=g, margin=0.5)
    assert msg is not None and msg.startswith("omega_hz must be <= ") and msg.endswith("got 4")
    bound = float(msg.split("<= ")[1].split(" ")[0])
    # The bound it names is feasible and a little more is not.
    assert check_feasible(replace(gait, omega=bound), geometry=g, margin=0.5) is None
    assert check_feasible(replace(gait, omega=bound * 1.05), geometry=g, margin=0.5) is not None
    cable_max, _ = max_speeds(0.5)
    peak, _ = kin.peak_motor_speeds("rolling", kin.GaitParams(A=60 * DEG, xi=1.2, omega=bound), g)
    assert peak <= cable_max * (1 + 1e-6)


def test_feasibility_refuses_too_fast_twisting() -> None:
    g = kin.RobotGeometry()
    gait = replace(default_gait(), name="twisting", roll_speed=60 * DEG)
    msg = check_feasible(gait, geometry=g, margin=0.5)
    assert msg is not None and msg.startswith("roll_speed_deg_s must be <= ") and "got 60" in msg


def test_server_config_layers_and_rejects_unknown_keys() -> None:
    cfg = server_config_from({"controller": {"rate_hz": 50, "transition_G": 1.5}}, deadman_s=0.0)
    assert cfg.rate_hz == 50 and cfg.transition_G == 1.5 and cfg.deadman_s == 0.0
    with pytest.raises(ValueError, match="rat_hz"):
        server_config_from({"controller": {"rat_hz": 50}})
    with pytest.raises(ValueError, match="deadman_s must be >= 0"):
        ServerConfig(deadman_s=-1)
    with pytest.raises(ValueError, match=r"ramp_s in \[controller\] must be a number, got 'slow'"):
        server_config_from({"controller": {"ramp_s": "slow"}})
    with pytest.raises(ValueError, match=r"rate_hz in \[server\] must be a number, got True"):
        server_config_from({"server": {"rate_hz": True}})


def test_wait_done_withdraws_a_command_not_started_in_time() -> None:
    from concurrent.futures import Future

    from server.controller import Controller

    controller = Controller(None, geometry=kin.RobotGeometry())  # not started: nothing runs the queue
    future: Future[str] = Future()
    with pytest.raises(CommandRejected, match="withdrawn") as err:
        controller.wait_done(future, timeout_s=0.01)
    assert err.value.status_code == 504 and future.cancelled()
    done: Future[str] = Future()
    done.set_result("idle")
    assert controller.wait_done(done, timeout_s=0.01) == "idle"
