"""MilrRobot through make_robot on the MILR emulator: round trips, e-stop, faults mid-loop, reboot."""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Iterator

import numpy as np
import pytest

from hardware.config import load_config
from hardware.control_table import RAD_PER_TICK
from hardware.errors import (
    BusWatchdogError,
    HardwareAlertError,
    MotorTimeoutError,
    NotCalibratedError,
    PortLostError,
)
from hardware.factory import make_robot
from hardware.interface import MeasuredState, Robot
from hardware.robot import MilrRobot
from kinematics import cable_lengths

pytestmark = pytest.mark.integration

# The emulator is a thread in this test process on two shared cores: slack for its replies.
_DEFAULTS = load_config(None)
CONFIG = dataclasses.replace(
    _DEFAULTS, bus=dataclasses.replace(_DEFAULTS.bus, timeout_margin_ms=50.0, retries=3)
)
CABLE_TICK_M = RAD_PER_TICK * CONFIG.geometry.pulley_radius_m
ROLL_TICK_RAD = RAD_PER_TICK / CONFIG.geometry.roll_gear_ratio


@pytest.fixture
def robot() -> Iterator[MilrRobot]:
    r = make_robot(backend="emulator", config=CONFIG)
    r.connect()
    yield r
    r.close()


def _settle(robot: MilrRobot, *, max_reads: int = 1000) -> MeasuredState:
    """Read until every servo reports zero velocity and two reads agree (at rest); bounded."""
    last = robot.read()
    for _ in range(max_reads):
        time.sleep(0.01)
        now = robot.read()
        still = all(s.velocity == 0 for s in robot.bus.read_state().values())
        if still and (now.cable_left_m, now.cable_right_m, now.roll_rel_rad) == (
            last.cable_left_m, last.cable_right_m, last.roll_rel_rad
        ):
            return now
        last = now
    raise AssertionError("motors never came to rest")


def test_is_a_robot_and_starts_straight(robot: MilrRobot) -> None:
    assert isinstance(robot, Robot)
    state = robot.read()
    straight = float(cable_lengths(np.zeros(5), CONFIG.geometry)[0][0])
    assert np.allclose(state.cable_left_m, straight, atol=CABLE_TICK_M)
    assert np.allclose(state.cable_right_m, straight, atol=CABLE_TICK_M)
    assert np.allclose(state.roll_rel_rad, 0.0, atol=ROLL_TICK_RAD)
    assert len(state.motors) == 15
    assert all(m.voltage_v == pytest.approx(12.0) and m.temperature_c is not None for m in state.motors)
    assert robot.read().timestamp > state.timestamp


def test_commanded_lengths_and_rolls_read_back_within_one_tick(robot: MilrRobot) -> None:
    alpha = np.radians([20.0, -15.0, 10.0, -5.0, 0.0])
    left, right = cable_lengths(alpha, CONFIG.geometry)
    roll = np.radians([30.0, -45.0, 90.0, 0.0, -10.0])
    robot.command(left, right, roll)
    state = _settle(robot)
    assert np.all(np.abs(np.array(state.cable_left_m) - left) <= CABLE_TICK_M)
    assert np.all(np.abs(np.array(state.cable_right_m) - right) <= CABLE_TICK_M)
    assert np.all(np.abs(np.array(state.roll_rel_rad) - roll) <= ROLL_TICK_RAD)
    # ... and the emulator's own plant agrees on the joint angles the cables allow.
    emu = robot.emulator
    assert emu is not None
    with emu.sync():
        plant_alpha = np.array(emu.plant.state.alpha_rad)
    assert np.allclose(plant_alpha, alpha, atol=np.radians(0.5))


