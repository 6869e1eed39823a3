"""The data directory as hostile input, in the store and the bounded MCAP reader, on real files: damaged and
hostile recordings (a power cut's zero-filled tail, chunks that claim 2**62 bytes, a zstd bomb, garbage),
``meta.json`` files that are not what they claim, planted symlinks, 5000 trials, concurrent reports, a
name that looks like an option, and CSV cells a spreadsheet would run. Recovery never raises for an entry,
and what it cannot read is listed ``damaged`` with the reason, its file left as it was."""

from __future__ import annotations

import csv
import json
import os
import signal
import struct
import threading
import tracemalloc
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.trials import mcapio
from server.trials.store import MCAP_NAME, META_NAME, REPORT_NAME, TrialStore
from tests import trial_fixtures as fx

pytestmark = pytest.mark.integration


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tmp_path / "trials"


def _meta(root: Path, tid: str) -> dict[str, Any]:
    return dict(json.loads((root / tid / META_NAME).read_text()))


def _hostile(root: Path, tid: str, tail: bytes) -> bytes:
    """An unfinished trial whose MCAP is a real head (magic, header, metadata, schema) then ``tail``."""
    folder = fx.make_trial(root, tid, status="recording", seconds=1.0)
    data = fx.head_of(folder / MCAP_NAME) + tail
    (folder / MCAP_NAME).write_bytes(data)
    return data


def test_recovery_marks_damaged_files_with_the_reason_and_goes_on(root: Path) -> None:
    ids = [fx.trial_id(k) for k in range(7)]
    fx.make_trial(root, ids[0], status="recording", seconds=6.0, finish=False)  # a plain cut: recovered
    power_cut = fx.make_trial(root, ids[1], status="recording", seconds=6.0, finish=False)
    fx.zero_tail(power_cut / MCAP_NAME, 0.4)  # zeros over the last chunks: recovered up to them
    untouched = {
        ids[2]: _hostile(root, ids[2], fx.chunk_record(b"x" * 100, declared_size=2**62)),
        ids[3]: _hostile(root, ids[3], struct.pack("<BQ", 0x06, 2**62) + b"\0" * 64),
        ids[4]: _hostile(root, ids[4], fx.chunk_record(b"", declared_size=1000, compressed=fx.zstd_bomb())),
        ids[5]: _hostile(root, ids[5], bytes(4096)),  # nothing but zeros after the head
    }
    garbage = fx.make_trial(root, ids[6], status="recording")
    (garbage / MCAP_NAME).write_bytes(os.urandom(5000))
    untouched[ids[6]] = (garbage / MCAP_NAME).read_bytes()

    out = {i.id: i for i in TrialStore(root).recover_unfinished()}  # never raises

    assert out[ids[0]].status == "recovered" and out[ids[0]].error is None and out[ids[0]].ticks > 0
    cut = out[ids[1]]
    assert cut.status == "recovered" and 0 < cut.ticks < out[ids[0]].ticks
    assert (cut.error or "").startswith("kept what came before the damage: ") and "(at byte" in cut.error
    assert mcapio.is_complete(root / ids[1] / MCAP_NAME)
    reasons = {ids[2]: "claims 4611686018427387904 bytes inflated, over the bound",
               ids[3]: "claims 4611686018427387904 bytes, over the bound",
               ids[4]: "inflates past the 1000 bytes it declares",
               ids[5]: "invalid record opcode 0x00", ids[6]: "not an MCAP file"}
    for tid, words in reasons.items():
        info = out[tid]
        assert info.status == "damaged" and words in (info.error or ""), (tid, info.error)
        assert info.verdict is None and "damaged" in (info.report_error or "")
        assert _meta(root, tid)["status"] == "damaged"
        assert (root / tid / MCAP_NAME).read_bytes() == untouched[tid], f"{tid}'s file was rewritten"


