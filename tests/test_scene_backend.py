"""What crosses between the console and its scene process: the State decoded from the stream, commands
sent as the page sends them, refusals carried back whole, and the checks on viser's own port.

The API is the real app on the emulator (or the twin) served by uvicorn; the client is the one the scene
process runs.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import math
import statistics
from collections.abc import Iterator
from typing import Any

import pytest
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

import kinematics as kin
from hardware.arenas import Arena
from server.api.logs import QuietPolls
from server.api.telemetry import encode_state
from server.core import EStop, Home, PatchGait, Reset, Run, SetGait, SetMorphology, Stop
from server.core.errors import Rejected
from server.core.ratelog import RateLimitedLog
from server.core.state import State, from_user_dict
from server.scene.backend import BackendClient, request_of
from server.scene.wire import refusal
from tests.conftest import emulator_controller, live_server, wait_until

pytestmark = pytest.mark.integration

DEG = math.pi / 180


def _same(a: Any, b: Any, path: str = "state") -> None:
    """Field by field equality, floats to 1e-9 (the gait is published rounded to 1e-9 of its unit)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert isinstance(b, float) and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12), (path, a, b)
    else:
        assert a == b and type(a) is type(b), (path, a, b)


@pytest.fixture
def console() -> Iterator[tuple[Any, BackendClient]]:
    with emulator_controller() as (controller, app), live_server(app) as url:
        client = BackendClient(url)
        client.connect(timeout_s=30)
        try:
            yield controller, client
        finally:
            client.close()


def test_the_streamed_state_is_the_published_one(console: tuple[Any, BackendClient]) -> None:
    controller, client = console
    lease = controller.acquire_lease("test")
    controller.submit(Run(), source="test", lease_id=lease.lease_id)
    wait_until(lambda: client.snapshot().motion == "running", what="a running state on the stream")
    state = controller.snapshot()
    # Through the JSON every client gets and back: the same State, field by field.
    _same(state, from_user_dict(State, json.loads(encode_state(state))))
    assert client.geometry == controller.geometry
    streamed = client.snapshot()
    assert isinstance(streamed, State) and streamed.joints.cable_left_ids == state.joints.cable_left_ids


def test_the_twin_state_with_world_and_arena_round_trips() -> None:
    arena = Arena(kind="lattice", rows=2, columns=2)
    with emulator_controller(backend="sim", **{"sim.arena": arena}) as (controller, _app):
        state = wait_until(lambda: (s := controller.snapshot()).world is not None and s, what="world truth")
        back = from_user_dict(State, json.loads(encode_state(state)))
        _same(state, back)
        assert back.arena == arena and back.world is not None and len(back.world.modules_m) == 6


def test_json_that_is_not_a_state_is_refused_by_field() -> None:
    with emulator_controller() as (controller, _app):
        good = json.loads(encode_state(controller.snapshot()))
    with pytest.raises(ValueError, match=r"State\.loop must be an object"):
        from_user_dict(State, {**good, "loop": "fast"})
    with pytest.raises(ValueError, match=r"State\.tick must be int"):
        from_user_dict(State, {**good, "tick": "7"})
    with pytest.raises(ValueError, match=r"State\.joints\.alpha_cmd_deg is missing"):
        from_user_dict(State, {**good, "joints": {k: v for k, v in good["joints"].items()
                                                  if k != "alpha_cmd_deg"}})
    with pytest.raises(ValueError, match="gait is missing the field 'A_deg'"):
        from_user_dict(State, {**good, "gait": {"name": "rolling"}})
    assert from_user_dict(State, good).tick == good["tick"]


