"""The immutable State snapshot: everything one tick knows, published to every watcher.

``State.to_dict()`` is exactly the ``GET /api/state`` / WebSocket JSON. Units are in the
field names (degrees, Hz, millimetres, milliseconds) as at the API. Measured values from
a read that failed are never passed off as fresh: ``joints.measured_fresh`` is false and
``joints.measured_age_s`` says how old the last good read is.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

Mode = Literal["idle", "running", "transitioning", "stopping", "estop", "fault"]
MODES: tuple[str, ...] = ("idle", "running", "transitioning", "stopping", "estop", "fault")


@dataclass(frozen=True)
class Issue:
    """A fault or a warning shown to the user."""

    code: str
    """Machine-readable code, e.g. ``motor_timeout``, ``hardware_alert``, ``deadman``."""
    message: str
    """What happened, naming the motor and what was attempted."""
    motor_id: int | None = None
    """Dynamixel ID concerned, if any."""

    def to_dict(self) -> dict[str, Any]:
        return {"code": self.code, "message": self.message, "motor_id": self.motor_id}


@dataclass(frozen=True)
class GaitState:
    """A gait in API units."""

    name: str
    A_deg: float
    xi: float
    omega_hz: float
    G: float
    A_h_deg: float
    A_v_deg: float
    roll_speed_deg_s: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "A_deg": self.A_deg,
            "xi": self.xi,
            "omega_hz": self.omega_hz,
            "G": self.G,
            "A_h_deg": self.A_h_deg,
            "A_v_deg": self.A_v_deg,
            "roll_speed_deg_s": self.roll_speed_deg_s,
        }


@dataclass(frozen=True)
class MorphologyState:
    """Bending-plane angles, absolute in the head frame."""

    name: str
    """Named morphology, or ``"custom"``."""
    beta_deg: tuple[float, ...]
    """Absolute bending-plane angle per joint, degrees (bases are commanded relative)."""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "beta_deg": list(self.beta_deg)}


@dataclass(frozen=True)
class JointsState:
    """Per-joint commanded and measured values, i = 0..N-1 from the head."""

    alpha_cmd_deg: tuple[float, ...]
    """Commanded bend angle, degrees."""
    alpha_meas_deg: tuple[float, ...] | None
    """Bend angle from the taut cable's encoder (``alpha_from_cable``), degrees."""
    beta_cmd_deg: tuple[float, ...]
    """Commanded absolute bending-plane angle, degrees."""
    beta_meas_deg: tuple[float, ...] | None
    """Absolute bending-plane angle from the rolling-base encoders, degrees."""
    cable_left_cmd_mm: tuple[float, ...]
    cable_right_cmd_mm: tuple[float, ...]
    cable_left_meas_mm: tuple[float, ...] | None
    cable_right_meas_mm: tuple[float, ...] | None
    load_left: tuple[float, ...] | None
    """Present Load of each left spool motor, percent of max torque."""
    load_right: tuple[float, ...] | None
    taut_side: tuple[str, ...] | None = None
    """Which cable the measured alpha came from per joint: ``"left"``, ``"right"`` or ``"both"``."""
    measured_fresh: bool = False
    """True when this tick's read succeeded; false means the measured fields are the last good read."""
    measured_age_s: float | None = None
    """Age of the measured fields, seconds (None before the first good read)."""

    def to_dict(self) -> dict[str, Any]:
        def lst(v: tuple[Any, ...] | None) -> list[Any] | None:
            return None if v is None else list(v)

        return {
            "alpha_cmd_deg": list(self.alpha_cmd_deg),
            "alpha_meas_deg": lst(self.alpha_meas_deg),
            "beta_cmd_deg": list(self.beta_cmd_deg),
            "beta_meas_deg": lst(self.beta_meas_deg),
            "cable_left_cmd_mm": list(self.cable_left_cmd_mm),
            "cable_right_cmd_mm": list(self.cable_right_cmd_mm),
            "cable_left_meas_mm": lst(self.cable_left_meas_mm),
            "cable_right_meas_mm": lst(self.cable_right_meas_mm),
            "load_left": lst(self.load_left),
            "load_right": lst(self.load_right),
            "taut_side": lst(self.taut_side),
            "measured_fresh": self.measured_fresh,
            "measured_age_s": self.measured_age_s,
        }


@dataclass(frozen=True)
class MotorState:
    """Slow-rate health of one motor."""

    motor_id: int
    model: str
    temperature_c: float | None
    voltage_v: float | None
    error_bits: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "motor_id": self.motor_id,
            "model": self.model,
            "temperature_c": self.temperature_c,
            "voltage_v": self.voltage_v,
            "error_bits": self.error_bits,
        }


