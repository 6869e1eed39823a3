"""The in-memory fake robot (``hardware.fake``): it is a Robot, its motors follow their goals at the
datasheet speed and no faster, torque, e-stop and reboot behave as on MilrRobot, every injected fault
raises the typed error the bus would, and the core's fault paths run on it with the loop ticked by hand
(no thread, no pty, no wire)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from hardware.backends import traits
from hardware.config import default_config
from hardware.errors import HardwareAlertError, MotorTimeoutError, PortLostError
from hardware.factory import make_fake_robot, make_robot
from hardware.fake import TAUT_LOAD_PCT, FakeRobot
from hardware.interface import Interruptible, Robot, WatchdogChecked
from hardware.mapping import straight_cable_length_m
from kinematics import cable_lengths
from server.core import Controller, ControllerConfig, MotorIds, RebootMotor, Reset, Run
from server.settings import load_settings

pytestmark = pytest.mark.unit

CFG = default_config()
N = CFG.n_joints
DT = 0.01
STRAIGHT = straight_cable_length_m(CFG.geometry)
TICK_M = 2 * math.pi / 4096 * CFG.geometry.pulley_radius_m
"""One tick of cable, metres."""


def _straight() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full(N, STRAIGHT), np.full(N, STRAIGHT), np.zeros(N)


@pytest.fixture
def robot() -> Iterator[FakeRobot]:
    r = FakeRobot(CFG, lockstep_s=DT)
    r.connect()
    try:
        yield r
    finally:
        r.close()


def test_is_a_robot_that_starts_straight_with_both_cables_taut(robot: FakeRobot) -> None:
    assert isinstance(robot, Robot) and isinstance(robot, Interruptible)
    assert not isinstance(robot, WatchdogChecked)  # no Bus Watchdog: that is the wire's subject
    m = robot.read()
    assert np.allclose(m.cable_left_m, STRAIGHT) and np.allclose(m.cable_right_m, STRAIGHT)
    assert np.allclose(m.roll_rel_rad, 0.0)
    assert m.load_left == m.load_right == (TAUT_LOAD_PCT,) * N
    assert [s.motor_id for s in m.motors] == list(CFG.all_ids) and m.world is None
    assert all(s.error_bits == 0 and not s.alert and s.voltage_v == 12.0 for s in m.motors)


def test_a_goal_is_reached_at_the_datasheet_speed_and_never_overshot(robot: FakeRobot) -> None:
    left, right, roll = _straight()
    left[1] -= 0.01  # 1 cm shorter: reel in
    roll[2] = 0.3
    robot.command(left, right, roll)
    mid = CFG.cable_left_ids[1]
    speed = CFG.model_of(mid).max_speed_ticks_per_s
    goal = robot.goal_ticks()[mid]
    seen = []
    for _ in range(200):
        robot.read()
        seen.append(robot.present_ticks()[mid])
    steps = np.diff([0, *seen])
    # Each 10 ms read moves the motor by its no-load speed x 10 ms (within the encoder's rounding) ...
    assert abs(steps[0] - speed * DT) <= 1 and np.all(np.abs(steps) <= speed * DT + 1)
    # ... until it sits on its goal, which it never passes.
    assert seen[-1] == goal and all(0 <= s <= goal for s in seen)
    m = robot.read()
    assert abs(m.cable_left_m[1] - left[1]) <= TICK_M and abs(m.roll_rel_rad[2] - 0.3) < 1e-3
    assert np.allclose(np.delete(m.cable_left_m, 1), STRAIGHT)  # nothing else moved


def test_on_the_wall_clock_it_moves_by_the_time_that_passed() -> None:
    now = [100.0]
    r = FakeRobot(CFG, clock=lambda: now[0])
    r.connect()
    left, right, roll = _straight()
    right[0] += 0.02  # pay out 2 cm
    r.command(left, right, roll)
    mid = CFG.cable_right_ids[0]
    speed = CFG.model_of(mid).max_speed_ticks_per_s
    r.read()
    assert r.present_ticks()[mid] == 0  # no time has passed
    now[0] += 0.05
    r.read()
    assert abs(abs(r.present_ticks()[mid]) - speed * 0.05) <= 1
    assert r.time_s == pytest.approx(0.05)


def test_estop_drops_cable_torque_ignores_commands_and_enable_holds_the_pose(robot: FakeRobot) -> None:
    left, right, roll = _straight()
    left[0] -= 0.02
    robot.command(left, right, roll)
    for _ in range(5):
        robot.read()
    robot.estop()
    assert robot.estopped
    assert not any(robot.torque_on(m) for m in CFG.cable_ids)
    assert all(robot.torque_on(m) for m in CFG.roll_ids)
    held = robot.present_ticks()
    for _ in range(20):
        robot.read()
    assert robot.present_ticks() == held  # a limp cable motor stays where it stopped
    robot.command(*_straight())
    assert robot.ignored_commands == 1
    assert robot.read().load_left == (0.0,) * N  # limp cables carry nothing
    robot.enable()
    assert not robot.estopped and all(robot.torque_on(m) for m in CFG.all_ids)
    assert robot.goal_ticks() == held  # enable holds where it is: nothing snaps to the stale goal


def test_a_slack_cable_reads_no_load_and_the_taut_one_does(robot: FakeRobot) -> None:
    alpha = np.zeros(N)
    alpha[3] = math.radians(30)
    alpha[4] = math.radians(-30)
    left, right = (np.asarray(x, dtype=float) for x in cable_lengths(alpha, CFG.geometry))
    # 5 mm more than Eq. 1 on each bend's outer cable: slack, so the inner one holds the bend.
    left[3] += 0.005
    right[4] += 0.005
    robot.command(left, right, np.zeros(N))
    for _ in range(100):
        m = robot.read()
    assert (m.load_left[3], m.load_right[3]) == (0.0, TAUT_LOAD_PCT)
    assert (m.load_left[4], m.load_right[4]) == (TAUT_LOAD_PCT, 0.0)
    assert m.load_left[0] == m.load_right[0] == TAUT_LOAD_PCT


def test_a_dropped_motor_times_out_naming_it_and_restore_recovers(robot: FakeRobot) -> None:
    mid = CFG.roll_ids[1]
    robot.faults.drop(mid)
    with pytest.raises(MotorTimeoutError, match=f"motor {mid} .*rolling base.* did not answer") as err:
        robot.read()
    assert err.value.motor_id == mid
    with pytest.raises(MotorTimeoutError):
        robot.enable()
    robot.faults.restore(mid)
    assert robot.read().roll_rel_rad == (0.0,) * N


def test_a_hardware_error_alerts_until_a_reboot_and_shuts_the_motor_down(robot: FakeRobot) -> None:
    mid = CFG.cable_left_ids[2]
    robot.faults.set_hardware_error(mid, 0x20)
    assert not robot.torque_on(mid)  # overload is in the default Shutdown mask
    with pytest.raises(HardwareAlertError, match="overload") as err:
        robot.read()
    assert err.value.motor_id == mid and err.value.bits == 0x20
    status = {s.motor_id: s for s in robot.motor_status()}
    assert status[mid].error_bits == 0x20 and status[mid].alert
    with pytest.raises(HardwareAlertError):
        robot.enable()  # a reset cannot clear a latched error ...
    robot.reboot(mid)  # ... a reboot does, and leaves the motor's torque off
    assert not robot.torque_on(mid)
    m = robot.read()
    assert {s.motor_id: s for s in m.motors}[mid].error_bits == 0
    robot.enable()
    assert robot.torque_on(mid)
    with pytest.raises(ValueError, match="motor_id: 99 is not in the robot's ID plan"):
        robot.reboot(99)
    with pytest.raises(ValueError, match="bits must be"):
        robot.faults.set_hardware_error(mid, 0)


def test_a_pulled_port_is_lost_until_replugged_and_reconnected(robot: FakeRobot) -> None:
    robot.faults.pull_port()
    with pytest.raises(PortLostError):
        robot.read()
    with pytest.raises(PortLostError):
        robot.reconnect()
    robot.faults.replug()
    robot.reconnect()
    assert robot.connected and robot.read().cable_left_m


def test_close_confirms_torque_off_and_runs_its_hooks() -> None:
    r = FakeRobot(CFG)
    ran: list[str] = []
    r.on_close.append(lambda: ran.append("hook"))
    r.connect()
    assert r.close() is True and ran == ["hook"]
    assert not any(r.torque_on(m) for m in CFG.all_ids) and not r.connected
    assert r.close() is False  # twice is safe: nothing left to confirm


def test_bad_goals_are_refused_like_milr_robot(robot: FakeRobot) -> None:
    left, right, roll = _straight()
    with pytest.raises(ValueError, match=r"cable_left_m: expected 5 values"):
        robot.command(left[:3], right, roll)
    roll[0] = math.nan
    with pytest.raises(ValueError, match="roll_rel_rad: values must be finite"):
        robot.command(left, right, roll)


def test_the_backend_is_declared_built_and_accepted() -> None:
    t = traits("fake")
    assert not (t.real_hardware or t.world_truth or t.arenas or t.seeded) and t.lockstep_setting
    assert isinstance(make_fake_robot(CFG, lockstep_s=0.02), FakeRobot)
    with pytest.raises(ValueError, match="lockstep_s must be the gait period"):
        make_fake_robot(CFG, lockstep_s=0.0)
    with pytest.raises(ValueError, match="made by make_fake_robot"):
        make_robot(backend="fake", config=CFG)
    s = load_settings(overrides={"backend": "fake", "lockstep": True, "pacing": False,
                                 "emulator_process": False})
    assert s.backend == "fake" and s.lockstep


# --- the core's fault paths on the fake, the loop ticked by hand --------------------------------------
@dataclass
class Clock:
    now: float = 1000.0

    def __call__(self) -> float:
        return self.now


Rig = tuple[Controller, FakeRobot, Clock]


@pytest.fixture
def rig() -> Iterator[Rig]:
    robot = FakeRobot(CFG, lockstep_s=DT)
    clock = Clock()
    controller = Controller(
        robot, geometry=CFG.geometry, config=ControllerConfig(deadman_s=0.0, ramp_s=0.3, speed_margin=0.8),
        motor_ids=MotorIds(CFG.cable_left_ids, CFG.cable_right_ids, CFG.roll_ids), clock=clock,
        backend="fake")
    controller.loop.connect()
    try:
        yield controller, robot, clock
    finally:
        robot.close()


def _tick(c: Controller, clock: Clock, seconds: float = DT) -> None:
    for _ in range(max(1, round(seconds / DT))):
        clock.now += DT
        c.loop.tick(t=clock.now, dt=DT)


def test_a_run_moves_the_measured_joints_with_the_command(rig: Rig) -> None:
    c, _robot, clock = rig
    lease = c.acquire_lease("t").lease_id
    c.submit(Run(), source="test", lease_id=lease)
    _tick(c, clock, 3.0)
    s = c.snapshot()
    assert s.motion == "running" and s.safety == "ok", s.faults
    cmd = np.asarray(s.joints.alpha_cmd)
    meas = np.asarray(s.joints.alpha_meas)
    assert np.abs(cmd).max() > math.radians(5)  # the gait bends the body ...
    assert np.allclose(meas, cmd, atol=math.radians(5))  # ... and the robot follows it


def test_a_silent_motor_faults_the_core_naming_it_and_a_reset_recovers(rig: Rig) -> None:
    c, robot, clock = rig
    lease = c.acquire_lease("t").lease_id
    c.submit(Run(), source="test", lease_id=lease)
    _tick(c, clock, 0.5)
    mid = CFG.cable_right_ids[4]
    robot.faults.drop(mid)
    _tick(c, clock)
    s = c.snapshot()
    assert s.safety == "fault" and s.motion != "running"
    assert [(f.code, f.motor_id) for f in s.faults] == [("motor_timeout", mid)]
    robot.faults.restore(mid)
    c.submit(Reset(), source="test", lease_id=lease)
    _tick(c, clock, 0.1)
    assert c.snapshot().safety == "ok" and c.snapshot().faults == ()


def test_a_hardware_error_faults_the_core_and_a_reboot_then_reset_clears_it(rig: Rig) -> None:
    c, robot, clock = rig
    lease = c.acquire_lease("t").lease_id
    mid = CFG.cable_left_ids[0]
    robot.faults.set_hardware_error(mid, 0x20)
    _tick(c, clock)
    s = c.snapshot()
    assert s.safety == "fault"
    assert any(f.code == "hardware_alert" and f.motor_id == mid and "0x20" in f.message for f in s.faults)
    c.submit(RebootMotor(mid), source="test", lease_id=lease)
    _tick(c, clock, 0.1)
    assert any(f.code == "motor_rebooted" for f in c.snapshot().faults)
    c.submit(Reset(), source="test", lease_id=lease)
    _tick(c, clock, 0.1)
    s = c.snapshot()
    assert s.safety == "ok" and s.faults == () and robot.torque_on(mid)
    assert {m.motor_id: m for m in s.motors}[mid].error_bits == 0


def test_a_jammed_motor_is_a_tracking_fault(rig: Rig) -> None:
    c, robot, clock = rig
    lease = c.acquire_lease("t").lease_id
    mid = CFG.cable_left_ids[2]
    robot.faults.cap_speed(mid, 0.0)
    c.submit(Run(), source="test", lease_id=lease)
    _tick(c, clock, 5.0)
    s = c.snapshot()
    assert s.safety == "fault"
    assert [(f.code, f.motor_id) for f in s.faults] == [("motor_not_following", mid)], s.faults
