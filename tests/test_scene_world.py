"""The physics twin in the 3D scene: world pose, arena and the head's trail (real viser, no browser).

States carry a ``WorldState`` and an ``Arena`` built here, as ``--backend sim`` publishes them; every
assertion reads the scene's own node handles (poses, batched positions, line points, visibility).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import viser
import viser.transforms as vtf

import kinematics as kin
from hardware.arenas import Arena
from server.core.state import JointsState, LoopState, MorphologyState, State, WorldState, user_dict
from server.scene import RobotView
from server.scene.replay import ReplayDriver, ReplayPlayer, load_recording
from server.scene.server import SceneServer
from server.scene.status import MEASURED_LABEL, MEASURED_SIM_LABEL, status_html
from server.scene.world import GROUND_AHEAD_M, TrailStyle
from tests.conftest import wait_until
from tests.test_scene_replay import write_mcap

pytestmark = pytest.mark.integration

GEOM = kin.RobotGeometry()
N = GEOM.n_joints
ALPHA_TRUE = (0.35, -0.3, 0.25, -0.2, 0.15)
BETA_TRUE = (0.0, 0.05, 0.1, 0.05, 0.0)
ALPHA_MEAS = (0.30, -0.28, 0.27, -0.18, 0.12)  # the encoders' estimate differs from the truth
# The head frame's x points to the tail: at the start toward -x, here turned by 0.3 rad and rolled a bit.
HEAD_WXYZ = (vtf.SO3.from_z_radians(math.pi + 0.3) @ vtf.SO3.from_x_radians(0.1)).wxyz
LATTICE = Arena(kind="lattice", rows=3, columns=4, spacing_m=0.3, radius_m=0.02, height_m=0.12)
TRANSITION = Arena(kind="transition", rows=2, columns=3, open_m=0.8)


class FakeClock:
    """The trail's wall clock, moved by the test."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def sim_state(
    t: float,
    head_xy: tuple[float, float] = (0.1, -0.05),
    *,
    arena: Arena | None = LATTICE,
    world: bool = True,
    tick: int = 100,
) -> State:
    """A State as the twin publishes it (SI), its head at ``head_xy`` at physics time ``t``."""
    alpha_cmd = tuple(0.3 * (-1) ** i for i in range(N))
    left, right = kin.cable_lengths(np.array(ALPHA_MEAS), GEOM)
    joints = JointsState(
        alpha_cmd=alpha_cmd, beta_cmd=BETA_TRUE,
        cable_left_cmd=tuple(left.tolist()), cable_right_cmd=tuple(right.tolist()),
        alpha_meas=ALPHA_MEAS, alpha_meas_lo=ALPHA_MEAS, alpha_meas_hi=ALPHA_MEAS, observable=(True,) * N,
        beta_meas=BETA_TRUE, cable_left_meas=tuple(left.tolist()), cable_right_meas=tuple(right.tolist()),
        load_left=(1.0,) * N, load_right=(1.0,) * N, measured_fresh=True,
    )
    truth = WorldState(
        sim_time_s=t, com_m=(head_xy[0] - 0.33, head_xy[1] + 0.02, 0.03),
        modules_m=tuple((head_xy[0] - 0.06 - 0.117 * k, head_xy[1], 0.0325) for k in range(N + 1)),
        head_origin_m=(head_xy[0], head_xy[1], 0.0325), head_quat_wxyz=tuple(HEAD_WXYZ), heading=0.3,
        alpha_true=ALPHA_TRUE, beta_true=BETA_TRUE, motor_power_w=1.25,
    )
    gait = kin.GaitParams()
    return State(
        mode="running", motion="running", safety="ok", backend="sim", gait=gait, gait_effective=gait,
        morphology=MorphologyState("planar", (0.0,) * N), t=t, tick=tick, joints=joints, motors=(),
        loop=LoopState(nominal_rate_hz=100.0, rate_hz=100.0, lateness_p50=0.0, lateness_p99=0.0,
                       lateness_max=0.0),
        faults=(), warnings=(), lease=None, world=truth if world else None, arena=arena if world else None,
    )


def head_matrix(state: State) -> np.ndarray:
    assert state.world is not None
    out = np.eye(4)
    out[:3, :3] = vtf.SO3(np.array(state.world.head_quat_wxyz)).as_matrix()
    out[:3, 3] = state.world.head_origin_m
    return out


def node_matrix(node: Any) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = vtf.SO3(np.asarray(node.wxyz)).as_matrix()
    out[:3, 3] = node.position
    return out


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    with contextlib.redirect_stdout(io.StringIO()):
        s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def nodes(server: viser.ViserServer) -> set[str]:
    return set(server.scene._handle_from_node_name)


