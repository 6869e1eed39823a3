"""The immutable State snapshot, in SI units: everything one tick knows, handed to every watcher.

Values are SI (radians, metres, seconds). Each field that has another unit at the edge carries it in
its metadata (``user`` name and ``scale``), so :func:`user_dict` turns a snapshot into the JSON of
``GET /api/state`` and the WebSocket (degrees, millimetres, milliseconds, unit in every name) without
a second, hand-kept list of fields. Measured values from a read that failed are never passed off as
fresh: ``joints.measured_fresh`` is false and ``joints.measured_age_s`` says how old the last good read is.
"""

from __future__ import annotations

import math
import types
import typing
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any

import kinematics as kin
from hardware.arenas import Arena
from server.core.bounds import gait_from_user_dict, gait_to_user

_DEG = math.pi / 180.0
_MM = 1e-3
_MS = 1e-3


def _unit(user: str, scale: float, **kw: Any) -> Any:
    """A dataclass field whose user-facing name is ``user`` and whose user value is SI / ``scale``."""
    return field(metadata={"user": user, "scale": scale}, **kw)


@dataclass(frozen=True)
class MotorIds:
    """The motor ID plan: which Dynamixel ID drives what, per joint i = 0..N-1 from the head."""

    cable_left: tuple[int, ...]
    cable_right: tuple[int, ...]
    roll: tuple[int, ...]

    @property
    def all(self) -> frozenset[int]:
        return frozenset((*self.cable_left, *self.cable_right, *self.roll))


@dataclass(frozen=True)
class Issue:
    """A fault or a warning shown to the user."""

    code: str
    """Machine-readable code, e.g. ``motor_timeout``, ``hardware_alert``, ``deadman``."""
    message: str
    """What happened, naming the motor and what was attempted."""
    motor_id: int | None = None
    """Dynamixel ID concerned, if any."""


@dataclass(frozen=True)
class MorphologyState:
    """Bending-plane angles, absolute in the head frame."""

    name: str
    """Named morphology, or ``"custom"``."""
    beta: tuple[float, ...] = _unit("beta_deg", _DEG)
    """Absolute bending-plane angle per joint, rad (bases are commanded relative)."""


@dataclass(frozen=True)
class JointsState:
    """Per-joint commanded and measured values, i = 0..N-1 from the head, and the motor ID plan."""

    alpha_cmd: tuple[float, ...] = _unit("alpha_cmd_deg", _DEG)
    """Commanded bend angle, rad."""
    beta_cmd: tuple[float, ...] = _unit("beta_cmd_deg", _DEG)
    """Commanded absolute bending-plane angle, rad."""
    cable_left_cmd: tuple[float, ...] = _unit("cable_left_cmd_mm", _MM)
    """Commanded left cable length (paper Eq. 2), m."""
    cable_right_cmd: tuple[float, ...] = _unit("cable_right_cmd_mm", _MM)
    """Commanded right cable length, m."""
    alpha_meas: tuple[float | None, ...] | None = _unit("alpha_meas_deg", _DEG, default=None)
    """Bend angle measured from the spool encoders, rad: null for a joint that is not observable (both
    cables slack, or the cable torque off), never the command (None before the first read)."""
    alpha_meas_lo: tuple[float, ...] | None = _unit("alpha_meas_lo_deg", _DEG, default=None)
    """Smallest bend the two cable readings allow, rad (the right cable's inverse of Eq. 1)."""
    alpha_meas_hi: tuple[float, ...] | None = _unit("alpha_meas_hi_deg", _DEG, default=None)
    """Largest bend the two cable readings allow, rad (the left cable's inverse of Eq. 1)."""
    observable: tuple[bool, ...] | None = None
    """Per joint: whether the bend is known from a taut cable (else only its interval is)."""
    beta_meas: tuple[float, ...] | None = _unit("beta_meas_deg", _DEG, default=None)
    """Absolute bending-plane angle from the rolling-base encoders, rad."""
    cable_left_meas: tuple[float, ...] | None = _unit("cable_left_meas_mm", _MM, default=None)
    """Left cable length from the spool encoder, m."""
    cable_right_meas: tuple[float, ...] | None = _unit("cable_right_meas_mm", _MM, default=None)
    """Right cable length from the spool encoder, m."""
    load_left: tuple[float, ...] | None = None
    """Present Load of each left spool motor, percent of max torque (+ = reel-in)."""
    load_right: tuple[float, ...] | None = None
    """Present Load of each right spool motor, percent of max torque (+ = reel-in)."""
    taut_side: tuple[str, ...] | None = None
    """Which cable the measured alpha came from per joint: ``left``, ``right``, ``both`` or ``none``."""
    measured_fresh: bool = False
    """True when this tick's read succeeded; false means the measured fields are the last good read."""
    measured_age_s: float | None = None
    """Age of the measured fields, s (None before the first good read)."""
    cable_left_ids: tuple[int, ...] = ()
    """Motor ID spooling joint i's left cable."""
    cable_right_ids: tuple[int, ...] = ()
    """Motor ID spooling joint i's right cable."""
    roll_ids: tuple[int, ...] = ()
    """Motor ID of joint i's rolling base."""


