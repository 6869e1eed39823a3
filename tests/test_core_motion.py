"""The motion planner, tick by tick, with no thread and no clock: ramps, phase continuity, transitions.

``server.core.motion`` is a pure function of (plan, command) and (plan, dt), so these run the same on a
loaded machine as on a quiet one."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

import kinematics as kin
from server.core import motion
from server.core.bounds import default_gait
from server.core.commands import Home, PatchGait, Run, SetGait, SetMorphology, Stop
from server.core.config import ControllerConfig

pytestmark = pytest.mark.unit

DEG = math.pi / 180
DT = 0.01
CTX = motion.PlanContext(config=ControllerConfig(ramp_s=0.5), geometry=kin.RobotGeometry())


def _plan(**target: float | str) -> motion.Plan:
    gait = replace(default_gait(), **target)  # type: ignore[arg-type]
    return motion.initial(gait, alpha=np.zeros(5), beta=np.zeros(5), ctx=CTX)


def _run(plan: motion.Plan, seconds: float) -> tuple[motion.Plan, list[motion.Plan]]:
    seen = []
    for _ in range(round(seconds / DT)):
        plan, _ = motion.step(plan, DT, ctx=CTX)
        seen.append(plan)
    return plan, seen


def _max_jump(plans: list[motion.Plan]) -> float:
    a = np.array([p.alpha_cmd for p in plans])
    return float(np.abs(np.diff(a, axis=0)).max())


def test_slew_limits_amplitude_and_G_but_not_omega() -> None:
    cfg = ControllerConfig(amplitude_slew_deg_s=60.0, G_slew_per_s=2.0)
    cur = replace(default_gait(), A=0.0, G=0.0, omega=0.1)
    target = replace(cur, A=60 * DEG, G=1.0, omega=0.05)
    nxt = motion.slew_gait(cur, target, dt=0.01, config=cfg)
    assert pytest.approx(0.6 * DEG) == nxt.A  # 60 deg/s x 10 ms
    assert pytest.approx(0.02) == nxt.G
    assert nxt.omega == 0.05  # slower omega at once: the phase accumulator keeps it continuous
    for _ in range(200):
        nxt = motion.slew_gait(nxt, target, dt=0.01, config=cfg)
    assert nxt.A == target.A and nxt.G == target.G  # reaches the target exactly


def test_offset_slews_like_the_amplitude() -> None:
    cfg = ControllerConfig(amplitude_slew_deg_s=60.0)
    cur = replace(default_gait(), offset=0.0)
    nxt = motion.slew_gait(cur, replace(cur, offset=20 * DEG), dt=0.01, config=cfg)
    assert nxt.offset == pytest.approx(0.6 * DEG)


def test_faster_omega_waits_for_the_amplitude_ramp() -> None:
    cfg = ControllerConfig(amplitude_slew_deg_s=60.0)
    cur = replace(default_gait(), A=60 * DEG, omega=0.05)
    target = replace(cur, A=10 * DEG, omega=0.3)  # both ends feasible; (0.3 Hz, 60 deg) would not be
    g, seen = cur, []
    for _ in range(200):
        g = motion.slew_gait(g, target, dt=0.01, config=cfg)
        seen.append((g.A, g.omega))
    assert all(om == 0.05 for a, om in seen if a > 10 * DEG + 1e-12)
    assert g.omega == 0.3 and g.A == target.A


def test_run_ramps_in_no_faster_than_ramp_s_and_stop_ramps_out_to_idle() -> None:
    plan = motion.apply(_plan(A=30 * DEG), Run(), ctx=CTX)
    assert plan.motion == "running" and plan.envelope == 0.0
    plan, seen = _run(plan, 0.25)
    # At most half of the 0.5 s ramp: slower where the spools need the time (tests/test_core_ramps.py).
    assert 0.0 < seen[-1].envelope <= 0.5 + 1e-9
    plan, _ = _run(plan, 3.0)
    assert plan.envelope == 1.0
    plan = motion.apply(plan, Stop(), ctx=CTX)
    assert plan.motion == "stopping"
    plan, seen = _run(plan, 3.0)
    assert plan.motion == "idle" and plan.envelope == 0.0
    assert np.allclose(plan.alpha_cmd, 0.0, atol=1e-9)  # a controlled stop ends straight
    assert all(p.envelope >= q.envelope for p, q in itertools.pairwise(seen))


def test_an_omega_change_keeps_the_phase_continuous() -> None:
    plan = motion.apply(_plan(A=30 * DEG, omega=0.2), Run(), ctx=CTX)
    plan, _ = _run(plan, 1.0)
    before = plan.phase
    plan = motion.apply(plan, PatchGait((("omega", 0.05),)), ctx=CTX)
    plan, seen = _run(plan, 0.5)
    step0 = seen[0].phase - before
    assert step0 == pytest.approx(2 * math.pi * 0.05 * DT)  # the phase advances at the new rate, no jump
    # The commanded body moves by no more than the wave's own per-tick change at either rate.
    bound = 30 * DEG * 2 * math.pi * 0.2 * DT * 1.5 + 60 * DEG * DT
    assert _max_jump(seen) < bound


def test_commanded_angles_never_jump_across_gait_changes() -> None:
    plan = motion.apply(_plan(A=25 * DEG, omega=0.2), Run(), ctx=CTX)
    plan, a = _run(plan, 1.0)
    plan = motion.apply(plan, PatchGait((("A", 40 * DEG), ("omega", 0.1))), ctx=CTX)
    plan, b = _run(plan, 1.0)
    plan = motion.apply(plan, Stop(), ctx=CTX)
    plan = motion.apply(plan, SetGait(replace(plan.target, name="twisting")), ctx=CTX)  # chosen mid-stop
    plan, c = _run(plan, 1.0)
    seen = a + b + c
    # 60 deg/s amplitude slew + the wave's own speed at 40 deg and 0.2 Hz, per 10 ms tick, with margin.
    bound = (60 * DEG + 40 * DEG * 2 * math.pi * 0.2) * DT * 1.5
    assert _max_jump(seen) < bound
    # The wave keeps its shape while it ramps out; the new gait is only taken up once the body is still.
    assert all(p.eff.name == "lateral_undulation" for p in c if p.motion == "stopping")
    assert c[-1].motion == "idle" and c[-1].target.name == "twisting"


def test_turning_offset_shifts_every_bend_of_lateral_undulation() -> None:
    plan = motion.apply(_plan(A=20 * DEG, offset=15 * DEG, omega=0.1), Run(), ctx=CTX)
    plan, seen = _run(plan, 3.0)
    alpha = np.array([p.alpha_cmd for p in seen[-100:]])
    want, _ = kin.gait_angles("lateral_undulation", plan.phase, plan.eff, n_joints=5)
    assert np.allclose(plan.alpha_cmd, want)
    assert alpha.mean() == pytest.approx(15 * DEG, abs=3 * DEG)  # the wave is centred on the offset


def _to_sidewinding(mode: str, *, G: float = 0.0) -> tuple[motion.Plan, list[motion.Plan]]:
    plan = motion.apply(_plan(A=20 * DEG, G=G), Run(), ctx=CTX)
    plan, _ = _run(plan, 2.0)
    plan = motion.apply(plan, SetGait(replace(plan.target, name="sidewinding"), transition=mode), ctx=CTX)
    assert plan.motion == "transitioning" and plan.trans_name == "sidewinding" and plan.trans_resume
    assert plan.trans_mode == mode and plan.transition is not None
    return plan, []


def test_compliant_transition_raises_G_first_and_hands_back_after_the_fade_in() -> None:
    plan, _ = _to_sidewinding("compliant")
    assert plan.transition is not None and plan.transition.phases[0].name == "comply"
    plan, seen = _run(plan, plan.transition.duration + 0.05)
    during = [p for p in seen if p.motion == "transitioning"]
    rolling = [p for p in during
               if p.transition is not None and p.transition.phase_at(p.trans_elapsed) == "roll"]
    assert rolling and all(pytest.approx(CTX.config.transition_G) == p.eff.G for p in rolling)
    assert plan.motion == "running" and plan.morph_name == "sidewinding"
    assert same(plan.morph_beta, kin.morphology_beta("sidewinding", 5))
    # Hand-back: G stays raised until the new wave has faded in, then returns to the gait's own (0).
    plan, after = _run(plan, CTX.config.ramp_s + 10.0)  # the G ramp runs at the feasible rate
    fading = [p for p in after if p.envelope < 1.0]
    assert fading and all(pytest.approx(CTX.config.transition_G) == p.eff.G for p in fading)
    assert after[-1].eff.G == 0.0 and after[-1].hold_G is None


def test_home_transition_waits_for_straight_joints_before_any_base_rolls() -> None:
    plan, _ = _to_sidewinding("home", G=1.0)
    tr = plan.transition
    assert tr is not None and tr.confirm_after == "straighten"
    wait_at = tr.phase_end("straighten")
    # Not confirmed straight (a slack joint): it waits at the end of straighten, planes untouched, with
    # both cables tightened (G -> 0) so the measurement can confirm, and gives up after the timeout.
    seen = []
    for _ in range(round((wait_at + CTX.config.straighten_confirm_s + 0.5) / DT)):
        plan, warnings = motion.step(plan, DT, ctx=CTX, straight=False)
        seen.append(plan)
        if plan.motion != "transitioning":
            break
    assert plan.motion == "idle" and warnings and warnings[0][0] == "not_straight"
    assert all(np.allclose(p.beta_cmd, 0.0) for p in seen)  # no base rolled
    assert max(p.trans_elapsed for p in seen) == pytest.approx(wait_at)
    assert seen[-2].eff.G == 0.0
    straighten = [p for p in seen if p.trans_elapsed < wait_at - 1e-9]
    assert all(pytest.approx(1.0) == p.eff.G for p in straighten)  # straightened at the G it had
    # Confirmed: it goes on to home and roll, and runs sidewinding.
    plan, _ = _to_sidewinding("home", G=1.0)
    assert plan.transition is not None
    plan, _ = _run(plan, plan.transition.duration + 1.0)
    assert plan.motion == "running" and plan.morph_name == "sidewinding"


def same(a: np.ndarray, b: np.ndarray) -> bool:
    return motion.same_planes(a, b)


def test_stop_during_a_transition_finishes_it_then_idles_and_home_goes_planar() -> None:
    plan = motion.apply(_plan(), SetMorphology("sidewinding", tuple(kin.morphology_beta("sidewinding", 5))),
                        ctx=CTX)
    assert plan.motion == "transitioning" and not plan.trans_resume
    plan = motion.apply(plan, Stop(), ctx=CTX)
    assert plan.motion == "transitioning"
    assert plan.transition is not None
    plan, _ = _run(plan, plan.transition.duration + 0.05)
    assert plan.motion == "idle" and plan.morph_name == "sidewinding"
    plan = motion.apply(plan, Home(), ctx=CTX)
    assert plan.transition is not None
    plan, _ = _run(plan, plan.transition.duration + 0.05)
    assert plan.motion == "idle" and plan.morph_name == "planar" and np.allclose(plan.beta_cmd, 0.0)


def test_unattended_halt_stops_a_transition_where_it_is() -> None:
    plan = motion.apply(_plan(), SetMorphology("sidewinding", tuple(kin.morphology_beta("sidewinding", 5))),
                        ctx=CTX)
    assert plan.transition is not None
    plan, _ = _run(plan, plan.transition.duration / 2)
    halted, what = motion.halt_unattended(plan)
    assert what == "transition halted where it was" and halted.motion == "idle"
    assert np.array_equal(halted.morph_beta, plan.beta_cmd)  # the planes it reached become the morphology
    running = motion.apply(_plan(), Run(), ctx=CTX)
    stopped, what = motion.halt_unattended(running)
    assert what == "controlled stop" and stopped.motion == "stopping"


def test_after_twisting_the_planes_roll_back_the_short_way_without_a_jump() -> None:
    """Twisting leaves whole turns on the bases; the transition back rolls the short way and the gait
    then runs in the planes where they are (turns kept), so no base is ever commanded a jump."""
    plan = motion.apply(_plan(name="twisting", roll_speed=10 * DEG), Run(), ctx=CTX)
    plan, a = _run(plan, 40.0)
    plan = motion.apply(plan, Stop(), ctx=CTX)
    plan, b = _run(plan, 1.0)
    assert plan.motion == "idle" and np.abs(plan.morph_beta).max() > 2 * math.pi  # whole turns made
    plan = motion.apply(plan, SetGait(replace(plan.target, name="lateral_undulation")), ctx=CTX)
    plan = motion.apply(plan, Run(), ctx=CTX)
    assert plan.motion == "transitioning" and plan.transition is not None
    unwinding = kin.plan_transition(plan.alpha_cmd, plan.beta_cmd, np.zeros(5), unwind=True,
                                    limits=kin.TransitionLimits.from_motors(CTX.geometry, margin=1.0))
    assert plan.transition.duration < unwinding.duration  # the short way is shorter than unwinding
    plan, c = _run(plan, plan.transition.duration + 2.0)
    assert plan.motion == "running" and plan.morph_name == "planar"
    beta = np.array([p.beta_cmd for p in a + b + c])
    roll_step = kin.max_roll_rate(CTX.geometry, margin=1.0) * DT
    # Each base moves by its own rate plus its predecessors' (absolute planes), never by a turn.
    assert np.abs(np.diff(beta, axis=0)).max() < 5 * 1.5 * max(roll_step, 10 * DEG * DT)


def test_a_compliant_transition_with_per_joint_G_raises_every_joint() -> None:
    plan = motion.initial(replace(default_gait(), G=(0.0, 0.5, 1.0, 1.0, 1.0)), alpha=np.zeros(5),
                          beta=np.zeros(5), ctx=CTX)
    plan, _ = _run(plan, 1.0)
    plan = motion.apply(plan, Home(transition="compliant"), ctx=CTX)
    assert plan.transition is not None and plan.transition.phases[0].name == "comply"
    plan, seen = _run(plan, plan.transition.duration + 0.05)
    assert plan.motion == "idle"
    assert any(np.allclose(p.eff.G, CTX.config.transition_G) for p in seen if p.motion == "transitioning")
