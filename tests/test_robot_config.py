"""Robot config (TOML) and the joint <-> tick conversions."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hardware.config import ConfigError, RobotConfig, default_config_toml, load_config, save_calibration
from hardware.control_table import RAD_PER_TICK
from hardware.mapping import MotorMap, straight_cable_length_m
from kinematics import RobotGeometry, cable_lengths

pytestmark = pytest.mark.unit


def test_defaults_follow_the_documented_id_plan() -> None:
    cfg = load_config(None)
    assert cfg.cable_left_ids == (1, 3, 5, 7, 9)
    assert cfg.cable_right_ids == (2, 4, 6, 8, 10)
    assert cfg.roll_ids == (11, 12, 13, 14, 15)
    assert cfg.model_of(4).name == "2XL430-W250" and cfg.model_of(12).name == "XC330-T288"
    assert cfg.zeros is None and not cfg.calibrated
    assert set(cfg.signs.values()) == {1}
    assert cfg.bus.baud == 1_000_000


def test_missing_file_gives_defaults(tmp_path: Path) -> None:
    cfg = load_config(tmp_path / "nope.toml")
    assert cfg.all_ids == load_config(None).all_ids and cfg.zeros is None


def test_default_toml_parses_to_the_defaults(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(default_config_toml())
    cfg = load_config(path)
    default = load_config(None)
    assert (cfg.all_ids, cfg.bus, cfg.geometry) == (default.all_ids, default.bus, default.geometry)


def test_file_overrides_and_server_tables(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        "[geometry]\npulley_radius_m = 0.012\n"
        "[motors.signs]\n3 = -1\n"
        "[bus]\nbaud = 4000000\n"
        "[controller]\nrate_hz = 50\n[server]\nport = 9000\n"
    )
    cfg = load_config(path)
    assert cfg.geometry.pulley_radius_m == 0.012
    assert cfg.signs[3] == -1 and cfg.signs[4] == 1
    assert cfg.bus.baud == 4_000_000
    assert cfg.extra == {"controller": {"rate_hz": 50}, "server": {"port": 9000}}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[motors]\nroll_idz = [1]\n", "roll_idz"),
        ("[wheels]\nn = 1\n", "wheels"),
        ("[geometry]\npulley_radius = 0.01\n", "pulley_radius"),
        ("[motors.signs]\n3 = 2\n", "motors.signs.3"),
        ("[motors.signs]\n99 = -1\n", "99"),
        ("[motors]\nroll_ids = [11, 12, 13, 14, 1]\n", "[1]"),
        ("[motors]\nroll_ids = [11, 12]\n", "roll_ids"),
        ("[bus]\nbaud = 12345\n", "bus.baud"),
        ("[bus]\nbaud = 4500000\n", "XC330-T288"),
        ("[bus]\nwatchdog_ms = 30\n", "bus.watchdog_ms"),
        # Wrong types are named too (they used to escape as a bare TypeError from the bound checks).
        ('[bus]\nretries = "1"\n', "bus.retries: expected an integer, got '1'"),
        ('[bus]\ntimeout_margin_ms = "4"\n', "bus.timeout_margin_ms: expected a number"),
        ("[bus]\nhealth_every = 1.5\n", "bus.health_every: expected an integer, got 1.5"),
        ("[motors]\nroll_ids = 11\n", "motors.roll_ids: expected a list of integer motor IDs, got 11"),
        ('[motors]\ncable_left_ids = ["a", 3, 5, 7, 9]\n', "motors.cable_left_ids"),
        ("[calibration.zeros]\n1 = 5\n", "calibration.zeros"),
    ],
)
def test_bad_config_names_the_key(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert needle in str(info.value) and str(path) in str(info.value)


def test_save_calibration_creates_the_file_and_reloads(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "robot.toml"
    zeros = {mid: 1000 + 7 * mid for mid in load_config(None).all_ids}
    save_calibration(path, zeros)
    cfg = load_config(path)
    assert dict(cfg.zeros or {}) == zeros
    assert "[motors]" in path.read_text()  # written from the commented defaults


def test_save_calibration_keeps_the_rest_of_the_file(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        "[geometry]\npulley_radius_m = 0.011\n[server]\nport = 9001\n[calibration.zeros]\n1 = 3\n"
    )
    ids = load_config(None).all_ids
    save_calibration(path, dict.fromkeys(ids, -40))
    data = tomllib.loads(path.read_text())
    assert data["geometry"] == {"pulley_radius_m": 0.011}
    assert data["server"] == {"port": 9001}
    assert load_config(path).zeros == dict.fromkeys(ids, -40)


def test_save_calibration_refuses_a_partial_zero_set(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[server]\nport = 9001\n")
    with pytest.raises(ConfigError):
        save_calibration(path, {1: 0})
    assert path.read_text() == "[server]\nport = 9001\n"


def _calibrated(signs: dict[int, int] | None = None) -> RobotConfig:
    cfg = load_config(None)
    zeros = {mid: 3000 - 100 * mid for mid in cfg.all_ids}
    return dataclasses.replace(cfg, signs=signs or {}, zeros=zeros)


def test_straight_length_is_the_exact_model_at_zero() -> None:
    g = RobotGeometry()
    left, right = cable_lengths(np.zeros(g.n_joints), g)
    assert straight_cable_length_m(g) == pytest.approx(float(left[0]))
    assert float(right[0]) == pytest.approx(float(left[0]))


def test_zero_ticks_mean_straight_body() -> None:
    cfg = _calibrated()
    m = MotorMap(cfg)
    left, right, roll = m.decode(dict(cfg.zeros or {}))
    assert np.allclose(left, m.straight_m) and np.allclose(right, m.straight_m) and np.allclose(roll, 0)


def test_sign_convention_reel_in_and_gear() -> None:
    cfg = _calibrated(signs={3: -1, 12: -1})
    m = MotorMap(cfg)
    g = cfg.geometry
    shorter = m.straight_m - 0.001  # 1 mm reeled in on every cable
    goals = m.goal_ticks(np.full(5, shorter), np.full(5, m.straight_m), np.full(5, math.radians(10)))
    zeros = cfg.zeros or {}
    dticks = 0.001 / (RAD_PER_TICK * g.pulley_radius_m)
    assert goals[1] - zeros[1] == round(dticks)  # +1: ticks increase to reel in
    assert goals[3] - zeros[3] == -round(dticks)  # -1: the other way
    assert goals[2] == zeros[2]
    roll_ticks = math.radians(10) * g.roll_gear_ratio / RAD_PER_TICK
    assert goals[11] - zeros[11] == round(roll_ticks)  # through the 1:13 worm gear
    assert goals[12] - zeros[12] == -round(roll_ticks)


def test_ticks_round_trip_within_one_tick() -> None:
    cfg = _calibrated(signs={5: -1, 14: -1})
    m = MotorMap(cfg)
    rng = np.random.default_rng(1)
    left = m.straight_m + rng.uniform(-0.02, 0.02, 5)
    right = m.straight_m + rng.uniform(-0.02, 0.02, 5)
    roll = rng.uniform(-math.pi, math.pi, 5)
    back_l, back_r, back_roll = m.decode(m.goal_ticks(left, right, roll))
    cable_tick = RAD_PER_TICK * cfg.geometry.pulley_radius_m
    assert np.all(np.abs(back_l - left) <= cable_tick / 2 + 1e-12)
    assert np.all(np.abs(back_r - right) <= cable_tick / 2 + 1e-12)
    assert np.all(np.abs(back_roll - roll) <= RAD_PER_TICK / cfg.geometry.roll_gear_ratio / 2 + 1e-12)


def test_bad_commands_name_the_field() -> None:
    m = MotorMap(_calibrated())
    ok = np.full(5, m.straight_m)
    with pytest.raises(ValueError, match="cable_right_m"):
        m.goal_ticks(ok, ok[:4], np.zeros(5))
    with pytest.raises(ValueError, match="roll_rel_rad"):
        m.goal_ticks(ok, ok, np.array([0, 0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match=r"roll_rel_rad\[0\].*motor 11"):
        m.goal_ticks(ok, ok, np.array([1e4, 0, 0, 0, 0]))


def test_health_reads_are_bounded_to_once_a_minute(tmp_path: Path) -> None:
    from hardware.config import MAX_HEALTH_EVERY, ConfigError, load_config

    path = tmp_path / "robot.toml"
    path.write_text(f"[bus]\nhealth_every = {MAX_HEALTH_EVERY + 1}\n")
    bound = rf"bus.health_every: must be in \[0, {MAX_HEALTH_EVERY}\].*got 6001"
    with pytest.raises(ConfigError, match=bound):
        load_config(path)
    path.write_text("[bus]\nhealth_every = 0\n")
    assert load_config(path).bus.health_every == 0
