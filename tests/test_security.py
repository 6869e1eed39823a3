"""The edge against other sites and other hosts, against a real uvicorn: Origin, Host (DNS rebinding),
framing, the token on every endpoint and both WebSockets, the ?token= redirect and offline /docs."""

from __future__ import annotations

import re
import socket
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest
import websockets.sync.client as ws_client
from websockets.exceptions import InvalidStatus

from server.api.guard import host_name, normalise_origin
from tests.conftest import fake_controller, live_server, take_lease

pytestmark = pytest.mark.integration

TOKEN = "security-token-456"
EVIL = "http://evil.example"


@pytest.mark.parametrize(("origin", "normal"), [
    ("http://127.0.0.1:8000", "http://127.0.0.1:8000"), ("HTTP://LocalHost:80", "http://localhost"),
    ("https://robot.lab:443", "https://robot.lab"), ("http://[::1]:8000", "http://[::1]:8000"),
    ("null", None), ("file://", None), ("http://a.b/path", None), ("http://u@a.b", None),
    ("http://a:99999", None),
])
def test_normalise_origin(origin: str, normal: str | None) -> None:
    assert normalise_origin(origin) == normal


@pytest.mark.parametrize(("host", "name"), [
    ("127.0.0.1:8000", "127.0.0.1"), ("LOCALHOST", "localhost"), ("[::1]:80", "::1"),
    ("evil.example", "evil.example"),
    ("a b", None), ("x:99999", None), ("u@host", None), ("", None),
])
def test_host_name(host: str, name: str | None) -> None:
    assert host_name(host) == name


@pytest.fixture(scope="module")
def loopback() -> Iterator[tuple[Any, str]]:
    """A console on the default loopback bind (no token), allowing one extra origin."""
    with (fake_controller(**{"server.allowed_origins": ["https://robot.lab"]}) as (controller, app),
          live_server(app) as base):
        yield controller, base


def _state(base: str) -> dict[str, Any]:
    return httpx.get(f"{base}/api/state").json()


def test_a_foreign_origin_changes_nothing_not_even_the_estop(loopback: tuple[Any, str]) -> None:
    _, base = loopback
    before = _state(base)
    for path in ("/api/estop", "/api/stop", "/api/lease", "/api/run"):
        for origin in (EVIL, "null", base.replace("127.0.0.1", "localhost")):
            r = httpx.post(f"{base}{path}", headers={"Origin": origin}, json={"name": "x"})
            assert r.status_code == 403, (path, origin, r.status_code)
            assert "cross-origin" in r.json()["detail"]
    # A no-cors form post carries no JSON type and no lease: refused all the same.
    r = httpx.post(f"{base}/api/estop", headers={"Origin": EVIL, "Content-Type": "text/plain"}, content=b"x")
    assert r.status_code == 403
    after = _state(base)
    assert after["mode"] == before["mode"] == "idle" and after["lease"] is None
    assert after["last_command"] == before["last_command"]


def test_own_and_allowed_origins_and_no_origin_are_served(loopback: tuple[Any, str]) -> None:
    _, base = loopback
    port = urlsplit(base).port
    assert httpx.post(f"{base}/api/stop", headers={"Origin": base}).status_code == 202
    assert httpx.post(f"http://localhost:{port}/api/stop", headers={"Origin": f"http://localhost:{port}"}
                      ).status_code == 202
    assert httpx.post(f"{base}/api/stop", headers={"Origin": "https://robot.lab"}).status_code == 202
    assert httpx.post(f"{base}/api/stop").status_code == 202  # curl, scripts
    # Reads change nothing, so they are not guarded.
    assert httpx.get(f"{base}/api/health", headers={"Origin": EVIL}).status_code == 200


def test_websockets_refuse_a_foreign_origin(loopback: tuple[Any, str]) -> None:
    _, base = loopback
    ws = base.replace("http://", "ws://")
    for path in ("/ws", "/viser"):
        with pytest.raises(InvalidStatus) as e, ws_client.connect(f"{ws}{path}", origin=EVIL, open_timeout=5):
            pass
        assert e.value.response.status_code == 403, path
    with ws_client.connect(f"{ws}/ws", origin=base, open_timeout=5) as sock:
        assert "mode" in sock.recv(timeout=5)


def _raw_get(base: str, host: bytes) -> int:
    """GET /api/health with a Host header of any bytes (httpx would refuse to send some)."""
    url = urlsplit(base)
    with socket.create_connection((url.hostname, url.port), timeout=10) as s:
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: " + host + b"\r\nConnection: close\r\n\r\n")
        head = s.recv(4096)
    return int(head.split()[1])


def test_only_loopback_host_names_are_served_on_loopback(loopback: tuple[Any, str]) -> None:
    _, base = loopback
    port = str(urlsplit(base).port).encode()
    for host in (b"127.0.0.1:" + port, b"localhost:" + port, b"LOCALHOST", b"127.0.0.5:" + port,
                 b"[::1]:" + port, b"robot.lab"):
        assert _raw_get(base, host) == 200, host
    for host in (b"evil.example:" + port, b"127.0.0.1.evil.example", b"192.168.1.20:" + port):
        assert _raw_get(base, host) == 421, host  # DNS rebinding: the attacker's name points at 127.0.0.1
    assert _raw_get(base, b"a@b:1") == 400
    url = urlsplit(base)
    # The rebinding browser's socket: connected to 127.0.0.1, naming the attacker's host.
    sock = socket.create_connection((url.hostname, url.port), timeout=10)
    with pytest.raises(InvalidStatus) as e, ws_client.connect(f"ws://evil.example:{url.port}/ws", sock=sock,
                                                              open_timeout=5):
        pass
    assert e.value.response.status_code == 421


