"""The MILR plant: cables bound each joint's angle, slack reads no load, taut cables carry a disturbance."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite

from hardware.config import default_config
from hardware.control_table import RAD_PER_TICK, XC330_T288, XL2430_W250
from hardware.emulator import EmulatedMotor, Emulator, milr_emulator
from kinematics import RobotGeometry, alpha_from_cable, cable_length_slopes, cable_lengths
from tests.emulator_fixtures import *  # noqa: F403
from tests.emulator_fixtures import Bus

GEOMETRY = RobotGeometry()
TICK_M = RAD_PER_TICK * GEOMETRY.pulley_radius_m
STRAIGHT_M = float(np.asarray(cable_lengths(0.0, GEOMETRY)[0]))


@pytest.fixture
def emu() -> Emulator:
    """The MILR emulator without a pty (the plant is driven through emulator.sync())."""
    return milr_emulator(start=False)


def hold(m: EmulatedMotor, ticks: int) -> None:
    """Torque on and sitting at ``ticks`` (goal there too, so it stays)."""
    m.write_item("Torque_Enable", 1)
    m.write_item("Goal_Position", ticks)
    m.force_item("Present_Position", ticks)


def load(m: EmulatedMotor) -> int:
    return m.read_item("Present_Load")


def expected_load_units(tension_n: float) -> int:
    return round(1000 * tension_n * GEOMETRY.pulley_radius_m / 1.5)


def test_default_robot_plan() -> None:
    emu = milr_emulator(start=False)
    motors = emu.motors
    assert sorted(motors) == list(range(1, 16))
    assert all(motors[i].model is XL2430_W250 for i in range(1, 11))
    assert all(motors[i].model is XC330_T288 for i in range(11, 16))
    starts = list(emu.initial_positions.values())
    assert len(set(starts)) == 15 and all(1000 <= t < 3000 for t in starts)
    assert all(m.read_item("Return_Delay_Time") == 0 for m in motors.values())
    assert all(m.read_item("Torque_Enable") == 0 for m in motors.values())


def test_straight_and_taut_at_the_start(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1])
    hold(emu.motors[2], z[2])
    with emu.sync():
        state = emu.plant.state
    lo, hi = state.interval_rad[0]
    assert lo == pytest.approx(0.0, abs=1e-6) and hi == pytest.approx(0.0, abs=1e-6)
    assert state.alpha_rad[0] == pytest.approx(0.0, abs=1e-6)
    assert state.cable_left_m[0] == pytest.approx(STRAIGHT_M)
    # Both taut with only the pretension: a small positive load.
    assert 0 < load(emu.motors[1]) < 10 and 0 < load(emu.motors[2]) < 10


def test_slack_cable_reads_no_load_and_the_joint_stays(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1] - 130)  # pays out ~2 mm of left cable
    hold(emu.motors[2], z[2])
    with emu.sync():
        state = emu.plant.state
    left_m = STRAIGHT_M + 130 * TICK_M
    lo, hi = state.interval_rad[0]
    assert hi == pytest.approx(float(alpha_from_cable(left_m, "left", GEOMETRY)), abs=1e-9)
    assert lo == pytest.approx(0.0, abs=1e-6) and hi > 0.05
    assert state.alpha_rad[0] == pytest.approx(0.0, abs=1e-6)
    assert load(emu.motors[1]) == 0
    assert 0 < load(emu.motors[2]) < 10


@pytest.mark.parametrize("torque_nm", [0.05, 0.1])
def test_disturbance_pushes_to_the_edge_and_loads_that_cable(emu: Emulator, torque_nm: float) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1] - 130)
    hold(emu.motors[2], z[2])
    emu.plant.set_disturbance(0, torque_nm)
    with emu.sync():
        state = emu.plant.state
    hi = state.interval_rad[0][1]
    assert state.alpha_rad[0] == pytest.approx(hi)
    arm = abs(float(np.asarray(cable_length_slopes(hi, GEOMETRY)[0])))
    assert load(emu.motors[1]) == pytest.approx(expected_load_units(0.5 + torque_nm / arm), abs=1)
    assert load(emu.motors[2]) == 0  # the right cable went slack as the joint bent away from it
    # The other way the right cable (exact length, interval edge at 0) takes it.
    emu.plant.set_disturbance(0, -torque_nm)
    with emu.sync():
        state = emu.plant.state
    assert state.alpha_rad[0] == pytest.approx(0.0, abs=1e-6)
    assert load(emu.motors[1]) == 0
    assert load(emu.motors[2]) > expected_load_units(0.5 + torque_nm / 0.03)


def test_both_over_tight_both_read_load(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[3], z[3] + 60)  # reels in ~1 mm on each side of joint 1
    hold(emu.motors[4], z[4] + 60)
    with emu.sync():
        state = emu.plant.state
    lo, hi = state.interval_rad[1]
    assert lo > hi
    assert state.alpha_rad[1] == pytest.approx(0.5 * (lo + hi))
    assert load(emu.motors[3]) > 50 and load(emu.motors[4]) > 50
    assert state.tension_left_n[1] == pytest.approx(state.tension_right_n[1], rel=0.05)


def test_limp_cable_bounds_nothing(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[2], z[2])
    emu.motors[1].write_item("Torque_Enable", 0)
    emu.plant.set_disturbance(0, 0.2)
    with emu.sync():
        state = emu.plant.state
    assert state.alpha_rad[0] == pytest.approx(GEOMETRY.bend_limit_rad)  # up against the module stop
    assert load(emu.motors[1]) == 0 and load(emu.motors[2]) == 0


def test_roll_turns_through_the_gear(emu: Emulator) -> None:
    z = emu.initial_positions
    quarter = round(4096 * 13 / 4)
    emu.motors[12].force_item("Present_Position", z[12] + quarter)
    with emu.sync():
        rolls = emu.plant.state.roll_rel_rad
    assert rolls[1] == pytest.approx(math.pi / 2, abs=1e-3)
    assert rolls[0] == 0.0


def test_reboot_recounts_turns_but_leaves_the_cable_alone(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1])
    hold(emu.motors[2], z[2])
    emu.motors[1].write_item("Torque_Enable", 0)  # so it stays where it is put
    emu.motors[1].force_item("Present_Position", -200)  # spool wound below zero (multi-turn count)
    with emu.sync():
        before = emu.plant.state.cable_left_m[0]
        emu.motors[1].reboot(time.monotonic())
    assert emu.motors[1].read_item("Present_Position") == 4096 - 200
    with emu.sync():
        assert emu.plant.state.cable_left_m[0] == pytest.approx(before)


def test_config_ids_and_signs_are_used() -> None:
    base = default_config()
    config = type(base)(
        geometry=base.geometry, cable_left_ids=(21, 3, 5, 7, 9), cable_right_ids=(2, 4, 6, 8, 10),
        roll_ids=(11, 12, 13, 14, 15), signs={21: -1, 11: -1},
    )
    emu = milr_emulator(config, start=False)
    assert 21 in emu.motors and 1 not in emu.motors
    z = emu.initial_positions
    hold(emu.motors[21], z[21] + 130)  # sign -1: increasing ticks pays the cable out
    hold(emu.motors[2], z[2])
    emu.motors[11].force_item("Present_Position", z[11] + 4096 * 13)
    emu.plant.set_disturbance(0, 0.1)
    with emu.sync():
        state = emu.plant.state
    assert state.cable_left_m[0] == pytest.approx(STRAIGHT_M + 130 * TICK_M)
    assert state.roll_rel_rad[0] == pytest.approx(-2 * math.pi, abs=1e-3)
    assert load(emu.motors[21]) < -10  # taut, reported with the motor's direction sign


def test_loads_over_the_bus(milr_bus: Bus) -> None:
    ph, port, emu = milr_bus.ph, milr_bus.port, milr_bus.emu
    z = emu.initial_positions
    for mid in (1, 2):
        assert ph.write1ByteTxRx(port, mid, 64, 1) == (COMM_SUCCESS, 0)
    writer = GroupSyncWrite(port, ph, 116, 4)
    writer.addParam(1, list((z[1] - 130).to_bytes(4, "little")))
    writer.addParam(2, list(z[2].to_bytes(4, "little")))
    assert writer.txPacket() == COMM_SUCCESS
    emu.plant.set_disturbance(0, 0.1)
    # 130 ticks at ~4160 ticks/s: let the spool get there.
    for _ in range(100):
        if ph.read4ByteTxRx(port, 1, 132)[0] == z[1] - 130:
            break
        time.sleep(0.005)
    assert ph.read4ByteTxRx(port, 1, 132)[0] == z[1] - 130
    left, result, _ = ph.read2ByteTxRx(port, 1, 126)
    right, _, _ = ph.read2ByteTxRx(port, 2, 126)
    assert result == COMM_SUCCESS
    assert left > 20 and right == 0  # ~5.8 N of tension on a 10 mm spool: ~3.9 %
    with emu.sync():
        assert emu.plant.state.alpha_rad[0] > 0.05
