"""One immutable State from what one tick of the gait loop knows.

The loop hands :meth:`StateBuilder.build` a :class:`TickView` each tick: references to its plan, its last
read and its bookkeeping (no array is copied to make one). What stays fixed for the loop's life (backend,
motor IDs, rates, the stats and issue boards it keeps) is given once, to the builder. The builder knows
nothing of the loop, so the loop imports it and not the other way round.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

import kinematics as kin
from hardware.arenas import Arena
from hardware.interface import MeasuredState, MotorStatus
from server.core import motion
from server.core.config import ControllerConfig
from server.core.issues import IssueBoard
from server.core.modes import Safety, display_mode
from server.core.safety import LeaseBook
from server.core.state import (
    CommandRecord,
    JointsState,
    LeaseState,
    LoopState,
    MorphologyState,
    MotorIds,
    MotorState,
    State,
    TransitionState,
    WorldState,
)
from server.core.timing import LoopStats


class TickView(NamedTuple):
    """What one State needs from the tick just run, handed over by the loop (references, not copies).

    Immutable like a frozen dataclass, but one is built every tick, and a NamedTuple costs half as much
    to build (one tuple, no per-field ``object.__setattr__``)."""

    t: float
    """Loop time of the tick, s (``State.t``)."""
    now: float
    """The loop's clock when the state is built (ages and warning expiry)."""
    tick: int
    """The tick's index (``State.tick``)."""
    plan: motion.Plan
    safety: Safety
    estop_confirmed: bool | None
    meas: MeasuredState | None
    """The last good read (possibly from an earlier tick: see ``meas_fresh``)."""
    estimate: kin.AlphaEstimate | None
    """The joint-angle estimate from ``meas``."""
    meas_fresh: bool
    last_cmd: CommandRecord | None
    arena: Arena | None


class StateBuilder:
    """Turns a :class:`TickView` into a :class:`State` (once per tick, on the gait thread)."""

    def __init__(self, *, backend: str, motor_ids: MotorIds | None, config: ControllerConfig,
                 bend_limit_rad: float, stats: LoopStats, leases: LeaseBook, issues: IssueBoard) -> None:
        self._backend = backend
        self._ids = motor_ids
        self._rate_hz = config.rate_hz
        self._deadman_s = config.deadman_s
        self._bend_limit = float(bend_limit_rad)
        self._stats = stats
        self._leases = leases
        self._issues = issues
        # The last motor statuses converted, and the result: a robot returns one tuple until a status changes.
        self._motors: tuple[tuple[MotorStatus, ...], tuple[MotorState, ...]] = ((), ())

    def build(self, v: TickView) -> State:
        """The snapshot of the tick ``v`` describes."""
        plan, meas, ids, stats = v.plan, v.meas, self._ids, self._stats
        joints = JointsState(
            alpha_cmd=tuple(plan.alpha_cmd.tolist()),
            beta_cmd=tuple(plan.beta_cmd.tolist()),
            cable_left_cmd=tuple(plan.cable_left.tolist()),
            cable_right_cmd=tuple(plan.cable_right.tolist()),
            cable_left_ids=ids.cable_left if ids else (),
            cable_right_ids=ids.cable_right if ids else (),
            roll_ids=ids.roll if ids else (),
            **self._measured(v),
        )
        rate, p50, p99, recent_max = stats.summary()
        h = self._leases.holder()
        return State(
            mode=display_mode(plan.motion, v.safety), motion=plan.motion, safety=v.safety,
            backend=self._backend, gait=plan.target, gait_effective=motion.effective_shown(plan),
            morphology=MorphologyState(plan.morph_name, tuple(plan.morph_beta.tolist())),
            t=v.t, tick=v.tick, joints=joints,
            motors=() if meas is None else self._motor_states(meas.motors),
            loop=LoopState(nominal_rate_hz=self._rate_hz, rate_hz=rate, lateness_p50=p50, lateness_p99=p99,
                           lateness_max=stats.lateness_max_s, overruns=stats.overruns,
                           lateness_recent_max=recent_max),
            faults=self._issues.faults, warnings=self._issues.warnings(v.now),
            lease=None if h is None else LeaseState(holder=h[0], heartbeat_age_s=h[1]),
            transition=_transition(plan), last_command=v.last_cmd,
            envelope=plan.envelope if plan.motion in ("running", "stopping") else 0.0,
            phase_rad=plan.phase, roll_angle_rad=plan.roll_angle, deadman_s=self._deadman_s,
            estop_confirmed=v.estop_confirmed,
            world=_world(meas), arena=v.arena,
        )

    def _measured(self, v: TickView) -> dict[str, Any]:
        meas, est = v.meas, v.estimate
        if meas is None or est is None:
            return {}
        n = len(est.alpha)
        if v.safety == "estop":
            # Cable torque off: the spools are limp and their readings say nothing about the joints.
            limit = self._bend_limit
            alpha: tuple[float | None, ...] = (None,) * n
            lo, hi, observable, sides = (-limit,) * n, (limit,) * n, (False,) * n, ("none",) * n
        else:
            # tolist() and math.isnan: a per-element np.isnan costs more than the rest of this block.
            alpha = tuple(None if math.isnan(a) else a for a in est.alpha.tolist())
            lo, hi = tuple(est.lo.tolist()), tuple(est.hi.tolist())
            observable, sides = tuple(map(bool, est.observable.tolist())), est.taut_side
        return dict(
            alpha_meas=alpha,
            alpha_meas_lo=lo,
            alpha_meas_hi=hi,
            observable=observable,
            beta_meas=tuple(kin.absolute_roll(np.asarray(meas.roll_rel_rad)).tolist()),
            cable_left_meas=tuple(map(float, meas.cable_left_m)),
            cable_right_meas=tuple(map(float, meas.cable_right_m)),
            load_left=tuple(map(float, meas.load_left)),
            load_right=tuple(map(float, meas.load_right)),
            taut_side=sides,
            measured_fresh=v.meas_fresh,
            measured_age_s=max(0.0, v.now - meas.timestamp),
        )

    def _motor_states(self, status: tuple[MotorStatus, ...]) -> tuple[MotorState, ...]:
        src, done = self._motors
        if status is src:
            return done
        done = tuple(MotorState(m.motor_id, m.model, m.temperature_c, m.voltage_v, m.error_bits, m.alert)
                     for m in status)
        self._motors = (status, done)
        return done


def _transition(plan: motion.Plan) -> TransitionState | None:
    tr = plan.transition
    if plan.motion != "transitioning" or tr is None:
        return None
    phase = str(tr.phase_at(plan.trans_elapsed))
    if (plan.trans_mode == "home" and tr.confirm_after is not None and not plan.trans_confirmed
            and plan.trans_elapsed >= tr.phase_end(tr.confirm_after)):
        phase = "confirm"  # waiting for the measurement to show the joints straight
    return TransitionState(
        phase=phase, elapsed_s=plan.trans_elapsed, duration_s=float(tr.duration),
        target_beta=tuple(plan.trans_beta.tolist()), resume=plan.trans_resume, mode=plan.trans_mode,
    )


def _world(meas: MeasuredState | None) -> WorldState | None:
    w = None if meas is None else meas.world
    if w is None:
        return None
    return WorldState(sim_time_s=w.sim_time_s, com_m=w.com_m, modules_m=w.modules_m,
                      head_origin_m=w.head_origin_m, head_quat_wxyz=w.head_quat_wxyz, heading=w.heading_rad,
                      alpha_true=w.alpha_true_rad, beta_true=w.beta_true_rad, motor_power_w=w.motor_power_w)
