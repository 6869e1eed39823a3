"""The robot's scene nodes: measured body solid, commanded body as a translucent ghost, cables, ground.

:class:`RobotView` creates every node once and afterwards only moves them, from plain SI arrays
(:class:`RobotPose`), so it can be driven without a controller. :func:`pose_from_state` takes those
arrays straight from the core's SI ``State``.

A joint whose bend the cables cannot tell (both slack, or the torque off) is never drawn as a confident
solid: the measured chain takes the middle of the interval the readings allow, a fuchsia sweep at the
joint spans that interval, and the housing of the module the joint carries turns fuchsia.

With the physics twin (``RobotPose.world``, :mod:`server.scene.world`) the head frame sits at its true
world pose instead: the true body is the solid, the encoders' estimate a wireframe (sweeps and tint as
above), the commanded ghost on the same head, over the arena and the head's trail.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import viser

import kinematics as kin
from hardware.arenas import Arena
from server.core.state import State
from server.scene.bodies import BodyNodes, Uncertainty
from server.scene.cables import (
    DEFAULT_CABLE_STYLE,
    CableStyle,
    cable_polylines,
    load_colors,
    segment_colors,
    segments_from_polylines,
)
from server.scene.poses import (
    RobotPose,
    measured_bends,
    pose_from_state,
    pose_matrix,
    wxyz_from_matrix,
)
from server.scene.props import set_pose
from server.scene.world import (
    DEFAULT_TRAIL,
    ArenaNodes,
    Clock,
    Trail,
    TrailStyle,
)

FloatArray = npt.NDArray[np.float64]
Body = Literal["measured", "commanded", "true"]
Layer = Literal["measured", "commanded", "cables", "true", "arena", "trail"]
BODIES: tuple[Body, Body] = ("measured", "commanded")
"""The bodies every backend draws (``true`` exists only once a physics twin's State was drawn)."""


def lay_out(server: viser.ViserServer, geometry: kin.RobotGeometry) -> None:
    """The scene's layout, live or replayed: the panel docked right (it leaves the 3D view its own
    canvas instead of covering the robot), and a camera that frames the whole body."""
    server.gui.configure_theme(control_width="medium", show_logo=False, show_share_button=False)
    server.gui.main_panel.dock_right()
    server.gui.main_panel.set_width(330)
    body_len = geometry.body_length_m
    server.initial_camera.position = (0.2 * body_len, -0.95 * body_len, 0.6 * body_len)
    server.initial_camera.look_at = (0.0, 0.0, 0.0)


_NO_ARENA = object()
"""What the view shows when there is no arena and no twin: the default ground only."""
_GROUND_ONLY = object()
"""A twin that named no arena: the world's ground grid, no course."""


class RobotView:
    """Scene nodes of the robot, created once and then only moved (no nodes per tick).

    Scene tree: ``/ground`` grid; ``/robot`` placed so the measured body's virtual chassis
    (``kinematics.body_frame``) sits at the origin on the ground, with children ``measured``,
    ``commanded`` (the ghost) and ``cables``, all in the head frame; ``/body_frame`` axes.

    With the physics twin (a pose with ``world``) ``/robot`` is the head's world pose instead, and the
    twin's nodes are made on its first State: ``/robot/true`` (the true body, solid; the measured body
    turns wireframe), ``/world/arena`` (ground sized to the course, posts, open ground; it replaces
    ``/ground``) and ``/world/trail``. With ``follow`` on, ``/world`` and ``/robot`` are shifted by
    :meth:`world_offset` so the centre of mass stays over the scene's origin: the camera (each user's
    own orbit, never moved by the server) keeps the body in view as it travels.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        geometry: kin.RobotGeometry,
        *,
        cable_style: CableStyle = DEFAULT_CABLE_STYLE,
        trail_style: TrailStyle = DEFAULT_TRAIL,
        clock: Clock = time.monotonic,
    ) -> None:
        self.server = server
        self.geometry = geometry
        self.cable_style = cable_style
        self.trail_style = trail_style
        self._clock = clock
        # Guards the drawing state below: the updater thread draws while GUI callbacks toggle layers.
        self._draw_lock = threading.Lock()
        self._previous_body: FloatArray | None = None
        scene = server.scene
        body_len = geometry.body_length_m
        scene.set_up_direction("+z")
        self.ground = scene.add_grid(
            "/ground", width=4 * body_len, height=4 * body_len, cell_size=0.05, section_size=0.25,
            plane="xy",
        )
        self.root = scene.add_frame("/robot", show_axes=False)
        self.bodies: dict[str, BodyNodes] = {
            "measured": BodyNodes(scene, "/robot/measured", geometry, ghost=False),
            "commanded": BodyNodes(scene, "/robot/commanded", geometry, ghost=True),
        }
        self.uncertainty = Uncertainty(scene, self.bodies["measured"], geometry)
        n_seg = 2 * geometry.n_joints * cable_style.segments
        self.cables = scene.add_line_segments(
            "/robot/cables",
            np.zeros((n_seg, 2, 3), dtype=np.float32),
            np.zeros((n_seg, 2, 3), dtype=np.uint8),
            thickness=0.0025,
        )
        self.body_frame_axes = scene.add_frame(
            "/body_frame", axes_length=0.12 * body_len, axes_radius=0.0025
        )
        # The twin's nodes, made when its first State is drawn (none on the other backends).
        self.world_frame: viser.FrameHandle | None = None
        self.arena_nodes: ArenaNodes | None = None
        self.trail: Trail | None = None
        self._arena_key: object = _NO_ARENA
        self._sim = False
        self._has_true = False
        self._measured_wire = False
        self._follow = True
        self._offset = np.zeros(3)
        self._placed: tuple[FloatArray, FloatArray, FloatArray] | None = None
        """The last twin drawing: head pose, body-frame pose (world) and centre of mass."""
        self._has_measured = False
        self._want: dict[str, bool] = {
            "measured": True, "commanded": True, "cables": True, "true": True, "arena": True, "trail": True,
        }
        self.draw(
            RobotPose(alpha_cmd=np.zeros(geometry.n_joints), beta_cmd=np.zeros(geometry.n_joints))
        )

    # ----------------------------------------------------------------- layers

    def set_layer_visible(self, layer: Layer, visible: bool) -> None:
        """Show or hide the measured solid, the commanded ghost, the cables, or a twin's layer."""
        with self._draw_lock:
            self._want[layer] = visible
            self._apply_visibility()

    def layer_visible(self, layer: Layer) -> bool:
        return self._want[layer]

    def _apply_visibility(self) -> None:
        self.bodies["measured"].group.visible = self._want["measured"] and self._has_measured
        self.bodies["commanded"].group.visible = self._want["commanded"]
        self.cables.visible = self._want["cables"]
        if "true" in self.bodies:
            self.bodies["true"].group.visible = self._want["true"] and self._sim and self._has_true
        if self.trail is not None:
            self.trail.group.visible = self._want["trail"] and self._sim
        if self.arena_nodes is not None:
            self.arena_nodes.course.visible = self._want["arena"]

    # ----------------------------------------------------------------- the twin's view

    @property
    def follow(self) -> bool:
        """Whether the scene is shifted to keep the twin's body over the origin."""
        return self._follow

    def set_follow(self, on: bool) -> None:
        """Follow the body (shift the world under it) or show world coordinates as they are."""
        with self._draw_lock, self.server.atomic():
            self._follow = bool(on)
            if self._placed is not None:
                self._place_world(*self._placed)

    def shows_world(self) -> bool:
        """Whether the last drawing placed the body at a physics twin's world pose."""
        return self._sim

    def world_offset(self) -> FloatArray:
        """(3,) the shift from the twin's world frame to the scene's (zero with ``follow`` off)."""
        with self._draw_lock:
            return self._offset.copy()

    def clear_trail(self) -> None:
        """Forget the head's trail (a replay seeks)."""
        with self._draw_lock, self.server.atomic():
            self._restart_trail()

    def _restart_trail(self) -> None:
        """Empty the trail and send that at once (the caller holds the draw lock)."""
        if self.trail is not None:
            self.trail.clear()
            self.trail.flush(force=True)

    def _ensure_world_frame(self) -> viser.FrameHandle:
        if self.world_frame is None:
            self.world_frame = self.server.scene.add_frame("/world", show_axes=False)
        return self.world_frame

    def _enter_sim(self) -> None:
        """Make the twin's nodes on its first State, and restyle the measured body as the estimate."""
        self._ensure_world_frame()
        scene = self.server.scene
        if "true" not in self.bodies:
            self.bodies["true"] = BodyNodes(scene, "/robot/true", self.geometry, ghost=False)
        if self.trail is None:
            self.trail = Trail(scene, "/world/trail", style=self.trail_style, clock=self._clock)
        self._sim = True

    def _leave_sim(self) -> None:
        """Back to the heuristic placement (a replay of a recording without the twin, say)."""
        self._sim = False
        self._placed = None
        self._offset = np.zeros(3)
        if self.world_frame is not None:
            self.world_frame.position = (0.0, 0.0, 0.0)
        self.body_frame_axes.wxyz = (1.0, 0.0, 0.0, 0.0)
        self._restart_trail()

    def _style_measured(self, *, estimate: bool) -> None:
        # With the truth drawn solid, the encoders' estimate is a wireframe over it: where the two part
        # is what the cables could not tell (the sweeps and tint still say which joints). Without true
        # angles the measured body stays the solid.
        if estimate == self._measured_wire:
            return
        self._measured_wire = estimate
        for mesh in self.bodies["measured"].meshes:
            mesh.wireframe = estimate
            mesh.cast_shadow = not estimate

    def _show_arena(self, arena: Arena | None, *, sim: bool) -> None:
        """Build the arena's nodes when it changed (by value); the trail starts again with it."""
        key: object = arena if arena is not None else (_GROUND_ONLY if sim else _NO_ARENA)
        if key == self._arena_key:
            return
        self._arena_key = key
        if self.arena_nodes is not None:
            self.arena_nodes.remove()
            self.arena_nodes = None
        self._restart_trail()
        if key is _NO_ARENA:
            self.ground.visible = True
            return
        self._ensure_world_frame()
        self.arena_nodes = ArenaNodes(self.server.scene, "/world/arena", arena,
                                      body_length_m=self.geometry.body_length_m)
        self.arena_nodes.course.visible = self._want["arena"]
        self.ground.visible = False  # the world's own ground replaces the display ground

    def _place_world(self, head: FloatArray, body_axes: FloatArray, com: FloatArray) -> None:
        """Put the head frame and the body-frame axes at their world poses, shifted when following."""
        self._placed = (head, body_axes, com)
        self._offset = np.array([-com[0], -com[1], 0.0]) if self._follow else np.zeros(3)
        set_pose(self.root, wxyz=wxyz_from_matrix(head[:3, :3]), position=head[:3, 3] + self._offset)
        set_pose(self.body_frame_axes, wxyz=wxyz_from_matrix(body_axes[:3, :3]),
                 position=body_axes[:3, 3] + self._offset)
        if self.world_frame is not None:
            self.world_frame.position = self._offset

    # ----------------------------------------------------------------- drawing

    def draw(self, pose: RobotPose, *, arena: Arena | None = None) -> None:
        """Move every node to ``pose``, in one atomic batch for the clients (``arena``: the twin's)."""
        g = self.geometry
        bends = measured_bends(pose, g.bend_limit_rad)
        has_meas = bends is not None
        # The nodes only need the joint angles; FK is for placing the body and drawing the cables.
        if bends is not None:
            alpha_m = bends.alpha
            assert pose.beta_meas is not None  # measured_bends gives None without it
            frames_meas = kin.forward_kinematics(alpha_m, pose.beta_meas, g)
        else:
            alpha_m = np.asarray(pose.alpha_cmd)
            frames_meas = kin.forward_kinematics(pose.alpha_cmd, pose.beta_cmd, g)
        world = pose.world
        has_true = world is not None and world.alpha_true is not None and world.beta_true is not None
        root, head, body_axes = np.eye(4), np.eye(4), np.eye(4)
        lift = 0.0
        if world is None:
            # The display frame: virtual chassis at the origin, lowest backbone point on the ground.
            chassis = kin.body_frame(frames_meas, geometry=g, previous=self._previous_body)
            root = np.asarray(np.linalg.inv(chassis), dtype=np.float64)  # float64 already (stubs: floating)
            pts = kin.body_points(frames_meas, g)
            z_world = (root[:3, :3] @ pts.T).T[:, 2] + root[2, 3]
            lift = g.diameter_m / 2 - float(z_world.min())
            root[2, 3] += lift
        else:
            # The twin knows where the head is: no guess. The chassis axes are the true body's.
            frames_true = frames_meas
            if world.alpha_true is not None and world.beta_true is not None:
                frames_true = kin.forward_kinematics(world.alpha_true, world.beta_true, g)
            chassis = kin.body_frame(frames_true, geometry=g, previous=self._previous_body)
            head = pose_matrix(world.head_wxyz, world.head_origin)
            body_axes = head @ chassis
        self._previous_body = chassis

        cable_points: npt.NDArray[np.float32] | None = None
        colors: npt.NDArray[np.uint8] | None = None
        if pose.cable_left_m is not None and pose.cable_right_m is not None:
            polylines, excess = cable_polylines(
                frames_meas, alpha_m, (pose.cable_left_m, pose.cable_right_m), g, style=self.cable_style
            )
            loads = None
            if pose.load_left is not None and pose.load_right is not None:
                loads = np.stack([pose.load_left, pose.load_right], axis=1)
            cable_points = segments_from_polylines(polylines).astype(np.float32)
            rgb = load_colors(loads, excess, style=self.cable_style)
            colors = segment_colors(rgb, self.cable_style.segments)

        with self._draw_lock, self.server.atomic():
            was_sim = self._sim
            self._show_arena(arena, sim=world is not None)
            if world is None:
                if self._sim:
                    self._leave_sim()
                set_pose(self.root, wxyz=wxyz_from_matrix(root[:3, :3]), position=root[:3, 3])
                set_pose(self.body_frame_axes, position=(0.0, 0.0, lift))
            else:
                self._enter_sim()
                self._place_world(head, body_axes, world.com)
                if has_true and world.alpha_true is not None and world.beta_true is not None:
                    self.bodies["true"].set_joints(world.alpha_true, world.beta_true)
                if self.trail is not None:
                    head_xy = (float(world.head_origin[0]), float(world.head_origin[1]))
                    self.trail.add(world.sim_time_s, head_xy)
                    self.trail.flush()
            self.bodies["commanded"].set_joints(pose.alpha_cmd, pose.beta_cmd)
            if has_meas:
                self.bodies["measured"].set_joints(alpha_m, np.asarray(pose.beta_meas))
            self.uncertainty.update(bends)
            if cable_points is not None and colors is not None:
                self.cables.points = cable_points
                self.cables.colors = colors
            self._style_measured(estimate=has_true)
            if has_meas != self._has_measured or has_true != self._has_true or was_sim != self._sim:
                self._has_measured = has_meas
                self._has_true = has_true
                self._apply_visibility()

    def draw_state(self, state: State) -> None:
        """Draw the core's SI ``State`` (and the twin's arena, when it has one)."""
        self.draw(pose_from_state(state), arena=state.arena)

    # ----------------------------------------------------------------- reading back (tests, tools)

    def module_poses(self, body: Body = "measured") -> FloatArray:
        """(N+1, 4, 4) module frames as the scene nodes hold them, in the head frame (the ``/robot`` node)."""
        with self._draw_lock:
            return self.bodies[body].module_frames()

    def uncertain_joints(self) -> tuple[bool, ...]:
        """Per joint: whether its sweep is shown (it is not observable)."""
        with self._draw_lock:
            return self.uncertainty.shown()

    def root_pose(self) -> FloatArray:
        """4x4 pose of ``/robot`` (head frame) in the scene: with a twin, its world pose shifted by
        :meth:`world_offset`."""
        with self._draw_lock:
            return pose_matrix(self.root.wxyz, self.root.position)


@dataclass(frozen=True)
class DrawnFrame:
    """One drawn frame as the scene holds it (for tests and tools)."""

    state: State | None
    """The ``State`` that was drawn (None before the first frame)."""
    measured: FloatArray
    """(N+1, 4, 4) module frames of the measured body, head frame."""
    commanded: FloatArray
    """(N+1, 4, 4) module frames of the commanded ghost, head frame."""
    root: FloatArray
    """4x4 pose of the head frame (``/robot``) in the world."""
    true: FloatArray | None = None
    """(N+1, 4, 4) module frames of the twin's true body, head frame (None without a twin)."""


