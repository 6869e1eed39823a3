"""The immutable State snapshot, in SI units: everything one tick knows, handed to every watcher.

Values are SI (radians, metres, seconds). Each field carries its description and, where the edge shows
another unit, its user name and ``scale`` in its metadata (``_field``), and its CSV column if it has one.
``server.core.state_schema.field_plan`` reads that once, and every view of the State is derived from it:
:func:`user_dict` turns a snapshot into the JSON of ``GET /api/state`` and the WebSocket (degrees,
millimetres, milliseconds, unit in every name), :func:`from_user_dict` reads it back, and the OpenAPI
models, the MCAP schema, the CSV columns and the replay reader follow the same plan, so a new field is
one edit here. Measured values from a read that failed are never passed off as fresh:
``joints.measured_fresh`` is false and ``joints.measured_age_s`` says how old the last good read is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import kinematics as kin
from hardware.arenas import Arena
from server.core import state_schema as ss
from server.core.bounds import gait_from_user_dict, gait_to_user
from server.core.state_schema import Csv

_DEG = math.pi / 180.0
_MM = 1e-3
_MS = 1e-3


def _field(doc: str, *, user: str | None = None, scale: float | None = None, csv: Csv | None = None,
           **kw: Any) -> Any:
    """A State field: its description (SI units); its user-facing name ``user``, whose user value is
    SI / ``scale``; its CSV column (``state_schema.Csv``). ``kw``: the dataclass field's (``default``)."""
    return field(metadata=ss.meta(doc, user=user, scale=scale, csv=csv), **kw)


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

    code: str = _field("Machine-readable code, e.g. ``motor_timeout``, ``hardware_alert``, ``deadman``.")
    message: str = _field("What happened, naming the motor and what was attempted.")
    motor_id: int | None = _field("Dynamixel ID concerned, if any.", default=None)


@dataclass(frozen=True)
class MorphologyState:
    """Bending-plane angles, absolute in the head frame."""

    name: str = _field('Named morphology, or ``"custom"``.', csv=Csv(7, "morphology"))
    beta: tuple[float, ...] = _field(
        "Absolute bending-plane angle per joint, rad (bases are commanded relative).",
        user="beta_deg", scale=_DEG)


@dataclass(frozen=True)
class JointsState:
    """Per-joint commanded and measured values, i = 0..N-1 from the head, and the motor ID plan."""

    alpha_cmd: tuple[float, ...] = _field(
        "Commanded bend angle, rad.",
        user="alpha_cmd_deg", scale=_DEG, csv=Csv(0))
    beta_cmd: tuple[float, ...] = _field(
        "Commanded absolute bending-plane angle, rad.",
        user="beta_cmd_deg", scale=_DEG, csv=Csv(3))
    cable_left_cmd: tuple[float, ...] = _field(
        "Commanded left cable length (paper Eq. 2), m.",
        user="cable_left_cmd_mm", scale=_MM, csv=Csv(5))
    cable_right_cmd: tuple[float, ...] = _field(
        "Commanded right cable length, m.",
        user="cable_right_cmd_mm", scale=_MM, csv=Csv(6))
    alpha_meas: tuple[float | None, ...] | None = _field(
        "Bend angle measured from the spool encoders, rad: null for a joint that is not observable (both "
        "cables slack, or the cable torque off), never the command (None before the first read).",
        user="alpha_meas_deg", scale=_DEG, default=None, csv=Csv(1, blank_unless="observable"))
    alpha_meas_lo: tuple[float, ...] | None = _field(
        "Smallest bend the two cable readings allow, rad (the right cable's inverse of Eq. 1).",
        user="alpha_meas_lo_deg", scale=_DEG, default=None)
    alpha_meas_hi: tuple[float, ...] | None = _field(
        "Largest bend the two cable readings allow, rad (the left cable's inverse of Eq. 1).",
        user="alpha_meas_hi_deg", scale=_DEG, default=None)
    observable: tuple[bool, ...] | None = _field(
        "Per joint: whether the bend is known from a taut cable (else only its interval is).",
        default=None, csv=Csv(2))
    beta_meas: tuple[float, ...] | None = _field(
        "Absolute bending-plane angle from the rolling-base encoders, rad.",
        user="beta_meas_deg", scale=_DEG, default=None, csv=Csv(4))
    cable_left_meas: tuple[float, ...] | None = _field(
        "Left cable length from the spool encoder, m.",
        user="cable_left_meas_mm", scale=_MM, default=None, csv=Csv(7))
    cable_right_meas: tuple[float, ...] | None = _field(
        "Right cable length from the spool encoder, m.",
        user="cable_right_meas_mm", scale=_MM, default=None, csv=Csv(8))
    load_left: tuple[float, ...] | None = _field(
        "Present Load of each left spool motor, percent of max torque (+ = reel-in).",
        default=None)
    load_right: tuple[float, ...] | None = _field(
        "Present Load of each right spool motor, percent of max torque (+ = reel-in).",
        default=None)
    taut_side: tuple[str, ...] | None = _field(
        "Which cable the measured alpha came from per joint: ``left``, ``right``, ``both`` or ``none``.",
        default=None)
    measured_fresh: bool = _field(
        "True when this tick's read succeeded; false means the measured fields are the last good read.",
        default=False, csv=Csv(10))
    measured_age_s: float | None = _field(
        "Age of the measured fields, s (None before the first good read).",
        default=None)
    cable_left_ids: tuple[int, ...] = _field("Motor ID spooling joint i's left cable.", default=())
    cable_right_ids: tuple[int, ...] = _field("Motor ID spooling joint i's right cable.", default=())
    roll_ids: tuple[int, ...] = _field("Motor ID of joint i's rolling base.", default=())