def test_every_panel_command_goes_through_the_api_with_the_cores_answer(
        console: tuple[Any, BackendClient]) -> None:
    controller, client = console
    # Without the lease: the core's conflict, carried back whole.
    with pytest.raises(Rejected) as no_lease:
        client.submit(Run(), source="viser:1", lease_id=None)
    assert no_lease.value.kind == "conflict" and "needs the control lease" in no_lease.value.message
    grant = client.acquire_lease("viser client 1")
    lease = grant.lease_id
    # A value past its bound: the same refusal, field and all, as a direct submit gives.
    bad = PatchGait((("A", 95 * DEG),))
    with pytest.raises(Rejected) as direct:
        controller.submit(bad, source="test", lease_id=lease)
    with pytest.raises(Rejected) as remote:
        client.submit(bad, source="viser:1", lease_id=lease)
    assert (remote.value.kind, remote.value.field, remote.value.message) == (
        direct.value.kind, "A_deg", direct.value.message)
    nan = PatchGait((("A", math.nan),))
    with pytest.raises(Rejected, match="A_deg must be a finite number, got nan"):
        client.submit(nan, source="viser:1", lease_id=lease)
    gait = dataclasses.replace(controller.snapshot().gait, name="lateral_undulation", A=30 * DEG, xi=1.2)
    for command in (SetGait(gait), PatchGait((("offset", 5 * DEG), ("G", (0.5,) * 5))),
                    SetMorphology("planar"), Run(), Stop(), Home(transition="home")):
        seq = client.submit(command, source="viser:1", lease_id=lease)
        assert seq > 0
    target = wait_until(lambda: (s := controller.snapshot()).gait.offset > 0 and s.gait, what="the patch")
    assert math.isclose(target.A, 30 * DEG) and math.isclose(target.xi, 1.2)
    assert pytest.approx((0.5,) * 5) == target.G
    client.submit(EStop(), source="viser:1")
    wait_until(lambda: controller.snapshot().mode == "estop", what="the e-stop")
    reset = Reset()
    client.submit(reset, source="viser:1", lease_id=lease)
    assert client.wait_done(reset) == "idle"
    assert client.lease_for(None) is None
    client.release_lease(lease)
    assert controller.lease_holder() is None


def test_a_custom_morphology_is_sent_in_degrees() -> None:
    beta = (0.5, -0.25, 0.0, 1.0, -1.5)
    method, path, body = request_of(SetMorphology("custom", beta=beta, transition="compliant"))
    assert (method, path) == ("PUT", "/api/morphology")
    assert body == {"beta_deg": [round(math.degrees(b), 9) for b in beta], "transition": "compliant"}
    assert request_of(SetMorphology("sidewinding"))[2] == {"name": "sidewinding"}


def test_the_page_session_and_the_panel_share_one_lease(console: tuple[Any, BackendClient]) -> None:
    controller, client = console
    session = "s" * 24
    grant = controller.acquire_lease("page", owner=session)
    mine = wait_until(lambda: client.lease_for(session), what="the session's lease through the API")
    assert mine.lease_id == grant.lease_id and mine.holder == "page"
    assert client.lease_for("t" * 24) is None  # another browser's session holds nothing
    with pytest.raises(Rejected, match="held by 'page'"):
        client.acquire_lease("viser client 3", owner="t" * 24)


def test_viser_port_checks() -> None:
    def h(*pairs: tuple[str, str]) -> Headers:
        headers = Headers()
        for k, v in pairs:
            headers[k] = v
        return headers

    assert refusal(h(("Host", "127.0.0.1:9000"))) is None
    assert refusal(h(("Host", "localhost:9000"), ("Origin", "http://localhost:9000"))) is None
    assert refusal(h(("Host", "[::1]:9000"))) is None
    assert "cross-origin" in str(refusal(h(("Host", "127.0.0.1:9000"), ("Origin", "http://evil.example"))))
    assert "not a loopback" in str(refusal(h(("Host", "evil.example:9000"))))
    assert "Host" in str(refusal(h(("Host", "127.0.0.1:9000"), ("Host", "evil.example"))))
    assert "Origin" in str(refusal(h(("Host", "127.0.0.1:9000"), ("Origin", "a"), ("Origin", "b"))))
    assert refusal(h()) is not None
    # Bound elsewhere (milr replay --host), any Host; still no other site's page.
    assert refusal(h(("Host", "192.168.1.5:8090")), loopback=False) is None
    assert refusal(h(("Host", "192.168.1.5:8090"), ("Origin", "http://evil.example")), loopback=False)


