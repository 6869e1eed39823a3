"""A starved gait thread trips the servos' Bus Watchdog: the controller shows `fault` with code
`bus_watchdog` naming the motor, and POST /api/reset re-arms the watchdog so the robot follows again.
Real MilrRobot + dynamixel-sdk + emulator; the stall is a state subscriber that blocks the gait thread
(subscribers run on it), which is exactly how a starved or stuck loop silences the bus."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.core.commands import Run
from tests.conftest import TEST_BUS_TOML, take_lease, wait_mode, wait_until

pytestmark = pytest.mark.integration


def _stall_gait_thread_until_watchdog_fires(controller: Any, emu: Any) -> None:
    """Block the gait thread once, until every servo's watchdog has fired (bounded)."""
    stalled = threading.Event()
    done = threading.Event()

    def stall(_state: Any) -> None:
        if stalled.is_set():
            return
        stalled.set()
        try:
            # Polls the emulator's registers directly: nothing goes over the bus meanwhile.
            wait_until(lambda: all(m.read_item("Bus_Watchdog") == -1 for m in emu.motors.values()),
                     timeout_s=30.0, what="every servo's Bus Watchdog to fire")
        finally:
            done.set()

    unsubscribe = controller.subscribe(stall)
    try:
        assert done.wait(40.0), "the gait thread never ran the stalling subscriber"
    finally:
        unsubscribe()


def test_starved_gait_thread_faults_with_bus_watchdog_then_reset_rearms(client: TestClient) -> None:
    controller = client.app.state.controller
    emu = controller.robot.emulator
    assert emu is not None
    lease = take_lease(client)
    assert client.post("/api/run", headers=lease).status_code == 202
    wait_mode(client, "running")

    _stall_gait_thread_until_watchdog_fires(controller, emu)
    s = wait_mode(client, "fault", timeout_s=15)
    s = wait_until(lambda: (x := client.get("/api/state").json()) and any(
        f["code"] == "bus_watchdog" for f in x["faults"]) and x, what="a bus_watchdog fault")
    fault = next(f for f in s["faults"] if f["code"] == "bus_watchdog")
    mid = fault["motor_id"]
    assert mid in controller.robot.config.all_ids
    assert f"motor {mid}" in fault["message"] and "Bus Watchdog" in fault["message"], fault
    assert "2000 ms" in fault["message"], fault  # the test stack's watchdog (tests/conftest.py)
    # While in fault the servos still refuse goals: the watchdog stays fired until the reset.
    assert emu.motors[mid].watchdog_fired

    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200, r.text
    s = wait_mode(client, "idle")
    assert s["faults"] == []
    assert all(m.read_item("Bus_Watchdog") == 100 and not m.watchdog_fired for m in emu.motors.values())
    # The robot follows goals again: a running wave moves the cable motors.
    cable = controller.robot.config.cable_left_ids[0]
    start = emu.motors[cable].read_item("Present_Position")
    assert client.post("/api/run", headers=lease).status_code == 202
    wait_mode(client, "running")
    wait_until(lambda: abs(emu.motors[cable].read_item("Present_Position") - start) > 20,
             timeout_s=15, what=f"motor {cable} to follow the running gait")
    assert client.get("/api/state").json()["mode"] == "running"


def test_a_motor_its_watchdog_stopped_is_a_bus_watchdog_fault_not_a_tracking_one(
        make_controller: Callable[..., tuple[Any, Any]], tmp_path: Path) -> None:
    # No health rotation at all: the fired watchdog can only be found when a motor stops following. The
    # rotation reads 98 only every 60 reads (0.6 s at 100 Hz, longer on a loaded machine), so without
    # this the tracking monitor's 0.5 s could name the symptom first, on any machine.
    config = tmp_path / "robot.toml"
    config.write_text(TEST_BUS_TOML + "health_every = 0\n")
    controller, _ = make_controller(config_path=config)
    emu = controller.robot.emulator
    lease = controller.acquire_lease("test")
    controller.submit(Run(), source="test", lease_id=lease.lease_id)
    wait_until(lambda: controller.snapshot().motion == "running", what="running")

    _stall_gait_thread_until_watchdog_fires(controller, emu)
    state = wait_until(lambda: (s := controller.snapshot()).safety == "fault" and s, timeout_s=15,
                       what="a fault")
    assert [f.code for f in state.faults] == ["bus_watchdog"], state.faults
    fault = state.faults[0]
    assert f"motor {fault.motor_id}" in fault.message and "Bus Watchdog fired" in fault.message, fault
    assert "Bus Watchdog check (98)" in fault.message, fault  # what was attempted
