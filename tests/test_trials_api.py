"""The trial routes end to end on a live uvicorn over the fake-robot console: the lease, the body
checks, the list, the report and the downloads with their content types and headers; ids and paths
that try to leave the data directory are refused; the token, the Origin check and the body bound hold
for these routes as for every other."""

from __future__ import annotations

import http.client
import io
import re
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from mcap.reader import make_reader

from tests.conftest import fake_controller, live_server, take_lease, wait_until

pytestmark = pytest.mark.integration

ID = re.compile(r"[0-9]{8}T[0-9]{6}Z-[a-z0-9-]{1,40}")


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[httpx.Client, Path]]:
    data = tmp_path / "trials"
    with fake_controller(**{"server.data_dir": data}) as (_, app), live_server(app) as url, \
            httpx.Client(base_url=url, timeout=30) as client:
        yield client, data


def test_record_list_stop_and_download_a_trial_with_the_lease(served: tuple[httpx.Client, Path]) -> None:
    http, data = served
    assert http.get("/api/trials").json() == []
    r = http.post("/api/trials", json={"name": "first"})
    assert r.status_code == 409 and "lease" in r.json()["detail"]
    lease = take_lease(http)
    refused = (({"name": 3}, "name", "string"), ({"name": "a" * 65}, "name", "64"),
               ({"name": "  "}, "name", "empty"), ({"name": "x", "notes": "n" * 2001}, "notes", "2000"),
               ({"name": "x", "extra": 1}, "extra", "not a known field"), ({}, "name", "required"))
    for body, field, words in refused:
        r = http.post("/api/trials", json=body, headers=lease)
        assert r.status_code == 422, (body, r.text)
        (problem,) = r.json()["errors"]
        assert problem["field"] == field and words in problem["message"], (body, problem)
    assert http.get("/api/trials").json() == [] and not data.exists()  # refused: nothing made

    r = http.post("/api/trials", json={"name": "Sidewinding, run #1", "notes": "dry floor"}, headers=lease)
    assert r.status_code == 201, r.text
    started = r.json()
    trial_id = started["id"]
    assert ID.fullmatch(trial_id) and trial_id.endswith("-sidewinding-run-1")
    assert started["status"] == "recording" and started["source"].startswith("api:127.0.0.1:")
    r = http.post("/api/trials", json={"name": "second"}, headers=lease)
    assert r.status_code == 409 and trial_id in r.json()["detail"]
    assert http.post("/api/run", headers=lease).status_code == 202
    wait_until(lambda: http.get("/api/trials").json()[0]["duration_s"] >= 1.0, what="1 s recorded")
    (listed,) = http.get("/api/trials").json()
    assert listed["status"] == "recording" and listed["ticks"] > 0 and listed["verdict"] is None
    for tail in ("/mcap", "/csv"):
        r = http.get(f"/api/trials/{trial_id}{tail}")
        assert r.status_code == 409 and "still recording" in r.json()["detail"]
    assert http.get(f"/api/trials/{trial_id}/report.html").status_code == 404

    assert http.post("/api/trials/current/stop").status_code == 409  # no lease
    r = http.post("/api/trials/current/stop", headers=lease)
    assert r.status_code == 200, r.text
    done = r.json()
    assert done["status"] == "done" and done["verdict"] in ("pass", "fail", "not_checkable")
    assert done["segments"] and done["segments"][0]["gait"]["name"] == "lateral_undulation"
    r = http.post("/api/trials/current/stop", headers=lease)
    assert r.status_code == 409 and r.json()["detail"].startswith("no trial is recording")
    http.post("/api/stop")

    detail = http.get(f"/api/trials/{trial_id}").json()
    assert detail["verdict"] == detail["report"]["verdict"] == done["verdict"]
    assert [t["id"] for t in http.get("/api/trials").json()] == [trial_id]

    mcap = http.get(f"/api/trials/{trial_id}/mcap")
    assert mcap.status_code == 200 and mcap.headers["content-type"] == "application/octet-stream"
    assert mcap.headers["content-disposition"] == f'attachment; filename="{trial_id}.mcap"'
    reader = make_reader(io.BytesIO(mcap.content))
    states = sum(1 for _, ch, _ in reader.iter_messages() if ch.topic == "/state")
    assert states == done["ticks"]
    csv = http.get(f"/api/trials/{trial_id}/csv")
    assert csv.status_code == 200 and csv.headers["content-type"] == "text/csv; charset=utf-8"
    assert len(csv.text.splitlines()) == done["ticks"] + 1
    page = http.get(f"/api/trials/{trial_id}/report.html")
    assert page.status_code == 200 and page.headers["content-type"] == "text/html; charset=utf-8"
    assert "sandbox" in page.headers["content-security-policy"] and "default-src 'none'" in \
        page.headers["content-security-policy"]
    assert page.headers["x-frame-options"] == "DENY" and page.headers["x-content-type-options"] == "nosniff"
    assert "Sidewinding, run #1" in page.text


