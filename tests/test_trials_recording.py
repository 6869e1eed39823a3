"""Trial recording on the real emulator-backed console: the MCAP opens with the ``mcap`` reader, every JSON
message validates against its channel's schema, ``/tf`` decodes as ``foxglove.FrameTransforms`` of the
forward kinematics, commands carry their source and outcome, the CSV has one documented row per tick, a
full queue is counted and never holds up the gait loop, a write that fails ends the trial ``failed``
while the robot runs on, a ``milr serve`` killed with SIGKILL mid-trial is recovered at its next start,
and the live Foxglove stream is read-only."""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import resource
import signal
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import jsonschema
import numpy as np
import pytest
import websockets.sync.client as ws_client
from mcap.reader import make_reader

import kinematics as kin
from server.core.commands import EStop, PatchGait, Reset, Run, Stop
from server.core.errors import Rejected
from server.core.state import user_dict
from server.trials import channels, mcapio
from server.trials.frames import ROOT_FRAME, UNOBSERVABLE_FRAME
from server.trials.recorder import TrialRecorder
from server.trials.store import TrialStore
from tests.conftest import TEST_BUS_TOML, emulator_controller, wait_until
from tests.serve_process import free_port, milr_serve, wait_served

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def console(tmp_path: Path) -> Iterator[tuple[Any, TrialRecorder, TrialStore, str]]:
    """A started emulator console recording into ``tmp_path/trials``, and a lease id."""
    with emulator_controller(**{"server.data_dir": tmp_path / "trials"}) as (controller, app):
        lease = controller.acquire_lease("tester").lease_id
        yield controller, app.state.trial_recorder, app.state.trial_store, lease


def ticks_pass(controller: Any, n: int) -> None:
    """Wait for ``n`` more published states: counted, not read off the tick number, which a loaded
    machine's skipped periods advance with nothing published (and nothing recorded)."""
    seen = [0]

    def count(_: Any) -> None:
        seen[0] += 1

    unsubscribe = controller.subscribe(count)
    try:
        wait_until(lambda: seen[0] >= n, what=f"{n} published states")
    finally:
        unsubscribe()


# ------------------------------------------------------------------ a tiny protobuf reader for /tf

def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return out, i