@dataclass(frozen=True)
class LoopState:
    """Gait-loop timing statistics (over the last few seconds)."""

    nominal_rate_hz: float
    rate_hz: float
    """Achieved tick rate, Hz."""
    lateness_p50_ms: float
    """Tick start minus its deadline, median, ms."""
    lateness_p99_ms: float
    lateness_max_ms: float
    overruns: int
    """Periods skipped since start because a tick ran past the next deadline."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "nominal_rate_hz": self.nominal_rate_hz,
            "rate_hz": self.rate_hz,
            "lateness_p50_ms": self.lateness_p50_ms,
            "lateness_p99_ms": self.lateness_p99_ms,
            "lateness_max_ms": self.lateness_max_ms,
            "overruns": self.overruns,
        }


@dataclass(frozen=True)
class LeaseState:
    """Who holds the control lease (the id is never published)."""

    holder: str
    heartbeat_age_s: float
    """Seconds since the holder's last heartbeat."""

    def to_dict(self) -> dict[str, Any]:
        return {"holder": self.holder, "heartbeat_age_s": self.heartbeat_age_s}


@dataclass(frozen=True)
class TransitionState:
    """Progress of a morphology transition."""

    phase: str
    """Current phase of the plan (e.g. ``home``, ``roll``, ``settle``)."""
    elapsed_s: float
    duration_s: float
    target_beta_deg: tuple[float, ...]
    resume: bool
    """Whether the gait resumes (running) after it, or the robot idles."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "phase": self.phase,
            "elapsed_s": self.elapsed_s,
            "duration_s": self.duration_s,
            "target_beta_deg": list(self.target_beta_deg),
            "resume": self.resume,
        }


@dataclass(frozen=True)
class CommandRecord:
    """Where the last applied command came from, and when its effect reached the bus."""

    id: int
    """Sequence number returned by ``Controller.submit``."""
    kind: str
    source: str
    """Who sent it: ``api:<client>``, ``ws``, ``viser``, ``deadman``, ..."""
    submitted_t: float
    """time.monotonic() at submit, seconds (system-wide clock: comparable across processes)."""
    applied_tick: int | None = None
    written_t: float | None = None
    """time.monotonic() when the first goal write after applying it completed."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "source": self.source,
            "submitted_t": self.submitted_t,
            "applied_tick": self.applied_tick,
            "written_t": self.written_t,
        }


@dataclass(frozen=True)
class State:
    """One tick's complete, immutable snapshot."""

    mode: str
    """One of ``MODES``."""
    backend: str
    gait: GaitState
    """The gait the operator asked for (targets)."""
    gait_effective: GaitState
    """The parameters actually commanded this tick (slew-limited, scaled by the start/stop ramp)."""
    morphology: MorphologyState
    t: float
    """Gait-loop time, seconds since start (deadline time of this tick)."""
    tick: int
    joints: JointsState
    motors: tuple[MotorState, ...]
    loop: LoopState
    faults: tuple[Issue, ...]
    warnings: tuple[Issue, ...]
    lease: LeaseState | None
    transition: TransitionState | None = None
    last_command: CommandRecord | None = None
    envelope: float = 0.0
    """Start/stop ramp, 0..1: the share of the gait wave in the command."""
    deadman_s: float = 0.0
    """Heartbeat timeout, s (0: off)."""
    world: dict[str, Any] | None = field(default=None)
    """Ground-truth world pose from a physics backend; None on hardware and the emulator."""

    def to_dict(self) -> dict[str, Any]:
        """The ``/api/state`` JSON."""
        return {
            "mode": self.mode,
            "backend": self.backend,
            "gait": self.gait.to_dict(),
            "gait_effective": self.gait_effective.to_dict(),
            "morphology": self.morphology.to_dict(),
            "t": self.t,
            "tick": self.tick,
            "joints": self.joints.to_dict(),
            "motors": [m.to_dict() for m in self.motors],
            "loop": self.loop.to_dict(),
            "faults": [f.to_dict() for f in self.faults],
            "warnings": [w.to_dict() for w in self.warnings],
            "lease": None if self.lease is None else self.lease.to_dict(),
            "transition": None if self.transition is None else self.transition.to_dict(),
            "last_command": None if self.last_command is None else self.last_command.to_dict(),
            "envelope": self.envelope,
            "deadman_s": self.deadman_s,
            "world": self.world,
        }