def _raw_get(base: str, path: str) -> tuple[int, bytes]:
    """GET ``path`` exactly as written (httpx would resolve the dot segments before sending)."""
    parts = urlsplit(base)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=10)
    try:
        conn.request("GET", path)
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


def test_ids_and_paths_that_leave_the_data_dir_are_refused(served: tuple[httpx.Client, Path],
                                                           tmp_path: Path) -> None:
    http, data = served
    (tmp_path / "secret.txt").write_text("TOP SECRET")
    (tmp_path / "20260101T000000Z-secret").mkdir()
    (tmp_path / "20260101T000000Z-secret" / "meta.json").write_text("TOP SECRET")
    data.mkdir()
    base = str(http.base_url)
    paths = ["/api/trials/..%2Fsecret.txt/mcap", "/api/trials/..%2F..%2F..%2Fetc%2Fpasswd/csv",
             "/api/trials/%2e%2e/mcap", "/api/trials/../secret.txt", "/api/trials/../../secret.txt/mcap",
             "/api/trials/..%2F20260101T000000Z-secret",
             "/api/trials/20260101T000000Z-x%2F..%2F..%2Fsecret.txt",
             "/api/trials/20260101T000000Z-UPPER/mcap", "/api/trials/20260101T000000Z-nope/report.html",
             "/api/trials/20260101T000000Z-a%0A/csv", "/api/trials/%00/mcap"]
    for path in paths:
        status, body = _raw_get(base, path)
        assert status in (400, 404, 422), (path, status, body[:200])
        assert b"TOP SECRET" not in body and b"root:" not in body, path
    r = http.get("/api/trials/not-an-id")
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "trial_id"
    assert "20260101T120000Z-my-trial" in r.json()["detail"]
    r = http.get("/api/trials/20260101T000000Z-nope/mcap")
    assert r.status_code == 404 and r.json() == {"detail": "no trial 20260101T000000Z-nope"}


def test_the_token_the_origin_check_and_the_body_bound_cover_the_trial_routes(tmp_path: Path) -> None:
    token = "t0ken-for-the-test"
    auth = {"X-Token": token}
    with fake_controller(token=token, **{"server.data_dir": tmp_path / "trials"}) as (_, app), \
            live_server(app) as url, httpx.Client(base_url=url, timeout=30, headers=auth) as http:
        assert httpx.get(f"{url}/api/trials").status_code == 401
        lease = take_lease(http)
        r = http.post("/api/trials", json={"name": "x"}, headers={**lease, "Origin": "http://evil.example"})
        assert r.status_code == 403
        r = http.post("/api/trials", json={"name": "x", "notes": "n" * 70_000}, headers=lease)
        assert r.status_code == 413
        assert http.get("/api/trials").json() == []
        r = http.post("/api/trials", json={"name": "x"}, headers={**lease, "Origin": url})
        assert r.status_code == 201
        assert http.post("/api/trials/current/stop", headers=lease).json()["status"] == "done"


def test_a_repeated_listing_is_served_from_its_encoding_until_an_entry_changes(tmp_path: Path) -> None:
    """The page's JSON is reused only while it holds the same entries: a trial renamed on disk (another
    process) or saved by the store shows in the next listing once the index looks again."""
    import dataclasses
    import json

    from server.trials.store import TrialStore
    from tests.trial_fixtures import make_data_dir

    ids = make_data_dir(tmp_path, 3)
    with fake_controller(**{"server.data_dir": tmp_path}) as (_c, app), live_server(app) as url, \
            httpx.Client(base_url=url) as http:
        store: TrialStore = app.state.trial_store
        first = http.get("/api/trials").json()
        assert [t["id"] for t in first] == ids[::-1] and http.get("/api/trials").json() == first
        info = store.get(ids[0])
        store.save(dataclasses.replace(info, name="renamed by the store"))
        assert http.get("/api/trials").json()[-1]["name"] == "renamed by the store"
        meta = tmp_path / ids[1] / "meta.json"
        data = json.loads(meta.read_text())
        meta.write_text(json.dumps({**data, "name": "renamed on disk"}))
        store.index.rescan_s = 0.0  # the index looks again at once (it would within 2 s)
        assert http.get("/api/trials").json()[1]["name"] == "renamed on disk"
