"""Parameter bounds in API units: the one source for pydantic validation and the UI's sliders.

Every bound says why it is there, so a 422 can name the field, the bound and the reason.
The controller checks a second, state-dependent layer on top (the motor-speed feasibility
check and the bend limit of the configured geometry); see ``server/feasibility.py``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

GAIT_NAMES: tuple[str, ...] = ("lateral_undulation", "sidewinding", "rolling", "twisting")
"""Gait names accepted at the API (the keys of ``kinematics.GAITS``)."""

BEND_LIMIT_DEG = 70.0
"""Joint bend limit, degrees (the paper: module self-collision)."""


@dataclass(frozen=True)
class Bound:
    """Closed interval for one numeric API field, with what a slider needs to show it."""

    field: str
    """API field name, unit in the name (``A_deg``, ``omega_hz``)."""
    lo: float
    """Smallest accepted value."""
    hi: float
    """Largest accepted value."""
    default: float
    """Value used when a PUT leaves the field out."""
    step: float
    """Slider step."""
    unit: str
    """Unit shown next to the value ("deg", "Hz", "", "deg/s")."""
    label: str
    """Short human label."""
    why_lo: str
    """Reason for the lower bound, quoted in the 422 message."""
    why_hi: str
    """Reason for the upper bound, quoted in the 422 message."""
    description: str
    """One line for the OpenAPI page."""

    def check(self, value: float) -> str | None:
        """Return a message naming field, bound and value when ``value`` is out of range."""
        if value != value:  # NaN
            return f"{self.field} must be a finite number, got NaN"
        if value < self.lo:
            return f"{self.field} must be >= {self.lo:g} ({self.why_lo}), got {value:g}"
        if value > self.hi:
            return f"{self.field} must be <= {self.hi:g} ({self.why_hi}), got {value:g}"
        return None


PARAM_BOUNDS: dict[str, Bound] = {
    b.field: b
    for b in (
        Bound(
            field="A_deg", lo=0.0, hi=BEND_LIMIT_DEG, default=30.0, step=1.0, unit="deg",
            label="amplitude A", why_lo="amplitude is a magnitude", why_hi="bend limit",
            description="Joint-wave amplitude A, degrees (lateral undulation, rolling).",
        ),
        Bound(
            field="xi", lo=0.0, hi=2.5, default=1.1, step=0.05, unit="",
            label="spatial frequency ξ", why_lo="waves on the body cannot be negative",
            why_hi="N/2 waves on 5 joints is the sampling limit",
            description="Spatial frequency ξ: waves expressed on the body (dimensionless).",
        ),
        Bound(
            field="omega_hz", lo=-5.0, hi=5.0, default=0.2, step=0.01, unit="Hz",
            label="temporal frequency ω", why_lo="API range", why_hi="API range",
            description="Temporal frequency ω, Hz; the sign sets the direction of travel. "
            "The motor-speed feasibility check may refuse values inside this range.",
        ),
        Bound(
            field="G", lo=0.0, hi=3.0, default=0.0, step=0.05, unit="",
            label="compliance G", why_lo="G=0 is the rigid (bidirectionally non-compliant) end",
            why_hi="beyond G=3 the slack stops the wave (paper: high G loses progression)",
            description="Generalised compliance G (dimensionless): 0 rigid, 0.5 directional, "
            "1 the paper's lattice setting.",
        ),
        Bound(
            field="A_h_deg", lo=0.0, hi=BEND_LIMIT_DEG, default=20.0, step=1.0, unit="deg",
            label="horizontal amplitude A_H", why_lo="amplitude is a magnitude", why_hi="bend limit",
            description="Sidewinding: amplitude of the horizontal-plane wave (odd joints), degrees.",
        ),
        Bound(
            field="A_v_deg", lo=0.0, hi=BEND_LIMIT_DEG, default=30.0, step=1.0, unit="deg",
            label="vertical amplitude A_V", why_lo="amplitude is a magnitude", why_hi="bend limit",
            description="Sidewinding: amplitude of the vertical-plane wave (even joints), degrees.",
        ),
        Bound(
            field="roll_speed_deg_s", lo=-60.0, hi=60.0, default=10.0, step=0.5, unit="deg/s",
            label="roll speed", why_lo="API range", why_hi="API range",
            description="Twisting: rolling-base angular speed per joint, degrees per second "
            "(paper: 5.6 to 22.5).",
        ),
    )
}
"""Bounds of every gait parameter, keyed by API field name."""

BETA_BOUND = Bound(
    field="beta_deg", lo=-180.0, hi=180.0, default=0.0, step=1.0, unit="deg",
    label="bending-plane angle β", why_lo="one turn", why_hi="one turn",
    description="Absolute bending-plane angle of each joint in the head frame, degrees "
    "(rolling bases are commanded relative: β_rel_i = β_i − β_(i−1)).",
)
"""Bound of each entry of a custom morphology's ``beta_deg`` list."""


def limits_dict() -> dict[str, Any]:
    """All bounds as plain JSON (served at ``GET /api/limits`` for the UI)."""
    return {
        "gaits": list(GAIT_NAMES),
        "params": {k: asdict(v) for k, v in PARAM_BOUNDS.items()},
        "beta_deg": asdict(BETA_BOUND),
        "bend_limit_deg": BEND_LIMIT_DEG,
    }