# ----------------------------------------------------------------- the world pose


def test_the_head_frame_sits_at_the_world_pose_and_the_true_body_is_the_solid(
    server: viser.ViserServer,
) -> None:
    view = RobotView(server, GEOM)
    view.set_follow(False)
    state = sim_state(3.0)
    view.draw_state(state)
    head = head_matrix(state)
    np.testing.assert_allclose(view.root_pose(), head, atol=1e-6)
    np.testing.assert_allclose(view.world_offset(), 0.0)
    # The three bodies hang from that one head: the truth, the encoders' estimate, the command.
    np.testing.assert_allclose(view.module_poses("true"), kin.forward_kinematics(ALPHA_TRUE, BETA_TRUE, GEOM),
                               atol=1e-6)
    np.testing.assert_allclose(view.module_poses("measured"),
                               kin.forward_kinematics(ALPHA_MEAS, BETA_TRUE, GEOM), atol=1e-6)
    alpha_cmd = state.joints.alpha_cmd
    np.testing.assert_allclose(view.module_poses("commanded"),
                               kin.forward_kinematics(alpha_cmd, BETA_TRUE, GEOM), atol=1e-6)
    # The true body is the solid; the estimate a wireframe over it; the display ground gives way.
    assert view.bodies["true"].group.visible and view.bodies["measured"].group.visible
    assert all(m.wireframe for m in view.bodies["measured"].meshes)
    assert not any(m.wireframe for m in view.bodies["true"].meshes)
    assert not view.ground.visible
    # The body-frame axes are the true body's virtual chassis, in the world.
    chassis = kin.body_frame(kin.forward_kinematics(ALPHA_TRUE, BETA_TRUE, GEOM), geometry=GEOM)
    np.testing.assert_allclose(node_matrix(view.body_frame_axes), head @ chassis, atol=1e-6)


def test_a_twin_without_true_angles_keeps_the_measured_body_solid_at_the_world_pose(
    server: viser.ViserServer,
) -> None:
    view = RobotView(server, GEOM)
    view.set_follow(False)
    state = sim_state(1.0)
    assert state.world is not None
    view.draw_state(dataclasses.replace(state, world=dataclasses.replace(state.world, alpha_true=(),
                                                                         beta_true=())))
    np.testing.assert_allclose(view.root_pose(), head_matrix(state), atol=1e-6)
    assert not view.bodies["true"].group.visible
    assert not any(m.wireframe for m in view.bodies["measured"].meshes)
    view.draw_state(sim_state(1.1))  # the truth arrives: it is the solid, the estimate a wireframe
    assert view.bodies["true"].group.visible and all(m.wireframe for m in view.bodies["measured"].meshes)


def test_following_shifts_the_world_under_the_body_and_keeps_their_relative_pose(
    server: viser.ViserServer,
) -> None:
    view = RobotView(server, GEOM)
    assert view.follow  # on by default
    state = sim_state(3.0, (1.4, 0.6))
    view.draw_state(state)
    assert state.world is not None
    com = np.array(state.world.com_m)
    offset = view.world_offset()
    np.testing.assert_allclose(offset, [-com[0], -com[1], 0.0])
    assert view.world_frame is not None
    np.testing.assert_allclose(view.world_frame.position, offset)  # arena and trail move with it
    # Seen from the arena, the head is exactly at its world pose; the centre of mass is over the origin.
    in_world = np.linalg.inv(node_matrix(view.world_frame)) @ view.root_pose()
    np.testing.assert_allclose(in_world, head_matrix(state), atol=1e-6)
    np.testing.assert_allclose((com + offset)[:2], 0.0, atol=1e-12)
    view.set_follow(False)  # applied at once, without a new State
    np.testing.assert_allclose(view.root_pose(), head_matrix(state), atol=1e-6)
    np.testing.assert_allclose(view.world_frame.position, 0.0)


# ----------------------------------------------------------------- the arena