def test_a_bomb_inflates_in_bounded_memory_and_a_lie_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bomb.mcap"
    folder = fx.make_trial(tmp_path, fx.trial_id(0), seconds=1.0)
    bomb = fx.zstd_bomb()
    assert len(bomb) < 64 * 1024
    path.write_bytes(fx.head_of(folder / MCAP_NAME) + fx.chunk_record(b"", declared_size=60 << 20,
                                                                         compressed=bomb))
    tracemalloc.start()
    try:
        with pytest.raises(mcapio.UnreadableError) as err:
            list(mcapio.read_states(path))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert "inflates past the 62914560 bytes it declares" in str(err.value) and str(path) in str(err.value)
    assert peak < 100 << 20, f"reading a {len(bomb)}-byte bomb took {peak >> 20} MiB"


def test_the_bounds_of_bytes_and_time_per_file_mark_it_damaged_and_leave_it(root: Path) -> None:
    a, b = fx.trial_id(0), fx.trial_id(1)
    fx.make_trial(root, a, status="recording", seconds=4.0, finish=False)
    fx.make_trial(root, b, status="recording", seconds=4.0, finish=False)
    before = {t: (root / t / MCAP_NAME).read_bytes() for t in (a, b)}
    store = TrialStore(root)
    out = {i.id: i for i in store.recover_unfinished(limits=mcapio.Limits(max_total_bytes=10_000))}
    assert out[a].status == out[b].status == "damaged"
    assert "inflates to more than the bound of 10000 bytes" in (out[a].error or "")
    out = {i.id: i for i in TrialStore(root).recover_unfinished(limits=mcapio.Limits(max_seconds=0.0))}
    assert out == {}  # damaged ones are not retried
    for t in (a, b):
        assert (root / t / MCAP_NAME).read_bytes() == before[t]
    c = fx.trial_id(2)
    fx.make_trial(root, c, status="recording", seconds=4.0, finish=False)
    (done,) = TrialStore(root).recover_unfinished(limits=mcapio.Limits(max_seconds=0.0))
    assert done.status == "damaged" and "longer than the bound of 0 s a file" in (done.error or "")


def test_sigterm_stops_recovery_after_the_current_trial_and_reaches_the_handler(root: Path) -> None:
    ids = [fx.trial_id(k) for k in range(3)]
    for tid in ids:
        fx.make_trial(root, tid, status="recording", seconds=2.0, finish=False)
    heard: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: heard.append(signum))
    try:
        done = TrialStore(root).recover_unfinished(on_progress=lambda _: signal.raise_signal(signal.SIGTERM))
        assert signal.getsignal(signal.SIGTERM) is not None and heard == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert [i.id for i in done] == [ids[2]]  # newest first; then the signal
    assert [_meta(root, t)["status"] for t in ids[:2]] == ["recording", "recording"]  # for the next start


