"""The motion planner: a pure function of (plan, command) and (plan, dt). No clock, no I/O, no threads.

:class:`Plan` is everything the body's motion depends on: the gait target and its slewed, effective
value, the wave phase, the start/stop envelope, the planes and a transition in progress. The gait thread
applies queued commands with :func:`apply` and advances time with :func:`step`; each returns a new Plan.
Because nothing here reads a clock, the ramps, phase continuity and transitions are tested tick by tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

import kinematics as kin
from server.core.commands import Home, PatchGait, Run, SetGait, SetMorphology, Stop
from server.core.config import ControllerConfig
from server.core.modes import Motion
from server.core.slew import blend as _blend
from server.core.slew import slew_gait as slew_gait  # part of the planner's interface

FloatArray = npt.NDArray[np.float64]
_DEG = math.pi / 180.0


def _frozen(a: npt.ArrayLike) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Plan:
    """The body's motion state. Arrays are per joint and read-only."""

    target: kin.GaitParams
    """The gait the operator asked for."""
    eff: kin.GaitParams
    """The slew-limited gait actually followed (before the start/stop envelope)."""
    motion: Motion = "idle"
    morph_name: str = "planar"
    """The planes the gait runs in (the target of a transition once it arrives)."""
    morph_beta: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    phase: float = 0.0
    """Wave phase accumulator phi, radians in [0, 2 pi)."""
    roll_angle: float = 0.0
    """Twisting: integrated relative roll of each base since the gait started, radians."""
    envelope: float = 0.0
    """Start/stop ramp 0..1: the share of the wave in the command."""
    alpha_rest: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    """The pose the envelope blends from (the body when the gait started or stops)."""
    alpha_cmd: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    beta_cmd: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    cable_left: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    """Commanded cable lengths (paper Eq. 2), m."""
    cable_right: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    transition: kin.Transition | None = None
    trans_elapsed: float = 0.0
    trans_name: str = "planar"
    trans_beta: FloatArray = field(default_factory=lambda: _frozen(np.zeros(5)))
    trans_resume: bool = False
    """Whether the gait runs once the transition is over (else the robot idles)."""
    trans_mode: str = "home"
    """``home`` (straighten, confirm straight from the measurement, home, roll) or ``compliant`` (raise G,
    then reorient without forcing the joints straight); paper Sec. IV-C."""
    trans_confirmed: bool = False
    """``home``: the measurement confirmed straight joints, so the bases may roll."""
    trans_wait: float = 0.0
    """``home``: how long the transition has waited for that confirmation, s."""
    hold_G: float | None = None
    """After a compliant transition, the raised G held until the new gait has faded in fully."""
    limits: kin.RampLimits | None = None
    """Feasible ramp rates from the effective toward the target gait (kinematics.ramp_limits)."""
    limits_age: float = math.inf
    """Seconds since ``limits`` were derived (they are renewed while a ramp runs)."""


@dataclass(frozen=True)
class PlanContext:
    """The fixed inputs of the planner."""

    config: ControllerConfig
    geometry: kin.RobotGeometry

    @property
    def n(self) -> int:
        return int(self.geometry.n_joints)


def at_rest(gait: kin.GaitParams) -> kin.GaitParams:
    """``gait`` with no wave: the effective gait of a body that holds still."""
    return replace(gait, A=0.0, A_h=0.0, A_v=0.0, offset=0.0, roll_speed=0.0)


def cables(
    eff: kin.GaitParams, alpha: FloatArray, geometry: kin.RobotGeometry
) -> tuple[FloatArray, FloatArray]:
    """Commanded cable lengths for bends ``alpha`` under ``eff``'s compliance (paper Eq. 2)."""
    peak = kin.gait_peak_bends(eff.name, eff, n_joints=int(geometry.n_joints))
    left, right = kin.compliant_cable_lengths(alpha, peak, eff.G, geometry)
    return _frozen(left), _frozen(right)


