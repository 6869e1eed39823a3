"""The body never jumps: across gait changes, omega changes, stops, transitions and a gait chosen
mid-stop, the commanded angles move by a bounded amount per tick. Emulator backend, every tick
recorded through Controller.subscribe (the gait thread's own snapshots)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from server.commands import GaitSetting, PatchGait, Run, SetGait, Stop
from server.state import State
from tests.conftest import wait_for

DEG = math.pi / 180


def _gait(name: str, **kw: float) -> SetGait:
    base = dict(A=25 * DEG, xi=1.1, omega=0.2, G=0.0, A_h=15 * DEG, A_v=25 * DEG, roll_speed=8 * DEG)
    base.update(kw)
    return SetGait(GaitSetting(name=name, **base))


def test_commanded_angles_never_jump(make_controller: Callable[..., tuple[Any, Any]]) -> None:
    controller, _ = make_controller()
    states: list[State] = []
    unsubscribe = controller.subscribe(states.append)
    lease = controller.acquire_lease("t").lease_id

    def submit(cmd: Any) -> None:
        controller.submit(cmd, source="test", lease_id=lease)

    def mode_is(mode: str) -> bool:
        return controller.snapshot().mode == mode

    submit(_gait("lateral_undulation"))
    submit(Run())
    wait_for(lambda: controller.snapshot().envelope == 1.0, what="full amplitude")
    submit(PatchGait((("omega", 0.05),)))
    submit(PatchGait((("A", 40 * DEG), ("omega", 0.15))))
    time.sleep(0.5)
    submit(_gait("twisting"))  # no morphology needed: the wave fades out, the planes start turning
    time.sleep(0.8)
    submit(_gait("lateral_undulation"))  # needs planar again (twisting turned the planes): transition
    wait_for(lambda: mode_is("transitioning"), what="the transition")
    wait_for(lambda: mode_is("running"), timeout_s=30, what="running after the transition")
    time.sleep(0.3)
    submit(Stop())
    def seen() -> str:
        snap = controller.snapshot()
        return f"mode {snap.mode}, faults {[f.message for f in snap.faults]}"

    # The stop ramp lasts ramp_s (0.3 s): a starved test thread may only look again once it is over,
    # so idle also ends the wait; the subscriber's record below must still contain "stopping".
    wait_for(lambda: controller.snapshot().mode in ("stopping", "idle"), what=lambda: f"stopping ({seen()})")
    submit(_gait("rolling"))  # chosen mid-stop: must not reshape the wave while it stops
    wait_for(lambda: mode_is("idle"), timeout_s=10, what=lambda: f"idle ({seen()})")
    unsubscribe()

    alpha = np.array([s.joints.alpha_cmd_deg for s in states]) * DEG
    beta = np.array([s.joints.beta_cmd_deg for s in states]) * DEG
    ticks = np.array([s.tick for s in states])
    gaps = np.maximum(np.diff(ticks), 1)
    dt = 1.0 / controller.config.rate_hz
    # Largest honest step per tick: the wave (A 2 pi omega), the start/stop ramp (2A / ramp_s) and
    # the transition's bend rate, with a factor 2 of slack. A shape switch would be ~2A at once.
    bound = 2 * (40 * DEG * 2 * math.pi * 0.2 + 2 * 40 * DEG / controller.config.ramp_s + 3.0) * dt
    step_a = np.abs(np.diff(alpha, axis=0)).max(axis=1) / gaps
    assert step_a.max() < bound, (step_a.max(), bound, int(step_a.argmax()))
    # Plane angles change only at the rolling bases' speed (transition or twisting).
    step_b = np.abs(np.diff(beta, axis=0)).max(axis=1) / gaps
    i = int(step_b.argmax())
    around = [(s.tick, s.mode, s.gait_effective.name, s.joints.beta_cmd_deg) for s in states[i - 1:i + 3]]
    assert step_b.max() < 2 * (5 * 8 * DEG + 1.0) * dt, around
    # The run really covered what it claims.
    modes = {s.mode for s in states}
    assert {"running", "transitioning", "stopping", "idle"} <= modes
    assert {s.gait_effective.name for s in states} >= {"lateral_undulation", "twisting"}
