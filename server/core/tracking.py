"""Does every motor follow its goal? A spool or base that stays off it names itself as a fault."""

from __future__ import annotations

import numpy as np

import kinematics as kin
from hardware.interface import MeasuredState
from server.core.config import ControllerConfig
from server.core.motion import Plan
from server.core.state import Issue, MotorIds


class TrackingMonitor:
    """Remembers since when each motor has been off its goal (gait thread only; times are passed in).

    Position control makes a spool follow its goal whether its cable is taut or slack, so a cable motor
    more than ``tracking_tol_mm`` of cable off its goal, or a rolling base more than ``tracking_tol_deg``
    at the output, for longer than ``tracking_hold_s`` has lost torque or is jammed.
    """

    def __init__(self, *, config: ControllerConfig, motor_ids: MotorIds | None) -> None:
        self.config = config
        self.motor_ids = motor_ids
        self._off_since: dict[int, float] = {}

    def clear(self) -> None:
        self._off_since.clear()

    def check(self, meas: MeasuredState, plan: Plan, *, now: float) -> Issue | None:
        """The ``motor_not_following`` fault of the first motor off its goal for too long, else None."""
        ids = self.motor_ids
        if ids is None:
            return None
        cfg = self.config
        cable_err = np.concatenate([np.abs(np.asarray(meas.cable_left_m) - plan.cable_left),
                                    np.abs(np.asarray(meas.cable_right_m) - plan.cable_right)]) * 1e3
        roll_goal = kin.relative_roll(plan.beta_cmd)
        roll_err = np.degrees(np.abs(np.angle(np.exp(1j * (np.asarray(meas.roll_rel_rad) - roll_goal)))))
        errors = [(mid, e, cfg.tracking_tol_mm, "mm")
                  for mid, e in zip((*ids.cable_left, *ids.cable_right), cable_err, strict=True)]
        errors += [(mid, e, cfg.tracking_tol_deg, "deg") for mid, e in zip(ids.roll, roll_err, strict=True)]
        for mid, err, tol, unit in errors:
            if err <= tol:
                self._off_since.pop(mid, None)
                continue
            since = self._off_since.setdefault(mid, now)
            if now - since >= cfg.tracking_hold_s:
                self._off_since.clear()
                msg = (f"motor {mid} is not following its goal: {err:.1f} {unit} off for {now - since:.2f} s "
                       f"(tolerance {tol:g} {unit}); torque lost or jammed")
                return Issue("motor_not_following", msg, mid)
        return None
