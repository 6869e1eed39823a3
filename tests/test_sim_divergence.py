"""A twin whose physics blows up is a named fault, reconnect then reset recover it, and no call of the sim
backend can hang the gait thread (issue 19, item 7).

The console tests run the app built by ``server.app.build`` on the MuJoCo twin behind a real uvicorn, with
the real gait thread; a hang is a failure (a ``wait_until`` deadline and a thread join with a timeout),
never a stuck suite. No legal arena blows the physics up (that is what the arena bounds are for), so two
tests stand in for a blow-up: one writes an absurd joint speed into the twin's state on the gait thread (a
state subscriber runs there, between ticks), one builds a world whose friction skipped the Arena's checks.
"""

from __future__ import annotations

import logging
import math
import threading
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from hardware.arenas import Arena
from hardware.config import default_config
from hardware.errors import HardwareError
from hardware.sim import SimRobot
from hardware.sim.robot import INTERRUPT_EVERY_STEPS, MAX_CATCH_UP_S, SimDivergedError
from tests.conftest import emulator_controller, live_server, take_lease, wait_until

pytestmark = pytest.mark.integration

CFG = default_config()


def _gait_thread_ends(controller: Any, console_exit: Any) -> None:
    """Leave the console's context and check that the gait thread really ended (within the join's 10 s)."""
    thread = controller._thread
    console_exit()
    assert thread is not None
    thread.join(timeout=10.0)
    assert not thread.is_alive(), "the gait thread did not end: it is stuck in a backend call"


def _ticks_go_on(http: httpx.Client) -> dict[str, Any]:
    start = http.get("/api/state").json()["tick"]
    return wait_until(lambda: (s := http.get("/api/state").json())["tick"] > start + 5 and s,
                      what="the gait thread to tick on")


def test_the_issue_sequence_friction_1e308_then_reconnect_reset_estop_leaves_the_gait_thread_live() -> None:
    """The issue's steps in order: an absurd friction, the documented recovery, then E-STOP, which must be
    applied (the old twin took the friction, blew up, and its gait thread stepped for ever)."""
    cm = emulator_controller(backend="sim")
    controller, app = cm.__enter__()
    try:
        with live_server(app) as url, httpx.Client(base_url=url, timeout=30) as http:
            lease = take_lease(http)
            put = http.put("/api/arena", json={"kind": "flat", "friction": 1e308}, headers=lease)
            reconnect = http.post("/api/reconnect", headers=lease)
            reset = http.post("/api/reset", headers=lease)
            assert http.post("/api/estop").status_code == 202
            s = wait_until(lambda: (st := http.get("/api/state").json())["safety"] == "estop" and st,
                           what="the e-stop to be applied by the gait thread")
            assert s["estop_confirmed"] is True
            _ticks_go_on(http)
            # The friction was refused before anything was built, naming the field, the bound and the value.
            assert put.status_code == 422, put.text
            error = put.json()["errors"][0]
            assert error["field"] == "friction"
            assert "arena.friction must be a number in [0.01, 2]" in error["message"]
            assert "1e+308" in error["message"]
            assert http.get("/api/arena").json()["friction"] == Arena().friction
            # Reconnect (idle, healthy) rebuilt a clean world; reset had nothing to recover from.
            assert reconnect.status_code == 200, reconnect.text
            assert reset.status_code == 409 and "reset" in reset.json()["detail"].lower(), reset.text
    finally:
        _gait_thread_ends(controller, lambda: cm.__exit__(None, None, None))


def test_a_blown_up_world_is_a_named_fault_and_reconnect_then_reset_recover_it() -> None:
    cm = emulator_controller(backend="sim")
    controller, app = cm.__enter__()
    try:
        robot = controller.robot
        bend2 = robot.model.joint("bend2").dofadr[0]
        blown: list[bool] = []

        def blow_up(state: Any) -> None:  # on the gait thread, between ticks: no race with the stepping
            # Not before 1 s of physics: the rebuilt world's clock, read a few ticks after the reconnect,
            # must be behind the broken one's even when a loaded machine takes a while to answer.
            if not blown and state.world is not None and state.world.sim_time_s >= 1.0:
                robot.data.qvel[bend2] = 5e3  # rad/s: what a step that blows up produces
                blown.append(True)

        with live_server(app) as url, httpx.Client(base_url=url, timeout=30) as http:
            lease = take_lease(http)
            unsubscribe = controller.subscribe(blow_up)
            s = wait_until(lambda: (st := http.get("/api/state").json())["faults"] and st,
                           what="the blow-up to be a fault")
            unsubscribe()
            fault = s["faults"][0]
            assert fault["code"] == "sim_diverged", fault
            assert fault["message"].startswith("physics diverged: a speed of 5e+03 at joint 'bend2'"), fault
            assert "reconnect to rebuild the world, then reset" in fault["message"]
            assert s["safety"] == "fault" and s["mode"] == "fault"
            # Telemetry flows and the e-stop is applied while the world is broken.
            assert http.post("/api/estop").status_code == 202
            wait_until(lambda: http.get("/api/state").json()["safety"] == "estop", what="the e-stop")
            broken_t = http.get("/api/state").json()["world"]["sim_time_s"]
            assert robot.diverged is not None

            # Reconnect: a clean world (time restarts at the start pose); the fault stays until reset.
            r = http.post("/api/reconnect", headers=lease)
            assert r.status_code == 200, r.text
            assert robot.diverged is None
            s = _ticks_go_on(http)
            assert s["world"]["sim_time_s"] < broken_t
            assert max(abs(a) for a in s["world"]["alpha_true_deg"]) < 1.0
            assert all(math.isfinite(x) for x in s["world"]["com_m"])
            # Reset: the e-stop and the fault are cleared, the body held where it is.
            r = http.post("/api/reset", headers=lease)
            assert r.status_code == 200, r.text
            s = _ticks_go_on(http)
            assert s["safety"] == "ok" and s["mode"] == "idle" and s["faults"] == []
            # And it moves again.
            assert http.post("/api/run", headers=lease).status_code == 202
            wait_until(lambda: http.get("/api/state").json()["motion"] == "running", what="running")
            http.post("/api/stop")
    finally:
        _gait_thread_ends(controller, lambda: cm.__exit__(None, None, None))


