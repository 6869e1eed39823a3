"""A trial's report is computed in a child process (``python -m server.trials.summary``), so that a long
trial's analysis never shares the GIL with the gait thread; what the child finds is what the trial says,
and a child that fails is named in the trial, never hidden."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.core.commands import Run
from server.trials import pool as pool_module
from server.trials.store import REPORT_NAME
from server.trials.summary import summarize, summarize_in_child
from tests.conftest import fake_controller, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture
def recorded(tmp_path: Path) -> Iterator[tuple[Any, Any, Path]]:
    """A short recorded trial (a running gait), its TrialInfo and its folder."""
    with fake_controller(**{"server.data_dir": tmp_path / "trials"}) as (controller, app):
        recorder, store = app.state.trial_recorder, app.state.trial_store
        lease = controller.acquire_lease("tester").lease_id
        recorder.start("finish", source="script")
        controller.submit(Run(), source="script", lease_id=lease)
        start = controller.snapshot().tick
        wait_until(lambda: controller.snapshot().tick >= start + 80, what="80 ticks")
        info = recorder.stop()
        yield store, info, store.mcap_path(info.id).parent


def test_the_child_finds_what_the_same_code_finds_here(recorded: tuple[Any, Any, Path]) -> None:
    _, info, folder = recorded
    here = summarize(folder, title="t")
    assert info.ticks == here["ticks"] > 0
    assert info.verdict == here["verdict"]
    assert [s.t_start_s for s in info.segments] == [s["t_start_s"] for s in here["segments"]]
    assert info.duration_s == here["duration_s"]
    assert json.loads((folder / REPORT_NAME).read_text())["verdict"] == info.verdict
    child = summarize_in_child(folder, title="t", tolerance_deg=2.5)
    assert json.loads((folder / REPORT_NAME).read_text())["tolerance_deg"] == 2.5
    assert child["ticks"] == here["ticks"]


def test_the_report_is_computed_in_another_process(recorded: tuple[Any, Any, Path],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    store, info, _ = recorded
    seen: list[Any] = []
    real = pool_module.subprocess.Popen

    def watching(cmd: list[str], **kw: Any) -> Any:
        proc = real(cmd, **kw)
        seen.append((cmd, proc))
        return proc

    # Wraps (does not replace) Popen, to see that the child ran: the work happens for real.
    monkeypatch.setattr(pool_module.subprocess, "Popen", watching)
    again = store.finish(info, status="done")
    assert len(seen) == 1 and seen[0][1].returncode == 0 and again.ticks == info.ticks
    assert seen[0][0][1:3] == ["-m", "server.trials.summary"]


def test_a_failing_child_is_named_in_the_trial(recorded: tuple[Any, Any, Path], tmp_path: Path) -> None:
    store, info, folder = recorded
    (folder / "trial.mcap").write_bytes(b"not an mcap file at all")
    unreadable = store.finish(info, status="done")
    assert unreadable.verdict is None
    assert unreadable.report_error == ("the recording is not readable: not an MCAP file (no MCAP magic at "
                                       "its start)")
    gone = summarize_in_child(tmp_path / "no-such-trial", title="t")
    assert gone["verdict"] is None and gone["ticks"] == 0
    assert gone["report_error"].startswith("the recording is not readable: ")
    assert "no-such-trial" in gone["report_error"]
