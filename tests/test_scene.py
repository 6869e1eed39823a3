"""The 3D scene and its GUI panel, headless, on the emulated robot (real controller, real viser, real proxy).

GUI actions go through the real viser WebSocket protocol (``ViserWireClient``) via the FastAPI proxy,
and their effect is read back through the REST API, as a script would see it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import time
from collections.abc import Iterator

import httpx
import numpy as np
import psutil
import pytest
import viser
import viser.transforms as vtf
import websockets
from websockets.sync.client import connect

import kinematics as kin
from server.api.viser_proxy import VISER_CLIENT_DIR
from server.core.bounds import BETA_BOUND, PARAM_BOUNDS
from server.core.commands import Run, SetGait
from server.core.state import JointsState, LoopState, MorphologyState, State
from server.scene import DrawnFrame, RobotPose, RobotView, props
from server.scene.meshes import HOUSING_RGB, UNCERTAIN_RGB
from server.scene.plots import Plots, alpha_series_index
from server.scene.poses import wxyz_from_matrix
from server.scene.status import slider_label
from tests.conftest import wait_until
from tests.e2e.stack import (
    VISER_SUBPROTOCOL,
    Stack,
    ViserWireClient,
    open_wire_client,
    running_stack,
)

pytestmark = pytest.mark.integration


@pytest.fixture
def stack() -> Iterator[Stack]:
    with running_stack() as s:
        yield s


def drawn_after(stack: Stack, *, tick: int) -> DrawnFrame:
    """The scene's module frames (read from the server-side node handles) for a State past ``tick``."""
    return wait_until(
        lambda: (f := stack.scene.drawn()).state is not None and f.state.tick > tick and f,
        what=f"a frame drawn after tick {tick}",
    )


def run_gait(stack: Stack, name: str, *, ticks: int) -> None:
    c = stack.controller
    lease = c.acquire_lease("test")
    gait = dataclasses.replace(c.snapshot().gait, name=name)
    c.submit(SetGait(gait), source="test", lease_id=lease.lease_id)
    c.submit(Run(), source="test", lease_id=lease.lease_id)
    start = c.snapshot().tick
    wait_until(lambda: c.snapshot().mode == "running" and c.snapshot().tick >= start + ticks,
               what=f"{ticks} ticks of {name}")
    c.release_lease(lease.lease_id)


@pytest.mark.parametrize("gait", ["lateral_undulation", "twisting"])
def test_module_frames_in_viser_equal_forward_kinematics_of_the_state(stack: Stack, gait: str) -> None:
    run_gait(stack, gait, ticks=80)
    frame = drawn_after(stack, tick=stack.controller.snapshot().tick)
    assert frame.state is not None
    j = frame.state.joints
    assert j.alpha_meas is not None and j.beta_meas is not None
    geom = stack.controller.geometry
    # The State is SI: the scene draws its radians as they are.
    measured = kin.forward_kinematics(j.alpha_meas, j.beta_meas, geom)
    commanded = kin.forward_kinematics(j.alpha_cmd, j.beta_cmd, geom)
    np.testing.assert_allclose(frame.measured, measured, atol=1e-6)
    np.testing.assert_allclose(frame.commanded, commanded, atol=1e-6)
    # The body really moves: a moving gait is not drawn straight.
    if gait == "lateral_undulation":
        assert np.abs(np.array(j.alpha_meas)).max() > math.radians(3.0)
    else:
        assert np.ptp(np.array(j.beta_meas)) > math.radians(1.0)
    # The display frame puts the measured body's virtual chassis at the origin, on the ground.
    chassis = frame.root @ kin.body_frame(measured, geometry=geom)
    np.testing.assert_allclose(chassis[:2, 3], 0.0, atol=1e-6)
    world_points = (frame.root[:3, :3] @ kin.body_points(measured, geom).T).T + frame.root[:3, 3]
    assert world_points[:, 2].min() == pytest.approx(geom.diameter_m / 2, abs=1e-6)


