"""The headless runner: a checked :class:`~server.trials.script.TrialScript` played on a started Controller.

Every command goes through ``Controller.submit(..., source="script")``, like any front end. A gait step
counts only full-amplitude cycles: from the moment the wave runs at its commanded parameters (no
transition, the start envelope at 1, the slew limiter arrived), by the phase the gait thread reports, so
ten cycles are ten periods of the commanded wave whatever the transitions and ramps cost before them.
Time is the gait loop's (``State.t``); the wall clock only bounds how long the runner waits for the
robot to get somewhere (``settle_timeout_s``). A tqdm bar per step shows the step, the cycle and the
elapsed time.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any

import kinematics as kin
from server.core import Controller, PatchGait, Run, SetGait, SetMorphology, State, Stop
from server.trials.script import (
    ComplianceStep,
    GaitStep,
    MorphologyStep,
    Step,
    StopStep,
    TrialScript,
    WaitStep,
    describe,
)

SOURCE = "script"
"""The command source every scripted command carries (``State.last_command.source``)."""
_TAU = 2.0 * math.pi
_PARAMS = ("A", "A_h", "A_v", "xi", "omega", "roll_speed", "offset")


class TrialAborted(RuntimeError):  # noqa: N818 (an outcome of the trial, like Rejected)
    """The robot could not carry on with the script (a fault, an e-stop, a transition that gave up)."""


def _close(a: Any, b: Any, tol: float = 1e-6) -> bool:
    if isinstance(a, tuple) or isinstance(b, tuple):
        aa = a if isinstance(a, tuple) else (a,) * len(b)
        bb = b if isinstance(b, tuple) else (b,) * len(aa)
        return len(aa) == len(bb) and all(abs(x - y) <= tol for x, y in zip(aa, bb, strict=True))
    return bool(abs(a - b) <= tol)


def at_target(state: State, target: kin.GaitParams) -> bool:
    """The wave runs at ``target``: running, no transition, full envelope, every ramp arrived."""
    eff = state.gait_effective
    return (state.motion == "running" and state.transition is None and state.envelope >= 1.0 - 1e-9
            and state.gait == target and eff.name == target.name
            and all(_close(getattr(eff, p), getattr(target, p)) for p in _PARAMS)
            and _close(eff.G, target.G))


class _Watch:
    """Subscribed to the controller: the latest State, and the full-amplitude cycles and seconds since
    :meth:`arm` (called on the gait thread; it only does arithmetic under its lock)."""

    def __init__(self) -> None:
        # Guards everything below: written by the gait thread, read by the runner.
        self._lock = threading.Lock()
        self._last: State | None = None
        self._target: kin.GaitParams | None = None
        self._cycles = 0.0
        self._seconds = 0.0

    def __call__(self, state: State) -> None:
        with self._lock:
            prev, self._last = self._last, state
            target = self._target
            if target is None or prev is None or not (at_target(prev, target) and at_target(state, target)):
                return
            d = (state.phase_rad - prev.phase_rad + math.pi) % _TAU - math.pi
            self._cycles += abs(d) / _TAU
            self._seconds += max(0.0, state.t - prev.t)

    def arm(self, target: kin.GaitParams | None) -> None:
        """Count from now what runs at ``target`` (None: stop counting)."""
        with self._lock:
            self._target, self._cycles, self._seconds = target, 0.0, 0.0

    @property
    def last(self) -> State | None:
        with self._lock:
            return self._last

    def progress(self) -> tuple[float, float]:
        """(cycles, seconds) at the target since :meth:`arm`."""
        with self._lock:
            return self._cycles, self._seconds


@dataclass
class _Bar:
    """One step's progress bar (tqdm), or nothing when progress is off."""

    bar: Any
    started: float

    def show(self, n: float, status: str, trial_s: float) -> None:
        if self.bar is None:
            return
        n = min(n, self.bar.total) if self.bar.total else n
        self.bar.set_postfix_str(f"{status}, trial {_clock(trial_s)}", refresh=False)
        self.bar.update(n - self.bar.n)  # redraws at most every mininterval

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    return f"{m:02d}:{s:02d}"


