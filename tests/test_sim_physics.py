"""The physics questions, answered by the twin driven by the real core (``server.core.Controller`` ticked by
hand, the twin in lockstep: each tick advances one period of physics). No gait code here: the gaits are the
core's, submitted as an operator would (SetGait, Run) at the fastest omega the core accepts.

Each test prints its table (``pytest -s``) and asserts directions and invariants, not tuned numbers.
tests/benchmarks/bench_sim.py prints the same tables with more cycles.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import pytest

import kinematics as kin
from hardware.arenas import FLAT, Arena
from hardware.config import default_config
from hardware.sim import SimRobot
from hardware.sim.model import DEFAULT_PARAMS
from server.core import Controller, ControllerConfig, MotorIds, Rejected, Run, SetGait, State

# Every study here runs the twin in lockstep, as fast as the CPU allows.
pytestmark = [pytest.mark.integration, pytest.mark.lockstep]

FloatArray = npt.NDArray[np.float64]
DEG = math.pi / 180
RATE_HZ = 100.0
CFG = default_config()
GEO = CFG.geometry
BODY_M = GEO.body_length_m
CORE = ControllerConfig(rate_hz=RATE_HZ, deadman_s=0.0, speed_margin=0.9, ramp_s=0.5)
"""Deadman off (nobody sends heartbeats); 90 % of no-load speed, so the core's omega bound leaves the spool
servos a little headroom; a short start ramp."""

LATTICE = Arena(kind="lattice", start_m=-0.6, rows=8, columns=4, spacing_m=0.25)
"""The body starts inside: the straight body lies on y = 0 between the two middle columns (posts at
y = +-0.125 m, 0.25 m apart along x), three rows alongside it and five ahead; the far edge is 1.175 m
ahead of the head. The default arena's posts (0.35 m apart, the first row 0.15 m ahead) are out of reach of
a body that barely advances on isotropic ground, so it never touches them."""
INTERVAL_MARGIN_DEG = 0.3
"""Q4: on top of cable stretch and one encoder tick (see :func:`stretch_tolerance`), how far the true angle
may lie outside the encoder-only interval."""
STOP_OVERSHOOT_DEG = 1.5
"""Q4: how far past a +-70 deg stop a joint driven into it may be (MuJoCo's stop is stiff, not rigid)."""

SIDEWINDING = kin.GaitParams(name="sidewinding", A_h=60 * DEG, A_v=30 * DEG, xi=1.2, omega=4.0)
"""The paper's sidewinding trial (A_H 60 deg, A_V 30 deg, xi 1.2, "4 Hz": the core refuses that and names
the bound, which is used instead)."""
UNDULATION = kin.GaitParams(name="lateral_undulation", A=60 * DEG, xi=1.1, omega=2.0)
"""The paper's lattice trial (A 60 deg, xi 1.1, "2 Hz": likewise)."""
TWISTING = kin.GaitParams(name="twisting", roll_speed=60 * DEG)
"""Twisting faster than the XC330s allow: the core names the bound, which is used."""


@dataclass
class _Clock:
    now: float = 1000.0

    def __call__(self) -> float:
        return self.now


@dataclass(frozen=True)
class Trial:
    """What one driven run recorded, from the first tick at full amplitude on (one row per tick)."""

    gait: kin.GaitParams
    """The gait as the core accepted it (omega at its bound)."""
    t: FloatArray
    com: FloatArray
    heading: FloatArray
    head_x: FloatArray
    alpha_true: FloatArray
    alpha_cmd: FloatArray
    alpha_lo: FloatArray
    alpha_hi: FloatArray
    load: FloatArray
    """Per tick and joint: the larger of the two cables' Present Loads, percent."""
    post_contact: FloatArray
    """Per tick: 1 where a module touched a post."""
    faults: tuple[str, ...]
    lattice_end_m: float
    cycles: float

    @property
    def displacement(self) -> kin.Displacement:
        return kin.com_displacement(self.com, self.heading)

    @property
    def per_cycle_bl(self) -> float:
        """Net CoM displacement per wave cycle, body lengths."""
        return self.displacement.distance_m / BODY_M / self.cycles

    @property
    def axis_deg(self) -> float:
        """Angle of the displacement to the body's mean axis, degrees (0 head-first, 90 sideways)."""
        return math.degrees(self.displacement.axis_angle)

    @property
    def heading_change_deg(self) -> float:
        return math.degrees(kin.heading_change(self.heading))

    @property
    def through(self) -> bool:
        """The head got past the lattice's far edge."""
        return bool(self.lattice_end_m > 0 and self.head_x.max() > self.lattice_end_m)


def bounded(controller: Controller, lease_id: str, gait: kin.GaitParams) -> kin.GaitParams:
    """Submit ``gait``; if the core refuses its omega (or roll speed), resubmit at the bound it names."""
    try:
        controller.submit(SetGait(gait), source="test", lease_id=lease_id)
        return gait
    except Rejected as exc:
        found = re.search(r"(omega_hz|roll_speed_deg_s) must be <= ([0-9.]+)", exc.message)
        if found is None:
            raise
        bound = float(found.group(2))
        if found.group(1) == "omega_hz":
            fitted = replace(gait, omega=math.copysign(bound, gait.omega))
        else:
            fitted = replace(gait, roll_speed=math.copysign(bound * DEG, gait.roll_speed))
        controller.submit(SetGait(fitted), source="test", lease_id=lease_id)
        return fitted


def drive(gait: kin.GaitParams, *, arena: Arena = FLAT, cycles: float = 3.0, seed: int = 0,
          duration_s: float | None = None) -> Trial:
    """Run ``gait`` on the twin through the core for ``cycles`` wave periods (or ``duration_s``) after its
    morphology transition and start ramp are done."""
    clock = _Clock()
    dt = 1.0 / RATE_HZ
    robot = SimRobot(CFG, arena=arena, seed=seed, clock=clock, lockstep_s=dt)
    controller = Controller(robot, geometry=GEO, config=CORE, backend="sim", clock=clock,
                            motor_ids=MotorIds(CFG.cable_left_ids, CFG.cable_right_ids, CFG.roll_ids))
    controller.loop.connect()
    lease = controller.acquire_lease("physics test").lease_id
    gait = bounded(controller, lease, gait)
    controller.submit(Run(), source="test", lease_id=lease)
    post_ids = {robot.model.geom(f"post{k}").id for k in range(len(arena.posts_xy()))}

    def tick() -> State:
        clock.now += dt
        return controller.loop.tick(t=clock.now, dt=dt)

    state = tick()
    for _ in range(round(60.0 * RATE_HZ)):  # the transition and the ramp: seconds, not a minute
        if (state.motion == "running" and state.envelope >= 1.0) or state.faults:
            break
        state = tick()
    period = 1.0 / abs(gait.omega) if gait.omega else 1.0
    span = duration_s if duration_s is not None else cycles * period
    rows: list[State] = []
    contact: list[float] = []
    for _ in range(round(span * RATE_HZ)):
        rows.append(tick())
        d = robot.data
        contact.append(float(any(int(d.contact[j].geom1) in post_ids or int(d.contact[j].geom2) in post_ids
                                 for j in range(d.ncon))))
    robot.close()
    worlds = [s.world for s in rows]
    assert all(w is not None for w in worlds)
    joints = [s.joints for s in rows]
    return Trial(
        gait=gait,
        t=np.array([w.sim_time_s for w in worlds]),
        com=np.array([w.com_m for w in worlds]),
        heading=np.array([w.heading for w in worlds]),
        head_x=np.array([w.head_origin_m[0] for w in worlds]),
        alpha_true=np.array([w.alpha_true for w in worlds]),
        alpha_cmd=np.array([j.alpha_cmd for j in joints]),
        alpha_lo=np.array([j.alpha_meas_lo for j in joints]),
        alpha_hi=np.array([j.alpha_meas_hi for j in joints]),
        load=np.maximum(np.array([j.load_left for j in joints]), np.array([j.load_right for j in joints])),
        post_contact=np.array(contact),
        faults=tuple(f.message for f in rows[-1].faults),
        lattice_end_m=arena.lattice_end_m,
        cycles=span / period,
    )


@functools.cache
def sidewinding(flip_compensation: bool, cycles: float = 3.0) -> Trial:
    return drive(replace(SIDEWINDING, flip_compensation=flip_compensation), cycles=cycles)


LATTICE_OMEGA = math.floor(kin.max_gait_frequency_hz("lateral_undulation", replace(UNDULATION, G=1.0), GEO)
                           * CORE.speed_margin * 1000) / 1000
"""One omega for the whole G sweep: the core's bound at G >= 0.5 (the slack band makes the spools travel
further; G = 0 alone would allow more), so G is the only thing that changes."""


@functools.cache
def lattice_run(G: float, cycles: float = 8.0) -> Trial:
    return drive(replace(UNDULATION, G=G, omega=LATTICE_OMEGA), arena=LATTICE, cycles=cycles)


def stretch_tolerance(trial: Trial) -> FloatArray:
    """Per tick and joint, rad: how far the true angle can sit outside the encoders' interval because the
    taut cable stretches (tension / stiffness, over the cable's lever arm |dL/dalpha| of Eq. 1 at the true
    angle, the smaller of the two) and the spool reads whole encoder ticks; plus INTERVAL_MARGIN_DEG, and
    STOP_OVERSHOOT_DEG past a bend stop."""
    p = DEFAULT_PARAMS
    tension = trial.load / 100.0 * p.cable_stall_torque_nm / GEO.pulley_radius_m
    slope_l, slope_r = kin.cable_length_slopes(trial.alpha_true, GEO)
    arm = np.minimum(np.abs(slope_l), np.abs(slope_r))
    tick = 2 * math.pi / 4096 * GEO.pulley_radius_m
    # The estimate clips to the +-70 deg stops; a joint slammed into a stop overshoots it a little.
    stop = np.where(np.abs(trial.alpha_true) > GEO.bend_limit_rad, STOP_OVERSHOOT_DEG * DEG, 0.0)
    return (tension / p.cable_stiffness_n_per_m + tick) / arm + INTERVAL_MARGIN_DEG * DEG + stop


def row(name: str, trial: Trial) -> str:
    d = trial.displacement
    return (f"{name:<34}{trial.gait.omega:>8.3f}{trial.cycles:>7.1f}{trial.per_cycle_bl:>10.3f}"
            f"{trial.axis_deg:>9.0f}{d.along_m:>9.3f}{d.across_m:>9.3f}{trial.heading_change_deg:>9.0f}")


HEADER = (f"{'run':<34}{'omega':>8}{'cycles':>7}{'BL/cycle':>10}{'to axis':>9}{'along':>9}{'across':>9}"
          f"{'turned':>9}\n{'':<34}{'Hz':>8}{'':>7}{'':>10}{'deg':>9}{'m':>9}{'m':>9}{'deg':>9}")


def test_q1_flat_ground_sidewinding_goes_sideways_undulation_barely_moves_twisting_turns() -> None:
    sw = sidewinding(True)
    lu = drive(UNDULATION, cycles=3.0)
    tw = drive(TWISTING, duration_s=6.0)
    tw_moved = tw.displacement.distance_m
    print(f"\nQ1, flat ground (isotropic friction {FLAT.friction:g})\n{HEADER}")
    print(row("sidewinding (flip compensated)", sw))
    print(row("lateral undulation, G = 0", lu))
    print(f"{'twisting, 60 deg/s per base':<34}{'':>8}{'6 s':>7}{'':>10}{'':>9}{'':>9}{'':>9}"
          f"{tw.heading_change_deg:>9.0f}   CoM moved {tw_moved * 100:.1f} cm")
    for trial in (sw, lu, tw):
        assert not trial.faults, trial.faults
    # Sidewinding: mostly across the body's axis, and far more than undulation manages.
    assert 60.0 <= sw.axis_deg <= 120.0
    assert sw.per_cycle_bl > 0.05
    assert lu.per_cycle_bl < 0.3 * sw.per_cycle_bl
    # Twisting turns in place: a clear heading change for a CoM that stays within a few centimetres.
    assert abs(tw.heading_change_deg) > 10.0
    assert tw_moved < 0.05


def test_q2_sidewinding_planes_literal_pattern_against_flip_compensation() -> None:
    literal, compensated = sidewinding(False), sidewinding(True)
    lu = drive(UNDULATION, cycles=3.0)
    print(f"\nQ2, sidewinding planes {{90, 0, -90, 0, 90}} deg, A_H 60, A_V 30, xi 1.2\n{HEADER}")
    print(row("literal (flip_compensation off)", literal))
    print(row("flip_compensation on", compensated))
    print(row("planar lateral undulation", lu))
    for trial in (literal, compensated):
        assert not trial.faults, trial.faults
        assert np.all(np.isfinite(trial.com))
    # Both move; the compensated pattern (a travelling vertical wave) sidewinds: across the axis.
    assert 60.0 <= compensated.axis_deg <= 120.0
    assert min(literal.per_cycle_bl, compensated.per_cycle_bl) > lu.per_cycle_bl


G_SWEEP = (0.0, 0.5, 1.0, 1.5)


def test_q3_compliance_G_in_a_post_lattice() -> None:
    trials = {G: lattice_run(G) for G in G_SWEEP}
    print(f"\nQ3, lateral undulation A 60 deg, xi 1.1 in a lattice ({LATTICE.columns} columns, "
          f"{LATTICE.spacing_m:g} m apart, far edge {LATTICE.lattice_end_m:.3f} m ahead of the head)")
    print(f"{'G':>5}{'omega Hz':>10}{'cycles':>8}{'through':>9}{'head x max':>12}{'BL/cycle':>10}"
          f"{'to axis':>9}{'along m':>9}{'on posts':>10}{'|a - a_cmd|':>13}")
    for G, tr in trials.items():
        err = np.degrees(np.abs(tr.alpha_true - tr.alpha_cmd))
        print(f"{G:>5.1f}{tr.gait.omega:>10.3f}{tr.cycles:>8.1f}{tr.through!s:>9}{tr.head_x.max():>12.3f}"
              f"{tr.per_cycle_bl:>10.3f}{tr.axis_deg:>9.0f}{tr.displacement.along_m:>9.3f}"
              f"{tr.post_contact.mean():>10.0%}{err.mean():>9.1f} deg")
    for tr in trials.values():
        assert not tr.faults, tr.faults
        assert np.all(np.isfinite(tr.com))
    # Eq. 2 at G = 1.5: both cables stay slack over [-26, 26] deg whatever the command, so once the start ramp
    # (which slews G up from 0) is over, a joint is only nudged back into that band: no wave, no progress.
    # Below that the cables drive a full wave through the whole run.
    swing = {G: np.degrees(np.ptp(tr.alpha_true, axis=0)).max() for G, tr in trials.items()}
    print("largest swing of a true joint angle over the run, deg: "
          + ", ".join(f"G {G:g}: {v:.0f}" for G, v in swing.items()))
    assert trials[1.5].per_cycle_bl < 0.005
    for G in (0.0, 0.5, 1.0):
        assert swing[G] > 60.0 and swing[G] > swing[1.5] + 30.0


def test_q4_slack_is_real_and_the_encoder_interval_holds_the_true_angle() -> None:
    tr = lattice_run(1.0)
    err = np.abs(tr.alpha_true - tr.alpha_cmd)
    outside = np.maximum(tr.alpha_lo - tr.alpha_true, tr.alpha_true - tr.alpha_hi)
    tol = stretch_tolerance(tr)
    width = tr.alpha_hi - tr.alpha_lo
    on_posts = tr.post_contact > 0
    print(f"\nQ4, G = 1 in the lattice, {len(tr.t)} ticks ({on_posts.mean():.0%} with a module on a post); "
          f"'outside' is how far the true angle lies beyond the encoder-only interval [lo, hi]")
    print(f"{'joint':>6}{'|true - cmd| mean':>19}{'max':>7}{'width mean':>12}{'outside max':>13}"
          f"{'> 1 deg':>9}{'> tol':>7}{'tol max':>9}{'load max':>10}")
    for j in range(GEO.n_joints):
        print(f"{j:>6}{np.degrees(err[:, j].mean()):>15.1f} deg{np.degrees(err[:, j].max()):>7.1f}"
              f"{np.degrees(width[:, j].mean()):>8.1f} deg{np.degrees(outside[:, j].max()):>9.2f} deg"
              f"{np.count_nonzero(outside[:, j] > DEG):>9}{np.count_nonzero(outside[:, j] > tol[:, j]):>7}"
              f"{np.degrees(tol[:, j].max()):>5.1f} deg{tr.load[:, j].max():>8.1f} %")
    # The joints are where the cables and the posts put them, not where they were commanded ...
    assert np.degrees(err.max()) > 10.0
    assert np.degrees(err[on_posts].mean()) > 2.0
    # ... and the encoders alone, inverting Eq. 1 on each cable, still bound them, up to the stretch of a
    # taut cable (large only where its lever arm is short, near the bend limits) and a tick.
    assert np.all(outside <= tol)
    assert np.mean(outside > DEG) < 0.02