def test_the_scene_moves_its_nodes_without_creating_new_ones(stack: Stack) -> None:
    run_gait(stack, "lateral_undulation", ticks=10)
    api = stack.scene.server.scene
    buffer = stack.scene.server._websock_server._broadcast_buffer
    first = drawn_after(stack, tick=stack.controller.snapshot().tick)
    assert first.state is not None
    nodes_before = set(api._handle_from_node_name)
    messages_before = len(buffer.message_from_id)
    frames_before = stack.scene.frames_drawn
    later = drawn_after(stack, tick=first.state.tick + 100)
    assert stack.scene.frames_drawn >= frames_before + 10
    assert not np.allclose(later.measured, first.measured)  # it did move
    assert set(api._handle_from_node_name) == nodes_before
    # Pose updates replace each other in viser's buffer, so late joiners get the latest pose only.
    assert len(buffer.message_from_id) <= messages_before + 5


def bent_pose(geom: kin.RobotGeometry, phase: float) -> RobotPose:
    alpha = np.radians(35.0) * np.sin(np.arange(geom.n_joints) * 1.1 + phase)
    beta = np.radians(kin.MORPHOLOGIES["sidewinding"])
    return RobotPose(alpha_cmd=alpha, beta_cmd=beta, alpha_meas=0.9 * alpha, beta_meas=beta)


@pytest.mark.parametrize("fast", [True, False], ids=["queued-by-us", "viser-setters"])
def test_a_viewer_is_sent_every_pose_the_scene_draws(monkeypatch: pytest.MonkeyPatch, fast: bool) -> None:
    # Both ways of moving a node (our own queue of viser's pose messages, and viser's public setters,
    # which the scene falls back to) must reach a client with the drawn values.
    assert props.FAST_POSES, "this viser lacks what the fast pose path needs: the scene pays viser's checks"
    monkeypatch.setattr(props, "FAST_POSES", fast)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    client: ViserWireClient | None = None
    try:
        geom = kin.RobotGeometry()
        view = RobotView(server, geom)
        client = ViserWireClient(f"ws://127.0.0.1:{server.get_port()}")
        for phase in (0.0, 2.0):
            pose = bent_pose(geom, phase)
            view.draw(pose)
            sent: dict[str, tuple[float, ...]] = {}
            for body, alpha in (("commanded", pose.alpha_cmd), ("measured", pose.alpha_meas)):
                assert alpha is not None
                for node, a in zip(view.bodies[body].modules[1:], alpha, strict=True):
                    sent[node.name] = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))  # Rz(alpha_i)
                rel = kin.relative_roll(pose.beta_cmd)
                for node, b in zip(view.bodies[body].bases, rel, strict=True):
                    sent[node.name] = (math.cos(b / 2), math.sin(b / 2), 0.0, 0.0)  # Rx(beta_rel_i)
            sent[view.root.name] = tuple(view.root.wxyz)

            def received(sent: dict[str, tuple[float, ...]] = sent) -> bool:
                assert client is not None
                # A node left at its created orientation (a zero bend) is never sent a new one.
                return all(np.allclose(client.pose(n).get("wxyz", (1.0, 0.0, 0.0, 0.0)), q, atol=1e-9)
                           for n, q in sent.items())

            wait_until(received, what=f"the viewer to be sent the poses drawn at phase {phase}")
            assert not np.allclose(sent[view.root.name], (1.0, 0.0, 0.0, 0.0))  # the root really turned
            assert client.pose(view.root.name)["position"] == pytest.approx(tuple(view.root.position))
        # The last pose drawn, as the nodes now hold it.
        np.testing.assert_allclose(view.module_poses("measured"),
                                   kin.forward_kinematics(pose.alpha_meas, pose.beta_meas, geom), atol=1e-9)
    finally:
        if client is not None:
            client.close()
        server.stop()


def test_a_pose_of_the_wrong_length_is_refused_and_the_node_stays() -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        node = server.scene.add_frame("/probe", wxyz=(0.0, 1.0, 0.0, 0.0))
        with pytest.raises(ValueError, match="wxyz of /probe: expected 4 numbers, got 3"):
            props.set_pose(node, wxyz=(1.0, 0.0, 0.0))
        assert tuple(node.wxyz) == (0.0, 1.0, 0.0, 0.0)
        props.set_pose(node, position=(0.1, 0.2, 0.3))
        assert tuple(node.position) == pytest.approx((0.1, 0.2, 0.3))
    finally:
        server.stop()