def test_a_flood_of_refusals_is_a_few_lines(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    limited = RateLimitedLog(logging.getLogger("test.flood"), interval_s=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="test.flood"):
        written = [limited.warn("size", "refused %s", i) for i in range(1000)]
        now[0] = 5.1
        assert limited.warn("size", "refused %s", "again")
        assert limited.warn("origin", "refused %s", "other")  # another kind is not held back
    assert written.count(True) == 1 and limited.refused == 1002
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "refused 0"
    assert lines[1] == "refused again (999 more like it in the last 5 s not logged)"
    assert len(lines) == 3


def test_polls_answered_200_leave_the_access_log() -> None:
    quiet = QuietPolls()

    def record(method: str, path: str, status: int) -> logging.LogRecord:
        return logging.LogRecord("uvicorn.access", logging.INFO, "", 0, '%s - "%s %s HTTP/%s" %d',
                                 ("127.0.0.1:5", method, path, "1.1", status), None)

    assert not quiet.filter(record("POST", "/api/lease/heartbeat", 200))
    assert not quiet.filter(record("GET", "/api/scene", 200))
    assert quiet.filter(record("POST", "/api/lease/heartbeat", 409))  # a refused heartbeat is news
    assert quiet.filter(record("POST", "/api/run", 202))


class _NoScene:
    secret = "x" * 32

    def endpoint(self) -> None:
        return None

    def status(self) -> Any:
        from server.api.scene_link import SceneStatus

        return SceneStatus(state="restarting", detail="the 3D scene process exited with status 1")


def test_the_proxy_says_why_while_no_scene_runs() -> None:
    from fastapi import FastAPI

    from server.api.viser_proxy import viser_proxy_router

    app = FastAPI()
    app.include_router(viser_proxy_router(scene=_NoScene(), token=None))
    with live_server(app) as url, connect(url.replace("http", "ws") + "/viser", open_timeout=10) as ws, \
            pytest.raises(ConnectionClosed) as closed:
        ws.recv(timeout=10)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1013
    assert "exited with status 1" in closed.value.rcvd.reason


def test_kinematics_geometry_survives_the_api_units() -> None:
    from server.scene.backend import geometry_from_user

    g = kin.RobotGeometry(n_joints=4, module_length_m=0.1, bend_limit_rad=60 * DEG)
    user = {"geometry": {"n_joints": 4, "module_length_mm": 100.0, "diameter_mm": g.diameter_m * 1e3,
                         "cable_offset_mm": g.cable_offset_m * 1e3, "joint_offset_mm": g.joint_offset_m * 1e3,
                         "pulley_radius_mm": g.pulley_radius_m * 1e3,
                         "slack_mm_per_rad": g.slack_m_per_rad * 1e3, "bend_limit_deg": 60.0,
                         "roll_gear_ratio": g.roll_gear_ratio}}
    back = geometry_from_user(user)
    assert back.n_joints == 4 and math.isclose(back.module_length_m, 0.1)
    assert math.isclose(back.bend_limit_rad, 60 * DEG)


def test_the_scene_process_streams_at_its_frame_rate_and_the_page_at_the_shared_rate() -> None:
    """The scene's /ws (told apart by its secret) comes from a hub at --scene-fps; every other client
    shares the ws_rate_hz hub. Counted in ticks of the 100 Hz loop, not in wall time."""
    from websockets.sync.client import connect as ws_connect

    from tests.e2e.stack import running_stack

    with running_stack(overrides={"server.scene_fps": 25.0, "ws_rate_hz": 10.0}) as stack:
        client = stack.scene.controller
        assert isinstance(client, BackendClient)
        ticks: list[int] = []
        unsubscribe = client.subscribe(lambda s: ticks.append(s.tick))
        page: list[int] = []
        with ws_connect(f"{stack.ws_url}/ws", open_timeout=10) as ws:
            while len(page) < 12:
                page.append(int(json.loads(ws.recv(timeout=10))["tick"]))
        wait_until(lambda: len(ticks) >= 12, what="the scene's states")
        unsubscribe()

    def steps(seen: list[int]) -> list[int]:
        return [b - a for a, b in itertools.pairwise(seen[1:])]  # the first: the initial snapshot

    # Every 4th tick for the scene (100/25), every 10th for the page (100/10). A hub sends the first
    # State at least that many ticks after the last one it sent, and the tick counts periods: after a
    # skipped period a step is one longer, never shorter.
    assert min(steps(ticks)) == 4 and statistics.median(steps(ticks)) == 4, steps(ticks)
    assert min(steps(page)) == 10 and statistics.median(steps(page)) == 10, steps(page)


def test_handshakes_from_outside_the_proxy_are_budgeted() -> None:
    from server.scene.wire import HandshakeBudget

    now = [0.0]
    budget = HandshakeBudget(rate_per_s=10.0, burst=20, clock=lambda: now[0])
    assert sum(budget.take() for _ in range(100)) == 20  # the burst, then nothing at the same instant
    now[0] = 1.0
    assert sum(budget.take() for _ in range(100)) == 10  # ten a second after it
    now[0] = 100.0
    assert sum(budget.take() for _ in range(100)) == 20  # refilled to the burst, never beyond
