"""A recorded trial as arrays, and a play position over it: what a replay draws, with no GUI.

A trial's MCAP holds every tick's state on ``/state``, as the JSON of ``GET /api/state`` (user units).
:func:`load_recording` reads it once into per-frame SI arrays, decimated to the scene's draw rate (a
30 min trial at 100 Hz keeps 54 000 frames at 30 frames/s: a few MB), and gives each frame back as the
SI ``JointsState`` it was recorded from, so the view draws it through the live path
(``pose_from_joints``). :class:`ReplayPlayer` keeps the play position from an injected clock (play,
pause, speed, seek by bisection). Nothing here touches a controller or the bus.

A physics twin's trial also holds ``world`` (the ground truth) and ``arena`` in every state: the head's
world pose and the true joint angles are kept per frame, and each distinct arena once, so the replay
draws the body at its world pose over its arena, as the live view did.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from mcap.exceptions import McapError

import kinematics as kin
from hardware.arenas import Arena
from server.core.state import JointsState, WorldState
from server.core.state_schema import Nullable, Scalar, field_plan, per_joint
from server.scene.poses import RobotPose, pose_from_joints
from server.scene.world import WorldPose, make_world_pose
from server.trials.channels import STATE_TOPIC
from server.trials.mcapio import is_complete, read_metadata, read_states

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
DRAW_RATE_HZ = 30.0
"""Frames kept per second of recording and drawn per second at most (the live scene's default)."""
MAX_SPEED = 100.0
"""Fastest replay, times real time."""

FloatArray = npt.NDArray[np.float64]
Clock = Callable[[], float]


def _keys(cls: type) -> dict[str, tuple[str, float]]:
    """SI field of a State dataclass -> (its key in the recorded JSON, SI per user unit), from the field
    plan ``user_dict`` follows, so the replay cannot drift from the recording's names or units."""
    return {f.attr: (f.user, 1.0 if f.scale is None else float(f.scale)) for f in field_plan(cls)}


def joint_columns(cls: type = JointsState) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The per-joint number fields of ``JointsState`` (or a variant) the replay keeps: (those every
    state must have, those it may lack or hold null), from the field plan."""
    numbers = [f for f in field_plan(cls) if per_joint(f.node) in (Scalar(float), Nullable(Scalar(float)))]
    return (tuple(f.attr for f in numbers if f.required), tuple(f.attr for f in numbers if not f.required))


_JOINT_KEYS = _keys(JointsState)
_WORLD_KEYS = _keys(WorldState)
_ARENA_FIELDS = frozenset(f.name for f in fields(Arena))
_WORLD_VECTORS = {"head_origin_m": 3, "head_quat_wxyz": 4, "com_m": 3}
"""The twin's per-frame vectors the replay keeps (WorldState field -> length); the true angles are per
joint, ``sim_time_s`` a number."""


class ReplayError(ValueError):
    """A recording that cannot be replayed, or a replay control given a value out of its bounds."""


def _check_magic(path: Path) -> None:
    with path.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ReplayError(f"{path}: not an MCAP file (it starts with {head[:8]!r}, not the MCAP magic)")


@dataclass(frozen=True)
class Recording:
    """A trial's states, one row per kept frame, in SI units (the arrays of ``JointsState``)."""

    path: Path
    times_s: FloatArray
    """(F,) time of each frame from the first, s (the states' gait-loop ``t``)."""
    t0_s: float
    """Gait-loop time of the first frame, s."""
    ticks: npt.NDArray[np.int64]
    """(F,) the states' tick."""
    modes: tuple[str, ...]
    """(F,) the controller mode of each frame."""
    gaits: tuple[str, ...]
    """(F,) the gait name of each frame."""
    columns: dict[str, FloatArray]
    """SI field of ``JointsState`` -> (F, N) values, NaN for a null entry."""
    present: dict[str, npt.NDArray[np.bool_]]
    """SI field -> (F,) whether the state had it (null before the first read, say)."""
    observable: npt.NDArray[np.bool_]
    """(F, N) the joints' ``observable`` (False where the state had none)."""
    observable_present: npt.NDArray[np.bool_]
    states_read: int
    """States in the file (before decimation)."""
    complete: bool = True
    """False for a file its writer never finished (cut short): what was flushed is replayed."""
    skipped: int = 0
    """States dropped because their ``t`` went back in time."""
    geometry: kin.RobotGeometry = field(default_factory=kin.RobotGeometry)
    world: dict[str, FloatArray] = field(default_factory=dict)
    """A twin's ground truth, SI: WorldState field -> (F, k) values (head_origin_m, head_quat_wxyz, com_m,
    alpha_true, beta_true; sim_time_s is (F,)); empty for a recording without it."""
    world_present: npt.NDArray[np.bool_] | None = None
    """(F,) whether the state had ``world`` (None: no state had)."""
    arenas: tuple[Arena, ...] = ()
    """Each distinct arena of the recording, in the order met."""
    arena_index: npt.NDArray[np.int64] | None = None
    """(F,) index into ``arenas`` of each frame's arena, -1 for none (None: no state had one)."""
    joints_cls: type[JointsState] = JointsState
    """What :meth:`joints` builds (a variant of ``JointsState`` reads its own fields too)."""

    def __len__(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.columns["alpha_cmd"].shape[1])

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def index_at(self, time_s: float) -> int:
        """The frame on screen at ``time_s``: the last one recorded at or before it (bisection)."""
        return max(int(np.searchsorted(self.times_s, time_s, side="right")) - 1, 0)

    def joints(self, i: int) -> JointsState:
        """Frame ``i`` as the SI ``JointsState`` it was recorded from (a NaN entry is None again)."""
        values: dict[str, Any] = {}
        for name, col in self.columns.items():
            if self.present[name][i]:
                values[name] = tuple(None if math.isnan(x) else x for x in col[i].tolist())
        if self.observable_present[i]:
            values["observable"] = tuple(bool(x) for x in self.observable[i])
        return self.joints_cls(**values)

    def world_pose(self, i: int) -> WorldPose | None:
        """Frame ``i``'s ground truth (None for a frame, or a recording, without the twin)."""
        if self.world_present is None or not self.world_present[i]:
            return None
        w = self.world
        alpha, beta = w["alpha_true"][i], w["beta_true"][i]
        return make_world_pose(
            head_origin=w["head_origin_m"][i], head_wxyz=w["head_quat_wxyz"][i], com=w["com_m"][i],
            sim_time_s=float(w["sim_time_s"][i]), alpha_true=alpha, beta_true=beta, n_joints=self.n_joints,
        )

    def arena(self, i: int) -> Arena | None:
        """Frame ``i``'s arena (None for a frame, or a recording, without one)."""
        if self.arena_index is None or self.arena_index[i] < 0:
            return None
        return self.arenas[int(self.arena_index[i])]

    def pose(self, i: int) -> RobotPose:
        """What the view draws for frame ``i`` (the live path's ``pose_from_joints``, and the twin's pose)."""
        pose = pose_from_joints(self.joints(i))
        world = self.world_pose(i)
        return pose if world is None else dataclasses.replace(pose, world=world)


class _Rows:
    """Growing (F, N) buffers, so a long trial is not held as Python lists of floats."""

    def __init__(self, n: int, joints_cls: type[JointsState] = JointsState) -> None:
        self.n, self.size, self.cap = n, 0, 1024
        self.required, self.optional = joint_columns(joints_cls)
        self.keys = _keys(joints_cls)
        self.cols = {k: np.full((self.cap, n), np.nan) for k in (*self.required, *self.optional)}
        self.present = {k: np.zeros(self.cap, dtype=bool) for k in self.cols}
        self.obs = np.zeros((self.cap, n), dtype=bool)
        self.obs_present = np.zeros(self.cap, dtype=bool)
        self.world = {k: np.full((self.cap, m), np.nan) for k, m in
                      (*_WORLD_VECTORS.items(), ("alpha_true", n), ("beta_true", n), ("sim_time_s", 1))}
        self.world_present = np.zeros(self.cap, dtype=bool)
        self.any_world = False
        self.arenas: list[Arena] = []
        self.arena_index = np.full(self.cap, -1, dtype=np.int64)
        self._last_arena: tuple[Any, int] | None = None
        """The last arena dict met and its index: a trial's arena rarely changes, so it is built once."""
        self.times: list[float] = []
        self.ticks: list[int] = []
        self.modes: list[str] = []
        self.gaits: list[str] = []

    def _grow(self) -> None:
        self.cap *= 2
        for k, a in self.cols.items():
            self.cols[k] = np.concatenate([a, np.full_like(a, np.nan)])
            self.present[k] = np.concatenate([self.present[k], np.zeros_like(self.present[k])])
        self.obs = np.concatenate([self.obs, np.zeros_like(self.obs)])
        self.obs_present = np.concatenate([self.obs_present, np.zeros_like(self.obs_present)])
        for k, a in self.world.items():
            self.world[k] = np.concatenate([a, np.full_like(a, np.nan)])
        self.world_present = np.concatenate([self.world_present, np.zeros_like(self.world_present)])
        self.arena_index = np.concatenate([self.arena_index, np.full_like(self.arena_index, -1)])

    def _add_world(self, i: int, world: Any, where: str) -> None:
        """The twin's ground truth of one state (SI), or nothing when it has none."""
        if world is None:
            return
        if not isinstance(world, dict):
            raise ReplayError(f"{where}: world must be an object or null, got {_short(world)}")
        for name, m in _WORLD_VECTORS.items():
            key, scale = _WORLD_KEYS[name]
            value = world.get(key)
            if value is None or (isinstance(value, list) and any(x is None for x in value)):
                raise ReplayError(f"{where}: world.{key} must be a list of {m} numbers, got {_short(value)}")
            self.world[name][i] = _vector(value, m, f"{where}: world.{key}") * scale
        key, _ = _WORLD_KEYS["sim_time_s"]
        t = world.get(key)
        if not isinstance(t, int | float) or isinstance(t, bool):
            raise ReplayError(f"{where}: world.{key} must be a number of seconds, got {_short(t)}")
        self.world["sim_time_s"][i] = float(t)
        for name in ("alpha_true", "beta_true"):
            key, scale = _WORLD_KEYS[name]
            value = world.get(key)
            if value:  # [] (the backend gave none): the true body is not drawn
                self.world[name][i] = _vector(value, self.n, f"{where}: world.{key}") * scale
        self.world_present[i] = True
        self.any_world = True

    def _add_arena(self, i: int, arena: Any, where: str) -> None:
        if arena is None:
            return
        if self._last_arena is not None and arena == self._last_arena[0]:
            self.arena_index[i] = self._last_arena[1]
            return
        if not isinstance(arena, dict):
            raise ReplayError(f"{where}: arena must be an object or null, got {_short(arena)}")
        try:
            value = Arena(**{k: v for k, v in arena.items() if k in _ARENA_FIELDS})
        except (TypeError, ValueError) as exc:
            raise ReplayError(f"{where}: arena is not an arena: {exc}") from exc
        if value not in self.arenas:
            self.arenas.append(value)
        self._last_arena = (arena, self.arenas.index(value))
        self.arena_index[i] = self._last_arena[1]

    def add(self, state: dict[str, Any], t: float, where: str) -> None:
        if self.size == self.cap:
            self._grow()
        i = self.size
        joints = state.get("joints")
        if not isinstance(joints, dict):
            raise ReplayError(f"{where}: joints must be an object, got {_short(joints)}")
        for name in (*self.required, *self.optional):
            key, scale = self.keys[name]
            value = joints.get(key)
            if value is None:
                if name in self.required:
                    raise ReplayError(f"{where}: joints.{key} is missing")
                continue
            self.cols[name][i] = _vector(value, self.n, f"{where}: joints.{key}") * scale
            self.present[name][i] = True
        obs = joints.get("observable")
        if obs is not None:
            if not (isinstance(obs, list) and len(obs) == self.n and all(isinstance(x, bool) for x in obs)):
                raise ReplayError(f"{where}: joints.observable must be {self.n} booleans or null, "
                                  f"got {_short(obs)}")
            self.obs[i] = obs
            self.obs_present[i] = True
        self._add_world(i, state.get("world"), where)
        self._add_arena(i, state.get("arena"), where)
        self.times.append(t)
        tick = state.get("tick")
        self.ticks.append(int(tick) if isinstance(tick, int) else -1)
        self.modes.append(str(state.get("mode", "?")))
        gait = state.get("gait")
        self.gaits.append(str(gait.get("name", "?")) if isinstance(gait, dict) else "?")
        self.size += 1


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _vector(value: Any, n: int, where: str) -> FloatArray:
    """A recorded per-joint list (numbers, null for not observable) as floats, NaN for null."""
    ok = isinstance(value, list) and len(value) == n and all(
        x is None or (isinstance(x, int | float) and not isinstance(x, bool)) for x in value
    )
    if not ok:
        raise ReplayError(f"{where} must be a list of {n} numbers or nulls, got {_short(value)}")
    return np.array([np.nan if x is None else float(x) for x in value], dtype=np.float64)


def _state_time(state: Any, where: str) -> float:
    t = state.get("t") if isinstance(state, dict) else None
    if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
        raise ReplayError(f"{where}: t must be a finite number of seconds, got {_short(t)}")
    return float(t)


def recorded_geometry(path: Path) -> kin.RobotGeometry | None:
    """The robot's geometry from the trial's ``calibration`` metadata (None when it has none)."""
    text = read_metadata(path).get("calibration", {}).get("geometry")
    if text is None:
        return None
    try:
        values = json.loads(text)
        if not isinstance(values, dict):
            raise ValueError(f"expected an object, got {_short(values)}")
        return kin.RobotGeometry(**values)
    except (ValueError, TypeError) as exc:
        raise ReplayError(f"{path}: metadata calibration.geometry is not a robot geometry: {exc}") from exc


def load_recording(path: Path, *, rate_hz: float | None = DRAW_RATE_HZ,
                   geometry: kin.RobotGeometry | None = None,
                   joints_cls: type[JointsState] = JointsState) -> Recording:
    """Read ``path``'s states once, keeping at most ``rate_hz`` frames per second of recording (None: all).

    The bodies are drawn with ``geometry`` (the console's robot), else the one the trial recorded, else
    the built-in defaults. The first and the last state are always kept. A file cut short (its writer
    killed) replays what was flushed (``Recording.complete`` is False). Raises :class:`ReplayError`
    naming the file, the state and the field for a file that is missing, not MCAP, unreadable, or holds
    no state. ``joints_cls``: a variant of ``JointsState`` whose per-joint fields are read too.
    """
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ReplayError(f"rate_hz must be a finite number > 0 (or None for every state), got {rate_hz}")
    if not path.is_file():
        raise ReplayError(f"{path}: no such file")
    try:
        _check_magic(path)
    except OSError as exc:
        raise ReplayError(f"{path}: cannot be read: {exc}") from exc
    min_dt = 0.0 if rate_hz is None else 1.0 / rate_hz
    rows: _Rows | None = None
    count = skipped = 0
    last_t = next_t = -math.inf
    pending: tuple[dict[str, Any], float, str] | None = None  # the newest state not kept yet
    try:
        for _log_ns, state in read_states(path):
            where = f"{path.name}: state {count}"
            count += 1
            t = _state_time(state, where)
            if t < last_t:
                skipped += 1
                continue
            last_t = t
            if rows is None:
                joints = state.get("joints") if isinstance(state, dict) else None
                alpha = joints.get(_JOINT_KEYS["alpha_cmd"][0]) if isinstance(joints, dict) else None
                if not isinstance(alpha, list) or not alpha:
                    raise ReplayError(f"{where}: joints.alpha_cmd_deg must be a non-empty list, "
                                      f"got {_short(alpha)}")
                rows = _Rows(len(alpha), joints_cls)
            if t >= next_t:
                rows.add(state, t, where)
                # On the frame grid; after a gap (or at the start) the grid starts again from here.
                next_t += min_dt
                if next_t <= t:
                    next_t = t + min_dt
                pending = None
            else:
                pending = (state, t, where)
    except ReplayError:
        raise
    except (McapError, OSError, struct.error, EOFError, ValueError) as exc:
        raise ReplayError(
            f"{path}: unreadable after {count} states ({type(exc).__name__}: {exc or 'no detail'})"
        ) from exc
    complete = is_complete(path)
    if rows is None:
        cut = "" if complete else " (the file stops before its first state: cut short)"
        raise ReplayError(f"{path}: no {STATE_TOPIC} messages: nothing to replay{cut}")
    if pending is not None:
        rows.add(*pending)
    if skipped:
        log.warning("%s: %d states went back in time and were skipped", path, skipped)
    size = rows.size
    times = np.asarray(rows.times, dtype=np.float64)
    geometry = geometry or recorded_geometry(path) or kin.RobotGeometry(n_joints=rows.n)
    if geometry.n_joints != rows.n:
        raise ReplayError(f"{path}: the recording has {rows.n} joints, the geometry {geometry.n_joints}")
    return Recording(
        path=path, times_s=times - times[0], t0_s=float(times[0]),
        ticks=np.asarray(rows.ticks, dtype=np.int64), modes=tuple(rows.modes), gaits=tuple(rows.gaits),
        columns={k: v[:size].copy() for k, v in rows.cols.items()},
        present={k: v[:size].copy() for k, v in rows.present.items()},
        observable=rows.obs[:size].copy(), observable_present=rows.obs_present[:size].copy(),
        states_read=count, complete=complete, skipped=skipped, geometry=geometry,
        world={k: (v[:size, 0] if k == "sim_time_s" else v[:size]).copy() for k, v in rows.world.items()}
        if rows.any_world else {},
        world_present=rows.world_present[:size].copy() if rows.any_world else None,
        arenas=tuple(rows.arenas),
        arena_index=rows.arena_index[:size].copy() if rows.arenas else None, joints_cls=joints_cls,
    )


@dataclass(frozen=True)
class ReplayFrame:
    """Where a replay is: the frame on screen and the play state."""

    index: int
    time_s: float
    duration_s: float
    playing: bool
    speed: float
    tick: int
    mode: str
    gait: str


class ReplayPlayer:
    """The play position of one recording: play, pause, speed and seek, timed by ``clock`` (s).

    Thread-safe: GUI callbacks move it while the driver's thread reads it.
    """

    def __init__(self, recording: Recording, *, clock: Clock = time.monotonic, speed: float = 1.0) -> None:
        self.recording = recording
        self._clock = clock
        self._lock = threading.Lock()
        self._speed = self._checked_speed(speed)
        self._playing = False
        self._anchor_pos = 0.0
        self._anchor_clock = clock()

    @staticmethod
    def _checked_speed(speed: float) -> float:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and 0 < speed <= MAX_SPEED):
            raise ReplayError(f"speed must be > 0 and <= {MAX_SPEED:g} (times real time), got {speed}")
        return float(speed)

    def _position(self) -> float:
        if not self._playing:
            return self._anchor_pos
        pos = self._anchor_pos + (self._clock() - self._anchor_clock) * self._speed
        if pos >= self.recording.duration_s:  # the end: stop there
            self._playing, self._anchor_pos = False, self.recording.duration_s
            return self._anchor_pos
        return pos

    def _anchor(self, pos: float) -> None:
        self._anchor_pos, self._anchor_clock = pos, self._clock()

    @property
    def playing(self) -> bool:
        with self._lock:
            self._position()
            return self._playing

    @property
    def speed(self) -> float:
        return self._speed

    def position_s(self) -> float:
        """Replay time, s from the recording's first frame."""
        with self._lock:
            return self._position()

    def play(self) -> None:
        """Play from here (from the start when at the end)."""
        with self._lock:
            pos = self._position()
            self._anchor(0.0 if pos >= self.recording.duration_s else pos)
            self._playing = True

    def pause(self) -> None:
        with self._lock:
            self._anchor(self._position())
            self._playing = False

    def seek(self, time_s: float) -> None:
        """Go to ``time_s`` (s from the start), playing on if it was playing."""
        d = self.recording.duration_s
        if not (isinstance(time_s, int | float) and 0.0 <= time_s <= d):  # also refuses nan
            raise ReplayError(f"time_s must be in [0, {d:.3f}] s (the recording's length), got {time_s}")
        with self._lock:
            self._position()
            self._anchor(float(time_s))

    def set_speed(self, speed: float) -> None:
        checked = self._checked_speed(speed)
        with self._lock:
            self._anchor(self._position())
            self._speed = checked

    def frame(self) -> ReplayFrame:
        with self._lock:
            pos = self._position()
            playing = self._playing
        rec = self.recording
        i = rec.index_at(pos)
        return ReplayFrame(index=i, time_s=pos, duration_s=rec.duration_s, playing=playing,
                           speed=self._speed, tick=int(rec.ticks[i]), mode=rec.modes[i], gait=rec.gaits[i])
