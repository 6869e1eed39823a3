"""One immutable State from the gait loop's plan, its last read and its bookkeeping."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

import kinematics as kin
from server.core import motion
from server.core.state import (
    JointsState,
    LeaseState,
    LoopState,
    MorphologyState,
    MotorState,
    State,
    TransitionState,
    WorldState,
)

if TYPE_CHECKING:
    from hardware.interface import MeasuredState, MotorStatus
    from server.core.loop import GaitLoop


def _measured(loop: GaitLoop, now: float) -> dict[str, Any]:
    meas, est = loop.last_meas, loop.last_estimate
    if meas is None or est is None:
        return {}
    n = len(est.alpha)
    if loop.estop_latched:
        # Cable torque off: the spools are limp and their readings say nothing about the joints.
        limit = float(loop.ctx.geometry.bend_limit_rad)
        alpha: tuple[float | None, ...] = (None,) * n
        lo, hi, observable, sides = (-limit,) * n, (limit,) * n, (False,) * n, ("none",) * n
    else:
        alpha = tuple(None if np.isnan(a) else float(a) for a in est.alpha)
        lo, hi = tuple(est.lo.tolist()), tuple(est.hi.tolist())
        observable, sides = tuple(bool(o) for o in est.observable), est.taut_side
    return dict(
        alpha_meas=alpha,
        alpha_meas_lo=lo,
        alpha_meas_hi=hi,
        observable=observable,
        beta_meas=tuple(kin.absolute_roll(np.asarray(meas.roll_rel_rad)).tolist()),
        cable_left_meas=tuple(float(x) for x in meas.cable_left_m),
        cable_right_meas=tuple(float(x) for x in meas.cable_right_m),
        load_left=tuple(float(x) for x in meas.load_left),
        load_right=tuple(float(x) for x in meas.load_right),
        taut_side=sides,
        measured_fresh=loop.meas_fresh,
        measured_age_s=max(0.0, now - meas.timestamp),
    )


def _world(meas: MeasuredState | None) -> WorldState | None:
    w = None if meas is None else meas.world
    if w is None:
        return None
    return WorldState(sim_time_s=w.sim_time_s, com_m=w.com_m, modules_m=w.modules_m,
                      head_origin_m=w.head_origin_m, head_quat_wxyz=w.head_quat_wxyz, heading=w.heading_rad,
                      alpha_true=w.alpha_true_rad, beta_true=w.beta_true_rad, motor_power_w=w.motor_power_w)


_last_motors: tuple[tuple[MotorStatus, ...], tuple[MotorState, ...]] = ((), ())
"""The last motor statuses converted, and the result (a robot returns one tuple until a status changes)."""


def _motor_states(status: tuple[MotorStatus, ...]) -> tuple[MotorState, ...]:
    global _last_motors
    src, done = _last_motors
    if status is src:
        return done
    done = tuple(MotorState(m.motor_id, m.model, m.temperature_c, m.voltage_v, m.error_bits, m.alert)
                 for m in status)
    _last_motors = (status, done)
    return done


def build_state(loop: GaitLoop, *, t: float) -> State:
    """The snapshot of ``loop`` at loop time ``t`` (called once per tick, on the gait thread)."""
    now = loop.clock()
    plan = loop.plan
    ids = loop.motor_ids
    meas = loop.last_meas
    motors: tuple[MotorState, ...] = ()
    if meas is not None:
        motors = _motor_states(meas.motors)
    joints = JointsState(
        alpha_cmd=tuple(plan.alpha_cmd.tolist()),
        beta_cmd=tuple(plan.beta_cmd.tolist()),
        cable_left_cmd=tuple(plan.cable_left.tolist()),
        cable_right_cmd=tuple(plan.cable_right.tolist()),
        cable_left_ids=ids.cable_left if ids else (),
        cable_right_ids=ids.cable_right if ids else (),
        roll_ids=ids.roll if ids else (),
        **_measured(loop, now),
    )
    rate, p50, p99, recent_max = loop.stats.summary()
    h = loop.leases.holder()
    trans = None
    tr = plan.transition
    if plan.motion == "transitioning" and tr is not None:
        phase = str(tr.phase_at(plan.trans_elapsed))
        if (plan.trans_mode == "home" and tr.confirm_after is not None and not plan.trans_confirmed
                and plan.trans_elapsed >= tr.phase_end(tr.confirm_after)):
            phase = "confirm"  # waiting for the measurement to show the joints straight
        trans = TransitionState(
            phase=phase, elapsed_s=plan.trans_elapsed, duration_s=float(tr.duration),
            target_beta=tuple(plan.trans_beta.tolist()), resume=plan.trans_resume, mode=plan.trans_mode,
        )
    return State(
        mode=loop.mode, motion=loop.motion, safety=loop.safety, backend=loop.backend,
        gait=plan.target, gait_effective=motion.effective_shown(plan),
        morphology=MorphologyState(plan.morph_name, tuple(plan.morph_beta.tolist())),
        t=t, tick=loop.tick_index, joints=joints, motors=motors,
        loop=LoopState(nominal_rate_hz=loop.config.rate_hz, rate_hz=rate, lateness_p50=p50, lateness_p99=p99,
                       lateness_max=loop.stats.lateness_max_s, overruns=loop.stats.overruns,
                       lateness_recent_max=recent_max),
        faults=loop.issues.faults, warnings=loop.issues.warnings(now),
        lease=None if h is None else LeaseState(holder=h[0], heartbeat_age_s=h[1]),
        transition=trans, last_command=loop.last_cmd,
        envelope=plan.envelope if plan.motion in ("running", "stopping") else 0.0,
        phase_rad=plan.phase, roll_angle_rad=plan.roll_angle, deadman_s=loop.config.deadman_s,
        estop_confirmed=loop.estop_confirmed,
        world=_world(meas), arena=getattr(loop.robot, "arena", None),
    )