def test_the_posts_stand_where_the_arena_puts_them_and_change_with_it(server: viser.ViserServer) -> None:
    view = RobotView(server, GEOM)
    view.draw_state(sim_state(1.0, arena=LATTICE))
    arena_nodes = view.arena_nodes
    assert arena_nodes is not None and arena_nodes.posts is not None
    posts = arena_nodes.posts
    expected = np.array(LATTICE.posts_xy())
    assert len(expected) == LATTICE.rows * LATTICE.columns == 12
    np.testing.assert_allclose(posts.batched_positions[:, :2], expected, atol=1e-6)
    np.testing.assert_allclose(posts.batched_positions[:, 2], LATTICE.height_m / 2, atol=1e-6)
    v = posts.vertices
    assert np.hypot(v[:, 0], v[:, 1]).max() == pytest.approx(LATTICE.radius_m, rel=1e-5)
    assert np.ptp(v[:, 2]) == pytest.approx(LATTICE.height_m, rel=1e-5)
    assert arena_nodes.open_ground is None  # only the transition course has open ground
    # The ground covers the course, the body behind the start, and room ahead.
    ground = arena_nodes.ground
    x0 = ground.position[0] - ground.width / 2
    x1 = ground.position[0] + ground.width / 2
    assert x0 <= -GEOM.body_length_m and x1 >= LATTICE.lattice_end_m + GROUND_AHEAD_M
    assert ground.height / 2 >= expected[:, 1].max() + LATTICE.radius_m

    before = nodes(server)
    view.draw_state(sim_state(1.1, arena=dataclasses.replace(LATTICE)))  # an equal arena: nothing redrawn
    assert view.arena_nodes is arena_nodes and nodes(server) == before

    view.draw_state(sim_state(1.2, arena=TRANSITION))  # changed through the API while idle
    assert posts._impl.removed and view.arena_nodes is not arena_nodes
    changed = view.arena_nodes
    assert changed is not None and changed.posts is not None and changed.open_ground is not None
    np.testing.assert_allclose(changed.posts.batched_positions[:, :2], np.array(TRANSITION.posts_xy()),
                               atol=1e-6)
    open_x = changed.open_ground.vertices[:, 0]
    assert open_x.min() == pytest.approx(TRANSITION.lattice_end_m, abs=1e-6)
    assert open_x.max() == pytest.approx(TRANSITION.lattice_end_m + TRANSITION.open_m, abs=1e-6)

    view.draw_state(sim_state(1.3, arena=Arena(kind="flat")))
    flat = view.arena_nodes
    assert flat is not None and flat.posts is None and flat.open_ground is None
    assert not any("/posts" in name for name in nodes(server))

    view.set_layer_visible("arena", False)  # the course hides, the ground stays
    assert not flat.course.visible and flat.ground.visible


# ----------------------------------------------------------------- the trail


def test_the_trail_grows_at_its_rate_stays_bounded_and_sends_only_its_newest_piece(
    server: viser.ViserServer,
) -> None:
    clock = FakeClock()
    style = TrailStyle(rate_hz=5.0, window_s=2.0, piece=4, push_hz=2.0)
    view = RobotView(server, GEOM, trail_style=style, clock=clock)
    view.set_follow(False)
    dt, speed = 0.05, 0.02  # frames of 50 ms of physics time, the head at 2 cm/s along +x
    heads: list[tuple[float, float]] = []

    def frame(k: int) -> None:
        head = (0.1 + speed * k * dt, -0.05)
        heads.append(head)
        clock.now += dt
        view.draw_state(sim_state(k * dt, head, tick=k))

    for k in range(8):  # 0.35 s of physics time: samples at 0 and 0.2 s
        frame(k)
    trail = view.trail
    assert trail is not None
    kept = trail.points()
    assert len(kept) == 2  # 5 Hz of physics time, not one per frame
    np.testing.assert_allclose(kept[:, :2], [heads[0], heads[4]], atol=1e-12)
    np.testing.assert_allclose(kept[:, 2], style.height_m)  # a track on the ground
    # Not sent yet: the first push held one point (no line), the next is due half a second later.
    assert len(trail.drawn_points()) == 0
    for k in range(8, 12):  # the push comes due; a third sample at 0.4 s
        frame(k)
    assert len(trail.points()) == 3
    np.testing.assert_allclose(trail.drawn_points(), trail.points(), atol=1e-6)
    nodes_before = nodes(server)

    for k in range(12, 200):
        frame(k)
    kept = trail.points()
    # Bounded: never more than the ring holds, never less than the window once it is full.
    assert style.window_s * style.rate_hz <= len(kept) - 1 <= style.pieces * style.piece
    assert len(kept) <= style.max_points
    assert 0.0 <= heads[-1][0] - kept[-1, 0] < speed / style.rate_hz + 1e-9  # the newest is kept
    assert kept[0, 0] > heads[0][0]  # the oldest samples are gone
    assert nodes(server) == nodes_before  # the ring's nodes are reused, never added
    # What reached the scene lags by at most one push period, then equals what the trail holds.
    clock.now += 1.0
    view.draw_state(sim_state(200 * dt, (0.1 + speed * 200 * dt, -0.05), tick=200))
    np.testing.assert_allclose(trail.drawn_points(), trail.points(), atol=1e-6)
    # A push sends the piece that grew (and the one it started from, at a boundary), never the rest.
    held = [np.asarray(node.points).copy() for node in trail.nodes]
    sent = trail.pieces_sent
    for k in range(1, 5):  # one sample and one push per frame
        clock.now += 1.0
        t = 200 * dt + 0.2 * k
        view.draw_state(sim_state(t, (0.1 + speed * t, -0.05), tick=200 + k))
    assert 4 <= trail.pieces_sent - sent <= 5
    changed = {i for i, node in enumerate(trail.nodes) if not np.array_equal(node.points, held[i])}
    assert changed and changed <= set(trail._order[-2:])
    np.testing.assert_allclose(trail.drawn_points(), trail.points(), atol=1e-6)


