"""The controller's logic ticked by hand on an injected clock: the deadman, the allowed-command table,
a fault during an e-stop, the single command path. No gait thread and no sleeps, so no flakes.

The robot is the real one of ``make_robot(backend="emulator")``: MilrRobot and dynamixel-sdk talking
Protocol 2.0 to the emulator on a pty (replying at once). Only the clock is ours."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, replace

import pytest

from hardware.config import load_config
from hardware.emulator import Received
from hardware.factory import make_robot
from hardware.protocol import Instruction
from server.core import (
    Controller,
    ControllerConfig,
    EStop,
    Home,
    MotorIds,
    PatchGait,
    RebootMotor,
    Reconnect,
    Rejected,
    Reset,
    Run,
    SetGait,
    SetMorphology,
    Stop,
)
from server.core.modes import ALLOWED, MOTIONS, SAFETIES, check_allowed
from tests.conftest import TEST_BUS_TOML, wait_until

pytestmark = pytest.mark.integration

DEG = math.pi / 180
DT = 0.01


@dataclass
class FakeClock:
    """The controller's clock, advanced by the test."""

    now: float = 1000.0

    def __call__(self) -> float:
        return self.now


Rig = tuple[Controller, FakeClock]


@pytest.fixture
def rig(tmp_path: object) -> Iterator[Rig]:
    from pathlib import Path

    path = Path(str(tmp_path)) / "robot.toml"
    path.write_text(TEST_BUS_TOML)
    cfg = load_config(path)
    robot = make_robot(backend="emulator", config=cfg, pacing=False)
    clock = FakeClock()
    controller = Controller(
        robot, geometry=cfg.geometry, config=ControllerConfig(deadman_s=0.5, ramp_s=0.3, speed_margin=1.0),
        motor_ids=MotorIds(cfg.cable_left_ids, cfg.cable_right_ids, cfg.roll_ids), clock=clock,
    )
    controller.loop.connect()
    try:
        yield controller, clock
    finally:
        robot.close()


def _tick(controller: Controller, clock: FakeClock, seconds: float = DT) -> None:
    for _ in range(max(1, round(seconds / DT))):
        clock.now += DT
        controller.loop.tick(t=clock.now, dt=DT)