@dataclass(frozen=True)
class MotorState:
    """Slow-rate health of one motor."""

    motor_id: int = _field("Dynamixel ID.")
    model: str = _field("Model name, e.g. 2XL430-W250.")
    temperature_c: float | None = _field("Present Temperature, degrees Celsius.")
    voltage_v: float | None = _field("Present Input Voltage, volts.")
    error_bits: int = _field(
        "Hardware Error Status (70): 0x01 voltage, 0x04 overheat, 0x08 encoder, 0x10 shock, 0x20 overload.")
    alert: bool = _field(
        "The alert bit of the motor's last status packet (a hardware error is latched).",
        default=False)


@dataclass(frozen=True)
class LoopState:
    """Gait-loop timing statistics (over the last few seconds)."""

    nominal_rate_hz: float = _field("Configured loop rate, Hz.")
    rate_hz: float = _field("Achieved tick rate, Hz.")
    lateness_p50: float = _field(
        "Tick start minus its deadline, median, s.",
        user="lateness_p50_ms", scale=_MS)
    lateness_p99: float = _field("Tick lateness, 99th percentile, s.", user="lateness_p99_ms", scale=_MS)
    lateness_max: float = _field("Largest tick lateness since start, s.", user="lateness_max_ms", scale=_MS)
    overruns: int = _field(
        "Periods skipped since start because a tick ran past the next deadline.",
        default=0)
    lateness_recent_max: float = _field(
        "Largest tick lateness over the last 1000 ticks (the window of the percentiles), s.",
        user="lateness_recent_max_ms", scale=_MS, default=0.0)


@dataclass(frozen=True)
class LeaseState:
    """Who holds the control lease (the id is never published)."""

    holder: str = _field("Name the holder gave.")
    heartbeat_age_s: float = _field("Seconds since the holder's last heartbeat.")


@dataclass(frozen=True)
class TransitionState:
    """Progress of a morphology transition."""

    phase: str = _field(
        "Current phase of the plan: ``straighten``, ``confirm`` (waiting for the measurement), ``home``, "
        "``comply`` or ``roll``.")
    elapsed_s: float = _field("Time since the transition started, s.")
    duration_s: float = _field("Planned length, s.")
    target_beta: tuple[float, ...] = _field(
        "Planes it goes to, absolute, rad.",
        user="target_beta_deg", scale=_DEG)
    resume: bool = _field("Whether the gait resumes (running) after it, or the robot idles.", default=False)
    mode: str = _field(
        "``home`` (straighten, confirm, home, roll) or ``compliant`` (raise G, then reorient).",
        default="home")


@dataclass(frozen=True)
class CommandRecord:
    """Where the last applied command came from, and when its effect reached the bus."""

    id: int = _field("Sequence number returned by ``Controller.submit``.")
    kind: str = _field("Command type, e.g. SetGait, PatchGait, EStop.")
    source: str = _field("Who sent it: ``api:<client>``, ``viser:<client>``, ``script``, ``deadman``, ...")
    submitted_t: float = _field(
        "Controller clock (time.monotonic() in the server: comparable across processes) at submit, s.")
    applied_tick: int | None = _field("Tick at which the gait thread applied it.", default=None)
    written_t: float | None = _field(
        "Controller clock when the first goal write after applying it completed, s.",
        default=None)


