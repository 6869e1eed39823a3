"""Hostile trials input through the real app on a live uvicorn over the fake-robot console: a data
directory full of damaged and planted entries still lets the console start and list; text that is not
valid Unicode is a 422 naming the field (a documented error on ``/ws``) and makes nothing; 5000 trials
are paged; the CSV is refused to a foreign page and its cells are neutralised; a stop whose report is cut
by the shutdown is answered cleanly."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets

from server.core.commands import Run
from server.trials.store import CSV_NAME, MCAP_NAME, META_NAME
from tests import trial_fixtures as fx
from tests.conftest import fake_controller, live_server, take_lease, wait_until

pytestmark = pytest.mark.integration


@contextmanager
def served(data: Path, **overrides: Any) -> Iterator[tuple[httpx.Client, Any, str]]:
    with fake_controller(**{"server.data_dir": data, **overrides}) as (_, app), \
            live_server(app) as url, httpx.Client(base_url=url, timeout=60) as client:
        yield client, app, url


def _hostile_dir(data: Path, outside: Path) -> dict[str, str]:
    ids = {k: fx.trial_id(n, name=k) for n, k in enumerate(
        ("good", "list", "deep", "impostor", "surrogate", "bomb", "linked"))}
    fx.make_trial(data, ids["good"], seconds=2.0)
    for key, text in (("list", "[]"), ("deep", "[" * 100_000 + "]" * 100_000),
                      ("surrogate", json.dumps({"id": ids["surrogate"], "name": "\ud800", "notes": "",
                                                "status": "done", "started_at": "x"}))):
        (fx.make_trial(data, ids[key]) / META_NAME).write_text(text)
    impostor = fx.make_trial(data, ids["impostor"], status="recording")
    (impostor / META_NAME).write_text((data / ids["good"] / META_NAME).read_text())
    bomb = fx.make_trial(data, ids["bomb"], status="recording", seconds=1.0)
    (bomb / MCAP_NAME).write_bytes(fx.head_of(bomb / MCAP_NAME) + fx.chunk_record(
        b"", declared_size=1000, compressed=fx.zstd_bomb()))
    elsewhere = fx.make_trial(outside, ids["linked"], seconds=1.0)
    (data / ids["linked"]).symlink_to(elsewhere)
    return ids


def test_the_console_starts_and_lists_with_a_hostile_data_dir(tmp_path: Path) -> None:
    data = tmp_path / "trials"
    ids = _hostile_dir(data, tmp_path / "outside")
    good_meta = (data / ids["good"] / META_NAME).read_bytes()
    with served(data) as (http, _, _):
        r = http.get("/api/trials")
        assert r.status_code == 200, r.text
        assert {t["id"]: t["status"] for t in r.json()} == {ids["good"]: "done", ids["bomb"]: "damaged"}
        (damaged,) = [t for t in r.json() if t["status"] == "damaged"]
        assert "inflates past the 1000 bytes it declares" in damaged["error"]
        detail = http.get(f"/api/trials/{ids['bomb']}").json()
        assert detail["report"] is None and "the recording is damaged" in detail["report_error"]
        page = http.get(f"/api/trials/{ids['bomb']}/report.html")
        assert page.status_code == 404 and "damaged" in page.json()["detail"]
        csv = http.get(f"/api/trials/{ids['bomb']}/csv")
        assert csv.status_code == 404 and "damaged" in csv.json()["detail"]
        for key in ("list", "deep", "surrogate", "impostor", "linked"):
            assert http.get(f"/api/trials/{ids[key]}").status_code == 404, key
    assert (data / ids["good"] / META_NAME).read_bytes() == good_meta


def test_text_that_is_not_valid_unicode_is_422_naming_the_field_and_makes_nothing(tmp_path: Path) -> None:
    data = tmp_path / "trials"
    with served(data) as (http, _, url):
        raw = {"Content-Type": "application/json"}
        r = http.post("/api/lease", content=b'{"name": "op\\ud800"}', headers=raw)
        assert r.status_code == 422, r.text
        assert r.json()["errors"] == [{"field": "name", "message": "name must be valid Unicode text, got a "
                                       "lone surrogate U+D800 at character 2"}]
        assert http.get("/api/lease").json()["holder"] is None
        lease = take_lease(http)
        bodies = ((b'{"name": "\\ud800"}', "name"), (b'{"name": "x", "notes": "a\\udfff"}', "notes"))
        for body, field in bodies:
            r = http.post("/api/trials", content=body, headers={**raw, **lease})
            assert r.status_code == 422, r.text
            (problem,) = r.json()["errors"]
            assert problem["field"] == field and "must be valid Unicode text" in problem["message"]
        assert not data.exists()
        assert http.get("/api/trials").json() == [] and http.get("/api/lease").status_code == 200

        async def heartbeat() -> tuple[dict[str, Any], dict[str, Any]]:
            async with websockets.connect(url.replace("http", "ws") + "/ws") as ws:
                await ws.recv()  # the first state
                await ws.send('{"type": "heartbeat", "lease": "\\ud800"}')
                while (reply := json.loads(await ws.recv())).get("type") != "error":
                    pass
                await ws.send(json.dumps({"type": "heartbeat", "lease": lease["X-Lease"]}))
                state = json.loads(await ws.recv())  # still open: the stream goes on
                return reply, state

        reply, state = asyncio.run(heartbeat())
        assert reply == {"type": "error", "detail": "lease must be valid Unicode text, got a lone surrogate "
                                                    "U+D800 at character 0"}
        assert "mode" in state


def test_5000_trials_are_paged_and_a_page_reads_only_what_changed(tmp_path: Path) -> None:
    data = tmp_path / "trials"
    ids = fx.make_data_dir(data, 5000)
    with served(data) as (http, app, _):
        store = app.state.trial_store
        r = http.get("/api/trials")
        assert [t["id"] for t in r.json()] == ids[:-51:-1] and r.headers["x-next-before"] == ids[-50]
        reads = store.index.meta_reads
        seen: list[str] = [t["id"] for t in r.json()]
        cursor = r.headers.get("x-next-before")
        while cursor is not None:
            r = http.get("/api/trials", params={"limit": 200, "before": cursor})
            assert r.status_code == 200 and len(r.json()) <= 200
            seen.extend(t["id"] for t in r.json())
            cursor = r.headers.get("x-next-before")
        assert seen == ids[::-1]
        assert store.index.meta_reads == reads  # read once at start-up (recovery looked at each), not again
        refused = (({"limit": 0}, "limit"), ({"limit": 201}, "limit"), ({"before": "x"}, "before"))
        for params, field in refused:
            r = http.get("/api/trials", params=params)
            assert r.status_code == 422 and r.json()["errors"][0]["field"] == field, r.text


def test_the_csv_is_refused_to_a_foreign_page_and_its_text_cells_are_neutralised(tmp_path: Path) -> None:
    data = tmp_path / "trials"
    tid = fx.trial_id(0)
    folder = fx.make_trial(data, tid)
    fx.write_trial_mcap(folder / MCAP_NAME, recorded=fx.states(0.5, text={"gait": "=1+1", "mode": "@x"}))
    allowed = "http://lab.example:8000"
    with served(data, **{"server.allowed_origins": (allowed,)}) as (http, _, url):
        path = f"/api/trials/{tid}/csv"
        for headers in ({"Origin": "http://evil.example"}, {"Sec-Fetch-Site": "cross-site"},
                        {"Origin": "null"}, {"Sec-Fetch-Site": "same-site"}):
            r = http.get(path, headers=headers)
            assert r.status_code == 403 and "this console's own page" in r.json()["detail"], headers
        assert not (folder / CSV_NAME).exists(), "a refused request made the export"
        for headers in ({}, {"Origin": url}, {"Origin": allowed, "Sec-Fetch-Site": "same-site"},
                        {"Sec-Fetch-Site": "same-origin"}):
            r = http.get(path, headers=headers)
            assert r.status_code == 200, (headers, r.text)
        lines = r.text.splitlines()
        assert len(lines) == 51 and ",'@x," in lines[1] and ",'=1+1," in lines[1]


def test_a_stop_whose_report_the_shutdown_cuts_is_answered_with_why(tmp_path: Path) -> None:
    with served(tmp_path / "trials") as (http, app, _):
        store, controller = app.state.trial_store, app.state.controller
        lease = take_lease(http)
        r = http.post("/api/trials", json={"name": "cut by the shutdown"}, headers=lease)
        assert r.status_code == 201, r.text
        controller.submit(Run(), source="test", lease_id=lease["X-Lease"])
        start = controller.snapshot().tick
        wait_until(lambda: controller.snapshot().tick >= start + 50, what="50 ticks recorded")
        # Two long children fill the pool, so the stop's report waits for a place when the server stops.
        blocker = ["python3", "-c", "import sys; sys.stdin.read(); import time; time.sleep(120)"]
        blockers = [threading.Thread(target=lambda: store.pool.run(blocker, timeout_s=300, wait_s=1))
                    for _ in range(store.pool.size)]
        for t in blockers:
            t.start()
        wait_until(lambda: store.pool.running == store.pool.size, what="the pool full")
        answer: dict[str, httpx.Response] = {}
        stopper = threading.Thread(target=lambda: answer.setdefault(
            "r", http.post("/api/trials/current/stop", headers=lease)))
        stopper.start()
        wait_until(lambda: store.pool.waiting == 1, what="the stop's report waiting for a place")
        store.shutdown("the server is shutting down (SIGTERM)")
        stopper.join(timeout=30)
        for t in blockers:
            t.join(timeout=30)
        r = answer["r"]
        assert r.status_code == 200, r.text
        done = r.json()
        assert done["status"] == "done" and done["verdict"] is None
        assert done["report_error"] == "the report was not computed: the server is shutting down (SIGTERM)"
        assert store.pool.running == 0
        http.post("/api/stop")