def test_heartbeats_keep_it_running_and_silence_makes_a_controlled_stop(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("alice")
    c.submit(Run(), source="test", lease_id=grant.lease_id)
    for _ in range(10):  # 2 s with a heartbeat every 0.2 s
        _tick(c, clock, 0.2)
        c.heartbeat(grant.lease_id)
    assert c.snapshot().motion == "running" and c.lease_holder() == "alice"
    _tick(c, clock, 0.4)
    assert c.snapshot().motion == "running"  # 0.4 s of silence is inside the 0.5 s deadman
    _tick(c, clock, 0.2)
    s = c.snapshot()
    assert s.motion == "stopping" and s.lease is None
    assert any(w.code == "deadman" and "alice" in w.message for w in s.warnings)
    assert s.last_command is not None and s.last_command.source == "deadman"
    _tick(c, clock, 0.5)
    assert c.snapshot().motion == "idle"


def test_releasing_the_lease_while_moving_stops(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("bob")
    c.submit(Run(), source="test", lease_id=grant.lease_id)
    _tick(c, clock, 0.1)
    c.release_lease(grant.lease_id)
    _tick(c, clock)
    assert c.snapshot().motion == "stopping"


@pytest.mark.parametrize("command", [SetGait, PatchGait, SetMorphology, Run, Home, Reset, RebootMotor,
                                     Reconnect, Stop, EStop], ids=lambda t: t.__name__)
def test_allowed_command_table(command: type) -> None:
    examples = {SetGait: None, PatchGait: PatchGait((("A", 0.1),)), SetMorphology: SetMorphology("planar"),
                RebootMotor: RebootMotor(1)}
    # The table looks at the command's type only, so SetGait needs no real gait here.
    cmd = examples.get(command) or (command() if command is not SetGait else SetGait(None))  # type: ignore
    motions, safeties = ALLOWED[command]
    for motion in MOTIONS:
        for safety in SAFETIES:
            if motion in motions and safety in safeties:
                check_allowed(cmd, motion=motion, safety=safety)
            else:
                with pytest.raises(Rejected) as err:
                    check_allowed(cmd, motion=motion, safety=safety)
                assert err.value.kind == "conflict" and command.__name__ in err.value.message
                assert "/api" not in err.value.message and "409" not in err.value.message
    if command in (Stop, EStop):
        assert motions == set(MOTIONS) and safeties == set(SAFETIES)  # never refused


def test_motion_is_refused_in_estop_with_the_reason_and_nothing_changes(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("carol")
    c.submit(EStop(), source="test")
    _tick(c, clock)
    before = c.snapshot()
    assert before.mode == "estop" and before.safety == "estop"
    with pytest.raises(Rejected, match="e-stop is latched; reset it first") as err:
        c.submit(Run(), source="test", lease_id=grant.lease_id)
    assert err.value.kind == "conflict"
    _tick(c, clock)
    after = c.snapshot()
    assert (after.mode, after.gait, after.morphology) == (before.mode, before.gait, before.morphology)


def test_a_fault_during_an_estop_is_shown_and_both_clear_on_reset(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("dave")
    c.submit(Run(), source="test", lease_id=grant.lease_id)
    _tick(c, clock, 0.1)
    c.heartbeat(grant.lease_id)
    c.submit(EStop(), source="test")
    _tick(c, clock)
    emu = c.robot.emulator  # type: ignore[attr-defined]
    emu.pull_port()
    _tick(c, clock)
    s = c.snapshot()
    assert s.mode == "estop" and s.safety == "estop" and s.motion == "idle"
    assert s.faults, "the lost port must be listed while the e-stop is latched"
    c.heartbeat(grant.lease_id)
    # Reset while unplugged fails, and the e-stop stays latched.
    reset = Reset()
    c.submit(reset, source="test", lease_id=grant.lease_id)
    _tick(c, clock)
    with pytest.raises(Rejected, match="failed"):
        c.wait_done(reset, timeout_s=1.0)
    assert c.snapshot().safety == "estop"
    emu.replug()
    for cmd in (Reconnect(), Reset()):
        c.heartbeat(grant.lease_id)
        c.submit(cmd, source="test", lease_id=grant.lease_id)
        _tick(c, clock)
        c.wait_done(cmd, timeout_s=1.0)
    s = c.snapshot()
    assert (s.mode, s.safety, s.faults) == ("idle", "ok", ())


def test_one_command_path_names_field_bound_and_value(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("erin")
    before = c.snapshot()
    cases = {
        PatchGait((("G", 1000.0),)): ("G", "G must be <= 3"),
        PatchGait((("xi", -7.0),)): ("xi", "xi must be >= 0"),
        PatchGait((("G", math.nan),)): ("G", "G must be a finite number"),
        PatchGait((("A", True),)): ("A_deg", "A_deg must be a number"),
        SetMorphology("custom", (36000 * DEG, 0.0, 0.0, 0.0, 0.0)): ("beta_deg[0]", "must be <= 180"),
        SetMorphology("custom", (math.nan,) * 5): ("beta_deg[0]", "must be a finite number"),
        SetMorphology("custom", (0.0,) * 4): ("beta_deg", "exactly 5 entries"),
        SetMorphology("nope"): ("name", "name must be one of"),
        PatchGait((("offset", 50 * DEG),)): ("offset_deg", "|A_deg| + |offset_deg| <= 70"),
        SetGait(replace(before.gait, name="rolling", A=60 * DEG, omega=4.0)): ("omega_hz", "must be <="),
        RebootMotor(99): ("motor_id", "motor_id must be one of"),
    }
    for cmd, (field, text) in cases.items():
        with pytest.raises(Rejected) as err:
            c.submit(cmd, source="test", lease_id=grant.lease_id)
        assert err.value.field == field and text in err.value.message, (cmd, err.value)
        assert err.value.kind in ("invalid", "not_found")
    _tick(c, clock)
    after = c.snapshot()
    assert (after.gait, after.morphology, after.motion) == (before.gait, before.morphology, before.motion)
    assert after.last_command is None  # nothing was queued


def test_a_patch_is_checked_against_the_previous_accepted_one(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("fay")
    c.submit(PatchGait((("A", 40 * DEG),)), source="test", lease_id=grant.lease_id)
    # Not yet applied by a tick, but 40 + 35 already passes the bend limit: refused.
    with pytest.raises(Rejected, match=r"\|40\| \+ \|35\| = 75"):
        c.submit(PatchGait((("offset", 35 * DEG),)), source="test", lease_id=grant.lease_id)
    _tick(c, clock)
    assert pytest.approx(40 * DEG) == c.snapshot().gait.A


def test_same_operator_gets_the_same_lease_others_conflict(rig: Rig) -> None:
    c, _ = rig
    page = c.acquire_lease("page", owner="session-1")
    panel = c.acquire_lease("viser client 3", owner="session-1")
    assert panel == page and c.lease_for("session-1") == page
    assert c.lease_for("session-2") is None and c.lease_for(None) is None
    with pytest.raises(Rejected, match="held by 'page'") as err:
        c.acquire_lease("intruder", owner="session-2")
    assert err.value.kind == "conflict" and err.value.holder == "page"


def _leased_run(c: Controller, clock: FakeClock, name: str = "gina") -> str:
    grant = c.acquire_lease(name)
    c.submit(Run(), source="test", lease_id=grant.lease_id)
    _tick(c, clock, 0.1)
    c.heartbeat(grant.lease_id)
    assert c.snapshot().motion == "running"
    return grant.lease_id


@pytest.mark.parametrize("how", ["release", "takeover"])
def test_losing_the_holder_stops_even_with_the_deadman_off(tmp_path: object, how: str) -> None:
    from pathlib import Path

    path = Path(str(tmp_path)) / "robot.toml"
    path.write_text(TEST_BUS_TOML)
    cfg = load_config(path)
    robot = make_robot(backend="emulator", config=cfg, pacing=False)
    clock = FakeClock()
    c = Controller(robot, geometry=cfg.geometry, clock=clock,
                   config=ControllerConfig(deadman_s=0.0, ramp_s=0.3, speed_margin=1.0, lease_stale_s=2.0))
    c.loop.connect()
    try:
        lease = _leased_run(c, clock)
        if how == "release":
            c.release_lease(lease)
        else:
            with pytest.raises(Rejected, match="a takeover needs 2 s of silence"):
                c.acquire_lease("hank", takeover=True)
            _tick(c, clock, 2.5)  # gina goes quiet; with the deadman off nothing lapses by itself
            assert c.snapshot().motion == "running" and c.lease_holder() == "gina"
            with pytest.raises(Rejected, match="held by 'gina'"):
                c.acquire_lease("hank")  # a takeover must be asked for
            c.acquire_lease("hank", takeover=True)
        _tick(c, clock)
        s = c.snapshot()
        assert s.motion == "stopping", "motion must not outlive the operator who started it"
        assert any(w.code == "lease_lost" for w in s.warnings)
        if how == "takeover":
            assert any(w.code == "lease_takeover" and "'hank' took over" in w.message
                       and "'gina'" in w.message for w in s.warnings)
    finally:
        robot.close()


def test_a_rebooted_motor_blocks_run_until_reset_torques_it_on(rig: Rig) -> None:
    c, clock = rig
    grant = c.acquire_lease("ivy")
    reboot = RebootMotor(3)
    c.submit(reboot, source="test", lease_id=grant.lease_id)
    _tick(c, clock)
    assert c.wait_done(reboot, timeout_s=1.0) == "fault"
    s = c.snapshot()
    assert s.safety == "fault" and any(f.code == "motor_rebooted" and f.motor_id == 3 for f in s.faults)
    with pytest.raises(Rejected, match="fault"):
        c.submit(Run(), source="test", lease_id=grant.lease_id)
    reset = Reset()
    c.heartbeat(grant.lease_id)
    c.submit(reset, source="test", lease_id=grant.lease_id)
    _tick(c, clock)
    assert c.wait_done(reset, timeout_s=1.0) == "idle"
    emu = c.robot.emulator  # type: ignore[attr-defined]
    assert emu.motors[3].torque_on
    c.submit(Run(), source="test", lease_id=grant.lease_id)
    _tick(c, clock)
    assert c.snapshot().motion == "running"


def test_a_motor_that_does_not_follow_its_goal_is_a_fault_naming_it(rig: Rig) -> None:
    c, clock = rig
    lease = _leased_run(c, clock)
    emu = c.robot.emulator  # type: ignore[attr-defined]
    emu.motors[5].write_item("Torque_Enable", 0)  # the spool goes limp behind the controller's back
    for _ in range(100):
        c.heartbeat(lease)
        _tick(c, clock, 0.05)
        if c.snapshot().safety == "fault":
            break
    s = c.snapshot()
    assert s.safety == "fault" and s.motion == "idle"
    fault = next(f for f in s.faults if f.code == "motor_not_following")
    assert fault.motor_id == 5 and "motor 5" in fault.message


def test_the_tracking_hold_runs_in_loop_time_not_on_the_wall_clock(rig: Rig) -> None:
    # A twin in lockstep runs many ticks per wall second: the hold must count the robot's time (t), so a
    # spool that stays off its goal is a fault after tracking_hold_s of ticks even with the clock frozen.
    c, clock = rig
    lease = _leased_run(c, clock)
    emu = c.robot.emulator  # type: ignore[attr-defined]
    emu.motors[5].write_item("Torque_Enable", 0)
    t = clock.now
    for _ in range(round(5 * c.config.tracking_hold_s / DT)):
        c.heartbeat(lease)
        t += DT
        c.loop.tick(t=t, dt=DT)  # clock.now never moves
        if c.snapshot().safety == "fault":
            break
    fault = next(f for f in c.snapshot().faults if f.code == "motor_not_following")
    assert fault.motor_id == 5


def test_an_estop_that_cannot_reach_the_bus_says_so_and_is_retried(rig: Rig) -> None:
    c, clock = rig
    _leased_run(c, clock)
    emu = c.robot.emulator  # type: ignore[attr-defined]
    emu.pull_port()
    c.submit(EStop(), source="test")
    _tick(c, clock)
    s = c.snapshot()
    assert s.mode == "estop" and s.estop_confirmed is False
    assert any(f.code == "estop_unconfirmed" for f in s.faults)
    emu.replug()
    c.robot.reconnect()  # the port is back (a reconnect is what the operator would do; torque stays off)
    _tick(c, clock, 1.0)  # the retry runs every fault_retry_s
    s = c.snapshot()
    assert s.estop_confirmed is True and not any(f.code == "estop_unconfirmed" for f in s.faults)
    cables = (*c.motor_ids.cable_left, *c.motor_ids.cable_right)  # type: ignore[union-attr]
    wait_until(lambda: all(not emu.motors[i].torque_on for i in cables), what="cable torque off")


def test_an_estop_wakes_the_gait_thread_instead_of_waiting_for_a_deadline(rig: Rig) -> None:
    c, clock = rig
    _leased_run(c, clock)
    emu = c.robot.emulator  # type: ignore[attr-defined]
    # The gait thread's wait for a deadline 30 s away, in a thread of its own: the cut must come from
    # the wake-up, while that wait is still going on (it ends harmlessly after the test).
    waiting = threading.Thread(target=c.loop._wait_until, args=(time.monotonic() + 30.0,), daemon=True)
    waiting.start()
    c.submit(EStop(), source="test")
    wait_until(lambda: c.loop.estop_latched and c.loop.estop_confirmed, what="the woken wait to cut torque")
    assert waiting.is_alive() and not c.loop.wake.is_set()
    assert c.snapshot().last_command.kind != "EStop"  # type: ignore[union-attr]  # torque off before the drain
    # A Sync Write has no reply: the emulator applies it in its own thread a moment later.
    cables = (*c.motor_ids.cable_left, *c.motor_ids.cable_right)  # type: ignore[union-attr]
    wait_until(lambda: all(not emu.motors[i].torque_on for i in cables), what="cable torque off")
    _tick(c, clock)
    assert c.snapshot().last_command.kind == "EStop"  # type: ignore[union-attr]


class _EStopOnFirstRead(deque[Received]):
    """The emulator's arrival log, submitting an e-stop when the first read of a tick arrives: on the
    emulator's thread, before that read is answered, so the e-stop lands mid-read every time."""

    def __init__(self, controller: Controller) -> None:
        super().__init__(maxlen=100)
        self.controller = controller
        self.fired = False

    def append(self, item: Received) -> None:
        super().append(item)
        if not self.fired and item.instruction in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
            self.fired = True
            self.controller.submit(EStop(), source="test")


GOAL_WRITE, TORQUE_OFF = (Instruction.SYNC_WRITE, 116), (Instruction.SYNC_WRITE, 64)
_READS = (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ)


def _bus_order_of_an_estop_tick(c: Controller, clock: FakeClock,
                                log: _EStopOnFirstRead) -> list[tuple[int, int]]:
    """Run, then one tick with ``log`` as the emulator's arrival log (it submits the e-stop): the
    (instruction, start address) of what reached the bus, once the e-stop latched and was confirmed."""
    _leased_run(c, clock)
    c.robot.emulator.received = log  # type: ignore[attr-defined]
    _tick(c, clock)
    assert log.fired and c.loop.estop_latched and c.loop.estop_confirmed
    return [(r.instruction, int.from_bytes(r.address, "little")) for r in log]


def test_an_estop_during_a_tick_cuts_torque_between_the_reads(rig: Rig) -> None:
    """Torque off goes out after the transaction in flight, not after the tick's other reads."""
    c, clock = rig
    order = _bus_order_of_an_estop_tick(c, clock, _EStopOnFirstRead(c))
    assert order[0] == GOAL_WRITE and order[2] == TORQUE_OFF, order
    assert order[1][0] in _READS
    assert order[3][0] in _READS  # the tick's read went on
    s = c.snapshot()  # the tick's own state already shows the EStop beside the mode it made
    assert s.mode == "estop" and s.last_command is not None and s.last_command.kind == "EStop"


class _EStopOnAFailedRead(_EStopOnFirstRead):
    """As above, and that first read fails (its first motor is silent for it): the retry comes next."""

    def __init__(self, controller: Controller) -> None:
        super().__init__(controller)
        self.silent = controller.robot.bus.sync.read_groups[0].ids[0]  # type: ignore[attr-defined]

    def append(self, item: Received) -> None:
        emu = self.controller.robot.emulator  # type: ignore[attr-defined]
        first_read = not self.fired and item.instruction in _READS
        if first_read:
            emu.faults.drop(self.silent)
        elif self.fired and emu.faults.is_dropped(self.silent):
            emu.faults.restore(self.silent)  # the next instruction on the bus: the e-stop's, or the retry
        super().append(item)


def test_an_estop_during_a_failed_read_cuts_torque_before_the_retry(rig: Rig) -> None:
    """A read that times out is retried; an e-stop that came meanwhile goes out first, not after the retry."""
    c, clock = rig
    assert c.robot.bus.retries >= 1  # type: ignore[attr-defined]
    order = _bus_order_of_an_estop_tick(c, clock, _EStopOnAFailedRead(c))
    assert order[0] == GOAL_WRITE and order[1][0] in _READS, order
    assert order[2] == TORQUE_OFF, order  # before the retry of the read that failed
    assert order[3] == order[1], order  # the retry
    assert c.snapshot().mode == "estop"


def test_the_estop_hook_runs_inside_a_read_only(rig: Rig) -> None:
    """Not inside enable() (a reset): an e-stop cut in there would be undone by its torque on."""
    c, _ = rig
    calls: list[str] = []
    c.robot.interrupt_with(lambda: calls.append("hook"))  # type: ignore[attr-defined]
    c.robot.enable()
    c.robot.reboot(c.motor_ids.cable_left[0])  # type: ignore[union-attr]
    assert calls == []
    c.robot.read()
    assert calls and set(calls) == {"hook"}  # between the two groups' reads (and before a health read)


@pytest.mark.parametrize("how", ["release", "deadman", "takeover"])
def test_a_run_applied_after_its_lease_ended_is_dropped_and_nothing_moves(rig: Rig, how: str) -> None:
    """The probe's race: a Run accepted, then its lease released, lapsed or taken over before the tick
    that applies it. It must be dropped, not run with nobody (or somebody else) in control."""
    c, clock = rig
    grant = c.acquire_lease("ada")
    c.submit(Run(), source="test", lease_id=grant.lease_id)  # accepted: the lease is live at submit
    if how == "release":
        c.release_lease(grant.lease_id)
    elif how == "deadman":
        clock.now += 0.6  # past the 0.5 s deadman: the same tick expires the lease, then drains the Run
    else:
        clock.now += 2.5  # silent for longer than lease_stale_s
        c.acquire_lease("eve", takeover=True)
    _tick(c, clock)
    s = c.snapshot()
    assert s.motion == "idle", f"a Run from a lease that ended ({how}) must not start motion"
    assert any(w.code == "command_dropped" and "no longer current" in w.message for w in s.warnings)
    _tick(c, clock, 1.0)  # and it stays idle: no later tick picks it up
    assert c.snapshot().motion == "idle"


def test_motion_never_runs_without_a_live_holder(rig: Rig) -> None:
    """Whatever started it, a moving robot with no live lease behind it stops (None never matches None)."""
    c, clock = rig
    grant = c.acquire_lease("ada")
    c.submit(Run(), source="test", lease_id=grant.lease_id)
    _tick(c, clock, 0.3)
    c.heartbeat(grant.lease_id)
    assert c.snapshot().motion == "running"
    c.loop._moving_under = None  # as the old code recorded a Run applied after its lease was released
    c.release_lease(grant.lease_id)
    _tick(c, clock)
    s = c.snapshot()
    assert s.motion == "stopping" and any(w.code == "lease_lost" for w in s.warnings)


def test_a_patch_from_a_replaced_lease_does_not_change_the_new_holders_gait(rig: Rig) -> None:
    c, clock = rig
    old = c.acquire_lease("ada")
    c.submit(PatchGait((("A", 20 * DEG),)), source="test", lease_id=old.lease_id)
    clock.now += 2.5
    new = c.acquire_lease("eve", takeover=True)
    _tick(c, clock)
    s = c.snapshot()
    assert not math.isclose(s.gait.A, 20 * DEG), "a queued patch of the old holder must not apply"
    c.submit(PatchGait((("A", 25 * DEG),)), source="test", lease_id=new.lease_id)  # the target is consistent
    _tick(c, clock)
    assert math.isclose(c.snapshot().gait.A, 25 * DEG)