def test_quaternions_of_rotation_matrices_match_viser_transforms() -> None:
    rng = np.random.default_rng(7)
    # Random rotations, and the near-half-turns where w is small and another branch must be taken.
    rotations = [vtf.SO3(q / np.linalg.norm(q)) for q in rng.normal(size=(200, 4))]
    rotations += [vtf.SO3.exp(np.pi * np.eye(3)[k] * (1 - 1e-9)) for k in range(3)]
    rotations += [vtf.SO3.exp(np.array([np.pi, 0.0, 0.0])), vtf.SO3.identity()]
    for rot in rotations:
        q = np.array(wxyz_from_matrix(rot.as_matrix()))
        assert q[0] >= 0.0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(vtf.SO3(q).as_matrix(), rot.as_matrix(), atol=1e-9)


def test_the_scene_draws_at_most_scene_fps_frames_a_second() -> None:
    with running_stack(overrides={"server.scene_fps": 4.0}) as stack:
        run_gait(stack, "lateral_undulation", ticks=10)  # a moving body: every state is a new frame
        f0 = stack.scene.frames_drawn
        t0 = time.monotonic()
        wait_until(lambda: stack.scene.frames_drawn >= f0 + 6, what="6 frames")
        elapsed = time.monotonic() - t0
    # 6 frames at most 4 a second take at least 1.25 s (a slow machine only takes longer); at the default
    # 30 frames a second they would take 0.2 s.
    assert elapsed >= 5 / 4.0 - 0.02, elapsed


def test_a_slider_moved_in_viser_changes_the_gait_and_the_rest_state_shows_it(stack: Stack) -> None:
    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        operator = panel.operators.get(cid)
        assert operator is not None and operator.session is None  # no cookie: an operator of its own
        client.click(operator.take)
        wait_until(lambda: stack.state()["lease"] is not None, what="the viser panel to take the lease")
        assert stack.state()["lease"]["holder"] == f"viser client {cid}"
        wait_until(lambda: "this console" in operator.lease_text.content, what="the panel to show control")
        client.set_value(panel.sliders["A_deg"], 42.0)
        state = wait_until(lambda: (s := stack.state())["gait"]["A_deg"] == pytest.approx(42.0) and s,
                           what="A_deg to become 42 in /api/state")
        assert state["last_command"]["source"] == f"viser:{cid}"
        assert state["last_command"]["kind"] == "PatchGait"
        assert math.isclose(stack.controller.snapshot().gait.A, math.radians(42.0), rel_tol=1e-9)
        client.set_value(panel.sliders["omega_hz"], -0.3)
        wait_until(lambda: stack.state()["gait"]["omega_hz"] == pytest.approx(-0.3), what="omega to follow")
        assert client.binary_frames > 0  # viser's binary frames came back through the proxy
    finally:
        client.close()
    # The holder's socket closed: the panel gives the lease back (so the deadman cannot be fooled).
    wait_until(lambda: stack.state()["lease"] is None, what="the lease to be released on disconnect")


def test_a_viser_client_without_the_lease_is_refused_and_nothing_changes(stack: Stack) -> None:
    panel = stack.scene.panel
    with stack.http() as http:
        lease = http.post("/api/lease", json={"name": "someone-else"}).json()["lease"]
        before = stack.state()["gait"]["A_deg"]
        client, cid = open_wire_client(stack)
        try:
            client.set_value(panel.sliders["A_deg"], before + 10.0)
            # The refusal is shown to this client under the sliders, and the slider snaps back.
            note = wait_until(lambda: panel.operators.note_text(cid, "gait"),
                              what="the refusal under the sliders")
            assert "someone-else" in note
            wait_until(lambda: panel.sliders["A_deg"].value == pytest.approx(before),
                       what="the slider to snap back to the server's value")
            assert stack.state()["gait"]["A_deg"] == pytest.approx(before)
            assert stack.state()["lease"]["holder"] == "someone-else"
            operator = panel.operators.get(cid)
            assert operator is not None
            wait_until(lambda: "someone-else" in operator.lease_text.content, what="the holder's name")
            assert "this console" not in operator.lease_text.content
        finally:
            client.close()
        http.delete("/api/lease", headers={"X-Lease": lease})


