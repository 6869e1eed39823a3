"""The bounds table: every gait parameter once, with its SI name, its unit at the edge and its limits.

It is the single source for validation (``server.core.validate``), the API schemas, the viser panel's
sliders and the page's controls (served as ``GET /api/limits``). Adding a gait parameter means adding
its field to ``kinematics.GaitParams`` and one :class:`Bound` here; every front end follows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import kinematics as kin

GAIT_NAMES: tuple[str, ...] = tuple(kin.GAITS)
"""Gait names (``kinematics.GAITS``)."""

BEND_LIMIT_DEG = 70.0
"""Joint bend limit of the default geometry, degrees (the paper: module self-collision)."""

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Bound:
    """Closed interval of one gait parameter, in the user's unit, with what a slider needs to show it."""

    attr: str
    """Attribute of ``kinematics.GaitParams`` (SI)."""
    field: str
    """Name at the API and in the UIs, unit in the name (``A_deg``, ``omega_hz``)."""
    scale: float
    """SI value = user value x scale (pi/180 for degrees, 1 otherwise)."""
    lo: float
    """Smallest accepted value, user unit."""
    hi: float
    """Largest accepted value, user unit."""
    default: float
    """Value used when a whole-gait command leaves the field out, user unit."""
    step: float
    """Slider step, user unit."""
    unit: str
    """Unit shown next to the value ("deg", "Hz", "", "deg/s")."""
    label: str
    """Short human label."""
    why_lo: str
    """Reason for the lower bound, quoted when a value is refused."""
    why_hi: str
    """Reason for the upper bound, quoted when a value is refused."""
    description: str
    """One line for tooltips and the API reference."""
    gaits: tuple[str, ...] = GAIT_NAMES
    """The gaits that use this parameter (the UIs show it for these)."""
    per_joint: bool = False
    """Whether the value may also be a list with one entry per joint (G: Eq. 2's G_i)."""
    slew: str | None = None
    """The ``ControllerConfig`` field that limits how fast the loop moves this parameter (in user units
    per second); None: applied at once (omega, whose phase accumulator keeps a change continuous)."""

    def to_si(self, value: Any) -> Any:
        """SI value of a user one (a per-joint list becomes a tuple)."""
        if isinstance(value, list | tuple):
            return tuple(v * self.scale for v in value)
        return value * self.scale

    def from_si(self, value: Any) -> Any:
        """User-unit value of an SI one, rounded to 1e-9 so 60 deg reads back as 60 (a tuple: a list)."""
        if isinstance(value, tuple | list):
            return [round(v / self.scale, 9) for v in value]
        return round(value / self.scale, 9)

    def problem(self, value: float, *, name: str | None = None) -> str | None:
        """The message naming field, bound and value when ``value`` (user unit) is out of range, else None."""
        f = name or self.field
        if not math.isfinite(value):
            return f"{f} must be a finite number, got {value:g}"
        if value < self.lo:
            return f"{f} must be >= {self.lo:g} ({self.why_lo}), got {value:g}"
        if value > self.hi:
            return f"{f} must be <= {self.hi:g} ({self.why_hi}), got {value:g}"
        return None


PARAM_BOUNDS: dict[str, Bound] = {
    b.field: b
    for b in (
        Bound(
            attr="A",
            field="A_deg",
            scale=_DEG,
            lo=0.0,
            hi=BEND_LIMIT_DEG,
            default=30.0,
            step=1.0,
            unit="deg",
            label="amplitude A",
            why_lo="amplitude is a magnitude",
            why_hi="bend limit",
            description="Joint-wave amplitude A, degrees (lateral undulation, rolling).",
            gaits=("lateral_undulation", "rolling"),
            slew="amplitude_slew_deg_s",
        ),
        Bound(
            attr="xi",
            field="xi",
            scale=1.0,
            lo=0.0,
            hi=2.5,
            default=1.1,
            step=0.05,
            unit="",
            label="spatial frequency ξ",
            why_lo="waves on the body cannot be negative",
            why_hi="N/2 waves on 5 joints is the sampling limit",
            description="Spatial frequency ξ: waves expressed on the body (dimensionless).",
            gaits=("lateral_undulation", "sidewinding", "rolling"),
            slew="xi_slew_per_s",
        ),
        Bound(
            attr="omega",
            field="omega_hz",
            scale=1.0,
            lo=-5.0,
            hi=5.0,
            default=0.2,
            step=0.01,
            unit="Hz",
            label="temporal frequency ω",
            why_lo="API range",
            why_hi="API range",
            description="Temporal frequency ω: cycles per second of each joint's wave; the sign sets the "
            "direction of travel. The motor-speed feasibility check may refuse values inside this range.",
            gaits=("lateral_undulation", "sidewinding", "rolling"),
        ),
        Bound(
            attr="G",
            field="G",
            scale=1.0,
            lo=0.0,
            hi=3.0,
            default=0.0,
            step=0.05,
            unit="",
            label="compliance G",
            why_lo="G=0 is the rigid (bidirectionally non-compliant) end",
            why_hi="beyond G=3 the slack stops the wave (paper: high G loses progression)",
            description="Generalised compliance G (dimensionless): 0 rigid, 0.5 directional, "
            "1 the paper's lattice setting.",
            per_joint=True,
            slew="G_slew_per_s",
        ),
        Bound(
            attr="A_h",
            field="A_h_deg",
            scale=_DEG,
            lo=0.0,
            hi=BEND_LIMIT_DEG,
            default=20.0,
            step=1.0,
            unit="deg",
            label="horizontal amplitude A_H",
            why_lo="amplitude is a magnitude",
            why_hi="bend limit",
            description="Sidewinding: amplitude of the horizontal-plane wave (odd joints), degrees.",
            gaits=("sidewinding",),
            slew="amplitude_slew_deg_s",
        ),
        Bound(
            attr="A_v",
            field="A_v_deg",
            scale=_DEG,
            lo=0.0,
            hi=BEND_LIMIT_DEG,
            default=30.0,
            step=1.0,
            unit="deg",
            label="vertical amplitude A_V",
            why_lo="amplitude is a magnitude",
            why_hi="bend limit",
            description="Sidewinding: amplitude of the vertical-plane wave (even joints), degrees.",
            gaits=("sidewinding",),
            slew="amplitude_slew_deg_s",
        ),
        Bound(
            attr="roll_speed",
            field="roll_speed_deg_s",
            scale=_DEG,
            lo=-60.0,
            hi=60.0,
            default=10.0,
            step=0.5,
            unit="deg/s",
            label="roll speed",
            why_lo="API range",
            why_hi="API range",
            description="Twisting: rolling-base angular speed per joint, degrees per second "
            "(paper: 5.6 to 22.5).",
            gaits=("twisting",),
            slew="roll_speed_slew_deg_s2",
        ),
        Bound(
            attr="offset",
            field="offset_deg",
            scale=_DEG,
            lo=-BEND_LIMIT_DEG,
            hi=BEND_LIMIT_DEG,
            default=0.0,
            step=1.0,
            unit="deg",
            label="turning offset",
            why_lo="bend limit",
            why_hi="bend limit",
            description="Lateral undulation: turning offset added to every bend angle, degrees "
            "(steers; |A| + |offset| must stay within the bend limit).",
            gaits=("lateral_undulation",),
            slew="amplitude_slew_deg_s",
        ),
    )
}
"""Bounds of every gait parameter, keyed by API field name, in display order."""

