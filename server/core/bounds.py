"""The bounds table: every gait parameter once, with its SI name, its unit at the edge and its limits.

It is the single source for validation (``server.core.validate``), the API schemas, the viser panel's
sliders and the page's controls (served as ``GET /api/limits``). Adding a gait parameter means adding
its field to ``kinematics.GaitParams``, its range to ``kinematics.PARAM_RANGES`` and one :class:`Bound`
here; every front end follows. The ranges, and which gaits use a parameter, are the gaits' own
declarations (``kinematics.gaits``): a registered gait needs no edit here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, overload

import kinematics as kin


class _GaitNames(Sequence[str]):
    """The registered gait names, read from the registry on every use (a gait registered after import,
    such as a test's, is listed at once)."""

    @overload
    def __getitem__(self, index: int) -> str: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[str]: ...
    def __getitem__(self, index: int | slice) -> str | Sequence[str]:
        return kin.gait_names()[index]

    def __len__(self) -> int:
        return len(kin.gait_names())

    def __repr__(self) -> str:
        return repr(kin.gait_names())


GAIT_NAMES: Sequence[str] = _GaitNames()
"""Gait names (``kinematics.gait_names()``, the registry: the paper's four first), a live view."""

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
    per_joint: bool = False
    """Whether the value may also be a list with one entry per joint (G: Eq. 2's G_i)."""
    slew: str | None = None
    """The ``ControllerConfig`` field that limits how fast the loop moves this parameter (in user units
    per second); None: applied at once (omega, whose phase accumulator keeps a change continuous)."""

    @property
    def gaits(self) -> tuple[str, ...]:
        """The registered gaits that use this parameter (their ``Gait.params``; the UIs show it for these)."""
        if self.attr in kin.PARAM_RANGES:
            return kin.gaits.gaits_using(self.attr)
        return kin.gait_names()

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


def _table(attr: str, scale: float) -> dict[str, Any]:
    """A Bound's attr, range and reasons from the gaits' table (``kinematics.PARAM_RANGES``), user unit."""
    r = kin.PARAM_RANGES[attr]
    return {"attr": attr, "lo": round(r.lo / scale, 9), "hi": round(r.hi / scale, 9), "why_lo": r.why_lo,
            "why_hi": r.why_hi}


PARAM_BOUNDS: dict[str, Bound] = {
    b.field: b
    for b in (
        Bound(
            **_table("A", _DEG),
            field="A_deg",
            scale=_DEG,
            default=30.0,
            step=1.0,
            unit="deg",
            label="amplitude A",
            description="Joint-wave amplitude A, degrees (lateral undulation, rolling).",
            slew="amplitude_slew_deg_s",
        ),
        Bound(
            **_table("xi", 1.0),
            field="xi",
            scale=1.0,
            default=1.1,
            step=0.05,
            unit="",
            label="spatial frequency ξ",
            description="Spatial frequency ξ: waves expressed on the body (dimensionless).",
            slew="xi_slew_per_s",
        ),
        Bound(
            **_table("omega", 1.0),
            field="omega_hz",
            scale=1.0,
            default=0.2,
            step=0.01,
            unit="Hz",
            label="temporal frequency ω",
            description="Temporal frequency ω: cycles per second of each joint's wave; the sign sets the "
            "direction of travel. The motor-speed feasibility check may refuse values inside this range.",
        ),
        Bound(
            **_table("G", 1.0),
            field="G",
            scale=1.0,
            default=0.0,
            step=0.05,
            unit="",
            label="compliance G",
            description="Generalised compliance G (dimensionless): 0 rigid, 0.5 directional, "
            "1 the paper's lattice setting.",
            per_joint=True,
            slew="G_slew_per_s",
        ),
        Bound(
            **_table("A_h", _DEG),
            field="A_h_deg",
            scale=_DEG,
            default=20.0,
            step=1.0,
            unit="deg",
            label="horizontal amplitude A_H",
            description="Sidewinding: amplitude of the horizontal-plane wave (odd joints), degrees.",
            slew="amplitude_slew_deg_s",
        ),
        Bound(
            **_table("A_v", _DEG),
            field="A_v_deg",
            scale=_DEG,
            default=30.0,
            step=1.0,
            unit="deg",
            label="vertical amplitude A_V",
            description="Sidewinding: amplitude of the vertical-plane wave (even joints), degrees.",
            slew="amplitude_slew_deg_s",
        ),
        Bound(
            **_table("roll_speed", _DEG),
            field="roll_speed_deg_s",
            scale=_DEG,
            default=10.0,
            step=0.5,
            unit="deg/s",
            label="roll speed",
            description="Twisting: rolling-base angular speed per joint, degrees per second "
            "(paper: 5.6 to 22.5).",
            slew="roll_speed_slew_deg_s2",
        ),
        Bound(
            **_table("offset", _DEG),
            field="offset_deg",
            scale=_DEG,
            default=0.0,
            step=1.0,
            unit="deg",
            label="turning offset",
            description="Lateral undulation: turning offset added to every bend angle, degrees "
            "(steers; |A| + |offset| must stay within the bend limit).",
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


def gait_bound(gait: str, attr: str) -> Bound | None:
    """The Bound of ``attr`` with the range gait ``gait`` declares for it (``Gait.params``: the table's, or
    narrower), None when the gait does not use it. ValueError naming the registered gaits for an unknown
    one."""
    r = kin.gaits.param_range(gait, attr)
    b = BY_ATTR.get(attr)
    if r is None or b is None:
        return None
    lo, hi = round(r.lo / b.scale, 9), round(r.hi / b.scale, 9)
    if (lo, hi, r.why_lo, r.why_hi) == (b.lo, b.hi, b.why_lo, b.why_hi):
        return b
    return replace(b, lo=lo, hi=hi, why_lo=r.why_lo, why_hi=r.why_hi)


def default_gait(name: str = "lateral_undulation") -> kin.GaitParams:
    """The gait the controller starts with: ``name`` at the table's defaults."""
    # A name from the user is checked by GaitParams itself (ValueError naming the registered gaits).
    return kin.GaitParams(name=name, **{b.attr: b.to_si(b.default) for b in PARAM_BOUNDS.values()})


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
        # Per gait, the parameters it uses and the range it accepts (narrower than "params" for some gaits).
        "gait_params": {
            name: {b.field: {"lo": b.lo, "hi": b.hi}
                   for b in (gait_bound(name, r.attr) for r in kin.get_gait(name).params) if b is not None}
            for name in GAIT_NAMES
        },
        "params": {k: plain(b) for k, b in PARAM_BOUNDS.items()},
        "beta_deg": plain(BETA_BOUND),
        "options": dict(GAIT_OPTIONS),
        "bend_limit_deg": BEND_LIMIT_DEG,
        "morphologies": {
            k: [round(math.degrees(v), 9) for v in kin.morphology_beta(k, n_joints)] for k in kin.MORPHOLOGIES
        },
    }