class ScriptRunner:
    """Plays a script on ``controller`` (started, with ``lease_id`` held). Not reusable."""

    def __init__(self, controller: Controller, script: TrialScript, *, lease_id: str, progress: bool = True,
                 out: IO[str] | None = None, settle_timeout_s: float = 120.0, poll_s: float = 0.05) -> None:
        self.controller = controller
        self.script = script
        self.lease_id = lease_id
        self.progress = progress
        self.out = out or sys.stderr
        self.settle_timeout_s = settle_timeout_s
        """Longest wait for the robot to reach a step's state (a transition, a ramp), wall-clock s."""
        self.poll_s = poll_s
        self.step_number = 0
        """The step being run (1-based; 0 before the first)."""
        self._watch = _Watch()
        self._t0: float | None = None

    # ------------------------------------------------------------------ the whole script

    def run(self) -> None:
        """Run every step, then a controlled stop. Raises TrialAborted when the robot cannot carry on;
        KeyboardInterrupt passes through (the caller stops the robot, see :meth:`stop`)."""
        unsubscribe = self.controller.subscribe(self._watch)
        try:
            self._wait(lambda s: s, "the first state")
            for number, step in enumerate(self.script.steps, start=1):
                self.step_number = number
                self._run_step(number, step)
            self.step_number = 0
            self.stop()
        finally:
            unsubscribe()

    def stop(self, *, timeout_s: float | None = None) -> State:
        """Controlled stop (never refused) and wait for idle; returns the last State."""
        self.controller.submit(Stop(), source=SOURCE)
        cfg = self.controller.config
        limit = timeout_s if timeout_s is not None else cfg.ramp_s + self.settle_timeout_s
        deadline = time.monotonic() + limit
        while True:
            state = self.controller.snapshot()
            if state.motion == "idle" or state.safety != "ok" or time.monotonic() > deadline:
                return state
            time.sleep(self.poll_s)

    # ------------------------------------------------------------------ steps

    def _submit(self, command: Any) -> int:
        return self.controller.submit(command, source=SOURCE, lease_id=self.lease_id)

    def _run_step(self, number: int, step: Step) -> None:
        label = f"step {number}/{len(self.script.steps)} {describe(step)}"
        if isinstance(step, GaitStep):
            self._submit(SetGait(step.gait, transition=step.transition))
            seq = self._submit(Run(transition=step.transition))
            self._hold(label, step.gait, seq, cycles=step.cycles, seconds=step.seconds)
        elif isinstance(step, ComplianceStep):
            state = self._state()
            target = _with_G(state.gait, step.G)
            seq = self._submit(PatchGait((("G", step.G),)))
            if state.motion == "running" or step.cycles is not None:
                self._hold(label, target, seq, cycles=step.cycles, seconds=step.seconds or 0.0)
            else:  # idle: the target changes, nothing moves; hold means wait
                self._applied(seq, label)
                if step.seconds:
                    self._pause(label, step.seconds)
        elif isinstance(step, MorphologyStep):
            self._morph(label, step, self._submit(SetMorphology(step.name, step.beta, step.transition)))
        elif isinstance(step, WaitStep):
            self._pause(label, step.seconds)
        elif isinstance(step, StopStep):
            state = self.stop()
            self._check(state, label)
            if state.motion != "idle":
                raise TrialAborted(f"{label}: the robot did not come to rest ({self._why(state)})")
        else:  # pragma: no cover - the script parser makes only the four kinds
            raise TypeError(f"unknown step {step!r}")

    def _hold(self, label: str, target: kin.GaitParams, seq: int, *, cycles: float | None,
              seconds: float | None) -> None:
        """Wait until the wave runs at ``target``, then for ``cycles`` or ``seconds`` of it."""
        self._watch.arm(target)
        unit, total = ("cycle", cycles) if cycles is not None else ("s", seconds or 0.0)
        bar = self._bar(label, total, unit)
        deadline = time.monotonic() + self.settle_timeout_s
        try:
            while True:
                state = self._state()
                self._check(state, label)
                done_cycles, done_s = self._watch.progress()
                done = done_cycles if cycles is not None else done_s
                applied = state.last_command is not None and state.last_command.id >= seq
                settled = at_target(state, target)
                if applied and not settled:
                    if state.motion == "idle" and state.transition is None:
                        raise TrialAborted(f"{label}: the robot stopped before the gait ran "
                                           f"({self._why(state)})")
                    if done == 0 and time.monotonic() > deadline:
                        raise TrialAborted(f"{label}: the gait did not reach its commanded parameters within "
                                           f"{self.settle_timeout_s:g} s (motion {state.motion})")
                bar.show(done, self._status(state, settled), self._trial_s(state))
                if done >= total - 1e-9 and (settled or total == 0):
                    return
                time.sleep(self.poll_s)
        finally:
            self._watch.arm(None)
            bar.close()

    def _morph(self, label: str, step: MorphologyStep, seq: int) -> None:
        state = self._applied(seq, label)
        bar = self._bar(label, 1.0, "transition")
        deadline = time.monotonic() + self.settle_timeout_s
        try:
            while state.transition is not None or state.motion == "transitioning":
                self._check(state, label)
                tr = state.transition
                share = tr.elapsed_s / tr.duration_s if tr is not None and tr.duration_s > 0 else 0.0
                bar.show(share, f"transition {tr.phase if tr else ''}".strip(), self._trial_s(state))
                if time.monotonic() > deadline:
                    raise TrialAborted(f"{label}: the transition did not finish within "
                                       f"{self.settle_timeout_s:g} s")
                time.sleep(self.poll_s)
                state = self._state()
            self._check(state, label)
            if not all(abs(math.remainder(a - b, _TAU)) < 1e-6
                       for a, b in zip(state.morphology.beta, step.beta, strict=True)):
                raise TrialAborted(f"{label}: the transition ended short of the planes ({self._why(state)})")
            bar.show(1.0, "done", self._trial_s(state))
        finally:
            bar.close()

    def _pause(self, label: str, seconds: float) -> None:
        state = self._state()
        t0 = state.t
        bar = self._bar(label, seconds, "s")
        try:
            while state.t - t0 < seconds:
                self._check(state, label)
                bar.show(state.t - t0, state.motion, self._trial_s(state))
                time.sleep(self.poll_s)
                state = self._state()
            bar.show(seconds, state.motion, self._trial_s(state))
        finally:
            bar.close()

    # ------------------------------------------------------------------ helpers

    def _state(self) -> State:
        self.controller.heartbeat(self.lease_id)  # no deadman in a script, but a live holder all the same
        return self.controller.snapshot()

    def _wait(self, predicate: Callable[[State], Any], what: str) -> State:
        deadline = time.monotonic() + self.settle_timeout_s
        while True:
            state = self._state()
            if predicate(state):
                return state
            if time.monotonic() > deadline:
                raise TrialAborted(f"timed out after {self.settle_timeout_s:g} s waiting for {what}")
            time.sleep(self.poll_s)

    def _applied(self, seq: int, label: str) -> State:
        def applied(s: State) -> bool:
            self._check(s, label)
            return s.last_command is not None and s.last_command.id >= seq

        return self._wait(applied, f"{label} to be applied")

    def _check(self, state: State, label: str) -> None:
        if state.safety != "ok":
            raise TrialAborted(f"{label}: the robot is in {state.safety}: {self._why(state)}")

    @staticmethod
    def _why(state: State) -> str:
        issues = [f"{i.code}: {i.message}" for i in (*state.faults, *state.warnings)]
        return "; ".join(issues) or "no fault or warning reported"

    @staticmethod
    def _status(state: State, settled: bool) -> str:
        if settled:
            return "running"
        if state.transition is not None:
            return f"transition {state.transition.phase}"
        return "ramping" if state.motion == "running" else state.motion

    def _trial_s(self, state: State) -> float:
        if self._t0 is None:
            self._t0 = state.t
        return state.t - self._t0

    def _bar(self, label: str, total: float, unit: str) -> _Bar:
        if not self.progress:
            return _Bar(None, time.monotonic())
        from tqdm import tqdm

        bar = tqdm(total=total, desc=label, unit=unit, file=self.out, leave=True, mininterval=0.5,
                   bar_format="{desc}: {percentage:3.0f}%|{bar:20}| {n:.2f}/{total:g} {unit} "
                              "[{elapsed}{postfix}]")
        return _Bar(bar, time.monotonic())


def _with_G(gait: kin.GaitParams, G: float | tuple[float, ...]) -> kin.GaitParams:
    from dataclasses import replace

    return replace(gait, G=G)


def run_script(controller: Controller, script: TrialScript, *, lease_id: str, progress: bool = True,
               out: IO[str] | None = None) -> None:
    """Run ``script`` on ``controller`` (see :class:`ScriptRunner`)."""
    ScriptRunner(controller, script, lease_id=lease_id, progress=progress, out=out).run()