def test_estop_drops_cable_torque_at_once_and_enable_restores(robot: MilrRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    robot.estop()
    robot.read()  # the sync write has been handled once the next exchange completes
    assert all(emu.motors[i].read_item("Torque_Enable") == 0 for i in CONFIG.cable_ids)
    assert all(emu.motors[i].read_item("Torque_Enable") == 1 for i in CONFIG.roll_ids)
    before = {i: emu.motors[i].read_item("Goal_Position") for i in CONFIG.all_ids}
    left, right = cable_lengths(np.radians([30.0] * 5), CONFIG.geometry)
    robot.command(left, right, np.ones(5))
    robot.read()
    assert {i: emu.motors[i].read_item("Goal_Position") for i in CONFIG.all_ids} == before
    assert robot.ignored_commands == 1
    robot.enable()
    assert all(emu.motors[i].read_item("Torque_Enable") == 1 for i in CONFIG.all_ids)
    assert not robot.estopped


def test_dropped_motor_mid_loop_raises_and_never_returns_stale_data(robot: MilrRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    for _ in range(5):
        robot.read()
    emu.faults.drop(7)
    for _ in range(2):  # every read raises while the motor is gone: no old values passed off as new
        with pytest.raises(MotorTimeoutError) as info:
            robot.read()
        assert info.value.motor_id == 7 and "joint 3 left cable" in str(info.value)
    emu.faults.restore(7)
    assert len(robot.read().cable_left_m) == 5


def test_pulled_port_mid_loop_raises_port_lost_then_reconnects(robot: MilrRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    robot.read()
    emu.pull_port()
    with pytest.raises(PortLostError):
        robot.read()
    with pytest.raises(PortLostError):
        robot.read()
    emu.replug()
    robot.reconnect()
    assert len(robot.read().roll_rel_rad) == 5


def test_overload_alert_then_reboot(robot: MilrRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    emu.faults.set_hardware_error(3, 0x20)
    with pytest.raises(HardwareAlertError) as info:
        robot.read()
    assert (info.value.motor_id, info.value.bits) == (3, 0x20)
    robot.reboot(3)
    state = robot.read()
    assert next(m for m in state.motors if m.motor_id == 3).alert is False
    assert emu.motors[3].read_item("Torque_Enable") == 0  # nothing moves before the reset
    robot.enable()
    assert emu.motors[3].read_item("Torque_Enable") == 1


def test_motor_status_is_one_tuple_until_a_status_changes(robot: MilrRobot) -> None:
    def uncached() -> tuple[object, ...]:
        robot._status_cache = None
        return robot.motor_status()

    reads = [robot.read() for _ in range(12)]
    # Reused between the health rotation's reads (every 10th), and always what a fresh build gives.
    same = sum(b.motors is a.motors for a, b in itertools.pairwise(reads))
    assert same >= 9
    assert reads[-1].motors == uncached()
    emu = robot.emulator
    assert emu is not None
    emu.faults.set_hardware_error(3, 0x20)
    # A ping's status packet carries the alert bit, and only that changes: no health read.
    robot.bus.ping(3)
    m3 = next(m for m in robot.motor_status() if m.motor_id == 3)
    assert (m3.alert, m3.error_bits) == (True, 0)
    with pytest.raises(HardwareAlertError):
        robot.read()  # the alert makes the bus read Hardware Error Status
    assert next(m for m in robot.motor_status() if m.motor_id == 3).error_bits == 0x20
    assert robot.motor_status() == uncached()


def test_host_gone_quiet_trips_the_watchdog_raises_and_enable_rearms(robot: MilrRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    straight = cable_lengths(np.zeros(5), CONFIG.geometry)
    # A long roll of base 0 (ID 11), then silence: it stops part-way, short of its goal.
    far = np.radians([90.0, 0.0, 0.0, 0.0, 0.0])
    robot.command(straight[0], straight[1], far)
    m11 = emu.motors[11]
    deadline = time.monotonic() + 10.0
    while not all(m.read_item("Bus_Watchdog") == -1 for m in emu.motors.values()):
        assert time.monotonic() < deadline, "the 200 ms watchdog never fired"
        time.sleep(0.01)
    stale_goal = m11.read_item("Goal_Position")
    stopped_at = m11.read_item("Present_Position")
    assert stale_goal != stopped_at
    # Driving on: goals are refused in silence (Sync Write has no reply); a health read names it.
    err: BusWatchdogError | None = None
    for _ in range(10 * CONFIG.bus.health_every * 6):  # bounded by reads: a full health rotation is 6
        robot.command(straight[0], straight[1], np.zeros(5))
        try:
            robot.read()
        except BusWatchdogError as exc:
            err = exc
            break
    assert err is not None, "no BusWatchdogError within ten health rotations"
    assert err.motor_id == 1 and err.tripped == tuple(CONFIG.all_ids) and err.code == "bus_watchdog"
    assert "motor 1 (2XL430-W250, joint 0 left cable)" in str(err) and "200 ms" in str(err)
    assert m11.read_item("Present_Position") == stopped_at  # it really did not follow
    # Re-arm: the hold goal is the present position (not the stale one), then goals are followed.
    robot.enable()
    robot.read()
    assert all(m.read_item("Bus_Watchdog") == 10 and not m.watchdog_fired for m in emu.motors.values())
    hold = m11.read_item("Goal_Position")
    assert abs(hold - stopped_at) < 0.1 * abs(stale_goal - stopped_at), (hold, stopped_at, stale_goal)
    robot.command(straight[0], straight[1], np.zeros(5))
    state = _settle(robot)
    assert state.roll_rel_rad[0] == pytest.approx(0.0, abs=ROLL_TICK_RAD)
    assert np.allclose(state.cable_left_m, straight[0], atol=CABLE_TICK_M)


def test_dynamixel_backend_without_calibration_refuses_and_says_how() -> None:
    with pytest.raises(NotCalibratedError) as info:
        make_robot(backend="dynamixel", config=CONFIG, device="/dev/ttyUSB0")
    assert "milr calibrate --device /dev/ttyUSB0" in str(info.value)


def test_reboot_keeps_a_multi_turn_roll_calibrated(robot: MilrRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    straight = cable_lengths(np.zeros(5), CONFIG.geometry)
    roll = np.radians([0.0, 0.0, 40.0, 0.0, 0.0])  # 13 x 40 deg: 1.4 motor turns at ID 13
    robot.command(straight[0], straight[1], roll)
    before = _settle(robot)
    assert before.roll_rel_rad[2] == pytest.approx(roll[2], abs=ROLL_TICK_RAD)
    emu.faults.set_hardware_error(13, 0x04)
    with pytest.raises(HardwareAlertError):
        robot.read()
    robot.reboot(13)  # the servo forgets whole turns across a reboot
    assert abs(emu.motors[13].read_item("Present_Position")) < 4096 * 2
    after = robot.read()
    assert after.roll_rel_rad[2] == pytest.approx(roll[2], abs=ROLL_TICK_RAD)
    robot.enable()
    robot.command(straight[0], straight[1], roll)  # same goal: no motion
    assert _settle(robot).roll_rel_rad[2] == pytest.approx(roll[2], abs=ROLL_TICK_RAD)


def test_close_turns_watchdog_and_torque_off_and_stops_the_emulator() -> None:
    robot = make_robot(backend="emulator", config=CONFIG)
    robot.connect()
    emu = robot.emulator
    assert emu is not None
    robot.read()
    assert all(m.read_item("Bus_Watchdog") == 10 for m in emu.motors.values())  # 200 ms while driving
    robot.close()
    assert not emu.port_open
    assert all(m.read_item("Torque_Enable") == 0 for m in emu.motors.values())
    assert all(m.read_item("Bus_Watchdog") == 0 for m in emu.motors.values())
    robot.close()  # twice is fine
    with pytest.raises(PortLostError):
        robot.read()
