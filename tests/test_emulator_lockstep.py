"""The emulator in lockstep with the gait loop: its clock (a StepClock) stands still between the loop's
reads and moves one period at each, so the servos move by loop time, not by wall time. The real
dynamixel-sdk talks to it on a pty, as everywhere else."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler
from mcap.reader import make_reader

from hardware.config import default_config
from hardware.control_table import XL2430_W250
from hardware.emulator import EmulatedMotor, Emulator, StepClock
from hardware.factory import make_robot
from server.cli import main
from server.core.commands import Run
from server.settings import load_settings
from tests.conftest import TEST_BUS_TOML, emulator_controller, wait_until
from tests.emulator_fixtures import open_port

pytestmark = pytest.mark.integration

GOAL = 116
PRESENT = 132
TORQUE = 64


def _present(port: object, ph: PacketHandler, motor_id: int) -> int:
    value, result, error = ph.read4ByteTxRx(port, motor_id, PRESENT)
    assert result == COMM_SUCCESS and error == 0, (result, error)
    return value - (1 << 32) if value & 0x80000000 else value


@pytest.fixture
def stepped() -> Iterator[tuple[Emulator, StepClock, object, PacketHandler]]:
    """Two 2XL430 axes on an unpaced emulator whose time is a StepClock, both told to move far."""
    clock = StepClock()
    motors = [EmulatedMotor(XL2430_W250, 1, position=1000, return_delay=0),
              EmulatedMotor(XL2430_W250, 2, position=1000, return_delay=0)]
    with Emulator(motors, pacing=False, clock=clock) as emu:
        port = open_port(emu.device_path)
        ph = PacketHandler(2.0)
        try:
            for mid in (1, 2):
                assert ph.write1ByteTxRx(port, mid, TORQUE, 1)[0] == COMM_SUCCESS
                assert ph.write4ByteTxRx(port, mid, GOAL, 3000)[0] == COMM_SUCCESS
            yield emu, clock, port, ph
        finally:
            port.closePort()
    assert emu.errors == []


def test_servos_stand_still_on_the_wall_clock_and_move_by_the_step_clock(stepped: tuple) -> None:
    emu, clock, port, ph = stepped
    before = _present(port, ph, 1)
    time.sleep(0.3)  # wall time passes; the emulator's does not
    assert _present(port, ph, 1) == before
    clock.advance(0.05)
    moved = _present(port, ph, 1) - before
    assert moved > 0
    # Equal steps move the motor equally (constant speed, far from the goal): time is the clock's alone.
    time.sleep(0.1)
    clock.advance(0.05)
    assert abs(_present(port, ph, 1) - before - 2 * moved) <= 1
    assert emu.clock() == clock()


def test_a_step_clock_refuses_a_step_that_is_not_forward() -> None:
    clock = StepClock()
    t = clock()
    for bad in (0.0, -0.01, math.nan):
        with pytest.raises(ValueError, match="dt must be > 0"):
            clock.advance(bad)
    assert clock() == t


def test_a_paced_emulator_keeps_the_wall_clock() -> None:
    with pytest.raises(ValueError, match="needs pacing=False"):
        Emulator({1: XL2430_W250}, pacing=True, clock=StepClock())


def test_the_factory_refuses_lockstep_that_cannot_be_kept() -> None:
    config = default_config()
    with pytest.raises(ValueError, match="only in this process and unpaced"):
        make_robot(backend="emulator", config=config, pacing=True, lockstep_s=0.01)
    with pytest.raises(ValueError, match="only in this process and unpaced"):
        make_robot(backend="emulator", config=config, pacing=False, process=True, lockstep_s=0.01)
    with pytest.raises(ValueError, match=r"lockstep_s must be the gait period in \(0, 1\] s, got 0"):
        make_robot(backend="emulator", config=config, pacing=False, lockstep_s=0)


@pytest.mark.parametrize("overrides, named", [
    ({"lockstep": True}, "pacing=True"),
    ({"lockstep": True, "pacing": False}, "emulator_process=True"),
    ({"lockstep": True, "pacing": False, "emulator_process": False, "backend": "sim"}, "backend='sim'"),
    ({"lockstep": "yes"}, "lockstep must be true or false, got 'yes'"),
])
def test_settings_refuse_lockstep_outside_the_in_process_unpaced_emulator(overrides: dict,
                                                                        named: str) -> None:
    with pytest.raises(ValueError, match="lockstep") as err:
        load_settings(overrides=overrides)
    assert named in str(err.value)


@pytest.mark.lockstep
def test_the_loop_in_lockstep_moves_the_servos_one_period_per_tick() -> None:
    """The emulator's clock is the loop's: after n reads it has moved exactly n periods (a lost or doubled
    step would show), the loop never waits (time_scale inf), and the gait tracks its goals."""
    with emulator_controller(pacing=False, emulator_process=False, lockstep=True) as (controller, _app):
        robot = controller.robot
        clock = robot.emulator.clock
        assert isinstance(clock, StepClock) and controller.loop.time_scale == math.inf
        period = 1.0 / controller.config.rate_hz
        lease = controller.acquire_lease("lockstep").lease_id
        controller.submit(Run(), source="test", lease_id=lease)
        wait_until(lambda: controller.snapshot().motion == "running", what="running")
        start = controller.snapshot().tick
        wait_until(lambda: controller.snapshot().tick >= start + 300, timeout_s=60.0, what="300 ticks")
        s = controller.snapshot()
        assert s.safety == "ok" and s.motion == "running", [f.message for f in s.faults]
    # The loop has stopped: every read it made moved the servos' time by one period, no more, no less.
    assert robot._reads > 300
    assert math.isclose(clock() - clock.epoch, robot._reads * period, rel_tol=0, abs_tol=1e-6)


@pytest.mark.lockstep
def test_milr_trial_lockstep_runs_a_script_and_records_that_it_did(tmp_path: Path) -> None:
    """``milr trial --lockstep`` (through the command line's own parser): the trial passes, and its
    recording says it ran in lockstep, so nobody mistakes it for a wall-clock run."""
    script = tmp_path / "short.toml"
    script.write_text('name = "short"\n[[step]]\ngait = "lateral_undulation"\nA_deg = 30\nxi = 1.1\n'
                      'omega_hz = 0.2\ncycles = 1\n')
    config = tmp_path / "robot.toml"
    config.write_text(TEST_BUS_TOML)
    out = tmp_path / "trials"
    code = main(["trial", str(script), "--lockstep", "--no-progress", "--out", str(out),
                 "--config", str(config)])
    assert code == 0
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    assert json.loads((folder / "meta.json").read_text())["verdict"] == "pass"
    with (folder / "trial.mcap").open("rb") as f:
        settings = {m.name: m.metadata for m in make_reader(f).iter_metadata()}["settings"]
    shown = (settings["lockstep"], settings["pacing"], settings["emulator_process"])
    assert shown == ("true", "false", "false")


def test_lockstep_gives_the_bus_the_slack_of_a_clock_that_stands_still() -> None:
    """In lockstep a wait on the wire costs the servos no time, so the host waits out a starved emulator
    thread (the largest margin, more retries) instead of faulting; wall-clock emulation keeps its own."""
    config = default_config()
    locked = make_robot(backend="emulator", config=config, pacing=False, lockstep_s=0.01)
    plain = make_robot(backend="emulator", config=config, pacing=False)
    try:
        assert (locked.config.bus.timeout_margin_ms, locked.config.bus.retries) == (100.0, 5)
        assert (plain.config.bus.timeout_margin_ms, plain.config.bus.retries) == (20.0, 2)
    finally:
        locked.close()
        plain.close()