def test_meta_json_is_trusted_only_as_an_object_for_its_own_folder(root: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    good, victim = fx.trial_id(0), fx.trial_id(1)
    fx.make_trial(root, good, seconds=1.0)
    fx.make_trial(root, victim, status="done", seconds=1.0, notes="victim's own")
    victim_meta = (root / victim / META_NAME).read_bytes()
    impostor = fx.trial_id(2, name="impostor")
    fx.make_trial(root, impostor, status="recording", seconds=1.0, finish=False)
    (root / impostor / META_NAME).write_text(json.dumps({**_meta(root, victim), "status": "recording"}))
    for k, text in enumerate(("[1, 2, 3]", "[" * 100_000 + "]" * 100_000, '"a string"',
                              '{"id": 3}', '{"id": "x", "name": "\\ud800"}')):
        bad = fx.make_trial(root, fx.trial_id(10 + k, name="bad"))
        (bad / META_NAME).write_text(text)
    store = TrialStore(root)
    assert store.recover_unfinished() == []
    assert (root / victim / META_NAME).read_bytes() == victim_meta, "recovery rewrote another trial"
    assert [i.id for i in store.list()] == [victim, good]
    warned = caplog.text
    assert f"{root / impostor}: meta.json names trial {victim!r}, not its own folder" in warned
    assert f"{root / fx.trial_id(11, name='bad')}: meta.json is nested too deep" in warned
    assert f"{root / fx.trial_id(10, name='bad')}: expected a JSON object, got list" in warned


def test_symlinks_in_the_data_dir_are_never_followed(root: Path, tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    secret = outside / "secret.txt"
    secret.write_text("keep me")
    elsewhere = fx.make_trial(outside, fx.trial_id(0, name="elsewhere"), seconds=1.0)
    root.mkdir()
    (root / fx.trial_id(0, name="elsewhere")).symlink_to(elsewhere)  # a folder link
    linked_meta = fx.make_trial(root, fx.trial_id(1, name="linked-meta"))
    (linked_meta / META_NAME).unlink()
    (linked_meta / META_NAME).symlink_to(elsewhere / META_NAME)
    real = fx.make_trial(root, fx.trial_id(2), status="recording", seconds=2.0, finish=False)
    for planted in ("trial.mcap.tmp", "meta.json.tmp", "trial.csv.tmp", "report.json.tmp"):
        (real / planted).symlink_to(secret)
    store = TrialStore(root)
    (recovered,) = store.recover_unfinished()
    assert recovered.status == "recovered"
    store.csv_path(recovered.id)
    assert [i.id for i in store.list()] == [recovered.id]
    assert secret.read_text() == "keep me"
    link = real / "trial.csv"
    link.unlink()
    link.symlink_to(secret)  # a planted CSV: rebuilt in place of the link, the target untouched
    store.csv_path(recovered.id)
    assert not link.is_symlink() and secret.read_text() == "keep me"
    (real / MCAP_NAME).rename(real / "real.mcap")
    (real / MCAP_NAME).symlink_to(real / "real.mcap")
    with pytest.raises(Exception, match="no recording"):
        store.csv_path(recovered.id)


def test_a_page_of_5000_trials_opens_only_its_own_meta_files(root: Path) -> None:
    ids = fx.make_data_dir(root, 5000)
    (root / ids[4990] / META_NAME).write_text("[]")  # a bad one in the first page: skipped, page still full
    store = TrialStore(root)
    first, cursor = store.page(limit=50)
    assert [i.id for i in first] == [t for t in reversed(ids[-51:]) if t != ids[4990]]
    assert cursor == ids[-51] and store.index.meta_reads == 51
    again, _ = store.page(limit=50)
    assert again == first and store.index.meta_reads == 51  # unchanged files are not reopened
    seen: list[str] = [i.id for i in first]
    while cursor is not None:
        page, cursor = store.page(limit=200, before=cursor)
        seen.extend(i.id for i in page)
    assert seen == [t for t in reversed(ids) if t != ids[4990]]
    assert store.index.scans == 1


def test_at_most_the_pool_size_of_report_children_run_at_once(root: Path) -> None:
    ids = [fx.trial_id(k) for k in range(6)]
    for tid in ids:
        fx.make_trial(root, tid, seconds=2.0)
    from server.trials.pool import ChildPool

    store = TrialStore(root, pool=ChildPool(size=2))
    infos = {i.id: i for i in store.list()}
    done: dict[str, Any] = {}
    threads = [threading.Thread(target=lambda t=t: done.__setitem__(t, store.finish(infos[t], status="done")))
               for t in ids]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=300)
    assert store.pool.started == 6 and store.pool.peak == 2
    assert all(done[t].verdict is not None and (root / t / REPORT_NAME).is_file() for t in ids), done


def test_the_pool_refuses_past_its_queue_and_says_why() -> None:
    from server.trials.pool import ChildPool

    pool = ChildPool(size=1, max_waiting=0)
    sleeper = ["python3", "-c", "import sys; sys.stdin.read()"]
    holder = threading.Thread(target=lambda: pool.run(sleeper, stdin="", timeout_s=60, wait_s=60))
    holder.start()
    try:
        from tests.conftest import wait_until

        wait_until(lambda: pool.running == 1, what="the first child running")
        with pytest.raises(RuntimeError, match="1 report processes are running and 0 waiting"):
            pool.run(sleeper, timeout_s=60, wait_s=60)
    finally:
        pool.shutdown("test over")
        holder.join(timeout=30)


@pytest.mark.parametrize("name", ["-h"])
def test_a_name_that_looks_like_an_option_gets_its_report(root: Path, name: str) -> None:
    tid = fx.trial_id(0)
    fx.make_trial(root, tid, seconds=2.0, name=name)
    store = TrialStore(root)
    done = store.finish(store.get(tid), status="done")
    assert done.report_error is None and done.verdict is not None
    assert name in (root / tid / "report.html").read_text()


def test_csv_text_that_a_spreadsheet_would_run_is_neutralised(tmp_path: Path) -> None:
    text = {"mode": "=HYPERLINK(\"http://evil\")", "motion": "+1+1", "safety": "-2+3", "gait": "@SUM(A1)",
            "morphology": "\tplanar"}
    states = fx.states(0.1, text=text)
    path = tmp_path / "t.csv"
    mcapio.write_csv(((k, s) for k, s in enumerate(states)), path)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["mode"] == "'=HYPERLINK(\"http://evil\")" and rows[0]["motion"] == "'+1+1"
    assert rows[0]["safety"] == "'-2+3" and rows[0]["gait"] == "'@SUM(A1)"
    assert rows[0]["morphology"] == "'\tplanar"
    negative = [r["alpha_cmd_deg_0"] for r in rows if r["alpha_cmd_deg_0"].startswith("-")]
    assert negative and all(float(v) < 0 for v in negative)  # numbers stay numbers


def test_reading_a_file_names_it_and_the_byte(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"")
    with pytest.raises(mcapio.UnreadableError, match=f"{path}: empty file"):
        list(mcapio.read_states(path))
    folder = fx.make_trial(tmp_path, fx.trial_id(0), seconds=1.0)
    head = fx.head_of(folder / MCAP_NAME)
    path.write_bytes(head + bytes(100))
    with pytest.raises(mcapio.UnreadableError,
                       match=rf"invalid record opcode 0x00 .* \(at byte {len(head)}\)"):
        list(mcapio.read_states(path))


@pytest.fixture
def report_files(tmp_path: Path) -> Iterator[dict[str, Path]]:
    good = tmp_path / "good.mcap"
    fx.write_trial_mcap(good, seconds=3.0, rate_hz=50.0)
    files = {"good": good}
    files["garbage"] = tmp_path / "garbage.mcap"
    files["garbage"].write_bytes(b"this is not a recording\n" * 50)
    files["short"] = tmp_path / "short.mcap"
    files["short"].write_bytes(good.read_bytes()[:100])
    files["bomb"] = tmp_path / "bomb.mcap"
    files["bomb"].write_bytes(fx.head_of(good) + fx.chunk_record(b"", declared_size=2**62))
    yield files


def test_milr_report_exits_2_on_what_is_not_a_readable_recording(report_files: dict[str, Path],
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli.trial import run_report

    assert run_report(report_files["good"]) in (0, 1)
    capsys.readouterr()
    for kind, words in (("garbage", "not an MCAP file"), ("short", "holds no /state message"),
                        ("bomb", "over the bound")):
        assert run_report(report_files[kind]) == 2, kind
        err = capsys.readouterr().err
        assert err.startswith(f"milr report: {report_files[kind]}: not a readable recording: "), err
        assert words in err, err
    good = report_files["good"]
    before = good.read_bytes()
    assert run_report(good, html=good) == 2
    assert run_report(good, html=good.parent / ".." / good.parent.name / good.name) == 2
    assert "refusing to write over it" in capsys.readouterr().err and good.read_bytes() == before
