"""The physics twin in the 3D scene: the body's world pose, the arena, and the head's trail.

Only ``--backend sim`` publishes a :class:`~server.core.state.WorldState` and an
:class:`~hardware.arenas.Arena`; on every other backend none of these nodes exist. World frame as the
twin's: z up, ground at z = 0, the head's start at the origin, head-first motion toward +x.

- :class:`WorldPose`: the arrays a drawing needs from the ground truth (SI).
- :class:`ArenaNodes`: the ground grid sized to the course, the posts (one batched mesh) and, on the
  ``transition`` course, the open ground; built once per arena and removed when it changes.
- :class:`Trail`: the head's recent track on the ground, a ring of fixed line-segment nodes, so an update
  resends only the newest piece, at most ``push_hz``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh
import viser

from hardware.arenas import Arena
from server.core.state import WorldState

FloatArray = npt.NDArray[np.float64]
Clock = Callable[[], float]

POST_RGB = (125, 125, 135)
"""Posts: grey, nothing on the body uses it."""
OPEN_GROUND_RGB = (250, 214, 120)
"""The ``transition`` course's open ground: sand."""
OPEN_GROUND_OPACITY = 0.45
TRAIL_RGB = (20, 150, 110)
"""The head's trail: green (the cables' load colours run grey to red, the sweeps are fuchsia)."""
GROUND_CELL_M = 0.05
GROUND_SECTION_M = 0.25
GROUND_BEHIND_M = 1.0
"""Ground drawn behind the tail's start, metres."""
GROUND_AHEAD_M = 5.0
"""Ground drawn past the end of the course (the head's start on flat ground), metres."""
GROUND_SIDE_M = 3.0
"""Ground drawn beside the course, metres."""


@dataclass(frozen=True)
class WorldPose:
    """The ground truth one drawing needs, SI (metres, radians)."""

    head_origin: FloatArray
    """(3,) origin of the head module's frame in the world."""
    head_wxyz: FloatArray
    """(4,) unit quaternion of the head module's frame in the world."""
    com: FloatArray
    """(3,) centre of mass of the body (what the view follows)."""
    sim_time_s: float
    """Physics time, s (the trail's clock)."""
    alpha_true: FloatArray | None = None
    """True bend per joint, rad (None when the backend gave none)."""
    beta_true: FloatArray | None = None
    """True absolute bending-plane angle per joint, rad."""


def make_world_pose(
    *,
    head_origin: npt.ArrayLike,
    head_wxyz: npt.ArrayLike,
    com: npt.ArrayLike,
    sim_time_s: float,
    alpha_true: npt.ArrayLike | None,
    beta_true: npt.ArrayLike | None,
    n_joints: int,
) -> WorldPose | None:
    """A checked :class:`WorldPose`, or None when the pose is not finite (the view then places the body
    as on the other backends rather than send NaN). True angles of the wrong length or not finite are
    dropped: the true body is then hidden, the pose still used."""
    origin = np.asarray(head_origin, dtype=np.float64).reshape(-1)
    quat = np.asarray(head_wxyz, dtype=np.float64).reshape(-1)
    centre = np.asarray(com, dtype=np.float64).reshape(-1)
    norm = float(np.linalg.norm(quat)) if quat.shape == (4,) else 0.0
    if origin.shape != (3,) or centre.shape != (3,) or not (math.isfinite(norm) and norm > 1e-9) \
            or not (np.isfinite(origin).all() and np.isfinite(centre).all() and math.isfinite(sim_time_s)):
        return None

    def joint_array(v: npt.ArrayLike | None) -> FloatArray | None:
        if v is None:
            return None
        a = np.asarray(v, dtype=np.float64).reshape(-1)
        return a if a.shape == (n_joints,) and np.isfinite(a).all() else None

    alpha, beta = joint_array(alpha_true), joint_array(beta_true)
    if alpha is None or beta is None:
        alpha = beta = None
    return WorldPose(head_origin=origin, head_wxyz=quat / norm, com=centre, sim_time_s=float(sim_time_s),
                     alpha_true=alpha, beta_true=beta)