@dataclass(frozen=True)
class WorldState:
    """Ground truth from a physics backend (``--backend sim``): what the real robot cannot know.

    World frame: z up, ground at z = 0, the head's start at the origin, head-first motion toward +x.
    """

    sim_time_s: float = _field("Physics time, s.")
    com_m: tuple[float, ...] = _field("Centre of mass of the body, [x, y, z] in metres.")
    modules_m: tuple[tuple[float, ...], ...] = _field(
        "The N+1 module centres, head first, each [x, y, z] in metres.")
    head_origin_m: tuple[float, ...] = _field(
        "Origin of the head module's frame (its head end), [x, y, z] in metres.")
    head_quat_wxyz: tuple[float, ...] = _field(
        "Orientation of the head module's frame, unit quaternion [w, x, y, z].")
    heading: float = _field(
        "Direction of the body's mean axis (tail to head) in the ground plane, from +x toward +y, rad.",
        user="heading_deg", scale=_DEG)
    alpha_true: tuple[float, ...] = _field(
        "True bend angle of each joint, rad.",
        user="alpha_true_deg", scale=_DEG, default=())
    beta_true: tuple[float, ...] = _field(
        "True absolute bending-plane angle of each joint, rad.",
        user="beta_true_deg", scale=_DEG, default=())
    motor_power_w: float = _field(
        "Positive mechanical power of all motors, W (spool tension x reel-in speed, base torque x speed).",
        default=0.0)


@dataclass(frozen=True)
class State:
    """One tick's complete, immutable snapshot."""

    mode: str = _field("The display mode: ``safety`` when it is not ok, else ``motion``.", csv=Csv(3))
    motion: str = _field("What the body does: idle, running, transitioning or stopping.", csv=Csv(4))
    safety: str = _field(
        "Whether it may move: ok, estop (latched) or fault. Faults are listed even during an e-stop.",
        csv=Csv(5))
    backend: str = _field("emulator or dynamixel.")
    gait: kin.GaitParams = _field("The gait the operator asked for (targets).", csv=Csv(6, gait="name"))
    gait_effective: kin.GaitParams = _field(
        "The parameters actually commanded this tick (slew-limited, scaled by the start/stop ramp).",
        csv=Csv(11, "gait_", gait="params"))
    morphology: MorphologyState = _field(
        "The planes the gait runs in (the target of a transition only once it arrives).")
    t: float = _field("Gait-loop time, s since start (deadline time of this tick).", csv=Csv(0, "time_s"))
    tick: int = _field("Tick index since start (skipped periods count).", csv=Csv(2))
    joints: JointsState = _field("Per-joint commanded and measured values.")
    motors: tuple[MotorState, ...] = _field("Health of every motor (slow rate).")
    loop: LoopState = _field("Gait-loop timing.")
    faults: tuple[Issue, ...] = _field("Why the controller is in fault (cleared by reset).")
    warnings: tuple[Issue, ...] = _field(
        "Recent warnings (deadman, dropped commands, reboots), kept warning_ttl_s.")
    lease: LeaseState | None = _field("Who holds the control lease, or null.")
    transition: TransitionState | None = _field("Progress of a morphology transition, or null.", default=None)
    last_command: CommandRecord | None = _field(
        "The last applied command, where it came from and when it reached the bus.",
        default=None)
    envelope: float = _field(
        "Start/stop ramp, 0..1: the share of the gait wave in the command.",
        default=0.0, csv=Csv(8))
    phase_rad: float = _field(
        "Wave phase accumulator phi (phi += 2 pi omega dt), radians in [0, 2 pi).",
        default=0.0, csv=Csv(9))
    roll_angle_rad: float = _field(
        "Twisting: integrated relative roll of each base since the gait started, radians.",
        default=0.0)
    deadman_s: float = _field("Heartbeat timeout, s (0: off).", default=0.0)
    estop_confirmed: bool | None = _field(
        "With the e-stop latched: whether cable torque off reached the motors (false: retried until it "
        "does); null when no e-stop is latched.",
        default=None)
    world: WorldState | None = _field(
        "Ground truth from a physics backend (``--backend sim``); None on hardware and the emulator.",
        default=None)
    arena: Arena | None = _field(
        "The physics backend's arena (ground, posts); None on hardware and the emulator.",
        default=None)


