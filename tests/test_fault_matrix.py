"""Every injected fault in every mode (tests/fault_matrix.py): the resulting mode and safety state, the
message naming the motor, telemetry that keeps flowing, and the documented recovery back to a robot that
runs. Real MilrRobot + dynamixel-sdk + the Protocol 2.0 emulator on a pty; faults through the emulator."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.conftest import take_lease, wait_mode, wait_until
from tests.fault_matrix import FAULTS, MODES, MOTOR, Fault, table

pytestmark = pytest.mark.integration

TRANSITION_BETA = [90.0, -90.0, 90.0, -90.0, 90.0]  # seconds of rolling behind the worm gears
STALL_S = 2.6  # longer than the suite's 2 s Bus Watchdog (tests/conftest.py TEST_BUS_TOML)


def _state(client: TestClient) -> dict[str, Any]:
    return client.get("/api/state").json()


def _enter(client: TestClient, lease: dict[str, str], mode: str) -> None:
    if mode == "running":
        assert client.post("/api/run", headers=lease).status_code == 202
    elif mode == "transitioning":
        r = client.put("/api/morphology", json={"beta_deg": TRANSITION_BETA}, headers=lease)
        assert r.status_code == 202, r.text
    elif mode == "stopping":
        assert client.post("/api/run", headers=lease).status_code == 202
        wait_mode(client, "running")
        wait_until(lambda: _state(client)["envelope"] > 0.2, what="the wave to ramp in")
        assert client.post("/api/stop").status_code == 202
    elif mode == "estop":
        assert client.post("/api/estop").status_code == 202
    if mode != "idle":
        wait_mode(client, mode)


def _stall_gait_thread(controller: Any) -> None:
    """Block the gait thread (a state subscriber that sleeps once) for longer than the Bus Watchdog."""
    stalled, done = threading.Event(), threading.Event()

    def stall(_state: Any) -> None:
        if not stalled.is_set():
            stalled.set()
            done.wait(STALL_S)  # the injected stall itself, not a timing assertion

    unsubscribe = controller.subscribe(stall)
    try:
        assert stalled.wait(10.0), "the gait thread never reached the stalling subscriber"
    finally:
        unsubscribe()


def _inject(fault: Fault, client: TestClient, controller: Any, lease: dict[str, str]) -> Any:
    emu = controller.robot.emulator
    if fault.key == "drop":
        emu.faults.drop(MOTOR)
    elif fault.key == "crc":
        emu.faults.corrupt_crc_every(1)
    elif fault.key == "overload":
        emu.faults.set_hardware_error(MOTOR, 0x20)
    elif fault.key == "port":
        emu.pull_port()
    elif fault.key == "latency":
        emu.latency_s = 0.2
    elif fault.key == "reboot":
        return client.post(f"/api/motors/{MOTOR}/reboot", headers=lease)
    elif fault.key == "stall":
        _stall_gait_thread(controller)
    return None


def _recover(fault: Fault, client: TestClient, controller: Any, lease: dict[str, str]) -> None:
    emu = controller.robot.emulator
    if fault.key == "drop":
        emu.faults.restore(MOTOR)
    elif fault.key == "crc":
        emu.faults.corrupt_crc_every(0)
    elif fault.key == "overload":
        r = client.post(f"/api/motors/{MOTOR}/reboot", headers=lease)
        assert r.status_code == 200, r.text
    elif fault.key == "port":
        emu.replug()
        r = client.post("/api/reconnect", headers=lease)
        assert r.status_code == 200, r.text
    elif fault.key == "latency":
        emu.latency_s = 0.0
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200, r.text


def _reported(fault: Fault, s: dict[str, Any]) -> bool:
    hits = [f for f in s["faults"] if f["code"] in fault.codes]
    if fault.names_motor:
        hits = [f for f in hits if f["motor_id"] == MOTOR and f"motor {MOTOR}" in f["message"]]
    return bool(hits)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("fault", FAULTS, ids=lambda f: f.key)
def test_fault_in_every_mode(
    make_controller: Callable[..., tuple[Any, Any]], fault: Fault, mode: str
) -> None:
    controller, app = make_controller(ramp_s=4.0)  # a controlled stop lasts long enough to fault in it
    with TestClient(app) as client:
        lease = take_lease(client)
        _enter(client, lease, mode)
        answer = _inject(fault, client, controller, lease)
        if fault.moving_refused and mode in ("running", "transitioning", "stopping"):
            assert answer is not None and answer.status_code == 409, answer
            assert "stop" in answer.json()["detail"]
            s = _state(client)
            assert s["safety"] == "ok" and s["faults"] == []
            return
        if answer is not None:
            assert answer.status_code == 200, answer.text
        want_safety = "estop" if mode == "estop" else "fault"
        if mode == "estop" and fault.silent_in_estop:
            s = _state(client)
            assert s["safety"] == "estop" and not any(f["code"] in fault.codes for f in s["faults"])
        else:
            s = wait_until(
                lambda: (x := _state(client))["safety"] == want_safety and _reported(fault, x) and x,
                timeout_s=15, what=lambda: f"{fault.key} reported in {mode}: {_state(client)}",
            )
            assert s["mode"] == want_safety and s["motion"] == "idle"
        # Telemetry keeps flowing.
        tick = s["tick"]
        wait_until(lambda: _state(client)["tick"] > tick + 5, what="ticks to keep coming")
        # The documented recovery brings back a robot that runs.
        _recover(fault, client, controller, lease)
        s = wait_mode(client, "idle")
        assert s["safety"] == "ok" and s["faults"] == []
        assert client.post("/api/run", headers=lease).status_code == 202
        wait_mode(client, "running")


def test_the_reliability_doc_shows_this_matrix() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "reliability.md").read_text()
    assert table() in doc, "regenerate the table: python -m tests.fault_matrix"