def test_holder_names_are_shown_as_plain_text(stack: Stack) -> None:
    panel = stack.scene.panel
    name = '<img src=x onerror="alert(1)"> **bold**'
    with stack.http() as http:
        lease = http.post("/api/lease", json={"name": name}).json()["lease"]
        client, cid = open_wire_client(stack)
        try:
            operator = panel.operators.get(cid)
            assert operator is not None
            wait_until(lambda: "&lt;img src=x" in operator.lease_text.content, what="the escaped holder name")
            assert "<img" not in operator.lease_text.content
            assert "<img" not in panel.status.content
            # What reached the browser is the escaped text, never the markup.
            wait_until(lambda: any("&lt;img" in t for t in client.texts(operator.lease_text)),
                       what="the escaped name on the wire")
            assert not any("<img" in t for t in client.texts(operator.lease_text))
        finally:
            client.close()
        http.delete("/api/lease", headers={"X-Lease": lease})


def test_widgets_follow_changes_made_elsewhere(stack: Stack) -> None:
    panel = stack.scene.panel
    client, cid = open_wire_client(stack)
    try:
        with stack.http() as http:
            lease = http.post("/api/lease", json={"name": "script"}).json()["lease"]
            r = http.patch("/api/gait", json={"xi": 0.75, "G": 0.5}, headers={"X-Lease": lease})
            assert r.status_code == 202, r.text
            # sync() sets the sliders one after the other on the updater thread: wait for both (a clean-clone
            # run read G between the two).
            wait_until(lambda: (panel.sliders["xi"].value == pytest.approx(0.75)
                                and panel.sliders["G"].value == pytest.approx(0.5)),
                       what=lambda: f"the xi and G sliders to follow (xi {panel.sliders['xi'].value}, "
                                    f"G {panel.sliders['G'].value})")
            assert not panel.sliders["roll_speed_deg_s"].visible
            assert panel.sliders["offset_deg"].visible
            body = {**stack.state()["gait"], "name": "twisting", "roll_speed_deg_s": 12.5}
            r = http.put("/api/gait", json=body, headers={"X-Lease": lease})
            assert r.status_code == 202, r.text
            # sync() sets the sliders one after the other on the updater thread: wait for the last one too.
            sliders = panel.sliders
            wait_until(lambda: sliders["roll_speed_deg_s"].visible and not sliders["offset_deg"].visible,
                       what="the roll-speed slider to show and the offset slider to hide")
            assert panel.sliders["roll_speed_deg_s"].value == pytest.approx(12.5)
            assert not panel.sliders["A_h_deg"].visible
            assert not panel.sliders["offset_deg"].visible
            assert panel.gait_buttons["twisting"].color == "blue"
            operator = panel.operators.get(cid)
            assert operator is not None
            wait_until(lambda: "script" in operator.lease_text.content, what="the holder in the control line")
            http.delete("/api/lease", headers={"X-Lease": lease})
    finally:
        client.close()


def test_estop_disables_the_motion_controls_and_shows_why(stack: Stack) -> None:
    panel = stack.scene.panel
    assert not panel.run.disabled
    with stack.http() as http:
        assert http.post("/api/estop").status_code in (200, 202)
        # sync() sets the widgets one after the other on the updater thread: wait for all of them.
        wait_until(lambda: panel.run.disabled and all(s.disabled for s in panel.sliders.values())
                   and panel.reset.visible and "E-STOP" in panel.status.content,
                   what="Run and the sliders disabled, Reset shown, E-STOP in the status")
        assert not panel.estop.disabled and not panel.stop.disabled
        lease = http.post("/api/lease", json={"name": "op"}).json()["lease"]
        assert http.post("/api/reset", headers={"X-Lease": lease}).status_code in (200, 202)
        wait_until(lambda: not panel.run.disabled and not panel.reset.visible,
                   what="Run enabled and Reset hidden after the reset")
        assert not panel.estop.disabled