def world_pose_from_state(world: WorldState | None, *, n_joints: int) -> WorldPose | None:
    """The :class:`WorldPose` of a State's ``world`` (None on the backends without one)."""
    if world is None:
        return None
    return make_world_pose(
        head_origin=world.head_origin_m, head_wxyz=world.head_quat_wxyz, com=world.com_m,
        sim_time_s=world.sim_time_s, alpha_true=world.alpha_true or None, beta_true=world.beta_true or None,
        n_joints=n_joints,
    )


# ----------------------------------------------------------------- arena


@dataclass(frozen=True)
class GroundExtent:
    """The ground grid's rectangle in the world, metres (centred on section lines)."""

    center: tuple[float, float]
    size: tuple[float, float]


def _snap(value: float, step: float) -> float:
    return step * round(value / step)


def lattice_half_width(arena: Arena) -> float:
    """Half the lattice's width across the direction of travel, to the posts' outer edges, metres."""
    return 0.5 * (arena.columns - 1) * arena.spacing_m + arena.radius_m


def course_end_m(arena: Arena | None) -> float:
    """x of the end of the course: the lattice's far edge, plus the open ground on ``transition``."""
    if arena is None or not arena.has_posts:
        return 0.0
    return arena.lattice_end_m + (arena.open_m if arena.kind == "transition" else 0.0)


def ground_extent(arena: Arena | None, *, body_length_m: float) -> GroundExtent:
    """A rectangle covering the course, the body's start behind it, and room on every side.

    Its centre and half-sizes are whole sections, so the grid's lines fall on round world coordinates.
    """
    x0 = -body_length_m - GROUND_BEHIND_M
    x1 = course_end_m(arena) + GROUND_AHEAD_M
    half_y = (lattice_half_width(arena) if arena is not None and arena.has_posts else 0.0) + GROUND_SIDE_M
    cx = _snap(0.5 * (x0 + x1), GROUND_SECTION_M)
    half_x = GROUND_SECTION_M * math.ceil(max(x1 - cx, cx - x0) / GROUND_SECTION_M)
    half_y = GROUND_SECTION_M * math.ceil(half_y / GROUND_SECTION_M)
    return GroundExtent(center=(cx, 0.0), size=(2 * half_x, 2 * half_y))


def post_mesh(arena: Arena) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """One post: a cylinder of the arena's radius and height, centred on its frame, axis along z."""
    mesh = trimesh.creation.cylinder(radius=arena.radius_m, height=arena.height_m, sections=24)
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