_SCALARS = frozenset((float, int, str, bool, type(None)))
_Walk = tuple[tuple[str, str, float | None], ...]
_WALKS: dict[type, _Walk] = {}
"""Per dataclass: (attribute, user name, scale) of each field of its plan, the hot path of user_dict."""


def _walk(cls: type) -> _Walk:
    walk = _WALKS.get(cls)
    if walk is None:
        walk = _WALKS[cls] = tuple((f.attr, f.user, f.scale) for f in ss.field_plan(cls))
    return walk


def user_dict(value: Any) -> Any:
    """A snapshot (or any part of one) as plain JSON values in user units and names.

    Driven by the field plan (``state_schema.field_plan``), so the JSON cannot drift from the State.
    A gait becomes ``{"name", "A_deg", ...}`` through the bounds table. The recorder runs it every tick:
    the per-class walk is cached, and a scaled field (always numbers, or a tuple of numbers and nulls) is
    converted in place, not walked again.
    """
    cls = type(value)
    if cls in _SCALARS:
        return value
    if cls is kin.GaitParams:
        return gait_to_user(value)
    if cls is tuple or cls is list:
        return [user_dict(v) for v in value]
    try:
        walk = _walk(cls)
    except TypeError:  # not a dataclass: passed through as is
        return value
    out: dict[str, Any] = {}
    for attr, user, scale in walk:
        v = getattr(value, attr)
        if scale is not None and v is not None:
            out[user] = [None if x is None else x / scale for x in v] if type(v) is tuple else v / scale
        else:
            out[user] = user_dict(v)
    return out


def from_user_dict(cls: type, data: Any) -> Any:
    """The inverse of :func:`user_dict`: JSON in user units and names back to ``cls`` in SI.

    For a client of the API that wants the State the core published (the 3D scene's process reads the
    state stream with it, a replay the recorded ``/state`` messages). Driven by the same field plan, so
    the two cannot drift. Raises ``ValueError`` naming the field on JSON that is not a State of this
    version; a field this side has and the JSON lacks takes its default (a recording from before it).
    """
    return _decode(ss.Record(cls), data, path=cls.__name__)


def _decode(n: ss.Node, value: Any, *, path: str) -> Any:
    if isinstance(n, ss.Nullable):
        return None if value is None else _decode(n.inner, value, path=path)
    if isinstance(n, ss.OneOf):
        errors = []
        for option in n.options:  # e.g. float | tuple[float, ...] (per-joint G): the one that fits
            try:
                return _decode(option, value, path=path)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError("; ".join(errors))
    if isinstance(n, ss.Array | ss.Fixed):
        if not isinstance(value, list):
            raise ValueError(f"{path} must be a list, got {type(value).__name__}")
        if isinstance(n, ss.Array):
            return tuple(_decode(n.item, v, path=f"{path}[{i}]") for i, v in enumerate(value))
        if len(n.items) != len(value):
            raise ValueError(f"{path} must have {len(n.items)} entries, got {len(value)}")
        pairs = enumerate(zip(n.items, value, strict=True))
        return tuple(_decode(a, v, path=f"{path}[{i}]") for i, (a, v) in pairs)
    if isinstance(n, ss.Choice):
        if value not in n.values:
            raise ValueError(f"{path} must be one of {n.values}, got {value!r}")
        return value
    if isinstance(n, ss.Gait):
        if not isinstance(value, dict):
            raise ValueError(f"{path} must be an object, got {type(value).__name__}")
        return gait_from_user_dict(value)
    if isinstance(n, ss.Record):
        if not isinstance(value, dict):
            raise ValueError(f"{path} must be an object, got {type(value).__name__}")
        kwargs: dict[str, Any] = {}
        for spec in ss.field_plan(n.cls):
            if spec.user not in value:
                if spec.required:
                    raise ValueError(f"{path}.{spec.user} is missing")
                continue  # a field this client's State has and the server's does not: its default
            v = value[spec.user]
            if spec.scale is not None and v is not None:
                scale = spec.scale
                v = [None if x is None else x * scale for x in v] if isinstance(v, list) else v * scale
            kwargs[spec.attr] = _decode(spec.node, v, path=f"{path}.{spec.user}")
        return n.cls(**kwargs)
    if isinstance(n, ss.Scalar):
        tp = n.py
        if tp is float:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{path} must be a number, got {value!r}")
            return float(value)
        if not isinstance(value, tp) or (tp is int and isinstance(value, bool)):
            raise ValueError(f"{path} must be {tp.__name__}, got {value!r}")
        return value
    return value  # Opaque: any JSON