@dataclass(frozen=True)
class MotorState:
    """Slow-rate health of one motor."""

    motor_id: int
    """Dynamixel ID."""
    model: str
    """Model name, e.g. 2XL430-W250."""
    temperature_c: float | None
    """Present Temperature, degrees Celsius."""
    voltage_v: float | None
    """Present Input Voltage, volts."""
    error_bits: int
    """Hardware Error Status (70): 0x01 voltage, 0x04 overheat, 0x08 encoder, 0x10 shock, 0x20 overload."""
    alert: bool = False
    """The alert bit of the motor's last status packet (a hardware error is latched)."""


@dataclass(frozen=True)
class LoopState:
    """Gait-loop timing statistics (over the last few seconds)."""

    nominal_rate_hz: float
    """Configured loop rate, Hz."""
    rate_hz: float
    """Achieved tick rate, Hz."""
    lateness_p50: float = _unit("lateness_p50_ms", _MS)
    """Tick start minus its deadline, median, s."""
    lateness_p99: float = _unit("lateness_p99_ms", _MS)
    """Tick lateness, 99th percentile, s."""
    lateness_max: float = _unit("lateness_max_ms", _MS)
    """Largest tick lateness since start, s."""
    overruns: int = 0
    """Periods skipped since start because a tick ran past the next deadline."""
    lateness_recent_max: float = _unit("lateness_recent_max_ms", _MS, default=0.0)
    """Largest tick lateness over the last 1000 ticks (the window of the percentiles), s."""


@dataclass(frozen=True)
class LeaseState:
    """Who holds the control lease (the id is never published)."""

    holder: str
    """Name the holder gave."""
    heartbeat_age_s: float
    """Seconds since the holder's last heartbeat."""


@dataclass(frozen=True)
class TransitionState:
    """Progress of a morphology transition."""

    phase: str
    """Current phase of the plan: ``straighten``, ``confirm`` (waiting for the measurement), ``home``,
    ``comply`` or ``roll``."""
    elapsed_s: float
    """Time since the transition started, s."""
    duration_s: float
    """Planned length, s."""
    target_beta: tuple[float, ...] = _unit("target_beta_deg", _DEG)
    """Planes it goes to, absolute, rad."""
    resume: bool = False
    """Whether the gait resumes (running) after it, or the robot idles."""
    mode: str = "home"
    """``home`` (straighten, confirm, home, roll) or ``compliant`` (raise G, then reorient)."""


@dataclass(frozen=True)
class CommandRecord:
    """Where the last applied command came from, and when its effect reached the bus."""

    id: int
    """Sequence number returned by ``Controller.submit``."""
    kind: str
    """Command type, e.g. SetGait, PatchGait, EStop."""
    source: str
    """Who sent it: ``api:<client>``, ``viser:<client>``, ``script``, ``deadman``, ..."""
    submitted_t: float
    """Controller clock (time.monotonic() in the server: comparable across processes) at submit, s."""
    applied_tick: int | None = None
    """Tick at which the gait thread applied it."""
    written_t: float | None = None
    """Controller clock when the first goal write after applying it completed, s."""


