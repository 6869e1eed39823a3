"""Commands: pydantic request models at the API edge, and the internal command values.

The request models speak API units (degrees, Hz); ``to_command()`` turns them into the
frozen internal values (SI, radians) that ``Controller.submit`` queues for the gait thread.
"""

from __future__ import annotations

import math
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from server.limits import BETA_BOUND, GAIT_NAMES, PARAM_BOUNDS

_DEG = math.pi / 180.0


# ---------------------------------------------------------------------------------------------
# Internal command values (SI). Frozen: a command never changes after it was accepted.


@dataclass(frozen=True)
class GaitSetting:
    """A complete gait: name and every parameter, SI units (what the loop slews towards)."""

    name: str
    """Gait name, one of ``GAIT_NAMES``."""
    A: float
    """Amplitude, rad."""
    xi: float
    """Spatial frequency, waves on the body."""
    omega: float
    """Temporal frequency, Hz (signed)."""
    G: float
    """Generalised compliance."""
    A_h: float
    """Sidewinding horizontal amplitude, rad."""
    A_v: float
    """Sidewinding vertical amplitude, rad."""
    roll_speed: float
    """Twisting roll speed per joint, rad/s."""

    def to_api(self) -> dict[str, Any]:
        """Parameters in API units and names (rounded to 1e-9 so 60 deg reads back as 60)."""
        return {
            "name": self.name,
            "A_deg": round(math.degrees(self.A), 9),
            "xi": round(self.xi, 9),
            "omega_hz": round(self.omega, 9),
            "G": round(self.G, 9),
            "A_h_deg": round(math.degrees(self.A_h), 9),
            "A_v_deg": round(math.degrees(self.A_v), 9),
            "roll_speed_deg_s": round(math.degrees(self.roll_speed), 9),
        }


API_TO_SI: dict[str, tuple[str, float]] = {
    "A_deg": ("A", _DEG),
    "xi": ("xi", 1.0),
    "omega_hz": ("omega", 1.0),
    "G": ("G", 1.0),
    "A_h_deg": ("A_h", _DEG),
    "A_v_deg": ("A_v", _DEG),
    "roll_speed_deg_s": ("roll_speed", _DEG),
}
"""API field -> (GaitSetting attribute, factor from API unit to SI)."""


def default_gait() -> GaitSetting:
    """The gait the controller starts with: lateral undulation at the bounds' defaults."""
    values = {API_TO_SI[k][0]: b.default * API_TO_SI[k][1] for k, b in PARAM_BOUNDS.items()}
    return GaitSetting(name="lateral_undulation", **values)


@dataclass(frozen=True)
class SetGait:
    """Replace the gait (name and all parameters)."""

    gait: GaitSetting


@dataclass(frozen=True)
class PatchGait:
    """Change some gait parameters live. Keys are GaitSetting attribute names, values SI."""

    changes: tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class SetMorphology:
    """Move the bending planes to ``beta`` (absolute, head frame, rad) via the transition."""

    name: str
    """Morphology name, or ``"custom"``."""
    beta: tuple[float, ...]
    """Absolute bending-plane angle per joint, rad."""


@dataclass(frozen=True)
class Run:
    """Start (or resume) the gait."""


@dataclass(frozen=True)
class Stop:
    """Controlled stop: amplitudes ramp to zero and the robot holds. Needs no lease."""


@dataclass(frozen=True)
class EStop:
    """Cable torque off at once, latched until Reset. Needs no lease."""


@dataclass(frozen=True)
class Reset:
    """Leave estop or fault: torque the cables back on, hold the measured pose."""

    done: Future[str] = field(default_factory=Future, compare=False)
    """Resolved by the gait thread with the new mode, or with the error."""


@dataclass(frozen=True)
class Home:
    """Straight joints and aligned planes (all beta 0) via the transition, then idle."""


@dataclass(frozen=True)
class RebootMotor:
    """Reboot one motor (clears a latched hardware error)."""

    motor_id: int
    done: Future[str] = field(default_factory=Future, compare=False)


@dataclass(frozen=True)
class Reconnect:
    """Close and reopen the port, redo connect()."""

    done: Future[str] = field(default_factory=Future, compare=False)