BY_ATTR: dict[str, Bound] = {b.attr: b for b in PARAM_BOUNDS.values()}
"""The same bounds keyed by ``GaitParams`` attribute."""

BETA_BOUND = Bound(
    attr="beta",
    field="beta_deg",
    scale=_DEG,
    lo=-180.0,
    hi=180.0,
    default=0.0,
    step=1.0,
    unit="deg",
    label="bending-plane angle β",
    why_lo="one turn",
    why_hi="one turn",
    description="Absolute bending-plane angle of each joint in the head frame, degrees "
    "(rolling bases are commanded relative: β_rel_i = β_i − β_(i−1)).",
)
"""Bound of each entry of a custom morphology's ``beta_deg`` list."""


GAIT_OPTIONS: dict[str, str] = {
    "flip_compensation": (
        "Sidewinding and rolling: negate the bend of a joint whose plane is turned by 180 deg (the paper's "
        "{90, 0, -90, 0, 90} read as absolute planes flips joint 2), so the vertical joints carry a "
        "travelling wave instead of an arch. Off: the paper's pattern as written."
    ),
}
"""Switches of the gait (``GaitParams`` bool fields), by name, with what they do; the same name at the API."""


def default_gait(name: str = "lateral_undulation") -> kin.GaitParams:
    """The gait the controller starts with: ``name`` at the table's defaults."""
    # A name from the user is checked by GaitParams itself (ValueError), hence the cast.
    gait_name = cast(kin.GaitName, name)
    return kin.GaitParams(name=gait_name, **{b.attr: b.to_si(b.default) for b in PARAM_BOUNDS.values()})


def gait_to_user(gait: kin.GaitParams) -> dict[str, Any]:
    """A gait in user units and names: ``{"name": ..., "A_deg": ..., ...}``."""
    return {"name": gait.name, **{b.field: b.from_si(getattr(gait, b.attr)) for b in PARAM_BOUNDS.values()},
            **{k: bool(getattr(gait, k)) for k in GAIT_OPTIONS}}


def gait_from_user_dict(data: Mapping[str, Any]) -> kin.GaitParams:
    """The inverse of :func:`gait_to_user`: a published gait (a state's ``gait``) back to SI.

    For readers of recorded or streamed states; no bound is checked (it was, before it was published).
    Raises ``ValueError`` naming a missing or non-numeric field.
    """
    try:
        values: dict[str, Any] = {}
        for b in PARAM_BOUNDS.values():
            v = data[b.field]
            if isinstance(v, bool) or not isinstance(v, int | float | list):
                raise ValueError(f"gait.{b.field} must be a number, got {v!r}")
            values[b.attr] = b.to_si(v)
        options = {k: bool(data.get(k, False)) for k in GAIT_OPTIONS}
        return kin.GaitParams(name=data["name"], **values, **options)
    except KeyError as exc:
        raise ValueError(f"gait is missing the field {exc.args[0]!r}: got keys {sorted(data)}") from None


def limits_dict(n_joints: int) -> dict[str, Any]:
    """All bounds as plain JSON, for the UIs (``GET /api/limits``)."""

    def plain(b: Bound) -> dict[str, Any]:
        return {
            "field": b.field,
            "lo": b.lo,
            "hi": b.hi,
            "default": b.default,
            "step": b.step,
            "unit": b.unit,
            "label": b.label,
            "description": b.description,
            "why_lo": b.why_lo,
            "why_hi": b.why_hi,
            "gaits": list(b.gaits),
        }

    return {
        "gaits": list(GAIT_NAMES),
        "params": {k: plain(b) for k, b in PARAM_BOUNDS.items()},
        "beta_deg": plain(BETA_BOUND),
        "options": dict(GAIT_OPTIONS),
        "bend_limit_deg": BEND_LIMIT_DEG,
        "morphologies": {
            k: [round(math.degrees(v), 9) for v in kin.morphology_beta(k, n_joints)] for k in kin.MORPHOLOGIES
        },
    }
