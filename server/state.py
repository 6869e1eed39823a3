"""The immutable State snapshot: everything one tick knows, published to every watcher.

``State.to_dict()`` is exactly the ``GET /api/state`` / WebSocket JSON. Units are in the
field names (degrees, Hz, millimetres, milliseconds) as at the API. Measured values from
a read that failed are never passed off as fresh: ``joints.measured_fresh`` is false and
``joints.measured_age_s`` says how old the last good read is.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Literal

from pydantic import ConfigDict

# Lets FastAPI document every State field on /docs from the docstrings below (schema only: the
# values are built by the gait thread, never validated on the way out).
_DOC = ConfigDict(use_attribute_docstrings=True)

Mode = Literal["idle", "running", "transitioning", "stopping", "estop", "fault"]
MODES: tuple[str, ...] = ("idle", "running", "transitioning", "stopping", "estop", "fault")


@dataclass(frozen=True)
class Issue:
    """A fault or a warning shown to the user."""

    __pydantic_config__ = _DOC

    code: str
    """Machine-readable code, e.g. ``motor_timeout``, ``hardware_alert``, ``deadman``."""
    message: str
    """What happened, naming the motor and what was attempted."""
    motor_id: int | None = None
    """Dynamixel ID concerned, if any."""


@dataclass(frozen=True)
class GaitState:
    """A gait in API units."""

    __pydantic_config__ = _DOC

    name: str
    """Gait name: lateral_undulation, sidewinding, rolling or twisting."""
    A_deg: float
    """Amplitude A, degrees."""
    xi: float
    """Spatial frequency: waves on the body."""
    omega_hz: float
    """Temporal frequency, Hz (sign = direction)."""
    G: float
    """Generalised compliance (dimensionless)."""
    A_h_deg: float
    """Sidewinding horizontal amplitude, degrees."""
    A_v_deg: float
    """Sidewinding vertical amplitude, degrees."""
    roll_speed_deg_s: float
    """Twisting roll speed per joint, degrees per second."""


@dataclass(frozen=True)
class MorphologyState:
    """Bending-plane angles, absolute in the head frame."""

    __pydantic_config__ = _DOC

    name: str
    """Named morphology, or ``"custom"``."""
    beta_deg: tuple[float, ...]
    """Absolute bending-plane angle per joint, degrees (bases are commanded relative)."""


@dataclass(frozen=True)
class JointsState:
    """Per-joint commanded and measured values, i = 0..N-1 from the head."""

    __pydantic_config__ = _DOC

    alpha_cmd_deg: tuple[float, ...]
    """Commanded bend angle, degrees."""
    alpha_meas_deg: tuple[float, ...] | None
    """Bend angle from the taut cable's encoder (``alpha_from_cable``), degrees."""
    beta_cmd_deg: tuple[float, ...]
    """Commanded absolute bending-plane angle, degrees."""
    beta_meas_deg: tuple[float, ...] | None
    """Absolute bending-plane angle from the rolling-base encoders, degrees."""
    cable_left_cmd_mm: tuple[float, ...]
    """Commanded left cable length (paper Eq. 2), millimetres."""
    cable_right_cmd_mm: tuple[float, ...]
    """Commanded right cable length, millimetres."""
    cable_left_meas_mm: tuple[float, ...] | None
    """Left cable length from the spool encoder, millimetres."""
    cable_right_meas_mm: tuple[float, ...] | None
    """Right cable length from the spool encoder, millimetres."""
    load_left: tuple[float, ...] | None
    """Present Load of each left spool motor, percent of max torque (+ = reel-in)."""
    load_right: tuple[float, ...] | None
    """Present Load of each right spool motor, percent of max torque (+ = reel-in)."""
    taut_side: tuple[str, ...] | None = None
    """Which cable the measured alpha came from per joint: ``"left"``, ``"right"`` or ``"both"``."""
    measured_fresh: bool = False
    """True when this tick's read succeeded; false means the measured fields are the last good read."""
    measured_age_s: float | None = None
    """Age of the measured fields, seconds (None before the first good read)."""


@dataclass(frozen=True)
class MotorState:
    """Slow-rate health of one motor."""

    __pydantic_config__ = _DOC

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


@dataclass(frozen=True)
class LoopState:
    """Gait-loop timing statistics (over the last few seconds)."""

    __pydantic_config__ = _DOC

    nominal_rate_hz: float
    """Configured loop rate, Hz."""
    rate_hz: float
    """Achieved tick rate, Hz."""
    lateness_p50_ms: float
    """Tick start minus its deadline, median, ms."""
    lateness_p99_ms: float
    """Tick lateness, 99th percentile, ms."""
    lateness_max_ms: float
    """Largest tick lateness since start, ms."""
    overruns: int
    """Periods skipped since start because a tick ran past the next deadline."""


@dataclass(frozen=True)
class LeaseState:
    """Who holds the control lease (the id is never published)."""

    __pydantic_config__ = _DOC

    holder: str
    """Name the holder gave."""
    heartbeat_age_s: float
    """Seconds since the holder's last heartbeat."""


@dataclass(frozen=True)
class TransitionState:
    """Progress of a morphology transition."""

    __pydantic_config__ = _DOC

    phase: str
    """Current phase of the plan (e.g. ``home``, ``roll``, ``settle``)."""
    elapsed_s: float
    """Time since the transition started, s."""
    duration_s: float
    """Planned length, s."""
    target_beta_deg: tuple[float, ...]
    """Planes it goes to, absolute, degrees."""
    resume: bool
    """Whether the gait resumes (running) after it, or the robot idles."""


@dataclass(frozen=True)
class CommandRecord:
    """Where the last applied command came from, and when its effect reached the bus."""

    __pydantic_config__ = _DOC

    id: int
    """Sequence number returned by ``Controller.submit``."""
    kind: str
    """Command type, e.g. SetGait, PatchGait, EStop."""
    source: str
    """Who sent it: ``api:<client>``, ``ws``, ``viser``, ``deadman``, ..."""
    submitted_t: float
    """time.monotonic() at submit, seconds (system-wide clock: comparable across processes)."""
    applied_tick: int | None = None
    """Tick at which the gait thread applied it."""
    written_t: float | None = None
    """time.monotonic() when the first goal write after applying it completed."""


@dataclass(frozen=True)
class State:
    """One tick's complete, immutable snapshot."""

    __pydantic_config__ = _DOC

    mode: str
    """One of ``MODES``."""
    backend: str
    """emulator or dynamixel."""
    gait: GaitState
    """The gait the operator asked for (targets)."""
    gait_effective: GaitState
    """The parameters actually commanded this tick (slew-limited, scaled by the start/stop ramp)."""
    morphology: MorphologyState
    """The planes the gait runs in (the target of a transition only once it arrives)."""
    t: float
    """Gait-loop time, seconds since start (deadline time of this tick)."""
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
    world: dict[str, Any] | None = field(default=None)
    """Ground-truth world pose from a physics backend; None on hardware and the emulator."""

    def to_dict(self) -> dict[str, Any]:
        """The ``/api/state`` JSON: every field, nested snapshots as objects, tuples as lists."""
        return _plain(self)


def _plain(value: Any) -> Any:
    # Derived from the field lists, so the JSON can never drift from the documented schema.
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value
