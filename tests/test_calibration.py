"""`milr calibrate` against the MILR emulator: zeros persisted to the config file and reloaded."""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hardware.calibration import calibrate
from hardware.config import load_config
from hardware.control_table import RAD_PER_TICK
from hardware.emulator import Emulator, milr_emulator
from hardware.robot import MilrRobot
from kinematics import cable_lengths

pytestmark = pytest.mark.integration

BAUD = 1_000_000


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    emu = milr_emulator(load_config(None), baud=BAUD)
    yield emu
    emu.stop()


def test_calibrate_creates_the_file_and_the_robot_reads_straight(emulator: Emulator, tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    out = io.StringIO()
    code = calibrate(device=emulator.device_path, baud=BAUD, config_path=path, out=out, err=io.StringIO())
    assert code == 0
    assert str(path) in out.getvalue()
    config = load_config(path)
    assert dict(config.zeros or {}) == emulator.initial_positions
    # The motors' turn count is what the zeros are measured in: nothing was moved to calibrate.
    assert all(m.read_item("Torque_Enable") == 0 for m in emulator.motors.values())
    # Slack for the emulator thread's replies on a shared machine (the zeros are what is tested).
    slack = dataclasses.replace(config.bus, timeout_margin_ms=50.0, retries=3)
    robot = MilrRobot(dataclasses.replace(config, bus=slack), device=emulator.device_path, baud=BAUD)
    robot.connect()
    try:
        state = robot.read()
    finally:
        robot.close()
    straight = float(cable_lengths(np.zeros(5), config.geometry)[0][0])
    tick_m = RAD_PER_TICK * config.geometry.pulley_radius_m
    assert np.allclose(state.cable_left_m, straight, atol=tick_m)
    assert np.allclose(state.roll_rel_rad, 0.0, atol=RAD_PER_TICK / config.geometry.roll_gear_ratio)


def test_recalibration_keeps_the_rest_of_the_file(emulator: Emulator, tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[server]\nport = 9100\n\n[calibration.zeros]\n1 = 0\n")
    with pytest.raises(ValueError, match=r"calibration\.zeros"):
        load_config(path)  # a partial zero set is refused, not half-used
    assert calibrate(device=emulator.device_path, baud=BAUD, config_path=path, out=io.StringIO(),
                     err=io.StringIO()) == 0
    config = load_config(path)
    assert config.extra["server"] == {"port": 9100}
    assert dict(config.zeros or {}) == emulator.initial_positions


def test_calibrate_with_a_silent_motor_fails_and_writes_nothing(emulator: Emulator, tmp_path: Path) -> None:
    emulator.faults.drop(6)
    path = tmp_path / "robot.toml"
    err = io.StringIO()
    code = calibrate(device=emulator.device_path, baud=BAUD, config_path=path, out=io.StringIO(), err=err)
    assert code == 1
    assert "motor 6" in err.getvalue() and err.getvalue().count("\n") == 1
    assert not path.exists()


def test_calibrate_rejects_bad_baud_and_port(tmp_path: Path) -> None:
    err = io.StringIO()
    assert calibrate(device="/dev/null", baud=7, config_path=tmp_path / "r.toml", err=err) == 2
    assert "--baud 7" in err.getvalue()
    err = io.StringIO()
    assert calibrate(device=str(tmp_path / "nope"), baud=BAUD, config_path=tmp_path / "r.toml", err=err) == 2
    assert "no such serial port" in err.getvalue()