def _in_thread(fn: Any) -> list[Any]:
    """Run ``fn`` on a thread and join it with a deadline: a hang fails the test instead of the suite."""
    out: list[Any] = []

    def run() -> None:
        try:
            out.append(fn())
        except Exception as exc:
            out.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout=30.0)
    assert not thread.is_alive(), "the sim backend call did not return: an unbounded loop"
    return out


def _runaway_world() -> Arena:
    arena = Arena()
    object.__setattr__(arena, "friction", 1e308)  # past the Arena's own check: a world that blows up at once
    return arena


@pytest.mark.parametrize("lockstep_s", [0.01, None])
def test_a_world_that_blows_up_at_every_step_faults_in_bounded_time(lockstep_s: float | None) -> None:
    robot = SimRobot(CFG, arena=_runaway_world(), lockstep_s=lockstep_s)
    (connected,) = _in_thread(robot.connect)
    assert isinstance(connected, SimDivergedError), connected
    assert isinstance(connected, HardwareError) and connected.code == "sim_diverged"
    assert str(connected).startswith("physics diverged: ")
    assert connected.attempted == "settle the start pose"


def test_once_diverged_every_read_faults_at_once_until_reconnect_rebuilds_the_world() -> None:
    robot = SimRobot(CFG, lockstep_s=0.01)
    robot.connect()
    robot.read()
    robot.data.qvel[robot.model.joint("roll1").dofadr[0]] = float("nan")
    first, second = _in_thread(robot.read), _in_thread(robot.read)
    assert isinstance(first[0], SimDivergedError) and isinstance(second[0], SimDivergedError)
    assert str(first[0]) == str(second[0])  # one fault, not a new one every retry
    assert "non-finite velocity at joint 'roll1'" in str(first[0])
    t = robot.data.time
    _in_thread(robot.read)
    assert robot.data.time == t  # a blown-up world is not stepped any further
    robot.reconnect()
    s = robot.read()
    assert s.world is not None and s.world.sim_time_s == pytest.approx(0.01)
    assert np.all(np.isfinite(robot.data.qpos)) and robot.diverged is None


class _Clock:
    def __init__(self) -> None:
        self.now = 10.0

    def __call__(self) -> float:
        return self.now


def test_a_long_catch_up_read_is_bounded_and_lets_an_estop_cut_in() -> None:
    clock = _Clock()
    robot = SimRobot(CFG, clock=clock)
    robot.connect()
    calls: list[float] = []

    def hook() -> None:  # the gait loop's e-stop check, as GaitLoop.connect installs it
        calls.append(robot.data.time)
        if len(calls) == 1:
            robot.estop()

    robot.interrupt_with(hook)
    clock.now += 1000.0  # a stalled server: 1000 s of physics due
    s = robot.read()
    assert s.world is not None and s.world.sim_time_s == pytest.approx(MAX_CATCH_UP_S, abs=0.003)
    steps = round(MAX_CATCH_UP_S / robot.model.opt.timestep)
    assert len(calls) == (steps - 1) // INTERRUPT_EVERY_STEPS
    # The hook ran after the first 10 ms of physics; the cables went limp then, not after the whole read.
    assert calls[0] == pytest.approx(INTERRUPT_EVERY_STEPS * robot.model.opt.timestep, abs=1e-9)
    assert robot.estopped and max(s.load_left + s.load_right) == 0.0
    robot.interrupt_with(None)
    clock.now += 0.01
    robot.read()
    assert len(calls) == (steps - 1) // INTERRUPT_EVERY_STEPS


@pytest.mark.parametrize("lockstep_s", [0.0, -1.0, 1.5, math.inf, math.nan, True])
def test_a_lockstep_period_outside_its_bound_is_refused(lockstep_s: float) -> None:
    with pytest.raises(ValueError, match=r"lockstep_s must be a number in \(0, 1\] s .* got "):
        SimRobot(CFG, lockstep_s=lockstep_s)


def test_a_mujoco_instability_warning_is_a_fault_and_goes_to_the_log_not_to_a_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.chdir(tmp_path)
    robot = SimRobot(CFG, lockstep_s=0.01)
    robot.connect()
    robot.data.qpos[0] = 1e11  # the head 1e8 km away, at rest: only MuJoCo's own check (1e10) sees it
    with caplog.at_level(logging.WARNING, logger="hardware.sim.robot"), \
            pytest.raises(SimDivergedError, match=r"^physics diverged: MuJoCo found a nan, inf or huge qpos "
                                                  r"at joint 'root' \(unstable\)"):
        robot.read()
    assert any(r.getMessage().startswith("MuJoCo: Nan, Inf or huge value in QPOS") for r in caplog.records)
    assert list(tmp_path.iterdir()) == []  # MuJoCo's own handler would have written MUJOCO_LOG.TXT here
