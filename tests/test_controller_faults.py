"""Faults through the emulator's fault injection: dropped motor, hardware-error alert, pulled port.
Each goes to `fault` naming the motor and the reason, telemetry keeps flowing, and the API's
reboot / reconnect / reset bring the robot back. Real MilrRobot + dynamixel-sdk + emulator."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.conftest import take_lease, wait_mode, wait_until

pytestmark = pytest.mark.integration


def _emulator(client: TestClient) -> Any:
    emu = client.app.state.controller.robot.emulator
    assert emu is not None
    return emu


def _ticks_advance(client: TestClient) -> None:
    t0 = client.get("/api/state").json()["tick"]
    wait_until(lambda: client.get("/api/state").json()["tick"] > t0 + 5, what="telemetry to keep flowing")


def test_dropped_motor_faults_naming_it_then_reset_recovers(client: TestClient) -> None:
    lease = take_lease(client)
    client.post("/api/run", headers=lease)
    wait_mode(client, "running")
    emu = _emulator(client)
    emu.faults.drop(7)
    wait_mode(client, "fault", timeout_s=10)
    # (On a loaded box an unrelated timeout may be listed first; the dropped motor must be named.)
    s = wait_until(lambda: (x := client.get("/api/state").json()) and any(
        f["motor_id"] == 7 for f in x["faults"]) and x, what="a fault naming motor 7")
    fault = next(f for f in s["faults"] if f["motor_id"] == 7)
    assert fault["code"] == "motor_timeout" and "motor 7" in fault["message"]
    # Telemetry keeps flowing; the measurement is marked stale, not passed off as fresh.
    _ticks_advance(client)
    s = client.get("/api/state").json()
    assert s["mode"] == "fault" and s["joints"]["measured_fresh"] is False
    # Motion is refused while in fault, with the reason.
    r = client.post("/api/run", headers=lease)
    assert r.status_code == 409 and "fault" in r.json()["detail"]
    # Reset while the motor is still missing fails and stays in fault.
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 409 and client.get("/api/state").json()["mode"] == "fault"
    emu.faults.restore(7)
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200, r.text
    s = wait_mode(client, "idle")
    assert s["faults"] == []
    wait_until(lambda: client.get("/api/state").json()["joints"]["measured_fresh"], what="fresh reads")
    assert client.post("/api/run", headers=lease).status_code == 202
    wait_mode(client, "running")


def test_overload_alert_faults_then_reboot_and_reset_bring_it_back(client: TestClient) -> None:
    lease = take_lease(client)
    client.post("/api/run", headers=lease)
    wait_mode(client, "running")
    emu = _emulator(client)
    emu.faults.set_hardware_error(3, 0x20)
    wait_mode(client, "fault", timeout_s=10)
    s = wait_until(lambda: (x := client.get("/api/state").json()) and any(
        f["motor_id"] == 3 for f in x["faults"]) and x, what="a fault naming motor 3")
    fault = next(f for f in s["faults"] if f["motor_id"] == 3)
    assert fault["code"] == "hardware_alert" and "0x20" in fault["message"], fault
    _ticks_advance(client)
    r = client.post("/api/motors/3/reboot", headers=lease)
    assert r.status_code == 200, r.text
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200, r.text
    s = wait_mode(client, "idle")
    assert s["faults"] == []
    s = wait_until(lambda: (x := client.get("/api/state").json())["joints"]["measured_fresh"] and x)
    assert client.post("/api/run", headers=lease).status_code == 202
    wait_mode(client, "running")


def test_reboot_of_an_unknown_motor_is_refused(client: TestClient) -> None:
    lease = take_lease(client)
    r = client.post("/api/motors/99/reboot", headers=lease)
    assert r.status_code == 404 and "99" in r.json()["detail"]


def test_pulled_port_faults_then_reconnect_and_reset(client: TestClient) -> None:
    lease = take_lease(client)
    client.post("/api/run", headers=lease)
    wait_mode(client, "running")
    emu = _emulator(client)
    emu.pull_port()
    s = wait_mode(client, "fault", timeout_s=10)
    assert s["faults"] and s["faults"][0]["code"] in ("port_lost", "motor_timeout"), s["faults"]
    _ticks_advance(client)
    # Reconnect while unplugged fails, and says so.
    r = client.post("/api/reconnect", headers=lease)
    assert r.status_code == 409
    emu.replug()
    r = client.post("/api/reconnect", headers=lease)
    assert r.status_code == 200, r.text
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200, r.text
    wait_mode(client, "idle")
    assert client.post("/api/run", headers=lease).status_code == 202
    wait_mode(client, "running")


def test_estop_then_reset_holds_the_measured_pose(client: TestClient) -> None:
    lease = take_lease(client)
    client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 30}, headers=lease)
    client.post("/api/run", headers=lease)
    wait_until(lambda: client.get("/api/state").json()["envelope"] == 1.0, what="full amplitude")
    client.post("/api/estop")
    wait_mode(client, "estop")
    emu = _emulator(client)
    # Cable torque is off on the emulated servos; the rolling bases keep theirs.
    cable_ids = client.app.state.controller.robot.config.cable_ids
    roll_ids = client.app.state.controller.robot.config.roll_ids
    wait_until(lambda: all(not emu.motors[i].torque_on for i in cable_ids), what="cable torque off")
    assert all(emu.motors[i].torque_on for i in roll_ids)
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200
    # Fresh and observable: a read taken while the cables were still slack from the torque off shows a
    # joint as unknown (None), which a loaded machine can make the first read after the reset.
    s = wait_until(lambda: (x := client.get("/api/state").json())["joints"]["measured_fresh"]
                   and None not in x["joints"]["alpha_meas_deg"] and x, what="a fresh, observable read")
    # The new hold command is the measured pose (no snap back to the last wave command).
    for a_cmd, a_meas in zip(s["joints"]["alpha_cmd_deg"], s["joints"]["alpha_meas_deg"], strict=True):
        assert abs(a_cmd - a_meas) < 5.0
    assert all(emu.motors[i].torque_on for i in cable_ids)


def test_a_bug_in_a_waited_command_answers_at_once_and_faults_naming_it(client: TestClient) -> None:
    """A non-hardware exception in reboot is a bug: the request gets it (not a 504 after the
    command timeout) and the controller faults with internal_error naming it. The exception is
    injected by replacing the robot's reboot; everything else is the real stack."""
    lease = take_lease(client)
    robot = client.app.state.controller.robot

    def broken_reboot(motor_id: int) -> None:
        raise RuntimeError(f"bug while rebooting {motor_id}")

    robot.reboot = broken_reboot
    with pytest.raises(RuntimeError, match="bug while rebooting 3"):
        client.post("/api/motors/3/reboot", headers=lease)
    s = wait_mode(client, "fault")
    assert any(f["code"] == "internal_error" and "bug while rebooting 3" in f["message"] for f in s["faults"])