def test_pages_cannot_be_framed_by_others_and_viser_only_by_the_console(loopback: tuple[Any, str]) -> None:
    _, base = loopback
    for path in ("/", "/api/state", "/docs"):
        r = httpx.get(f"{base}{path}")
        assert r.headers["content-security-policy"] == "frame-ancestors 'none'", path
        assert r.headers["x-frame-options"] == "DENY"
    r = httpx.get(f"{base}/viser/index.html")  # headless here: a 404, but the policy is the path's
    assert r.headers["content-security-policy"] == "frame-ancestors 'self'"
    assert r.headers["x-frame-options"] == "SAMEORIGIN"


def test_docs_and_redoc_load_with_no_network(loopback: tuple[Any, str]) -> None:
    _, base = loopback
    for page in ("/docs", "/redoc"):
        html = httpx.get(f"{base}{page}").text
        urls = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html)
        urls += re.findall(r"""(?:url|openapi_url|spec-url)\s*[:=]\s*["']([^"']+)["']""", html)
        assert any(u.endswith(".js") for u in urls), (page, urls)
        for url in urls:
            assert not urlsplit(url).netloc, f"{page} loads {url} from another host"
            assert httpx.get(f"{base}{url}").status_code == 200, (page, url)


# ------------------------------------------------------------------------------ non-loopback: the token


@pytest.fixture(scope="module")
def secured() -> Iterator[str]:
    with (fake_controller(token=TOKEN, **{"server.host": "0.0.0.0"}) as (_, app),
          live_server(app, host="0.0.0.0") as base):
        yield base


def _operations(base: str) -> list[tuple[str, str]]:
    schema = httpx.get(f"{base}/openapi.json", headers={"X-Token": TOKEN}).json()
    ops = [(m.upper(), p.replace("{motor_id}", "1")) for p, item in schema["paths"].items() for m in item]
    assert len(ops) >= 14, ops
    return [*ops, ("GET", "/"), ("GET", "/docs"), ("GET", "/redoc"), ("GET", "/openapi.json"),
            ("GET", "/docs-assets/swagger-ui-bundle.js"), ("GET", "/viser/")]


def test_every_endpoint_refuses_a_missing_or_wrong_token(secured: str) -> None:
    before = httpx.get(f"{secured}/api/state", headers={"X-Token": TOKEN}).json()
    for method, path in _operations(secured):
        wrong = ({}, {"X-Token": "wrong"}, {"Authorization": "Bearer wrong"}, {"Cookie": "milr_token=wrong"})
        for headers in wrong:
            r = httpx.request(method, f"{secured}{path}", headers=headers, json={"name": "x"})
            assert r.status_code == 401, (method, path, headers, r.status_code)
        assert httpx.request(method, f"{secured}{path}?token=wrong").status_code == 401, path
    after = httpx.get(f"{secured}/api/state", headers={"X-Token": TOKEN}).json()
    assert after["last_command"] == before["last_command"] and after["lease"] is None


def test_both_websockets_refuse_a_missing_or_wrong_token(secured: str) -> None:
    ws = secured.replace("http://", "ws://")
    for path in ("/ws", "/viser"):
        for headers in ({}, {"X-Token": "wrong"}, {"Cookie": "milr_token=wrong"}):
            with (pytest.raises(InvalidStatus) as e,
                  ws_client.connect(f"{ws}{path}", additional_headers=headers, open_timeout=5)):
                pass
            assert e.value.response.status_code == 401, (path, headers)


def test_a_foreign_origin_is_refused_even_with_the_token(secured: str) -> None:
    r = httpx.post(f"{secured}/api/estop", headers={"X-Token": TOKEN, "Origin": EVIL})
    assert r.status_code == 403
    assert httpx.get(f"{secured}/api/state", headers={"X-Token": TOKEN}).json()["mode"] == "idle"


def test_the_page_sheds_the_token_from_its_url(secured: str) -> None:
    with httpx.Client(base_url=secured) as c:
        r = c.get("/", params={"token": TOKEN, "view": "3d"})
        assert r.status_code == 303 and r.headers["location"] == "/?view=3d"
        assert c.cookies.get("milr_token") == TOKEN
        page = c.get(r.headers["location"])
        assert page.status_code == 200 and "<html" in page.text.lower()
        # A script's API call with ?token= is answered as is (the access log redacts it).
        assert c.get("/api/health", params={"token": TOKEN}).status_code == 200


def test_the_token_redirect_never_leaves_the_server(secured: str) -> None:
    url = urlsplit(secured)
    with socket.create_connection((url.hostname, url.port), timeout=10) as s:
        s.sendall(f"GET //evil.example/x?token={TOKEN} HTTP/1.1\r\nHost: {url.netloc}\r\n"
                  "Connection: close\r\n\r\n".encode())
        head = s.recv(4096).decode("latin-1")
    assert head.startswith("HTTP/1.1 303")
    assert re.search(r"(?im)^location: /evil\.example/x\r$", head), head


def test_a_lease_taken_with_the_cookie_works(secured: str) -> None:
    with httpx.Client(base_url=secured, cookies={"milr_token": TOKEN}) as c:
        lease = take_lease(c, "cookie")
        assert c.post("/api/home", headers=lease).status_code == 202
        assert c.request("DELETE", "/api/lease", headers=lease).status_code == 200
