"""The deadman: the lease holder's heartbeat must keep coming or the robot makes a controlled stop
and the lease is released. Emulator backend, TestClient."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.conftest import take_lease, wait_mode, wait_until

pytestmark = pytest.mark.integration


def _client(make_controller: Callable[..., tuple[Any, Any]], **kw: Any) -> TestClient:
    _, app = make_controller(**kw)
    return TestClient(app)


def _other_browser(client: TestClient) -> TestClient:
    """A second client of the same app with its own cookie jar (its own console session)."""
    return TestClient(client.app)


def _heartbeat_age(client: TestClient) -> float:
    lease = client.get("/api/state").json()["lease"]
    return float(lease["heartbeat_age_s"]) if lease else -1.0


def _running_under(client: TestClient, holder: str) -> dict[str, str]:
    """Take the lease and run under it; a new lease if the deadman took the last one before the run came.

    With a deadman of a few tenths of a second, a starved test process (the parallel suite) can be slower
    than that between two requests: the run is then refused (409) for a lapsed lease, rightly, and that
    try proves nothing about what the test is for."""
    refused: list[str] = []
    for _try in range(5):
        lease = take_lease(client, holder)
        r = client.post("/api/run", headers=lease)
        if r.status_code == 202:
            return lease
        assert r.status_code == 409 and "lease" in r.text, r.text
        refused.append(r.text)
    raise AssertionError(f"every run was refused: {refused}")


def _deadman_stopped(client: TestClient, holder: str, says: str) -> dict[str, Any] | None:
    """The State once it is idle with the deadman's warning about ``holder`` saying ``says``."""
    s = client.get("/api/state").json()
    warned = any(w["code"] == "deadman" and repr(holder) in w["message"] and says in w["message"]
                 for w in s["warnings"])
    return s if warned and s["mode"] == "idle" else None


def test_a_rest_heartbeat_reaches_the_deadman(make_controller: Callable[..., Any]) -> None:
    """Whether a heartbeat arrives in time is the deadman's logic, tested tick by tick on an injected
    clock (tests/test_core_loop.py); here: a REST heartbeat really resets the age the deadman reads."""
    with _client(make_controller, deadman_s=60.0) as client:
        lease = take_lease(client, "alice")
        aged = wait_until(lambda: (a := _heartbeat_age(client)) >= 0.3 and a, what="the heartbeat to age")
        assert client.post("/api/lease/heartbeat", headers=lease).status_code == 200
        wait_until(lambda: 0.0 <= _heartbeat_age(client) < aged, what="the heartbeat age to reset")


def test_a_websocket_heartbeat_reaches_the_deadman(make_controller: Callable[..., Any]) -> None:
    with _client(make_controller, deadman_s=60.0) as client:
        lease = take_lease(client, "alice")
        with client.websocket_connect("/ws") as ws:
            aged = wait_until(lambda: (a := _heartbeat_age(client)) >= 0.3 and a, what="the heartbeat to age")
            ws.send_json({"type": "heartbeat", "lease": lease["X-Lease"]})
            wait_until(lambda: 0.0 <= _heartbeat_age(client) < aged, what="the heartbeat age to reset")


def test_silence_makes_a_controlled_stop_and_frees_the_lease(make_controller: Callable[..., Any]) -> None:
    with _client(make_controller, deadman_s=0.3) as client:
        lease = _running_under(client, "alice")
        # The warning says the deadman found the robot moving ("controlled stop"): a poller starved past
        # the run and its ramp (the parallel suite) would miss every moving state. (The ramp through
        # stopping is asserted tick by tick in tests/test_core_loop.py.)
        s = wait_until(lambda: _deadman_stopped(client, "alice", "controlled stop, lease released"),
                       timeout_s=15, what="the deadman stop")
        assert s["lease"] is None
        assert s["last_command"]["source"] == "deadman"
        # The old lease is gone: its heartbeat is refused, and motion with it too.
        assert client.post("/api/lease/heartbeat", headers=lease).status_code == 409
        assert client.post("/api/run", headers=lease).status_code == 409


