"""The controller's tunables: one frozen value, filled in by ``server.settings`` (defaults, TOML, flags)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import kinematics as kin
from hardware.os_thread import check_realtime_priority

TRANSITION_MODES: tuple[str, ...] = ("home", "compliant")
"""How a transition reorients the planes (see ``ControllerConfig.transition_mode``)."""


@dataclass(frozen=True)
class ConfigBound:
    """The range of one numeric ControllerConfig field, in its own unit, and why."""

    lo: float
    hi: float
    unit: str
    why: str
    """The reason for the range, quoted when a value is refused."""
    lo_open: bool = False
    """The lower end itself is refused (a fraction that must be above 0)."""
    off: float | None = None
    """One value outside the range that is allowed and means "off" (the deadman's 0)."""

    def check(self, name: str, value: float) -> None:
        """ValueError naming ``name``, the range with its reason and ``value``, unless it is in range."""
        if value == self.off:
            return
        above = value > self.lo if self.lo_open else value >= self.lo
        if above and value <= self.hi:
            return
        rng = f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]{' ' + self.unit if self.unit else ''}"
        off = f"{self.off:g} (off) or " if self.off is not None else ""
        raise ValueError(f"{name} must be {off}in {rng} ({self.why}), got {value:g}")


CONFIG_BOUNDS: dict[str, ConfigBound] = {
    # One tick's bus transactions (a goal write and the state reads of 15 motors) take 4.2 ms of wire at
    # 1 Mbps (238 ticks/s, docs/hardware.md) and about a quarter of that at the U2D2's 4 Mbps: 500 Hz is
    # what the fastest bus carries. Below 1 Hz a tick outlasts the default start ramp (1 s) and deadman
    # (0.5 s), and the twin's lockstep period would pass its 1 s bound.
    "rate_hz": ConfigBound(1.0, 500.0, "Hz", "slower, a tick outlasts the start ramp and the deadman; "
                                             "faster than the 4 Mbps bus carries a tick's transactions"),
    # The deadman is checked once a tick and a heartbeat crosses HTTP and a thread pool: under 50 ms
    # (5 ticks at 100 Hz) a live holder cannot keep it. Past a minute it is no deadman: 0 says so.
    "deadman_s": ConfigBound(0.05, 60.0, "s", "a live holder can keep it; past a minute it is no deadman",
                             off=0.0),
    "transition_G": ConfigBound(0.0, 3.0, "", "the G bound of the gait table"),
    # Each state is encoded once on the event loop and offered to every client; above a display's 60 Hz
    # that is cost with nothing to show.
    "ws_rate_hz": ConfigBound(1.0, 60.0, "Hz", "up to a display's refresh"),
    # Slews: from a minute for a whole range to a few ticks; the feasible ramp (kinematics.ramp_limits)
    # caps what the spools are asked for whatever the setting.
    "amplitude_slew_deg_s": ConfigBound(1.0, 1000.0, "deg/s", "a 60 deg amplitude within a minute, up to "
                                                              "the whole bend range in 0.14 s"),
    "xi_slew_per_s": ConfigBound(0.01, 25.0, "1/s", "xi's whole range (0 to 2.5) within 250 s down to "
                                                    "a tenth of a second"),
    "G_slew_per_s": ConfigBound(0.01, 30.0, "1/s", "G's whole range (0 to 3) within 300 s down to a tenth "
                                                   "of a second"),
    "roll_speed_slew_deg_s2": ConfigBound(1.0, 1000.0, "deg/s^2", "the roll speed's 60 deg/s within a "
                                                                  "minute, up to within 0.06 s"),
    # Under 50 ms (5 ticks at 100 Hz) the envelope is a step, not a ramp; nobody waits a minute for a stop.
    "ramp_s": ConfigBound(0.05, 60.0, "s", "5 ticks at 100 Hz up to a minute"),
    "speed_margin": ConfigBound(0.0, 1.0, "", "a fraction of each motor's no-load speed", lo_open=True),
    # A retry of a dead motor costs it a timeout: under 10 ms the loop does nothing else; past a minute a
    # motor that is back is not seen.
    "fault_retry_s": ConfigBound(0.01, 60.0, "s", "one tick up to a minute"),
    "warning_ttl_s": ConfigBound(0.5, 3600.0, "s", "long enough to be seen at 20 states a second, at most "
                                                    "an hour"),
    # The gait thread starts a command at its next tick; a reconnect on the real bus takes up to about
    # 1.5 s (docs/twin.md lists the backend calls). Past a minute the HTTP client has long given up.
    "command_timeout_s": ConfigBound(0.1, 60.0, "s", "ten ticks at 100 Hz up to a minute"),
    # A page heartbeats every 0.2 s, so below that a live page can lose its lease to a takeover; scripts
    # heartbeat faster (tests go down to 50 ms).
    "lease_stale_s": ConfigBound(0.05, 3600.0, "s", "5 ticks at 100 Hz up to an hour"),
    # One encoder tick is 15 um of cable: a tolerance under it faults on the first move (tests use that);
    # more than 100 mm is more than a cable's whole travel across a joint.
    "tracking_tol_mm": ConfigBound(0.001, 100.0, "mm", "a micrometre up to more than a cable's whole "
                                                       "travel"),
    "tracking_tol_deg": ConfigBound(0.01, 180.0, "deg", "under one encoder tick up to half a turn"),
    "tracking_hold_s": ConfigBound(0.01, 60.0, "s", "one tick at 100 Hz up to a minute"),
    "straighten_confirm_s": ConfigBound(0.1, 600.0, "s", "ten ticks up to ten minutes"),
    "band_tol_deg": ConfigBound(0.01, 30.0, "deg", "under one encoder tick up to a third of the bend range"),
    # Present Load is a percentage of the motor's maximum torque.
    "taut_load_pct": ConfigBound(0.0, 100.0, "%", "Present Load is a percentage of the maximum torque"),
    "load_margin_pct": ConfigBound(0.0, 100.0, "%", "Present Load is a percentage of the maximum torque",
                                   lo_open=True),
}
"""Every numeric ControllerConfig field but ``realtime_priority`` (0..99, ``hardware.os_thread``) -> its
range. The settings layer checks a TOML value, a flag and an override through the same table."""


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
        if self.transition_mode not in TRANSITION_MODES:
            raise ValueError(f"transition_mode must be one of {', '.join(TRANSITION_MODES)}, "
                             f"got {self.transition_mode!r}")
        check_realtime_priority(self.realtime_priority)
        for name, bound in CONFIG_BOUNDS.items():
            bound.check(name, getattr(self, name))

    @property
    def thresholds(self) -> kin.MeasurementThresholds:
        """The measured-state thresholds as the kinematics estimate takes them."""
        return kin.MeasurementThresholds(band_tol_deg=self.band_tol_deg, taut_load_pct=self.taut_load_pct,
                                         load_margin_pct=self.load_margin_pct)
