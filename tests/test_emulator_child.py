"""The default emulator backend runs the emulated bus in a child process (``milr emulate`` on a pty, as a
U2D2 would be): it starts with the console, stops with it, dies with it, and its crash is a lost port."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest

from hardware.emulator import EmulatorProcess
from server.app import build
from server.settings import load_settings
from tests.conftest import wait_until

pytestmark = pytest.mark.integration


def _console():
    return build(load_settings(overrides={"deadman_s": 0.0}), scene=False)


def test_default_backend_runs_the_emulator_in_a_child_that_stops_with_the_console() -> None:
    console = _console()
    emulator = console.controller.robot.emulator
    assert isinstance(emulator, EmulatorProcess)
    child = psutil.Process(emulator.proc.pid)
    assert child.ppid() == os.getpid()
    assert emulator.stable_path and os.path.exists(emulator.stable_path)
    console.start()
    try:
        wait_until(lambda: console.controller.snapshot().joints.measured_fresh, timeout_s=10.0)
        assert console.controller.snapshot().safety == "ok"
    finally:
        console.stop()
    wait_until(lambda: not child.is_running() or child.status() == psutil.STATUS_ZOMBIE, timeout_s=10.0)


def test_a_crashed_emulator_child_is_a_port_lost_fault_and_telemetry_keeps_flowing() -> None:
    console = _console()
    console.start()
    try:
        wait_until(lambda: console.controller.snapshot().joints.measured_fresh, timeout_s=10.0)
        os.kill(console.controller.robot.emulator.proc.pid, signal.SIGKILL)
        state = wait_until(lambda: (s := console.controller.snapshot()).safety == "fault" and s,
                           timeout_s=10.0)
        assert any(f.code == "port_lost" for f in state.faults), state.faults
        tick = state.tick
        wait_until(lambda: console.controller.snapshot().tick > tick + 5, timeout_s=5.0)
    finally:
        console.stop()


def test_the_emulator_child_dies_with_a_killed_server() -> None:
    # The "server" here is a python process that builds the console and waits; SIGKILL gives it no
    # chance to stop its child, so only the child's parent-death signal can.
    script = textwrap.dedent("""
        import sys, time
        from server.app import build
        from server.settings import load_settings
        console = build(load_settings(), scene=False)
        print(console.controller.robot.emulator.proc.pid, flush=True)
        time.sleep(60)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                              cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        assert parent.stdout is not None
        child = psutil.Process(int(parent.stdout.readline()))
        assert child.is_running()
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and child.is_running() and child.status() != psutil.STATUS_ZOMBIE:
            time.sleep(0.05)
        assert not child.is_running() or child.status() == psutil.STATUS_ZOMBIE
    finally:
        if parent.poll() is None:
            parent.kill()