def same_planes(a: npt.ArrayLike, b: npt.ArrayLike, *, atol: float = 1e-6) -> bool:
    """Whether two sets of absolute planes are the same modulo whole turns (the slip rings allow them)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return bool(np.allclose(np.angle(np.exp(1j * d)), 0.0, atol=atol))


def morphology_name(beta: FloatArray, n: int) -> str:
    """The named morphology whose planes ``beta`` are (within 1 deg, modulo a turn), else ``"custom"``."""
    for name in kin.MORPHOLOGIES:
        ref = np.asarray(kin.morphology_beta(name, n))
        if np.allclose(np.angle(np.exp(1j * (beta - ref))), 0.0, atol=1 * _DEG):
            return name
    return "custom"


def gait_planes(gait: str, n: int) -> tuple[str, FloatArray] | None:
    """The morphology a gait needs (its ``Gait.morphology``), or None when it runs in any (twisting)."""
    want = kin.gait_morphology(gait)
    if want is None:
        return None
    return want, _frozen(kin.morphology_beta(want, n))


def initial(target: kin.GaitParams, *, alpha: npt.ArrayLike, beta: npt.ArrayLike, ctx: PlanContext) -> Plan:
    """A plan that holds the body where it is (after connect, reset or reconnect), idle."""
    limit = float(ctx.geometry.bend_limit_rad)
    a = _frozen(np.clip(np.asarray(alpha, dtype=np.float64), -limit, limit))
    b = _frozen(beta)
    eff = at_rest(target)
    left, right = cables(eff, a, ctx.geometry)
    return Plan(
        target=target,
        eff=eff,
        morph_name=morphology_name(b, ctx.n),
        morph_beta=b,
        alpha_rest=a,
        alpha_cmd=a,
        beta_cmd=b,
        cable_left=left,
        cable_right=right,
        trans_beta=b,
    )


def hold(plan: Plan, *, alpha: npt.ArrayLike, beta: npt.ArrayLike, ctx: PlanContext) -> Plan:
    """``plan`` holding the measured pose: torque-on after an e-stop must not snap the body."""
    fresh = initial(plan.target, alpha=alpha, beta=beta, ctx=ctx)
    if same_planes(fresh.beta_cmd, plan.morph_beta, atol=2 * _DEG):
        # Still the same morphology: keep its name, and take the planes (whole turns included) as measured.
        fresh = replace(fresh, morph_name=plan.morph_name)
    return fresh


def halt(plan: Plan) -> Plan:
    """Motion ends where it is (e-stop, fault): no transition, no envelope, idle."""
    return replace(plan, motion="idle", transition=None, envelope=0.0, eff=at_rest(plan.eff),
                   alpha_rest=plan.alpha_cmd, hold_G=None)


def _begin_transition(plan: Plan, name: str, beta: FloatArray, *, resume: bool, ctx: PlanContext,
                      mode: str | None = None) -> Plan:
    cfg = ctx.config
    mode = mode or cfg.transition_mode
    limits = kin.TransitionLimits.from_motors(ctx.geometry, margin=cfg.speed_margin)
    # Compliant: hold the pose while G climbs to transition_G at its slew rate, then reorient.
    comply_s = 0.0
    if mode == "compliant":
        rise = float(np.max(np.abs(cfg.transition_G - np.asarray(plan.eff.G))))  # per-joint G: the largest
        feasible = _g_ramp_limits(plan.eff, cfg.transition_G, plan.alpha_cmd, ctx).G_per_s
        rate = min(cfg.G_slew_per_s, feasible) if feasible > 0 else cfg.G_slew_per_s
        comply_s = 1.05 * rise / rate + 0.05  # headroom for a ramp taken in discrete ticks
    tr = kin.plan_transition(plan.alpha_cmd, plan.beta_cmd, beta, limits, mode=mode, unwind=cfg.unwind_turns,
                             comply_s=comply_s)
    return replace(plan, motion="transitioning", transition=tr, trans_elapsed=0.0, trans_name=name,
                   trans_beta=_frozen(beta), trans_resume=resume, trans_mode=mode, trans_confirmed=False,
                   trans_wait=0.0, hold_G=None)


def _set_gait(plan: Plan, gait: kin.GaitParams, ctx: PlanContext, mode: str | None) -> Plan:
    old = plan.target.name
    plan = replace(plan, target=gait)
    if gait.name == old:
        return plan
    want = gait_planes(gait.name, ctx.n)
    if plan.motion in ("running", "transitioning") and want is not None:
        planes = plan.trans_beta if plan.motion == "transitioning" else plan.beta_cmd
        if not same_planes(want[1], planes):
            return _begin_transition(plan, want[0], want[1], resume=True, ctx=ctx, mode=mode)
    if plan.motion == "running":
        # Same planes, new wave: restart the envelope so the new shape fades in from rest.
        return replace(plan, alpha_rest=plan.alpha_cmd, envelope=0.0)
    return plan


def _run(plan: Plan, ctx: PlanContext, mode: str | None) -> Plan:
    if plan.motion == "running":
        return plan
    if plan.motion == "transitioning":
        return replace(plan, trans_resume=True)
    want = gait_planes(plan.target.name, ctx.n)
    if want is not None and not same_planes(want[1], plan.morph_beta):
        return _begin_transition(plan, want[0], want[1], resume=True, ctx=ctx, mode=mode)
    if plan.motion == "idle":
        plan = replace(plan, alpha_rest=plan.alpha_cmd, envelope=0.0)
    return replace(plan, motion="running")


def _stop(plan: Plan) -> Plan:
    if plan.motion == "transitioning":
        return replace(plan, trans_resume=False)  # finish moving the planes, then hold
    if plan.motion == "running":
        return replace(plan, alpha_rest=_frozen(np.zeros(len(plan.alpha_cmd))), motion="stopping")
    return plan


def apply(
    plan: Plan, command: SetGait | PatchGait | SetMorphology | Run | Stop | Home, *, ctx: PlanContext
) -> Plan:
    """The plan after a validated motion command (applied at a tick boundary)."""
    # A new target makes a new ramp: its feasible rates are derived again at the next step.
    return replace(_apply(plan, command, ctx=ctx), limits=None, limits_age=math.inf)


def _apply(
    plan: Plan, command: SetGait | PatchGait | SetMorphology | Run | Stop | Home, *, ctx: PlanContext
) -> Plan:
    mode = getattr(command, "transition", None)
    if isinstance(command, SetGait):
        return _set_gait(plan, command.gait, ctx, mode)
    if isinstance(command, PatchGait):
        changes: dict[str, Any] = dict(command.changes)  # validate() checked every key and value
        return replace(plan, target=replace(plan.target, **changes))
    if isinstance(command, SetMorphology):
        assert command.beta is not None, "validate() resolves the planes"
        resume = plan.motion == "running" or (plan.motion == "transitioning" and plan.trans_resume)
        return _begin_transition(plan, command.name, _frozen(command.beta), resume=resume, ctx=ctx, mode=mode)
    if isinstance(command, Run):
        return _run(plan, ctx, mode)
    if isinstance(command, Stop):
        return _stop(plan)
    if isinstance(command, Home):
        return _begin_transition(plan, "planar", _frozen(np.zeros(ctx.n)), resume=False, ctx=ctx, mode=mode)
    raise TypeError(f"not a motion command: {command!r}")


def halt_unattended(plan: Plan) -> tuple[Plan, str]:
    """Stop for want of an operator; returns the plan and what was done, for the warning.

    A running gait ramps down. A transition is not finished, as an operator's Stop would let it: that can
    take seconds of rolling with nobody watching. It halts at the pose it reached, and the planes there
    become the morphology.
    """
    if plan.motion == "transitioning":
        halted = replace(
            plan,
            motion="idle",
            transition=None,
            morph_beta=plan.beta_cmd,
            morph_name=morphology_name(plan.beta_cmd, len(plan.beta_cmd)),
            roll_angle=0.0,
            alpha_rest=plan.alpha_cmd,
            envelope=0.0,
        )
        return halted, "transition halted where it was"
    return _stop(plan), "controlled stop"


def _transition_G(plan: Plan, cfg: ControllerConfig) -> float | tuple[float, ...] | None:
    """The G a transition holds: compliant raises it to transition_G; home straightens at the G it had,
    then tightens both cables (G 0) so the measurement can confirm the joints straight and the planes turn
    with the body held exactly (at G >= 0.5 both cables are slack at alpha = 0)."""
    tr = plan.transition
    if tr is None:
        return None
    if plan.trans_mode == "compliant":
        return cfg.transition_G
    if tr.confirm_after is not None and plan.trans_elapsed < tr.phase_end(tr.confirm_after) - 1e-12:
        return plan.eff.G
    return 0.0


LIMITS_RENEW_S = 0.1
"""How often the feasible ramp rates are derived again while a ramp runs, s (about 1 ms each)."""

MIN_RAMP_SHARE = 0.1
"""The slowest a ramp may go when the ramp bound leaves it no room, as a share of its rate: the bound
(``kinematics.ramp_limits``) is conservative, and with a bent rest pose or G > 0 it takes the slack
branch's slope for the whole wave. At the highest feasible omega that wave bound alone can exceed what
the exact check left free at the target (``RAMP_RESERVE`` of the budget) part-way up the envelope, and
the ramp would stall there for good (a compliant hand-back into rolling at 0.222 Hz stopped at
e = 0.67). Only then does the ramp go on at this share: the target passed the exact check, and the
budget is ``speed_margin`` x the no-load speed, so this can use part of the margin, never the motors'
limit. With a straight rest pose the wave bound is exact and this never applies."""


def _g_ramp_limits(eff: kin.GaitParams, G_goal: Any, alpha: FloatArray, ctx: PlanContext) -> kin.RampLimits:
    """Feasible ramp rates for changing G with the body held at ``alpha`` and no wave."""
    still = replace(eff, omega=0.0)
    return kin.ramp_limits(eff.name, still, ctx.geometry, margin=ctx.config.speed_margin,
                           toward=replace(still, G=G_goal), rest=alpha)


def _feasible_ramp(plan: Plan, nxt: kin.GaitParams, e_step: float, dt: float,
                   ctx: PlanContext) -> tuple[kin.GaitParams, float, Plan, bool]:
    """Shrink one tick's ramp steps (amplitudes, offset, xi, G, envelope) so that the spools, following the
    wave and the ramps together, never need more than the speed margin (kinematics.ramp_limits).

    The flag says the bound left the ramp no room (it went on at ``MIN_RAMP_SHARE``)."""
    cur = plan.eff
    e_moving = e_step > 0 and ((plan.motion == "running" and plan.envelope < 1.0)
                               or (plan.motion == "stopping" and plan.envelope > 0.0))
    if nxt == cur and not e_moving:
        return nxt, e_step, plan, False
    age = plan.limits_age + dt
    limits = plan.limits
    moving_planes = plan.motion == "transitioning"
    if limits is None or age >= LIMITS_RENEW_S:
        if moving_planes:
            # The transition moves the bends itself (within its own limits) and no wave runs: only the G
            # ramp of the held pose counts.
            limits = _g_ramp_limits(cur, nxt.G, plan.alpha_cmd, ctx)
        else:
            limits = kin.ramp_limits(cur.name, cur, ctx.geometry, margin=ctx.config.speed_margin,
                                     toward=replace(plan.target, name=cur.name), rest=plan.alpha_rest)
        age = 0.0
    plan = replace(plan, limits=limits, limits_age=age)

    def d(attr: str) -> float:
        return float(np.max(np.abs(np.asarray(getattr(nxt, attr)) - np.asarray(getattr(cur, attr)))))

    steps = {"A": max(d("A"), d("A_h"), d("A_v")), "offset": d("offset"), "xi": d("xi"), "G": d("G"),
             "envelope": e_step if e_moving else 0.0}
    e_hi = min(1.0, plan.envelope + e_step) if plan.motion == "running" else plan.envelope
    e_wave = 0.0 if moving_planes else e_hi
    k = limits.scale(steps, dt, envelope=e_wave)
    stalled = limits.budget_m_s - e_wave * limits.wave_m_s < limits.reserve * limits.budget_m_s
    if stalled:
        k = max(k, MIN_RAMP_SHARE)  # the conservative bound would stall a feasible target for good
    if k >= 1.0:
        return nxt, e_step, plan, stalled
    scaled = replace(nxt, **{a: _blend(getattr(cur, a), getattr(nxt, a), k)
                             for a in ("A", "A_h", "A_v", "offset", "xi", "G")})
    return scaled, e_step * k, plan, stalled


def step(plan: Plan, dt: float, *, ctx: PlanContext,
         straight: bool = True) -> tuple[Plan, tuple[tuple[str, str], ...]]:
    """Advance ``plan`` by ``dt`` seconds; returns the new plan and (code, message) warnings.

    ``straight`` is the measurement's verdict that every joint is observable and straight
    (``kinematics.joints_straight``): a ``home`` transition waits for it before any base rolls.
    """
    cfg = ctx.config
    limit = float(ctx.geometry.bend_limit_rad)
    warnings: tuple[tuple[str, str], ...] = ()
    target = plan.target
    if plan.motion == "stopping":
        # A new gait chosen during a stop takes effect at the next run: switching the wave's shape mid-stop
        # would jump the body.
        target = replace(target, name=plan.eff.name)
    if plan.motion == "transitioning":
        # The wave's band stays the old gait's until the new one fades in; only G follows the transition.
        target = replace(plan.eff, G=plan.eff.G)
        G_override = _transition_G(plan, cfg)
    else:
        G_override = plan.hold_G
    eff = slew_gait(plan.eff, target, dt=dt, config=cfg, G_target=G_override)
    e_step = dt / cfg.ramp_s if plan.motion in ("running", "stopping") else 0.0
    eff, e_step, plan, stalled = _feasible_ramp(plan, eff, e_step, dt, ctx)
    plan = replace(plan, eff=eff)
    if plan.motion == "transitioning" and plan.transition is not None:
        tr = plan.transition
        elapsed = plan.trans_elapsed + dt
        if plan.trans_mode == "home" and tr.confirm_after is not None and not plan.trans_confirmed:
            wait_at = tr.phase_end(tr.confirm_after)
            if elapsed >= wait_at:
                elapsed = wait_at
                if straight and not np.any(eff.G):
                    plan = replace(plan, trans_confirmed=True)
                else:
                    plan = replace(plan, trans_wait=plan.trans_wait + dt)
                    if plan.trans_wait > cfg.straighten_confirm_s:
                        # No base has rolled yet: the planes are still the morphology.
                        halted = replace(plan, motion="idle", transition=None, alpha_rest=plan.alpha_cmd,
                                         envelope=0.0)
                        left, right = cables(halted.eff, halted.alpha_cmd, ctx.geometry)
                        return replace(halted, cable_left=left, cable_right=right), ((
                            "not_straight",
                            f"the joints were not confirmed straight within {cfg.straighten_confirm_s:g} s "
                            "(a slack or bent joint); the transition stopped before any base rolled",
                        ),)
        alpha, beta = tr.sample(min(elapsed, tr.duration))
        plan = replace(
            plan,
            trans_elapsed=elapsed,
            alpha_cmd=_frozen(np.clip(alpha, -limit, limit)),
            beta_cmd=_frozen(beta),
        )
        if elapsed >= tr.duration:
            # The planes land on the target plus whole turns (the short way round): keep those turns, or
            # the next command would roll every base back by them.
            final = _frozen(tr.final[1])
            plan = replace(
                plan,
                morph_beta=final,
                morph_name=plan.trans_name,
                beta_cmd=final,
                transition=None,
                roll_angle=0.0,
                alpha_rest=plan.alpha_cmd,
                envelope=0.0,
                motion="running" if plan.trans_resume else "idle",
                # Hand-back: a compliant transition keeps G raised until the new gait has faded in.
                hold_G=cfg.transition_G if plan.trans_mode == "compliant" and plan.trans_resume else None,
                limits=None,
            )
    elif plan.motion in ("running", "stopping"):
        ramp = e_step
        e = min(1.0, plan.envelope + ramp) if plan.motion == "running" else max(0.0, plan.envelope - ramp)
        phase = (plan.phase + 2.0 * math.pi * eff.omega * dt) % (2.0 * math.pi)
        rolls = kin.get_gait(eff.name).rolls  # the bases turn while it runs (twisting, Eq. 9)
        roll = plan.roll_angle + (e * eff.roll_speed * dt if rolls else 0.0)
        alpha_w, beta = kin.gait_angles(
            eff.name, phase, eff, n_joints=ctx.n, beta0=plan.morph_beta, roll_angle=roll
        )
        if not rolls:
            beta = plan.morph_beta  # the gait's planes, with any whole turns the bases have made
        alpha = e * np.asarray(alpha_w) + (1.0 - e) * plan.alpha_rest
        if np.any(np.abs(alpha) > limit + 1e-9):
            warnings = (("bend_limit", f"commanded alpha clipped to ±{math.degrees(limit):g} deg"),)
        plan = replace(
            plan,
            envelope=e,
            phase=phase,
            roll_angle=roll,
            alpha_cmd=_frozen(np.clip(alpha, -limit, limit)),
            beta_cmd=_frozen(beta),
        )
        # The hand-back ends when the new wave is in, or early when the raised G leaves its fade-in no
        # room: a gait feasible at its own G need not be at the transition's (rolling at 0.222 Hz is not
        # at G = 1), and G coming down is what makes room.
        if plan.hold_G is not None and (e >= 1.0 or plan.motion == "stopping" or stalled):
            plan = replace(plan, hold_G=None)
        if plan.motion == "stopping" and e <= 0.0:
            plan = replace(plan, motion="idle")
            if plan.roll_angle != 0.0:
                # Twisting leaves the planes where they stopped: that is the new morphology.
                plan = replace(
                    plan,
                    morph_beta=plan.beta_cmd,
                    morph_name=morphology_name(plan.beta_cmd, ctx.n),
                    roll_angle=0.0,
                )
    left, right = cables(plan.eff, plan.alpha_cmd, ctx.geometry)
    return replace(plan, cable_left=left, cable_right=right), warnings


def effective_shown(plan: Plan) -> kin.GaitParams:
    """The gait as commanded this tick: wave amplitudes scaled by the envelope (0 when not waving)."""
    e = plan.envelope if plan.motion in ("running", "stopping") else 0.0
    g = plan.eff
    return replace(
        g, A=g.A * e, A_h=g.A_h * e, A_v=g.A_v * e, offset=g.offset * e, roll_speed=g.roll_speed * e
    )
