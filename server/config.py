"""Server and controller settings: a frozen value with defaults, overridable from the robot TOML
(``[controller]`` and ``[server]`` tables, via ``hardware.config.RobotConfig.extra``) and CLI flags."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any


@dataclass(frozen=True)
class ServerConfig:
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
    """Largest rate of change of A, A_H and A_V, deg/s."""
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
    """How long an API call waits for the gait thread to execute reset/reboot/reconnect, s."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
        if self.rate_hz <= 0 or self.rate_hz > 1000:
            raise ValueError(f"rate_hz must be in (0, 1000], got {self.rate_hz}")
        if self.deadman_s < 0:
            raise ValueError(f"deadman_s must be >= 0 (0 turns it off), got {self.deadman_s}")
        if self.ws_rate_hz <= 0:
            raise ValueError(f"ws_rate_hz must be > 0, got {self.ws_rate_hz}")
        if not 0 < self.speed_margin <= 1:
            raise ValueError(f"speed_margin must be in (0, 1], got {self.speed_margin}")
        for name in ("amplitude_slew_deg_s", "xi_slew_per_s", "G_slew_per_s", "roll_speed_slew_deg_s2",
                     "ramp_s", "fault_retry_s", "warning_ttl_s", "command_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    def with_overrides(self, values: dict[str, Any], *, source: str) -> ServerConfig:
        """A copy with ``values`` applied; unknown keys are an error naming ``source``."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown key(s) {unknown} in {source}; known: {sorted(known)}")
        for k, v in values.items():
            # float("fast") or float(True) would fail without the key, or pass a bool as 1.0.
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"{k} in {source} must be a number, got {v!r}")
        return replace(self, **{k: float(v) for k, v in values.items()})


def server_config_from(extra: dict[str, Any] | None, **cli: float | None) -> ServerConfig:
    """Defaults, then the TOML's ``[controller]`` and ``[server]`` tables, then CLI flags (non-None)."""
    cfg = ServerConfig()
    extra = extra or {}
    for table in ("controller", "server"):
        values = extra.get(table) or {}
        if not isinstance(values, dict):
            raise ValueError(f"[{table}] in the config must be a table, got {values!r}")
        # [server] may also hold host/port for the CLI; those are not controller settings.
        values = {k: v for k, v in values.items() if k not in ("host", "port")}
        cfg = cfg.with_overrides(values, source=f"[{table}]")
    return cfg.with_overrides({k: v for k, v in cli.items() if v is not None}, source="command line")
