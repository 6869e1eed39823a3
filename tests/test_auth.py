"""Token auth on a non-loopback bind: a real uvicorn bound to 0.0.0.0, reached via 127.0.0.1."""

from __future__ import annotations

import json

import httpx
import pytest
import websockets.sync.client as ws_client
from websockets.exceptions import InvalidStatus

from server.api.auth import SESSION_COOKIE, is_loopback, scope_parts, token_ok
from tests.conftest import fake_controller, live_server, wait_until

pytestmark = pytest.mark.integration

TOKEN = "test-token-123"


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("localhost", True),
     ("0.0.0.0", False), ("::", False), ("192.168.1.20", False), ("example.org", False)],
)
def test_is_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_token_ok_sources() -> None:
    assert token_ok({}, {}, {}, None)
    assert not token_ok({}, {}, {}, "t")
    assert token_ok({"authorization": "Bearer t"}, {}, {}, "t")
    assert token_ok({"x-token": "t"}, {}, {}, "t")
    assert token_ok({}, {"token": "t"}, {}, "t")
    assert token_ok({}, {}, {"milr_token": "t"}, "t")
    assert not token_ok({"x-token": "u"}, {"token": "v"}, {"milr_token": "w"}, "t")


def test_a_malformed_cookie_header_carries_no_token_but_the_header_still_counts() -> None:
    scope = {"headers": [(b"cookie", b"a,b=c; milr_token=t"), (b"x-token", b"t")], "query_string": b""}
    headers, query, cookies = scope_parts(scope)
    assert cookies == {} and token_ok(headers, query, cookies, "t")
    good = {"headers": [(b"cookie", b"a=b; milr_token=t")], "query_string": b""}
    assert scope_parts(good)[2] == {"a": "b", "milr_token": "t"}


@pytest.fixture(scope="module")
def secured() -> str:
    with fake_controller(token=TOKEN) as (_, app), live_server(app, host="0.0.0.0") as base:
        yield base


def test_without_token_everything_is_401_and_nothing_moves(secured: str) -> None:
    ok = {"X-Token": TOKEN}
    before = httpx.get(f"{secured}/api/state", headers=ok).json()
    for method, path in (("GET", "/api/state"), ("GET", "/api/health"), ("POST", "/api/estop"),
                         ("POST", "/api/stop"), ("POST", "/api/lease"), ("GET", "/"), ("GET", "/docs")):
        r = httpx.request(method, f"{secured}{path}", json={"name": "x"} if path == "/api/lease" else None)
        assert r.status_code == 401, (path, r.status_code)
        assert "token" in r.json()["detail"]
        assert "set-cookie" not in r.headers  # no session (nor token cookie) for a refused request
    r = httpx.post(f"{secured}/api/estop", headers={"X-Token": "wrong"})
    assert r.status_code == 401
    after = httpx.get(f"{secured}/api/state", headers=ok).json()
    assert after["mode"] == before["mode"] == "idle" and after["lease"] is None
    assert after["last_command"] == before["last_command"]


def test_token_via_header_bearer_query_and_cookie(secured: str) -> None:
    assert httpx.get(f"{secured}/api/health", headers={"X-Token": TOKEN}).status_code == 200
    assert httpx.get(f"{secured}/api/health", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert httpx.get(f"{secured}/api/health", params={"token": TOKEN}).status_code == 200
    assert httpx.get(f"{secured}/api/health", cookies={"milr_token": TOKEN}).status_code == 200


def test_page_opened_with_token_sets_the_cookie(secured: str) -> None:
    with httpx.Client(base_url=secured) as c:
        r = c.get("/api/health", params={"token": TOKEN})
        assert r.status_code == 200
        assert c.cookies.get("milr_token") == TOKEN
        session = c.cookies.get(SESSION_COOKIE)
        assert session  # the console session comes with the first authorised answer
        assert c.get("/api/state").status_code == 200  # the cookie alone now suffices
        assert c.get("/api/lease").json()["yours"] is False
        lease = c.post("/api/lease", json={"name": "remote"}).json()["lease"]
        assert c.get("/api/lease").json() == {"holder": "remote", "yours": True, "lease": lease,
                                              "deadman_s": 0.0}
        assert c.cookies.get(SESSION_COOKIE) == session
        assert c.request("DELETE", "/api/lease", headers={"X-Lease": lease}).status_code == 200


def test_websocket_needs_the_token(secured: str) -> None:
    url = secured.replace("http://", "ws://") + "/ws"
    with pytest.raises(InvalidStatus) as e, ws_client.connect(url, open_timeout=5):
        pass
    assert e.value.response.status_code == 401
    with ws_client.connect(f"{url}?token={TOKEN}", open_timeout=5) as ws:
        state = json.loads(ws.recv(timeout=5))
        assert state["mode"] == "idle"
    with ws_client.connect(url, additional_headers={"Cookie": f"milr_token={TOKEN}"}, open_timeout=5) as ws:
        assert "joints" in json.loads(ws.recv(timeout=5))


def test_loopback_bind_needs_no_token() -> None:
    with fake_controller(token=None) as (_, app), live_server(app, host="127.0.0.1") as base:
        r = wait_until(lambda: (x := httpx.get(f"{base}/api/health")).status_code == 200 and x)
        assert r.json()["status"] == "ok"