@dataclass(frozen=True)
class WorldState:
    """Ground truth from a physics backend (``--backend sim``): what the real robot cannot know.

    World frame: z up, ground at z = 0, the head's start at the origin, head-first motion toward +x.
    """

    sim_time_s: float
    """Physics time, s."""
    com_m: tuple[float, ...]
    """Centre of mass of the body, [x, y, z] in metres."""
    modules_m: tuple[tuple[float, ...], ...]
    """The N+1 module centres, head first, each [x, y, z] in metres."""
    head_origin_m: tuple[float, ...]
    """Origin of the head module's frame (its head end), [x, y, z] in metres."""
    head_quat_wxyz: tuple[float, ...]
    """Orientation of the head module's frame, unit quaternion [w, x, y, z]."""
    heading: float = _unit("heading_deg", _DEG)
    """Direction of the body's mean axis (tail to head) in the ground plane, from +x toward +y, rad."""
    alpha_true: tuple[float, ...] = _unit("alpha_true_deg", _DEG, default=())
    """True bend angle of each joint, rad."""
    beta_true: tuple[float, ...] = _unit("beta_true_deg", _DEG, default=())
    """True absolute bending-plane angle of each joint, rad."""
    motor_power_w: float = 0.0
    """Positive mechanical power of all motors, W (spool tension x reel-in speed, base torque x speed)."""


@dataclass(frozen=True)
class State:
    """One tick's complete, immutable snapshot."""

    mode: str
    """The display mode: ``safety`` when it is not ok, else ``motion``."""
    motion: str
    """What the body does: idle, running, transitioning or stopping."""
    safety: str
    """Whether it may move: ok, estop (latched) or fault. Faults are listed even during an e-stop."""
    backend: str
    """emulator or dynamixel."""
    gait: kin.GaitParams
    """The gait the operator asked for (targets)."""
    gait_effective: kin.GaitParams
    """The parameters actually commanded this tick (slew-limited, scaled by the start/stop ramp)."""
    morphology: MorphologyState
    """The planes the gait runs in (the target of a transition only once it arrives)."""
    t: float
    """Gait-loop time, s since start (deadline time of this tick)."""
    tick: int
    """Tick index since start (skipped periods count)."""
    joints: JointsState
    """Per-joint commanded and measured values."""
    motors: tuple[MotorState, ...]
    """Health of every motor (slow rate)."""
    loop: LoopState
    """Gait-loop timing."""
    faults: tuple[Issue, ...]
    """Why the controller is in fault (cleared by reset)."""
    warnings: tuple[Issue, ...]
    """Recent warnings (deadman, dropped commands, reboots), kept warning_ttl_s."""
    lease: LeaseState | None
    """Who holds the control lease, or null."""
    transition: TransitionState | None = None
    """Progress of a morphology transition, or null."""
    last_command: CommandRecord | None = None
    """The last applied command, where it came from and when it reached the bus."""
    envelope: float = 0.0
    """Start/stop ramp, 0..1: the share of the gait wave in the command."""
    phase_rad: float = 0.0
    """Wave phase accumulator phi (phi += 2 pi omega dt), radians in [0, 2 pi)."""
    roll_angle_rad: float = 0.0
    """Twisting: integrated relative roll of each base since the gait started, radians."""
    deadman_s: float = 0.0
    """Heartbeat timeout, s (0: off)."""
    estop_confirmed: bool | None = None
    """With the e-stop latched: whether cable torque off reached the motors (false: retried until it does);
    null when no e-stop is latched."""
    world: WorldState | None = None
    """Ground truth from a physics backend (``--backend sim``); None on hardware and the emulator."""
    arena: Arena | None = None
    """The physics backend's arena (ground, posts); None on hardware and the emulator."""