def _fields(buf: bytes) -> Iterator[tuple[int, Any]]:
    """(field number, value) of a protobuf message: varints, doubles and length-delimited bytes."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = struct.unpack_from("<d", buf, i)[0], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        else:
            raise AssertionError(f"unexpected wire type {wire}")
        yield number, value


def decode_frame_transforms(data: bytes) -> list[dict[str, Any]]:
    """foxglove.FrameTransforms { repeated FrameTransform transforms = 1 }, FrameTransform { timestamp = 1,
    parent_frame_id = 2, child_frame_id = 3, Vector3 translation = 4, Quaternion rotation = 5 }."""
    out = []
    for number, raw in _fields(data):
        assert number == 1
        t: dict[str, Any] = {"parent": "", "child": "", "p": [0.0] * 3, "q": [0.0] * 4}
        for n, v in _fields(raw):
            if n == 2:
                t["parent"] = v.decode()
            elif n == 3:
                t["child"] = v.decode()
            elif n == 4:
                for k, x in _fields(v):
                    t["p"][k - 1] = x
            elif n == 5:
                for k, x in _fields(v):
                    t["q"][k - 1] = x
        out.append(t)
    return out


def rotation(q: list[float]) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# ------------------------------------------------------------------ the file


def test_the_file_opens_and_every_message_matches_its_schema(console: Any) -> None:
    controller, recorder, store, lease = console
    recorder.start("Schema check", "notes here", source="script")
    ticks_pass(controller, 3)
    controller.submit(Run(), source="api:127.0.0.1:1", lease_id=lease)
    wait_until(lambda: controller.snapshot().motion == "running", what="running")
    with pytest.raises(Rejected):
        controller.submit(PatchGait((("A", math.radians(400.0)),)), source="viser:7", lease_id=lease)
    ticks_pass(controller, 40)
    running = controller.snapshot()
    controller.submit(EStop(), source="api:127.0.0.1:2")
    wait_until(lambda: controller.snapshot().safety == "estop", what="the e-stop")
    snapshots = [running, controller.snapshot()]
    reset = Reset()
    controller.submit(reset, source="script", lease_id=lease)
    controller.wait_done(reset)
    ticks_pass(controller, 10)
    done = recorder.stop()
    assert done.status == "done" and done.ticks >= 40 and done.dropped == 0  # skipped periods publish nothing

    path = store.mcap_path(done.id)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert set(topics) == {"/state", "/commands", "/events", "/tf"}
        assert topics["/tf"].name == "foxglove.FrameTransforms" and topics["/tf"].encoding == "protobuf"
        validators = {t: jsonschema.Draft202012Validator(json.loads(s.data))
                      for t, s in topics.items() if s.encoding == "jsonschema"}
        assert set(validators) == {"/state", "/commands", "/events"}
        counts = dict.fromkeys(topics, 0)
        by_topic: dict[str, list[Any]] = {t: [] for t in topics}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            if channel.topic in validators:
                value = json.loads(message.data)
                validators[channel.topic].validate(value)  # raises naming the path on any mismatch
                by_topic[channel.topic].append(value)
            else:
                by_topic["/tf"].append((message.log_time, message.data))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts["/state"] == counts["/tf"] == done.ticks
    assert {"trial", "settings", "calibration", "software", "gait"} <= set(metadata)
    assert metadata["trial"]["name"] == "Schema check" and metadata["trial"]["id"] == done.id
    assert json.loads(metadata["settings"]["controller.rate_hz"]) == controller.config.rate_hz

    commands = by_topic["/commands"]
    kinds = [(c["kind"], c["source"], c["outcome"]) for c in commands]
    assert ("Run", "api:127.0.0.1:1", "accepted") in kinds
    assert ("EStop", "api:127.0.0.1:2", "accepted") in kinds
    assert ("Reset", "script", "accepted") in kinds
    refused = next(c for c in commands if c["outcome"] == "rejected")
    assert refused["source"] == "viser:7" and refused["field"] == "A_deg" and "400" in refused["message"]
    assert refused["seq"] is None and refused["params"] == {"changes": {"A_deg": pytest.approx(400.0)}}

    events = [(e["kind"], e["action"], e["to"]) for e in by_topic["/events"]]
    assert ("motion", "initial", "idle") in events and ("motion", "changed", "running") in events
    assert ("safety", "changed", "estop") in events and ("safety", "changed", "ok") in events

    # The recorder's cached walk gives exactly user_dict, the JSON of GET /api/state.
    for state in (controller.snapshot(), *snapshots):
        assert channels.state_message(state) == user_dict(state)

    # /tf: the commanded frames are the forward kinematics of the tick's recorded command.
    states = list(mcapio.read_states(path))
    assert [t for t, _ in states] == [t for t, _ in by_topic["/tf"]]
    geometry = controller.geometry
    for (_, state), (_, data) in list(zip(states, by_topic["/tf"], strict=True))[::25]:
        tf = {t["child"]: t for t in decode_frame_transforms(data)}
        assert set(tf) == {f"{k}/module_{i}" for k in ("cmd", "meas") for i in range(geometry.n_joints + 1)}
        j = state["joints"]
        fk = kin.forward_kinematics(np.radians(j["alpha_cmd_deg"]), np.radians(j["beta_cmd_deg"]), geometry)
        for i in range(geometry.n_joints + 1):
            t = tf[f"cmd/module_{i}"]
            assert t["parent"] == ROOT_FRAME
            assert np.allclose(t["p"], fk[i, :3, 3], atol=1e-9)
            assert np.allclose(rotation(t["q"]), fk[i, :3, :3], atol=1e-9)
        # A measured module is placed only when every joint between it and the head is observable.
        observable = j["observable"] or [False] * geometry.n_joints
        for i in range(geometry.n_joints + 1):
            placed = j["beta_meas_deg"] is not None and j["observable"] is not None and all(observable[:i])
            assert tf[f"meas/module_{i}"]["parent"] == (ROOT_FRAME if placed else UNOBSERVABLE_FRAME)


def test_a_killed_server_s_trial_is_recovered_readable_up_to_the_last_second(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text(TEST_BUS_TOML)
    data = tmp_path / "trials"
    port = free_port()
    args = ["--headless", "--port", str(port), "--deadman-s", "0", "--data-dir", str(data)]
    with milr_serve(args, config=cfg, kill=True) as served:
        base = wait_served(served, port)
        lease = httpx.post(f"{base}/api/lease", json={"name": "ci"}).json()["lease"]
        h = {"X-Lease": lease}
        r = httpx.post(f"{base}/api/trials", json={"name": "killed halfway"}, headers=h)
        assert r.status_code == 201, r.text
        trial_id = r.json()["id"]
        assert httpx.post(f"{base}/api/run", headers=h).status_code == 202
        wait_until(lambda: httpx.get(f"{base}/api/trials").json()[0]["duration_s"] >= 2.5, timeout_s=30,
                   what="2.5 s recorded")
        served.proc.send_signal(signal.SIGKILL)
        killed_ns = time.time_ns()
        served.proc.wait(timeout=10)
    assert json.loads((data / trial_id / "meta.json").read_text())["status"] == "recording"
    assert not mcapio.is_complete(data / trial_id / "trial.mcap")

    with milr_serve(args, config=cfg) as served:
        base = wait_served(served, port)
        (listed,) = httpx.get(f"{base}/api/trials").json()
        assert listed["id"] == trial_id and listed["status"] == "recovered", listed
        detail = httpx.get(f"{base}/api/trials/{trial_id}").json()
        assert detail["report"] is not None and detail["verdict"] == detail["report"]["verdict"]
        mcap = httpx.get(f"{base}/api/trials/{trial_id}/mcap")
        assert mcap.status_code == 200
    recovered = tmp_path / "recovered.mcap"
    recovered.write_bytes(mcap.content)
    with open(recovered, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # a finished file: summary and footer
        last = max(m.log_time for _, ch, m in reader.iter_messages() if ch.topic == "/state")
        assert {m.name for m in reader.iter_metadata()} >= {"trial", "settings", "gait"}
    assert killed_ns - last <= 1_000_000_000, f"lost {(killed_ns - last) / 1e9:.2f} s"
    assert listed["duration_s"] >= 2.5 - 1.0  # at most the last second lost of the 2.5 s seen live


# ------------------------------------------------------------------ isolation from the loop


def test_a_full_queue_is_counted_and_never_holds_up_the_gait_loop(console: Any) -> None:
    controller, _, store, _ = console
    recorder = TrialRecorder(controller, store, metadata={}, queue_size=20)
    published = [0]

    def count(_: Any) -> None:
        published[0] += 1

    unsubscribe = controller.subscribe(count)
    try:
        recorder.start("small queue", source="script")
        ticks_pass(controller, 5)
        # Stall the recorder thread (as a slow disk would): it cannot take its lock to write.
        with recorder._lock:
            dropped0, published0 = recorder.dropped, published[0]
            ticks_pass(controller, 80)
            during, dropped = published[0] - published0, recorder.dropped - dropped0
        # The gait loop went on publishing; the queue kept at most its 20, twice (the thread may have
        # emptied it once, just before it blocked).
        assert dropped >= during - 2 * 20, (during, dropped)
        ticks_pass(controller, 30)  # recorded after the stall: the gap shows in the file
        info = recorder.stop()
    finally:
        unsubscribe()
        recorder.close()
    assert info.dropped == recorder.dropped > 0
    path = store.mcap_path(info.id)
    notes = [json.loads(m.data) for m in mcapio.read_messages(path, ["/events"])]
    assert any(e["kind"] == "dropped" and str(info.dropped) in e["message"] for e in notes)
    ticks = [s["tick"] for _, s in mcapio.read_states(path)]
    assert len(ticks) == info.ticks and ticks == sorted(ticks)
    assert max(b - a for a, b in itertools.pairwise(ticks)) >= 20  # the gap the drops left


def test_an_unwritable_data_dir_is_a_clear_error_and_the_robot_runs_on(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    with emulator_controller(**{"server.data_dir": blocker / "trials"}) as (controller, app):
        recorder: TrialRecorder = app.state.trial_recorder
        lease = controller.acquire_lease("tester").lease_id
        controller.submit(Run(), source="script", lease_id=lease)
        wait_until(lambda: controller.snapshot().motion == "running", what="running")
        with pytest.raises(OSError, match=r"cannot record into .*a-file/trials: Not a directory"):
            recorder.start("nowhere", source="script")
        ticks_pass(controller, 10)
        assert controller.snapshot().motion == "running" and controller.snapshot().safety == "ok"
        assert recorder.current() is None and app.state.trial_store.list() == []


def test_a_write_refused_mid_trial_marks_it_failed_and_the_robot_runs_on(console: Any) -> None:
    controller, recorder, store, lease = console
    controller.submit(Run(), source="script", lease_id=lease)
    info = recorder.start("disk fills up", source="script")
    mcap = store.mcap_path(info.id)
    wait_until(lambda: mcap.stat().st_size > 20_000, what="some of the trial on disk")
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    # The kernel refuses any write past this size (EFBIG), as a full disk refuses (ENOSPC): this process
    # only (the emulator runs in its own), and only for the moments until the recorder notices.
    resource.setrlimit(resource.RLIMIT_FSIZE, (mcap.stat().st_size + 4096, hard))
    try:
        wait_until(lambda: recorder.current() is None, what="the recorder to notice")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    failed = store.get(info.id)
    assert failed.status == "failed" and (failed.error or "").startswith(f"cannot write {mcap}: ")
    ticks_pass(controller, 10)
    state = controller.snapshot()
    assert state.motion == "running" and state.safety == "ok" and not state.faults
    with pytest.raises(Rejected, match="the last one failed: cannot write"):
        recorder.stop()
    # Consistent: the next trial records normally.
    again = recorder.start("after the failure", source="script")
    ticks_pass(controller, 10)
    assert recorder.stop().status == "done" and again.id != info.id
    controller.submit(Stop(), source="script")


# ------------------------------------------------------------------ CSV and ids


def documented_csv_columns() -> set[str]:
    """The backquoted names in the CSV section of docs/trials.md (``alpha_cmd_deg_<i>``: alpha_cmd_deg)."""
    text = (ROOT / "docs" / "trials.md").read_text()
    section = text[text.index("## CSV"):]
    end = section.find("\n## ", 4)
    section = section if end < 0 else section[:end]
    return {name.removesuffix("_<i>") for name in re.findall(r"`([A-Za-z_<>]+)`", section)}


def test_the_csv_has_one_row_per_tick_with_the_documented_columns(console: Any) -> None:
    controller, recorder, store, lease = console
    info = recorder.start("csv", source="script")
    controller.submit(Run(), source="script", lease_id=lease)
    ticks_pass(controller, 60)
    done = recorder.stop()
    states = list(mcapio.read_states(store.mcap_path(done.id)))
    with open(store.csv_path(done.id), newline="") as f:
        rows = list(csv.DictReader(f))
    n = controller.n_joints
    assert list(rows[0]) == mcapio.csv_columns(n)
    assert len(rows) == len(states) == done.ticks
    assert [int(r["tick"]) for r in rows] == [s["tick"] for _, s in states]
    documented = documented_csv_columns()
    for column in rows[0]:
        base = column.rsplit("_", 1)[0] if column[-1].isdigit() else column
        assert base in documented, f"{column} is not documented in docs/trials.md"
    for row, (_, s) in zip(rows, states, strict=True):
        for i in range(n):
            observable = s["joints"]["observable"]
            if observable is not None and not observable[i]:
                assert row[f"alpha_meas_deg_{i}"] == "" and row[f"observable_{i}"] == "0"
            elif observable is not None:
                assert float(row[f"alpha_meas_deg_{i}"]) == pytest.approx(s["joints"]["alpha_meas_deg"][i])
            assert float(row[f"alpha_cmd_deg_{i}"]) == pytest.approx(s["joints"]["alpha_cmd_deg"][i])
    assert info.id == done.id


def test_trial_ids_are_checked_and_no_path_leaves_the_data_dir(tmp_path: Path) -> None:
    store = TrialStore(tmp_path / "trials")
    (tmp_path / "trials").mkdir()
    (tmp_path / "secret").mkdir()
    (tmp_path / "secret" / "meta.json").write_text("{}")
    (tmp_path / "trials" / "20260101T000000Z-evil").symlink_to(tmp_path / "secret")
    for bad in ("..", "../secret", "20260101T000000Z-../../x", "20260101T000000Z-A", "20260101T000000Z-x\n",
                "20260101T000000Z-" + "a" * 41, "", "x/../..", "20260101T000000Z-x/../../secret"):
        with pytest.raises(Rejected) as exc:
            store.mcap_path(bad)
        assert exc.value.kind == "invalid" and exc.value.field == "trial_id"
    with pytest.raises(Rejected) as exc:
        store.mcap_path("20260101T000000Z-evil")  # well-formed, but a link out of the directory
    assert exc.value.kind == "not_found"
    with pytest.raises(Rejected) as exc:
        store.get("20260101T000000Z-absent")
    assert exc.value.kind == "not_found"
    assert store.list() == []


# ------------------------------------------------------------------ the command observer, live Foxglove


def test_the_command_observer_hears_every_submit_and_a_broken_one_changes_nothing(console: Any,
                                                                                   caplog: Any) -> None:
    controller, _, _, lease = console
    heard: list[Any] = []
    calls = 0

    def broken(_: Any) -> None:
        nonlocal calls
        calls += 1
        raise ValueError("observer bug")

    undo = [controller.observe_commands(heard.append), controller.observe_commands(broken)]
    seq = controller.submit(Run(), source="api:1", lease_id=lease)
    with pytest.raises(Rejected):
        controller.submit(Run(), source="api:2", lease_id="not-the-lease")
    controller.submit(Stop(), source="deadman-test")
    for u in undo:
        u()
    controller.submit(Stop(), source="after")
    assert [(e.seq, e.kind, e.source, e.outcome) for e in heard] == [
        (seq, "Run", "api:1", "accepted"), (None, "Run", "api:2", "rejected"),
        (seq + 1, "Stop", "deadman-test", "accepted")]
    assert "lease" in (heard[1].message or "")
    logged = [r for r in caplog.records if r.getMessage().startswith("command observer")]
    assert calls == 3 and len(logged) == 1  # logged once, not per command


def test_the_live_foxglove_stream_publishes_the_channels_and_is_read_only(tmp_path: Path) -> None:
    port = free_port()
    with emulator_controller(**{"server.data_dir": tmp_path, "server.foxglove_port": port}) as (_, app):
        with ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            info = json.loads(ws.recv(timeout=10))
            assert info["op"] == "serverInfo" and info["capabilities"] == []
            channels: dict[str, int] = {}
            while len(channels) < 4:
                msg = json.loads(ws.recv(timeout=10))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
            assert set(channels) == {"/state", "/commands", "/events", "/tf"}
            subscribe = {"op": "subscribe", "subscriptions": [{"id": 3, "channelId": channels["/state"]}]}
            ws.send(json.dumps(subscribe))
            frame = ws.recv(timeout=10)
            while isinstance(frame, str):
                frame = ws.recv(timeout=10)
            assert frame[0] == 1 and struct.unpack_from("<I", frame, 1)[0] == 3
            state = json.loads(frame[13:])  # opcode, subscription id, log time, then the message
            from server.trials.schema import state_schema

            jsonschema.Draft202012Validator(state_schema()).validate(state)
        assert app.state.trial_recorder.current() is None  # streaming live records nothing
        assert list(tmp_path.iterdir()) == []