def test_a_lease_in_the_websocket_url_is_not_a_heartbeat(make_controller: Callable[..., Any]) -> None:
    """The lease id is a secret: it travels in the message, never in a URL that lands in logs."""
    with _client(make_controller, deadman_s=0.3) as client:
        lease = _running_under(client, "alice")
        with client.websocket_connect(f"/ws?lease={lease['X-Lease']}") as ws:
            ws.send_json({"type": "heartbeat"})
            error = wait_until(lambda: (m := ws.receive_json()).get("type") == "error" and m,
                             what="the error answer to a heartbeat without a lease")
            assert "lease" in error["detail"]
            # Neither the socket nor its heartbeats kept the lease: the deadman stopped the running robot.
            s = wait_until(lambda: _deadman_stopped(client, "alice", "controlled stop, lease released"),
                           timeout_s=15, what="the deadman stop")
            assert s["lease"] is None


def test_deadman_zero_is_off(make_controller: Callable[..., Any]) -> None:
    with _client(make_controller, deadman_s=0.0) as client:
        lease = take_lease(client)
        client.post("/api/run", headers=lease)
        wait_mode(client, "running")
        time.sleep(1.0)  # no heartbeat at all, far past any deadman
        s = client.get("/api/state").json()
        assert s["mode"] == "running" and s["lease"] is not None and s["deadman_s"] == 0.0


def test_idle_lease_lapses_too(make_controller: Callable[..., Any]) -> None:
    with _client(make_controller, deadman_s=0.2) as client:
        take_lease(client, "alice")
        bob = _other_browser(client)
        r = bob.post("/api/lease", json={"name": "bob"})
        assert r.status_code == 409 and r.json()["holder"] == "alice"
        r = wait_until(lambda: (x := bob.post("/api/lease", json={"name": "bob"})).status_code == 200 and x,
                     what="the lease to lapse")
        assert r.json()["holder"] == "bob"
        # The lease is free the moment the gait thread drops it; the State with the warning is published at
        # the end of that tick, which a starved gait thread can reach after bob's request is answered.
        s = wait_until(lambda: _deadman_stopped(client, "alice", "lease released"), what="the warning")
        assert "stop" not in next(w["message"] for w in s["warnings"] if w["code"] == "deadman")


def test_silence_during_a_transition_halts_it_where_it_is(make_controller: Callable[..., Any]) -> None:
    """An operator's Stop lets a transition finish; a lapsed deadman must not: rolling the planes
    for seconds with nobody watching is motion without a live operator."""
    with _client(make_controller, deadman_s=0.3) as client:
        lease = take_lease(client, "alice")
        target = [90.0, -90.0, 90.0, -90.0, 90.0]  # several seconds of rolling at the worm gears
        assert client.put("/api/morphology", json={"beta_deg": target}, headers=lease).status_code == 202
        seen: list[str] = []

        def idle() -> dict[str, Any] | None:
            x = client.get("/api/state").json()
            seen.append(x["mode"])
            return x if x["mode"] == "idle" and "transitioning" in seen else None

        s = wait_until(idle, timeout_s=10, what="the deadman to end the transition")
        assert s["lease"] is None and s["transition"] is None
        assert any(w["code"] == "deadman" and "transition halted" in w["message"] for w in s["warnings"])
        # Halted short of the target, and the planes it reached are now the morphology.
        assert not np.allclose(s["joints"]["beta_cmd_deg"], target, atol=1.0)
        assert np.allclose(s["morphology"]["beta_deg"], s["joints"]["beta_cmd_deg"], atol=1e-9)
        # Nothing moves afterwards.
        later = wait_until(lambda: (x := client.get("/api/state").json())["tick"] > s["tick"] + 20 and x)
        assert later["joints"]["alpha_cmd_deg"] == s["joints"]["alpha_cmd_deg"]
        assert later["joints"]["beta_cmd_deg"] == s["joints"]["beta_cmd_deg"]