class ArenaNodes:
    """One arena's nodes under ``root``: ``ground`` (the grid) and ``course`` (posts, open ground).

    ``arena`` None draws the ground only (a twin that named no arena). Built once; :meth:`remove` takes
    every node away when the arena changes.
    """

    def __init__(
        self, scene: viser.SceneApi, root: str, arena: Arena | None, *, body_length_m: float
    ) -> None:
        self.arena = arena
        ext = ground_extent(arena, body_length_m=body_length_m)
        self.group = scene.add_frame(root, show_axes=False)
        self.ground = scene.add_grid(
            f"{root}/ground", width=ext.size[0], height=ext.size[1], plane="xy",
            cell_size=GROUND_CELL_M, section_size=GROUND_SECTION_M, position=(*ext.center, 0.0),
        )
        self.course = scene.add_frame(f"{root}/course", show_axes=False)
        self.posts: viser.BatchedMeshHandle | None = None
        self.open_ground: viser.MeshHandle | None = None
        self.open_label: viser.LabelHandle | None = None
        if arena is None or not arena.has_posts:
            return
        xy = np.asarray(arena.posts_xy(), dtype=np.float64)
        positions = np.column_stack([xy, np.full(len(xy), 0.5 * arena.height_m)])
        wxyzs = np.tile([1.0, 0.0, 0.0, 0.0], (len(xy), 1))
        vertices, faces = post_mesh(arena)
        self.posts = scene.add_batched_meshes_simple(
            f"{root}/course/posts", vertices, faces, wxyzs, positions, batched_colors=POST_RGB,
            cast_shadow=True, receive_shadow=False,
        )
        if arena.kind == "transition" and arena.open_m > 0:
            x0, x1 = arena.lattice_end_m, arena.lattice_end_m + arena.open_m
            w = lattice_half_width(arena) + 0.5 * arena.spacing_m
            # A hair above the ground, so the grid does not z-fight it.
            quad = np.array([[x0, -w, 0.001], [x1, -w, 0.001], [x1, w, 0.001], [x0, w, 0.001]], np.float32)
            self.open_ground = scene.add_mesh_simple(
                f"{root}/course/open_ground", quad, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
                color=OPEN_GROUND_RGB, opacity=OPEN_GROUND_OPACITY, side="double", cast_shadow=False,
                receive_shadow=False,
            )
            self.open_label = scene.add_label(
                f"{root}/course/open_label", "open ground", position=(0.5 * (x0 + x1), 0.0, 0.02),
                anchor="bottom-center",
            )

    def remove(self) -> None:
        self.group.remove()  # and its children


# ----------------------------------------------------------------- trail


