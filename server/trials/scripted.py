"""A scripted trial recorded: the lease taken, the recording started, the script played on a started
controller (:class:`~server.trials.runner.ScriptRunner`), and the recording finished whatever happens,
a controlled stop first when the robot could not carry on or on Ctrl-C. Shared by ``milr trial`` and each
run of ``milr sweep``.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any


@dataclasses.dataclass(frozen=True)
class Recorded:
    """What :func:`record_script` leaves behind."""

    info: Any
    """The finished trial's ``TrialInfo`` (its report computed at the script's tolerance)."""
    problem: str | None
    """Why the robot could not carry on (a fault, an e-stop, a transition that gave up), or None."""
    interrupted: bool
    """Ctrl-C stopped the script (a controlled stop; the notes name the step)."""
    step: int
    """The step the script was at when it stopped (1-based, as the notes name it); 0 once every step ran."""


def record_script(console: Any, script: Any, *, progress: bool) -> Recorded:
    """Take the lease, record ``script`` played on the started ``console`` (anything with a
    ``controller``, a ``store`` and a ``recorder``, as ``server.app.Console``) through its store, and finish
    the recording (a controlled stop first when the robot could not carry on, or on Ctrl-C)."""
    from server.trials.runner import ScriptRunner, TrialAborted

    controller, store, recorder = console.controller, console.store, console.recorder
    lease = controller.acquire_lease(f"script {script.name}"[:64])
    info = recorder.start(script.name, script.notes, source="script", metadata=_metadata(script))
    runner = ScriptRunner(controller, script, lease_id=lease.lease_id, progress=progress)
    problem: str | None = None
    interrupted = False
    try:
        runner.run()
    except TrialAborted as exc:
        problem = str(exc)
    except KeyboardInterrupt:
        interrupted = True
        step = runner.step_number
        print(f"\nmilr trial: interrupted at step {step}: controlled stop, finishing the recording",
              file=sys.stderr, flush=True)
        runner.stop()
    finally:
        if problem is not None:
            runner.stop()
        info = recorder.stop(tolerance_deg=script.tolerance_deg)
    if interrupted:
        info = _mark(store, info, f"[interrupted by the operator at step {runner.step_number}]")
    elif problem is not None:
        info = _mark(store, info, f"[aborted: {problem}]")
    return Recorded(info=info, problem=problem, interrupted=interrupted, step=runner.step_number)


def _mark(store: Any, info: Any, note: str) -> Any:
    marked = dataclasses.replace(info, notes=f"{info.notes} {note}".strip())
    store.save(marked, sync=True)
    return marked


def _metadata(script: Any) -> dict[str, dict[str, str]]:
    from hardware.config import read_toml_text
    from server.trials.script import summary

    text = read_toml_text(script.path)  # bounded like every TOML the console reads
    return {"script": {"path": str(script.path), "toml": text, "steps": "\n".join(summary(script)),
                       "settings": repr(dict(script.settings))}}