_SCALARS = frozenset((float, int, str, bool))
_FieldPlan = tuple[tuple[str, str, float | None], ...]
_PLANS: dict[type, _FieldPlan] = {}
"""Per dataclass: (attribute, user name, scale) of each field, read once from its metadata."""


def _field_plan(cls: type) -> _FieldPlan:
    plan = _PLANS.get(cls)
    if plan is None:
        plan = _PLANS[cls] = tuple(
            (f.name, f.metadata.get("user", f.name), f.metadata.get("scale")) for f in fields(cls)
        )
    return plan


def user_dict(value: Any) -> Any:
    """A snapshot (or any part of one) as plain JSON values in user units and names.

    Driven by the dataclass fields and their unit metadata, so the JSON cannot drift from the State.
    A gait becomes ``{"name", "A_deg", ...}`` through the bounds table.
    """
    cls = type(value)
    if cls in _SCALARS or value is None:
        return value
    if isinstance(value, kin.GaitParams):
        return gait_to_user(value)
    if isinstance(value, tuple | list):
        return [user_dict(v) for v in value]
    if is_dataclass(value) and not isinstance(value, type):
        # The plan is cached per class: fields() and its metadata lookups cost more than the values.
        out: dict[str, Any] = {}
        for name, user, scale in _field_plan(cls):
            v = getattr(value, name)
            if scale is not None and v is not None:
                v = tuple(None if x is None else x / scale for x in v) if isinstance(v, tuple) else v / scale
            out[user] = user_dict(v)
        return out
    return value


_HINTS: dict[type, dict[str, Any]] = {}


def from_user_dict(cls: type, data: Any) -> Any:
    """The inverse of :func:`user_dict`: JSON in user units and names back to ``cls`` in SI.

    For a client of the API that wants the State the core published (the 3D scene's process reads the
    state stream with it). Driven by the same field metadata and type hints, so the two cannot drift.
    Raises ``ValueError`` naming the field on JSON that is not a State of this version.
    """
    return _decode(cls, data, path=cls.__name__)


def _decode(tp: Any, value: Any, *, path: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        if value is None:
            return None
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        errors = []
        for option in options:  # e.g. float | tuple[float, ...] (per-joint G): the one that fits
            try:
                return _decode(option, value, path=path)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors))
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ValueError(f"{path} must be a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode(args[0], v, path=f"{path}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"{path} must have {len(args)} entries, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_decode(a, v, path=f"{path}[{i}]") for i, (a, v) in pairs)
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            raise ValueError(f"{path} must be one of {typing.get_args(tp)}, got {value!r}")
        return value
    if tp is kin.GaitParams:
        if not isinstance(value, dict):
            raise ValueError(f"{path} must be an object, got {type(value).__name__}")
        return gait_from_user_dict(value)
    if isinstance(tp, type) and is_dataclass(tp):
        if not isinstance(value, dict):
            raise ValueError(f"{path} must be an object, got {type(value).__name__}")
        hints = _HINTS.get(tp)
        if hints is None:
            hints = _HINTS[tp] = typing.get_type_hints(tp)
            hints["__required__"] = frozenset(
                f.name for f in fields(tp) if f.default is MISSING and f.default_factory is MISSING)
        kwargs: dict[str, Any] = {}
        for name, user, scale in _field_plan(tp):
            if user not in value:
                if name in hints["__required__"]:
                    raise ValueError(f"{path}.{user} is missing")
                continue  # a field this client's State has and the server's does not: its default
            v = value[user]
            if scale is not None and v is not None:
                v = [None if x is None else x * scale for x in v] if isinstance(v, list) else v * scale
            kwargs[name] = _decode(hints[name], v, path=f"{path}.{user}")
        return tp(**kwargs)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{path} must be a number, got {value!r}")
        return float(value)
    if tp in (int, str, bool):
        if not isinstance(value, tp) or (tp is int and isinstance(value, bool)):
            raise ValueError(f"{path} must be {tp.__name__}, got {value!r}")
        return value
    if tp is Any:
        return value
    raise ValueError(f"{path}: cannot decode a {tp!r}")