@dataclass(frozen=True)
class TrailStyle:
    """How the head's trail is sampled, kept and sent."""

    rate_hz: float = 5.0
    """Samples per second of physics time."""
    window_s: float = 60.0
    """Physics time the trail covers at least, s (the oldest piece goes whole: up to one piece more)."""
    piece: int = 50
    """Segments per line-segment node; an update resends only the newest piece."""
    push_hz: float = 2.0
    """Updates sent per second of wall time at most (the sim may run faster than real time)."""
    jump_m: float = 0.3
    """A step longer than this (plus ``max_speed_m_s`` times the time since the last sample) is a reset:
    a rebuild puts the robot back at the start."""
    max_speed_m_s: float = 1.0
    """Faster than this robot ever crawls (frames far apart in physics time are not jumps)."""
    height_m: float = 0.002
    """The track is drawn on the ground, a hair above it."""
    thickness_m: float = 0.004

    def __post_init__(self) -> None:
        for name in ("rate_hz", "window_s", "push_hz", "jump_m", "max_speed_m_s", "thickness_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"trail {name} must be a finite number > 0, got {value!r}")
        if self.piece < 1:
            raise ValueError(f"trail piece must be >= 1 segment, got {self.piece!r}")

    @property
    def pieces(self) -> int:
        """Nodes in the ring: enough for ``window_s`` while the newest piece fills."""
        return math.ceil(self.window_s * self.rate_hz / self.piece) + 1

    @property
    def max_points(self) -> int:
        """The most points the trail ever holds."""
        return self.pieces * self.piece + 1


DEFAULT_TRAIL = TrailStyle()


class Trail:
    """The head's recent track: samples at ``rate_hz`` of physics time, drawn as a ring of pieces.

    Each piece is one line-segment node of up to ``piece`` segments, starting at the last point of the
    piece before it. When the newest is full, the oldest is reused for the next one, so memory and
    nodes stay bounded and the old end of the trail drops a piece at a time. :meth:`add` only stores;
    :meth:`flush` sends the pieces that changed, at most ``push_hz`` (wall ``clock``).
    """

    def __init__(self, scene: viser.SceneApi, root: str, *, style: TrailStyle = DEFAULT_TRAIL,
                 clock: Clock = time.monotonic) -> None:
        self.style = style
        self._clock = clock
        self.group = scene.add_frame(root, show_axes=False)
        one = np.zeros((1, 2, 3), dtype=np.float32)
        self.nodes: list[viser.LineSegmentsHandle] = [
            scene.add_line_segments(f"{root}/p{k}", one, TRAIL_RGB, thickness=style.thickness_m,
                                    visible=False)
            for k in range(style.pieces)
        ]
        self._points: list[list[tuple[float, float, float]]] = [[] for _ in self.nodes]
        self._order: list[int] = []
        """Pieces in use, oldest first."""
        self._dirty: set[int] = set()
        self._last_t = -math.inf
        self._next_push = -math.inf
        self.resets = 0
        """Times a trail with samples was cleared (tests)."""
        self.pieces_sent = 0
        """Piece updates sent to viser so far (tests, benchmarks)."""

    def clear(self) -> None:
        """Forget every sample (the nodes are hidden at the next flush)."""
        if self._order:
            self.resets += 1
        self._dirty.update(self._order)
        for k in self._order:
            self._points[k] = []
        self._order = []
        self._last_t = -math.inf

    def add(self, t: float, xy: tuple[float, float]) -> bool:
        """Offer the head's position at physics time ``t``; True when it was kept as a sample.

        Time going back, or a step no crawl makes, clears the trail first (a rebuild, a seek back).
        """
        if self._order:
            step = math.dist(xy, self._points[self._order[-1]][-1][:2])
            if t < self._last_t or step > self.style.jump_m + self.style.max_speed_m_s * (t - self._last_t):
                self.clear()
        period = 1.0 / self.style.rate_hz
        if t - self._last_t < period * (1.0 - 1e-6):  # the margin: frame times carry rounding
            return False
        self._last_t = t
        p = (float(xy[0]), float(xy[1]), self.style.height_m)
        if not self._order:
            self._order = [0]
            self._points[0] = [p]
        else:
            k = self._order[-1]
            if len(self._points[k]) > self.style.piece:  # full: the next piece starts where it ends
                last = self._points[k][-1]
                if len(self._order) == len(self.nodes):
                    k = self._order.pop(0)  # the oldest piece, reused
                else:
                    k = next(i for i in range(len(self.nodes)) if i not in self._order)
                self._order.append(k)
                self._points[k] = [last]
            self._points[k].append(p)
        self._dirty.add(self._order[-1])
        return True

    def flush(self, *, force: bool = False) -> int:
        """Send the pieces that changed, if ``push_hz`` allows (``force``: now); the number sent."""
        if not self._dirty:
            return 0
        now = self._clock()
        if not force and now < self._next_push:
            return 0
        self._next_push = now + 1.0 / self.style.push_hz
        sent = 0
        for k in sorted(self._dirty):
            pts = self._points[k]
            node = self.nodes[k]
            if len(pts) >= 2:
                a = np.asarray(pts, dtype=np.float32)
                node.points = np.stack([a[:-1], a[1:]], axis=1)
                node.visible = True
            else:
                node.visible = False  # one point is no line yet
            sent += 1
        self._dirty.clear()
        self.pieces_sent += sent
        return sent

    def points(self) -> FloatArray:
        """(P, 3) the samples held, oldest first (what the pieces show once flushed)."""
        out: list[tuple[float, float, float]] = []
        for i, k in enumerate(self._order):
            out.extend(self._points[k] if i == 0 else self._points[k][1:])
        return np.asarray(out, dtype=np.float64).reshape(-1, 3)

    def drawn_points(self) -> FloatArray:
        """(P, 3) the polyline as the visible nodes hold it, oldest first (tests)."""
        out: list[npt.NDArray[np.float32]] = []
        for k in self._order:
            node = self.nodes[k]
            if not node.visible:
                continue
            seg = np.asarray(node.points)
            pts = np.concatenate([seg[:, 0], seg[-1:, 1]])
            out.append(pts if not out else pts[1:])  # a piece starts on the last point of the one before
        return np.concatenate(out).astype(np.float64) if out else np.zeros((0, 3))