Command = SetGait | PatchGait | SetMorphology | Run | Stop | EStop | Reset | Home | RebootMotor | Reconnect
"""Everything ``Controller.submit`` accepts."""

MOTION_COMMANDS: tuple[type, ...] = (
    SetGait, PatchGait, SetMorphology, Run, Home, Reset, RebootMotor, Reconnect
)
"""Commands that can start or change motion: they need the lease holder's id."""


def command_kind(command: Command) -> str:
    """Short name of a command for logs and the state's ``last_command``."""
    return type(command).__name__


# ---------------------------------------------------------------------------------------------
# Request models (API units).


def _param_field(key: str, *, optional: bool) -> Any:
    b = PARAM_BOUNDS[key]
    desc = f"{b.description} Range [{b.lo:g}, {b.hi:g}] {b.unit}".rstrip() + "."
    return Field(
        default=None if optional else b.default, ge=b.lo, le=b.hi, description=desc, examples=[b.default]
    )


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=False)


def _check_name(name: str) -> str:
    if name not in GAIT_NAMES:
        raise ValueError(f"name must be one of {', '.join(GAIT_NAMES)}, got {name!r}")
    return name


class GaitRequest(_Strict):
    """``PUT /api/gait``: the whole gait. Omitted parameters take their documented default."""

    name: str = Field(description=f"Gait name: one of {', '.join(GAIT_NAMES)}.", examples=["sidewinding"])
    A_deg: float = _param_field("A_deg", optional=False)
    xi: float = _param_field("xi", optional=False)
    omega_hz: float = _param_field("omega_hz", optional=False)
    G: float = _param_field("G", optional=False)
    A_h_deg: float = _param_field("A_h_deg", optional=False)
    A_v_deg: float = _param_field("A_v_deg", optional=False)
    roll_speed_deg_s: float = _param_field("roll_speed_deg_s", optional=False)

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return _check_name(v)

    def to_command(self) -> SetGait:
        values = {API_TO_SI[k][0]: getattr(self, k) * API_TO_SI[k][1] for k in API_TO_SI}
        return SetGait(GaitSetting(name=self.name, **values))


class GaitPatch(_Strict):
    """``PATCH /api/gait``: change some parameters of the running gait, live. At least one field."""

    A_deg: float | None = _param_field("A_deg", optional=True)
    xi: float | None = _param_field("xi", optional=True)
    omega_hz: float | None = _param_field("omega_hz", optional=True)
    G: float | None = _param_field("G", optional=True)
    A_h_deg: float | None = _param_field("A_h_deg", optional=True)
    A_v_deg: float | None = _param_field("A_v_deg", optional=True)
    roll_speed_deg_s: float | None = _param_field("roll_speed_deg_s", optional=True)

    @model_validator(mode="after")
    def _bounds(self) -> GaitPatch:
        values = self.model_dump(exclude_none=True)
        if not values:
            raise ValueError(f"body must set at least one of {', '.join(API_TO_SI)}")
        return self

    def to_command(self) -> PatchGait:
        values = self.model_dump(exclude_none=True)
        return PatchGait(tuple((API_TO_SI[k][0], v * API_TO_SI[k][1]) for k, v in values.items()))


class MorphologyRequest(_Strict):
    """``PUT /api/morphology``: a named morphology, or a custom ``beta_deg`` list (one per joint)."""

    name: str | None = Field(
        default=None, description="Named morphology (see GET /api/morphologies).", examples=["sidewinding"]
    )
    beta_deg: list[Annotated[float, Field(ge=BETA_BOUND.lo, le=BETA_BOUND.hi)]] | None = Field(
        default=None,
        description=f"{BETA_BOUND.description} Each in [{BETA_BOUND.lo:g}, {BETA_BOUND.hi:g}] deg; "
        "exactly one entry per bending joint.",
        examples=[[90, 0, -90, 0, 90]],
    )

    @model_validator(mode="after")
    def _one_of(self) -> MorphologyRequest:
        if (self.name is None) == (self.beta_deg is None):
            raise ValueError("body must set exactly one of name or beta_deg")
        return self


class LeaseRequest(_Strict):
    """``POST /api/lease``: ask for the control lease."""

    name: str = Field(min_length=1, max_length=64, description="Operator name shown to other clients.")