def test_the_trail_starts_again_after_a_rebuild_a_jump_or_a_new_arena(server: viser.ViserServer) -> None:
    clock = FakeClock()
    view = RobotView(server, GEOM, clock=clock)
    for k in range(20):
        clock.now += 1.0
        view.draw_state(sim_state(10.0 + k, (0.1 + 0.01 * k, 0.0)))
    trail = view.trail
    assert trail is not None and len(trail.points()) == 20
    # A rebuild: physics time starts again, the head back at the start.
    view.draw_state(sim_state(0.0, (0.0, 0.0)))
    assert len(trail.points()) == 1 and trail.resets == 1
    for k in range(1, 5):
        view.draw_state(sim_state(0.25 * k, (0.002 * k, 0.0)))
    assert len(trail.points()) == 5
    # A step no crawl makes in a quarter second, time running on.
    view.draw_state(sim_state(1.5, (2.0, 1.0)))
    np.testing.assert_allclose(trail.points()[:, :2], [[2.0, 1.0]])
    assert trail.resets == 2
    view.draw_state(sim_state(1.75, (2.001, 1.0)))
    clock.now += 1.0
    view.draw_state(sim_state(2.0, (2.002, 1.0), arena=TRANSITION))
    assert trail.resets == 3 and len(trail.points()) == 1
    clock.now += 1.0
    view.draw_state(sim_state(2.5, (2.003, 1.0), arena=TRANSITION))
    assert len(trail.drawn_points()) == 2  # the pieces from before the new arena are hidden


# ----------------------------------------------------------------- without a twin


def test_without_a_world_there_are_no_posts_no_trail_and_the_usual_placement(
    server: viser.ViserServer,
) -> None:
    view = RobotView(server, GEOM)
    before = nodes(server)
    plain = sim_state(1.0, world=False)
    assert plain.world is None and plain.arena is None
    view.draw_state(plain)
    assert nodes(server) == before
    assert not any(n.startswith("/world") or n.startswith("/robot/true") for n in nodes(server))
    assert view.trail is None and view.arena_nodes is None and "true" not in view.bodies
    assert view.ground.visible and not view.shows_world()
    assert not any(m.wireframe for m in view.bodies["measured"].meshes)
    # The display frame as always: the measured body's chassis at the origin, its lowest point on the ground.
    measured = kin.forward_kinematics(ALPHA_MEAS, BETA_TRUE, GEOM)
    root = view.root_pose()
    np.testing.assert_allclose((root @ kin.body_frame(measured, geometry=GEOM))[:2, 3], 0.0, atol=1e-6)
    low = ((root[:3, :3] @ kin.body_points(measured, GEOM).T).T + root[:3, 3])[:, 2].min()
    assert low == pytest.approx(GEOM.diameter_m / 2, abs=1e-6)

    # A twin's State, then one without (a replay of a hardware trial): back to the usual view.
    view.draw_state(sim_state(2.0))
    assert view.shows_world() and view.trail is not None
    view.draw_state(sim_state(2.1))
    view.draw_state(plain)
    assert not view.shows_world()
    np.testing.assert_allclose(view.root_pose(), root, atol=1e-6)
    assert not view.bodies["true"].group.visible and not view.trail.group.visible
    assert not any(m.wireframe for m in view.bodies["measured"].meshes)
    assert view.ground.visible and view.arena_nodes is None
    assert len(view.trail.points()) == 0


def test_the_status_names_the_twin_only_when_there_is_one() -> None:
    text = status_html(sim_state(12.34, (0.5, 0.2)))
    assert "physics twin: t 12.3 s" in text and "(0.17, 0.22) m" in text and "arena <b>lattice</b>" in text
    assert "heading 17°" in text and "1.2 W" in text
    assert "physics twin" not in status_html(sim_state(1.0, world=False))


