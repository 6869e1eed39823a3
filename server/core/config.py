"""The controller's tunables: one frozen value, filled in by ``server.settings`` (defaults, TOML, flags)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import kinematics as kin
from hardware.os_thread import check_realtime_priority

TRANSITION_MODES: tuple[str, ...] = ("home", "compliant")
"""How a transition reorients the planes (see ``ControllerConfig.transition_mode``)."""


@dataclass(frozen=True)
class ControllerConfig:
    """Every tunable of the gait loop, its safety layer and the telemetry stream."""

    rate_hz: float = 100.0
    """Gait-loop rate, Hz (absolute deadlines t0 + k/rate)."""
    deadman_s: float = 0.5
    """Longest gap between the lease holder's heartbeats before a controlled stop, s; 0 turns it off."""
    transition_G: float = 1.0
    """Compliance G held during a morphology transition (restored by the slew limiter afterwards)."""
    ws_rate_hz: float = 20.0
    """State snapshots per second streamed to each WebSocket client."""
    amplitude_slew_deg_s: float = 60.0
    """Largest rate of change of A, A_H, A_V and the turning offset, deg/s."""
    xi_slew_per_s: float = 1.0
    """Largest rate of change of the spatial frequency xi, 1/s."""
    G_slew_per_s: float = 2.0
    """Largest rate of change of the compliance G, 1/s."""
    roll_speed_slew_deg_s2: float = 60.0
    """Largest rate of change of the twisting roll speed, deg/s^2."""
    ramp_s: float = 1.0
    """Duration of the start ramp and of a controlled stop (the wave's envelope 0 <-> 1), s."""
    speed_margin: float = 0.5
    """Fraction of each motor's no-load speed a gait may ask for (feasibility check)."""
    fault_retry_s: float = 0.5
    """While in fault, how often a failed read is retried, s (a dead motor costs a timeout per try)."""
    warning_ttl_s: float = 10.0
    """How long a warning stays in the published state, s."""
    command_timeout_s: float = 5.0
    """How long a caller waits for the gait thread to execute reset/reboot/reconnect, s."""
    lease_stale_s: float = 2.0
    """How long a lease holder must have been silent before another operator may take it over, s."""
    tracking_tol_mm: float = 5.0
    """A cable motor whose spool is further than this from its goal, mm of cable, is not following."""
    tracking_tol_deg: float = 5.0
    """A rolling base further than this from its goal, degrees at the output, is not following."""
    tracking_hold_s: float = 0.5
    """How long a motor may stay off its goal before that is a fault naming it, s."""
    transition_mode: str = "home"
    """How a transition reorients the planes when a command does not say (paper Sec. IV-C): ``home``
    straightens at the current G and, once the measurement confirms the joints straight, homes and rolls;
    ``compliant`` raises G to transition_G first and reorients without forcing the joints straight."""
    straighten_confirm_s: float = 5.0
    """How long a ``home`` transition waits for the measurement to confirm straight joints before it gives
    up and stops where it is, s."""
    band_tol_deg: float = 0.5
    """Measured state: both cable readings within this of each other means both cables are taut, deg
    (``kinematics.MeasurementThresholds``; calibrate on the robot)."""
    taut_load_pct: float = 0.2
    """Measured state: a cable counts as taut only with at least this reel-in Present Load, percent."""
    load_margin_pct: float = 0.2
    """Measured state: ... and only when it pulls harder than the other cable by this much, percent."""
    realtime_priority: int = 20
    """SCHED_FIFO priority of the gait thread, 1..99; 0 leaves it time-shared. Real-time priority keeps
    a loaded machine from delaying a tick; it needs CAP_SYS_NICE or an rtprio limit, and without them
    the loop runs at normal priority and the log says so (docs/reliability.md)."""
    unwind_turns: bool = False
    """Roll the bases back through every whole turn they made (cables or wiring that must not twist);
    by default they take the short way, which the slip rings allow."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(f.default, bool):
                if not isinstance(v, bool):
                    raise ValueError(f"{f.name} must be true or false, got {v!r}")
            elif isinstance(f.default, str):
                if not isinstance(v, str):
                    raise ValueError(f"{f.name} must be a string, got {v!r}")
            elif isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
        if self.taut_load_pct < 0:
            raise ValueError(f"taut_load_pct must be >= 0, got {self.taut_load_pct:g}")
        if self.transition_mode not in TRANSITION_MODES:
            raise ValueError(f"transition_mode must be one of {', '.join(TRANSITION_MODES)}, "
                             f"got {self.transition_mode!r}")
        check_realtime_priority(self.realtime_priority)
        if self.rate_hz <= 0 or self.rate_hz > 1000:
            raise ValueError(f"rate_hz must be in (0, 1000], got {self.rate_hz:g}")
        if self.deadman_s < 0:
            raise ValueError(f"deadman_s must be >= 0 (0 turns it off), got {self.deadman_s:g}")
        if not 0 < self.speed_margin <= 1:
            raise ValueError(f"speed_margin must be in (0, 1], got {self.speed_margin:g}")
        for name in (
            "ws_rate_hz",
            "amplitude_slew_deg_s",
            "xi_slew_per_s",
            "G_slew_per_s",
            "roll_speed_slew_deg_s2",
            "ramp_s",
            "fault_retry_s",
            "warning_ttl_s",
            "command_timeout_s",
            "lease_stale_s",
            "tracking_tol_mm",
            "tracking_tol_deg",
            "tracking_hold_s",
            "straighten_confirm_s",
            "band_tol_deg",
            "load_margin_pct",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name):g}")

    @property
    def thresholds(self) -> kin.MeasurementThresholds:
        """The measured-state thresholds as the kinematics estimate takes them."""
        return kin.MeasurementThresholds(band_tol_deg=self.band_tol_deg, taut_load_pct=self.taut_load_pct,
                                         load_margin_pct=self.load_margin_pct)