def test_viser_listens_on_loopback_only(stack: Stack) -> None:
    listening = [
        c.laddr for c in psutil.Process().net_connections(kind="tcp")
        if c.status == psutil.CONN_LISTEN and c.laddr.port == stack.scene.port
    ]
    assert listening, "viser's port is not listening"
    assert {addr.ip for addr in listening} == {"127.0.0.1"}


def test_the_proxy_serves_the_viser_client_and_bridges_its_socket(stack: Stack) -> None:
    with stack.http() as http:
        page = http.get("/viser/")
        assert page.status_code == 200
        assert page.content == (VISER_CLIENT_DIR / "index.html").read_bytes()
        assert http.head("/viser/").status_code == 200
        assert http.get("/viser/..%2f..%2fpyproject.toml").status_code == 404
        assert http.get("/viser", follow_redirects=False).headers["location"] == "/viser/"
    with connect(f"{stack.ws_url}/viser", subprotocols=[VISER_SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == VISER_SUBPROTOCOL
        first = ws.recv(timeout=10)
        assert isinstance(first, bytes) and len(first) > 0


def test_the_proxy_refuses_a_socket_opened_by_another_site(stack: Stack) -> None:
    before = set(stack.scene.server.get_clients())
    with pytest.raises(websockets.InvalidStatus) as refused:
        connect(f"{stack.ws_url}/viser", subprotocols=[VISER_SUBPROTOCOL], open_timeout=10,
                origin=websockets.Origin("http://evil.example"))
    assert refused.value.response.status_code == 403
    assert set(stack.scene.server.get_clients()) == before
    # The page's own origin is fine.
    origin = websockets.Origin(f"http://127.0.0.1:{stack.port}")
    with connect(f"{stack.ws_url}/viser", subprotocols=[VISER_SUBPROTOCOL], origin=origin) as ws:
        assert isinstance(ws.recv(timeout=10), bytes)


def test_with_auth_on_the_proxy_needs_the_token() -> None:
    with running_stack(token="s3cret-token") as stack:
        with stack.http(with_token=False) as anon:
            assert anon.get("/viser/").status_code == 401
            assert anon.get("/").status_code == 401
            with pytest.raises(websockets.InvalidStatus) as refused:
                connect(f"{stack.ws_url}/viser", subprotocols=[VISER_SUBPROTOCOL], open_timeout=10)
            assert refused.value.response.status_code in (401, 403)
            # The token link leaves the token in the cookie (the page may be redirected without it).
            page = anon.get("/viser/?token=s3cret-token", follow_redirects=True)
            assert page.status_code == 200
            cookie = anon.cookies.get("milr_token")
            assert cookie == "s3cret-token"
        # The viser client's socket URL drops the query: the cookie carries the token.
        client = ViserWireClient(f"{stack.ws_url}/viser", headers={"Cookie": f"milr_token={cookie}"})
        try:
            wait_until(lambda: len(stack.scene.server.get_clients()) == 1, what="the authorised viser client")
        finally:
            client.close()
        with httpx.Client(base_url=stack.base_url) as anon2:
            assert anon2.get("/viser/?token=wrong").status_code == 401


@pytest.mark.parametrize("shadows", [True, False], ids=["default", "no-scene-shadows"])
def test_the_scene_tells_every_viewer_whether_the_sun_casts_shadows(shadows: bool) -> None:
    # A viewer that joins after the scene started is told too: viser keeps the message for late joiners.
    overrides = {} if shadows else {"server.scene_shadows": False}
    with running_stack(overrides=overrides) as stack:
        client = ViserWireClient(f"{stack.ws_url}/viser")
        try:
            wait_until(client.light_settings, what="the default-light settings to reach the viewer")
            assert client.light_settings() == [(True, shadows)]
        finally:
            client.close()


def test_gui_ranges_come_from_the_bounds_table(stack: Stack) -> None:
    panel = stack.scene.panel
    assert set(panel.sliders) == set(PARAM_BOUNDS)
    for key, bound in PARAM_BOUNDS.items():
        s = panel.sliders[key]
        assert (s.min, s.max, s.step) == (bound.lo, bound.hi, bound.step)
        assert s.label == slider_label(key)
    for h in panel.beta_inputs:
        assert (h.min, h.max, h.step) == (BETA_BOUND.lo, BETA_BOUND.hi, BETA_BOUND.step)
    assert math.isclose(panel.beta_inputs[0].max, 180.0)


# ----------------------------------------------------------------- joints the cables cannot tell

GEOM = kin.RobotGeometry()
DEG = math.pi / 180.0


def joint_state(
    alpha_meas: list[float | None], lo: list[float], hi: list[float], *, t: float = 1.0, tick: int = 100
) -> State:
    """A State whose joint i is observable where ``alpha_meas[i]`` is not None (SI: radians)."""
    n = len(alpha_meas)
    alpha_cmd = tuple(0.3 * (-1) ** i for i in range(n))
    left, right = kin.cable_lengths(np.array(alpha_cmd), GEOM)
    joints = JointsState(
        alpha_cmd=alpha_cmd, beta_cmd=(0.0,) * n,
        cable_left_cmd=tuple(left.tolist()), cable_right_cmd=tuple(right.tolist()),
        alpha_meas=tuple(alpha_meas), alpha_meas_lo=tuple(lo), alpha_meas_hi=tuple(hi),
        observable=tuple(a is not None for a in alpha_meas), beta_meas=(0.0,) * n,
        cable_left_meas=tuple(left.tolist()), cable_right_meas=tuple(right.tolist()),
        load_left=(1.0,) * n, load_right=(1.0,) * n,
        taut_side=tuple("left" if a is not None else "none" for a in alpha_meas), measured_fresh=True,
    )
    gait = kin.GaitParams()
    return State(
        mode="running", motion="running", safety="ok", backend="emulator", gait=gait, gait_effective=gait,
        morphology=MorphologyState("planar", (0.0,) * n), t=t, tick=tick, joints=joints, motors=(),
        loop=LoopState(nominal_rate_hz=100.0, rate_hz=100.0, lateness_p50=0.0, lateness_p99=0.0,
                       lateness_max=0.0),
        faults=(), warnings=(), lease=None,
    )


OBSERVED = [0.2, -0.1, 0.4, 0.0, -0.3]
HIDDEN = [0.2, None, 0.4, None, -0.3]
HIDDEN_LO = [0.2, -20 * DEG, 0.4, 5 * DEG, -0.3]
HIDDEN_HI = [0.2, 35 * DEG, 0.4, 50 * DEG, -0.3]


@pytest.fixture(scope="module")
def viser_server() -> Iterator[viser.ViserServer]:
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def test_a_joint_the_cables_cannot_tell_is_drawn_as_its_interval_never_as_a_solid(
    viser_server: viser.ViserServer,
) -> None:
    view = RobotView(viser_server, GEOM)
    uncertain = view.uncertainty
    view.draw_state(joint_state(OBSERVED, OBSERVED, OBSERVED))  # G = 0: every joint observable
    assert view.uncertain_joints() == (False,) * 5
    assert not any(f.visible for f in uncertain.fans)
    assert all(h.color == HOUSING_RGB for h in view.bodies["measured"].housings)
    api = viser_server.scene
    nodes = set(api._handle_from_node_name)

    view.draw_state(joint_state(HIDDEN, HIDDEN_LO, HIDDEN_HI))
    poses = view.module_poses("measured")
    assert np.isfinite(poses).all() and np.isfinite(view.root_pose()).all()
    # The chain takes the middle of each interval; the known joints keep their estimate.
    drawn = [0.2, 7.5 * DEG, 0.4, 27.5 * DEG, -0.3]
    np.testing.assert_allclose(poses, kin.forward_kinematics(drawn, [0.0] * 5, GEOM), atol=1e-6)
    # The sweep (and the amber module it carries) of exactly the two hidden joints, spanning [lo, hi].
    assert view.uncertain_joints() == (False, True, False, True, False)
    assert [f.visible for f in uncertain.fans] == [False, True, False, True, False]
    housings = view.bodies["measured"].housings
    assert [h.color == UNCERTAIN_RGB for h in housings] == [False, False, True, False, True, False]
    for i in (1, 3):
        v = uncertain.fans[i].vertices
        angles = np.arctan2(v[:, 1], v[:, 0])
        assert angles.min() == pytest.approx(HIDDEN_LO[i], abs=1e-5)
        assert angles.max() == pytest.approx(HIDDEN_HI[i], abs=1e-5)
        assert np.abs(v[:, 2]).max() == 0.0  # in the joint's bending plane

    view.draw_state(joint_state(OBSERVED, OBSERVED, OBSERVED, tick=200))
    assert view.uncertain_joints() == (False,) * 5 and not any(f.visible for f in uncertain.fans)
    assert all(h.color == HOUSING_RGB for h in housings)
    assert set(api._handle_from_node_name) == nodes  # shown and hidden, never created per frame


def test_an_estop_interval_over_the_whole_bend_range_is_drawn_straight_with_every_sweep(
    viser_server: viser.ViserServer,
) -> None:
    view = RobotView(viser_server, GEOM)
    limit = GEOM.bend_limit_rad
    view.draw_state(joint_state([None] * 5, [-limit] * 5, [limit] * 5))
    straight = kin.forward_kinematics([0.0] * 5, [0.0] * 5, GEOM)
    np.testing.assert_allclose(view.module_poses("measured"), straight, atol=1e-9)
    assert view.uncertain_joints() == (True,) * 5


def test_the_alpha_plot_has_gaps_where_not_observable_and_a_band_of_the_interval(
    viser_server: viser.ViserServer,
) -> None:
    plots = Plots(viser_server.gui, n_joints=5, period_s=0.0)
    bands = plots.alpha.bands
    assert bands is not None and len(bands) == 5
    assert [tuple(b["series"]) for b in bands] == [
        (alpha_series_index(i, "hi"), alpha_series_index(i, "lo")) for i in range(5)
    ]
    plots.record(joint_state(OBSERVED, OBSERVED, OBSERVED, t=1.0, tick=100))
    plots.record(joint_state(HIDDEN, HIDDEN_LO, HIDDEN_HI, t=1.5, tick=150))
    plots.push()
    data = plots.alpha.data
    for i in range(5):
        meas = data[alpha_series_index(i, "meas")]
        lo, hi = data[alpha_series_index(i, "lo")], data[alpha_series_index(i, "hi")]
        assert meas[0] == pytest.approx(math.degrees(OBSERVED[i]))
        assert lo[0] == hi[0] == pytest.approx(math.degrees(OBSERVED[i]))  # a known bend: the band closes
        if HIDDEN[i] is None:
            assert math.isnan(meas[1])
        else:
            assert meas[1] == pytest.approx(math.degrees(HIDDEN[i]))
        assert lo[1] == pytest.approx(math.degrees(HIDDEN_LO[i]))
        assert hi[1] == pytest.approx(math.degrees(HIDDEN_HI[i]))


def test_the_live_scene_draws_an_unobservable_body_without_nan(stack: Stack) -> None:
    """At G = 1 the emulated joints go slack: the scene keeps drawing, finite, with the sweeps shown."""
    c = stack.controller
    lease = c.acquire_lease("test")
    gait = dataclasses.replace(c.snapshot().gait, name="lateral_undulation", A=60 * DEG, omega=0.05, G=1.0)
    c.submit(SetGait(gait), source="test", lease_id=lease.lease_id)
    c.submit(Run(), source="test", lease_id=lease.lease_id)
    frame = wait_until(
        lambda: (f := stack.scene.drawn()).state is not None and f.state.joints.observable is not None
        and not all(f.state.joints.observable) and f,
        timeout_s=30, what="a drawn frame with a joint that is not observable",
    )
    assert np.isfinite(frame.measured).all() and np.isfinite(frame.root).all()
    wait_until(lambda: any(stack.scene.view.uncertain_joints()), what="a sweep shown")
    c.release_lease(lease.lease_id)