# ----------------------------------------------------------------- the live scene and the replay


class FakeTwin:
    """The few controller calls the scene makes, publishing twin States the test hands it."""

    def __init__(self, state: State) -> None:
        self.geometry = GEOM
        self.state = state
        self.subscribers: list[Any] = []

    def snapshot(self) -> State:
        return self.state

    def subscribe(self, cb: Any) -> Any:
        self.subscribers.append(cb)
        return lambda: self.subscribers.remove(cb)

    def publish(self, state: State) -> None:
        self.state = state
        for cb in list(self.subscribers):
            cb(state)


def test_the_scene_server_draws_the_twin_and_shows_its_layers_in_the_panel() -> None:
    twin = FakeTwin(sim_state(0.0, tick=0))
    with contextlib.redirect_stdout(io.StringIO()):
        scene = SceneServer(twin, gui_rate_hz=50.0)
    try:
        state = sim_state(5.0, (0.8, 0.1), tick=500)
        twin.publish(state)
        frame = wait_until(lambda: (f := scene.drawn()).state is not None and f.state.tick == 500 and f,
                           what="the twin's State drawn")
        offset = scene.view.world_offset()
        shifted = head_matrix(state)
        shifted[:3, 3] += offset
        np.testing.assert_allclose(frame.root, shifted, atol=1e-6)
        assert frame.true is not None
        np.testing.assert_allclose(frame.true, kin.forward_kinematics(ALPHA_TRUE, BETA_TRUE, GEOM), atol=1e-6)
        panel = scene.panel
        wait_until(lambda: panel.follow_box.visible, what="the twin's layers in the Display tab")
        assert panel.layer_boxes["true"].visible and panel.layer_boxes["trail"].visible
        assert panel.sim_legend.visible and "wireframe" in panel.sim_legend.content
        assert panel.layer_boxes["measured"].label == MEASURED_SIM_LABEL
    finally:
        scene.stop()


def test_a_hardware_scene_shows_none_of_the_twin_widgets() -> None:
    twin = FakeTwin(sim_state(0.0, world=False, tick=0))
    with contextlib.redirect_stdout(io.StringIO()):
        scene = SceneServer(twin, gui_rate_hz=50.0)
    try:
        twin.publish(sim_state(1.0, world=False, tick=100))
        wait_until(lambda: (f := scene.drawn()).state is not None and f.state.tick == 100, what="a frame")
        panel = scene.panel
        assert not panel.follow_box.visible and not panel.sim_legend.visible
        assert not any(panel.layer_boxes[k].visible for k in ("true", "arena", "trail"))
        assert panel.layer_boxes["measured"].label == MEASURED_LABEL
        assert scene.drawn().true is None
    finally:
        scene.stop()


@pytest.fixture(scope="module")
def twin_recording() -> Iterator[tuple[Path, list[State]]]:
    """A twin's trial as the recorder writes it: every state's ``user_dict`` on ``/state``."""
    states = [sim_state(0.1 * k, (0.1 + 0.004 * k, 0.0), tick=k,
                        arena=LATTICE if k < 30 else TRANSITION) for k in range(40)]
    dicts = [json.loads(json.dumps(user_dict(s))) for s in states]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "twin.mcap"
        write_mcap(path, dicts, log_times_ns=[int(1e9 + s.t * 1e9) for s in states])
        yield path, states


def test_a_replayed_twin_trial_is_drawn_at_its_world_pose_over_its_arena(
    server: viser.ViserServer, twin_recording: tuple[Path, list[State]]
) -> None:
    path, states = twin_recording
    rec = load_recording(path, rate_hz=None)
    assert rec.arenas == (LATTICE, TRANSITION)  # each arena once, however many frames carry it
    view = RobotView(server, GEOM)
    view.set_follow(False)
    driver = ReplayDriver(view)
    try:
        player = ReplayPlayer(rec)
        driver.start(player, title="twin")
        for k in (10, 35):
            player.seek(float(rec.times_s[k]))
            driver.draw_once()
            np.testing.assert_allclose(view.root_pose(), head_matrix(states[k]), atol=1e-6)
            np.testing.assert_allclose(view.module_poses("true"),
                                       kin.forward_kinematics(ALPHA_TRUE, BETA_TRUE, GEOM), atol=1e-6)
            assert view.arena_nodes is not None and view.arena_nodes.arena == states[k].arena
    finally:
        driver.close()