def test_a_lasting_warning_is_one_entry_not_one_per_tick(controller_app: tuple[Any, Any]) -> None:
    """A subscriber that raises on every tick is logged and shown once (refreshed), so the snapshot
    every client receives does not grow by the loop rate; the loop keeps running."""
    controller, _ = controller_app

    def broken(state: Any) -> None:
        raise ValueError("watcher bug")

    unsubscribe = controller.subscribe(broken)
    try:
        t0 = controller.snapshot().tick
        wait_until(lambda: controller.snapshot().tick > t0 + 50, what="50 ticks with a broken subscriber")
        errors = [w for w in controller.snapshot().warnings if w.code == "subscriber_error"]
        assert len(errors) == 1 and "watcher bug" in errors[0].message
    finally:
        unsubscribe()


def test_estop_from_anyone_latches_during_a_transition_and_in_fault(client: TestClient) -> None:
    """The e-stop needs no lease and works in every mode: mid-transition it abandons the move, and
    in fault (a motor missing) it still turns the reachable cable motors' torque off."""
    lease = take_lease(client)
    emu = _emulator(client)
    cable_ids = client.app.state.controller.robot.config.cable_ids
    assert client.put("/api/morphology", json={"name": "sidewinding"}, headers=lease).status_code == 202
    wait_mode(client, "transitioning")
    assert client.post("/api/estop").status_code == 202
    s = wait_mode(client, "estop")
    assert s["transition"] is None and s["last_command"]["kind"] == "EStop"
    wait_until(lambda: all(not emu.motors[i].torque_on for i in cable_ids), what="cable torque off")
    assert client.post("/api/reset", headers=lease).status_code == 200
    wait_until(lambda: all(emu.motors[i].torque_on for i in cable_ids), what="cable torque back on")
    emu.faults.drop(7)
    wait_mode(client, "fault")
    assert client.post("/api/estop").status_code == 202
    wait_mode(client, "estop")
    wait_until(lambda: all(not emu.motors[i].torque_on for i in cable_ids if i != 7),
             what="torque off on every reachable cable motor")
    emu.faults.restore(7)


def test_a_command_the_api_gave_up_on_is_withdrawn_not_run_later(
    make_controller: Callable[..., tuple[Any, Any]]
) -> None:
    """A reset that the gait thread cannot reach within command_timeout_s answers 504 and is
    withdrawn: when the thread gets to it, it does not run (the robot stays e-stopped, as the 504
    said) and nothing faults. The stall is a state subscriber blocking the gait thread."""
    controller, app = make_controller(command_timeout_s=0.3)
    with TestClient(app) as client:
        lease = take_lease(client)
        assert client.post("/api/estop").status_code == 202
        wait_mode(client, "estop")
        stalled, release = threading.Event(), threading.Event()

        def stall(_state: Any) -> None:
            if not stalled.is_set():
                stalled.set()
                release.wait(30.0)

        unsubscribe = controller.subscribe(stall)
        try:
            assert stalled.wait(10.0)
            r = client.post("/api/reset", headers=lease)
            assert r.status_code == 504 and "withdrawn" in r.json()["detail"], r.text
        finally:
            release.set()
            unsubscribe()
        s = wait_until(lambda: (x := client.get("/api/state").json()) and any(
            w["code"] == "command_withdrawn" for w in x["warnings"]) and x, what="the withdrawn reset")
        assert s["mode"] == "estop" and s["faults"] == [] and s["last_command"]["kind"] == "EStop"
        # A reset that is waited for still works.
        r = client.post("/api/reset", headers=lease)
        assert r.status_code == 200 and r.json()["mode"] == "idle"
