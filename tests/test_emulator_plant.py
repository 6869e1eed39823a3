"""The MILR plant: cables bound each joint's angle, a free joint drifts toward straight or is pushed onto a
cable, slack reads no load, the cable a joint rests on carries the torque; and the measured estimate
(kinematics.estimate_alpha), fed what the bus reports, never claims more than the cables tell."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite
from hypothesis import given, settings
from hypothesis import strategies as st

import kinematics as kin
from hardware.config import RobotConfig, default_config
from hardware.control_table import RAD_PER_TICK, XC330_T288, XL2430_W250
from hardware.emulator import EmulatedMotor, Emulator, initial_ticks, milr_emulator
from hardware.emulator.plant import JOINT_STIFFNESS_NM_PER_RAD, MilrPlant
from hardware.mapping import MotorMap
from kinematics import DEG, RobotGeometry, alpha_from_cable, cable_length_slopes, cable_lengths
from tests.emulator_fixtures import *  # noqa: F403
from tests.emulator_fixtures import Bus

pytestmark = pytest.mark.integration

GEOMETRY = RobotGeometry()
TICK_M = RAD_PER_TICK * GEOMETRY.pulley_radius_m
STRAIGHT_M = float(np.asarray(cable_lengths(0.0, GEOMETRY)[0]))


@pytest.fixture
def emu() -> Emulator:
    """The MILR emulator without a pty (the plant is driven through emulator.sync())."""
    return milr_emulator(start=False)


def hold(m: EmulatedMotor, ticks: int) -> None:
    """Torque on and sitting at ``ticks`` (goal there too, so it stays)."""
    m.write_item("Torque_Enable", 1)
    m.write_item("Goal_Position", ticks)
    m.force_item("Present_Position", ticks)


def load(m: EmulatedMotor) -> int:
    return m.read_item("Present_Load")


def expected_load_units(tension_n: float) -> int:
    return round(1000 * tension_n * GEOMETRY.pulley_radius_m / 1.5)


def test_default_robot_plan() -> None:
    emu = milr_emulator(start=False)
    motors = emu.motors
    assert sorted(motors) == list(range(1, 16))
    assert all(motors[i].model is XL2430_W250 for i in range(1, 11))
    assert all(motors[i].model is XC330_T288 for i in range(11, 16))
    starts = list(emu.initial_positions.values())
    assert len(set(starts)) == 15 and all(1000 <= t < 3000 for t in starts)
    assert all(m.read_item("Return_Delay_Time") == 0 for m in motors.values())
    assert all(m.read_item("Torque_Enable") == 0 for m in motors.values())


def test_straight_and_taut_at_the_start(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1])
    hold(emu.motors[2], z[2])
    with emu.sync():
        state = emu.plant.state
    lo, hi = state.interval_rad[0]
    assert lo == pytest.approx(0.0, abs=1e-6) and hi == pytest.approx(0.0, abs=1e-6)
    assert state.alpha_rad[0] == pytest.approx(0.0, abs=1e-6)
    assert state.cable_left_m[0] == pytest.approx(STRAIGHT_M)
    # Both taut with only the pretension: a small positive load.
    assert 0 < load(emu.motors[1]) < 10 and 0 < load(emu.motors[2]) < 10


def test_slack_cable_reads_no_load_and_a_straight_joint_stays(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1] - 130)  # pays out ~2 mm of left cable
    hold(emu.motors[2], z[2])
    with emu.sync():
        state = emu.plant.state
    left_m = STRAIGHT_M + 130 * TICK_M
    lo, hi = state.interval_rad[0]
    assert hi == pytest.approx(float(alpha_from_cable(left_m, "left", GEOMETRY)), abs=1e-9)
    assert lo == pytest.approx(0.0, abs=1e-6) and hi > 0.05
    assert state.alpha_rad[0] == pytest.approx(0.0, abs=1e-6)
    assert load(emu.motors[1]) == 0
    assert 0 < load(emu.motors[2]) < 10


def test_updates_at_one_instant_follow_every_changed_input(emu: Emulator) -> None:
    """In lockstep the clock stands still between ticks, so several packets update the plant at one
    instant: an update with nothing changed keeps the last result, and any changed input is taken."""
    z, plant, motors = emu.initial_positions, emu.plant, emu.motors
    hold(motors[1], z[1])
    hold(motors[2], z[2])
    plant.update(motors, 5.0)
    first = plant.state
    plant.update(motors, 5.0)
    assert plant.state is first  # nothing moved: nothing recomputed
    hold(motors[1], z[1] - 130)  # a shaft moved, no time passed
    plant.update(motors, 5.0)
    assert plant.state.interval_rad[0][1] > 0.05 and load(motors[1]) == 0
    motors[2].write_item("Torque_Enable", 0)  # a torque change
    plant.update(motors, 5.0)
    assert plant.state.interval_rad[0][0] == -math.inf and load(motors[2]) == 0
    before = plant.state
    plant.update(motors, 5.0)
    assert plant.state is before
    plant.set_disturbance(1, 0.1)  # a disturbance is an input too: recomputed (joint 1 rests on a cable)
    plant.update(motors, 5.0)
    assert plant.state is not before and plant.state.interval_rad[0][0] == -math.inf


def test_both_over_tight_both_read_load(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[3], z[3] + 60)  # reels in ~1 mm on each side of joint 1
    hold(emu.motors[4], z[4] + 60)
    with emu.sync():
        state = emu.plant.state
    lo, hi = state.interval_rad[1]
    assert lo > hi
    assert state.alpha_rad[1] == pytest.approx(0.5 * (lo + hi))
    assert load(emu.motors[3]) > 50 and load(emu.motors[4]) > 50
    assert state.tension_left_n[1] == pytest.approx(state.tension_right_n[1], rel=0.05)


def test_roll_turns_through_the_gear(emu: Emulator) -> None:
    z = emu.initial_positions
    quarter = round(4096 * 13 / 4)
    emu.motors[12].force_item("Present_Position", z[12] + quarter)
    with emu.sync():
        rolls = emu.plant.state.roll_rel_rad
    assert rolls[1] == pytest.approx(math.pi / 2, abs=1e-3)
    assert rolls[0] == 0.0


def test_reboot_recounts_turns_but_leaves_the_cable_alone(emu: Emulator) -> None:
    z = emu.initial_positions
    hold(emu.motors[1], z[1])
    hold(emu.motors[2], z[2])
    emu.motors[1].write_item("Torque_Enable", 0)  # so it stays where it is put
    emu.motors[1].force_item("Present_Position", -200)  # spool wound below zero (multi-turn count)
    with emu.sync():
        before = emu.plant.state.cable_left_m[0]
        emu.motors[1].reboot(time.monotonic())
    assert emu.motors[1].read_item("Present_Position") == 4096 - 200
    with emu.sync():
        assert emu.plant.state.cable_left_m[0] == pytest.approx(before)


def test_loads_over_the_bus(milr_bus: Bus) -> None:
    ph, port, emu = milr_bus.ph, milr_bus.port, milr_bus.emu
    z = emu.initial_positions
    for mid in (1, 2):
        assert ph.write1ByteTxRx(port, mid, 64, 1) == (COMM_SUCCESS, 0)
    writer = GroupSyncWrite(port, ph, 116, 4)
    writer.addParam(1, list((z[1] - 130).to_bytes(4, "little")))
    writer.addParam(2, list(z[2].to_bytes(4, "little")))
    assert writer.txPacket() == COMM_SUCCESS
    emu.plant.set_disturbance(0, 0.1)
    # 130 ticks at ~4160 ticks/s: let the spool get there.
    for _ in range(100):
        if ph.read4ByteTxRx(port, 1, 132)[0] == z[1] - 130:
            break
        time.sleep(0.005)
    assert ph.read4ByteTxRx(port, 1, 132)[0] == z[1] - 130
    left, result, _ = ph.read2ByteTxRx(port, 1, 126)
    right, _, _ = ph.read2ByteTxRx(port, 2, 126)
    assert result == COMM_SUCCESS
    # 0.1 N m less the passive 0.05 N m/rad x 0.1 rad over a 19 mm lever arm, plus 0.5 N: ~5.5 N of
    # tension on a 10 mm spool, ~3.7 %.
    assert left > 20 and right == 0
    with emu.sync():
        assert emu.plant.state.alpha_rad[0] > 0.05


# --- the passive joint, step by step on a clock of the test's own ------------------------------------

K = JOINT_STIFFNESS_NM_PER_RAD
N = GEOMETRY.n_joints
TOL = kin.MeasurementThresholds().band_tol_rad


class World:
    """The MILR motors and plant without a pty or the wall clock: time moves only in :meth:`advance`.
    Readings are what MilrRobot.read reports: lengths from Present Position, loads in percent, + = reel-in."""

    def __init__(self, config: RobotConfig | None = None, **plant_kw: float) -> None:
        base = config or default_config()
        self.motors = {mid: EmulatedMotor(base.model_of(mid), mid, position=initial_ticks(k), return_delay=0)
                       for k, mid in enumerate(base.all_ids)}
        zeros = {mid: round(m.position) for mid, m in self.motors.items()}
        self.config = base.with_zeros(zeros)
        self.map = MotorMap(self.config)
        self.plant = MilrPlant(geometry=base.geometry, cable_left_ids=base.cable_left_ids,
                               cable_right_ids=base.cable_right_ids, roll_ids=base.roll_ids,
                               signs=base.signs, zeros=zeros, **plant_kw)
        for m in self.motors.values():
            m.write_item("Operating_Mode", 4)
            m.write_item("Torque_Enable", 1)
            m.write_item("Goal_Position", round(m.position))
        self.t = 0.0
        self.advance(0.0)

    def advance(self, t: float) -> None:
        for m in self.motors.values():
            m.advance(t)
        self.plant.update(self.motors, t)
        self.t = t

    def step(self, seconds: float, dt: float = 0.01) -> None:
        for _ in range(round(seconds / dt)):
            self.advance(self.t + dt)

    def goals(self, left_m: np.ndarray, right_m: np.ndarray, *, place: bool = False) -> None:
        """Goal Positions for these cable lengths (``place``: the spools are there at once)."""
        for mid, ticks in self.map.goal_ticks(left_m, right_m, np.zeros(N)).items():
            if mid in self.config.cable_ids:
                self.motors[mid].write_item("Goal_Position", ticks)
                if place:
                    self.motors[mid].force_item("Present_Position", ticks)

    def estimate(self) -> kin.AlphaEstimate:
        c = self.config
        positions = {mid: self.motors[mid].read_item("Present_Position") for mid in c.all_ids}
        left, right, _ = self.map.decode(positions)

        def pct(ids: tuple[int, ...]) -> list[float]:
            return [self.motors[i].read_item("Present_Load") * 0.1 * c.signs[i] for i in ids]

        return kin.estimate_alpha(left, right, pct(c.cable_left_ids), pct(c.cable_right_ids),
                                  geometry=c.geometry)

    @property
    def alpha(self) -> np.ndarray:
        return np.array(self.plant.state.alpha_rad)


def assert_honest(e: kin.AlphaEstimate, truth: np.ndarray, eps: float = 1e-9) -> None:
    """The interval holds the true angle; an observable estimate is the true angle (within half of
    band_tol when both readings agree, which is as close as two readings band_tol apart can say)."""
    assert np.all(e.lo - eps <= truth) and np.all(truth <= e.hi + eps), (e, truth)
    for j, side in enumerate(e.taut_side):
        if e.observable[j]:
            tol = 0.5 * TOL if side == "both" else 0.0
            assert abs(e.alpha[j] - truth[j]) <= tol + eps, (j, side, e.alpha[j], truth[j])
        else:
            assert side == "none" and math.isnan(e.alpha[j])


def exact(alpha: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    left, right = cable_lengths(np.broadcast_to(np.asarray(alpha, dtype=float), (N,)), GEOMETRY)
    return np.asarray(left), np.asarray(right)


def test_a_slack_joint_drifts_toward_straight_and_is_reported_unobservable() -> None:
    w = World()
    left, right = exact(0.5)
    w.goals(left, right, place=True)
    w.step(0.1)
    assert np.allclose(w.alpha, 0.5, atol=0.2 * DEG)
    e = w.estimate()
    assert e.observable.all() and np.allclose(e.alpha, w.alpha, atol=0.5 * TOL)
    # Pay the right cable of joint 0 out to -0.2 rad: nothing holds the joint at 0.5 any more.
    right[0] = float(np.asarray(cable_lengths(-0.2, GEOMETRY)[1]))
    w.goals(left, right, place=True)
    path = []
    for _ in range(300):
        w.step(0.01)
        e = w.estimate()
        assert_honest(e, w.alpha)
        lo, hi = w.plant.state.interval_rad[0]
        if lo + 1e-6 < w.alpha[0] < hi - 1e-6:
            assert e.taut_side[0] == "none" and not e.observable[0]
        path.append(w.alpha[0])
    assert np.all(np.diff(path) <= 1e-12) and path[0] < 0.5  # toward straight, never overshooting
    assert abs(path[-1]) < 1e-3
    assert e.taut_side[0] == "none" and e.lo[0] == pytest.approx(-0.2, abs=0.2 * DEG)
    assert e.hi[0] == pytest.approx(0.5, abs=0.2 * DEG)
    assert w.motors[1].read_item("Present_Load") == 0 and w.motors[2].read_item("Present_Load") == 0
    # The other joints are still held at 0.5 by both cables, the right one carrying k x 0.5.
    assert e.observable[1:].all()
    arm = abs(float(np.asarray(cable_length_slopes(0.5, GEOMETRY)[1])))
    assert w.motors[4].read_item("Present_Load") >= expected_load_units(0.5 + K * 0.5 / arm) - 1


@pytest.mark.parametrize("torque_nm", [0.05, -0.05, 0.1])
def test_a_disturbance_pushes_a_slack_joint_onto_a_cable_which_carries_it(torque_nm: float) -> None:
    w = World()
    left, right = exact(0.0)
    left[0] = float(np.asarray(cable_lengths(0.3, GEOMETRY)[0]))
    right[0] = float(np.asarray(cable_lengths(-0.2, GEOMETRY)[1]))
    w.goals(left, right, place=True)
    w.step(0.05)
    w.plant.set_disturbance(0, torque_nm)
    sides = []
    for _ in range(100):
        w.step(0.01)
        e = w.estimate()
        assert_honest(e, w.alpha)
        sides.append(e.taut_side[0])
    lo, hi = w.plant.state.interval_rad[0]
    edge = hi if torque_nm > 0 else lo
    pushed, free = ((1, 2), "left") if torque_nm > 0 else ((2, 1), "right")
    assert w.alpha[0] == pytest.approx(edge, abs=1e-12)
    assert sides[0] == "none" and sides[-1] == free  # inside first, then on that cable
    arm = abs(float(np.asarray(cable_length_slopes(edge, GEOMETRY)[0 if torque_nm > 0 else 1])))
    carried = abs(torque_nm - K * edge) / arm
    expected = expected_load_units(0.5 + carried)
    assert w.motors[pushed[0]].read_item("Present_Load") == pytest.approx(expected, abs=1)
    assert w.motors[pushed[1]].read_item("Present_Load") == 0
    e = w.estimate()
    assert e.observable[0] and e.alpha[0] == pytest.approx(w.alpha[0], abs=1e-12)
    # Taken away, the joint leaves the cable toward straight and is unobservable again.
    w.plant.clear_disturbances()
    w.step(2.0)
    assert abs(w.alpha[0]) < 1e-3 and w.estimate().taut_side[0] == "none"


def test_the_passive_step_is_stable_for_any_dt_and_the_stops_hold() -> None:
    w = World()
    w.motors[1].write_item("Torque_Enable", 0)  # joint 0 limp: only the module stops bound it
    w.motors[2].write_item("Torque_Enable", 0)
    w.plant.set_disturbance(0, 0.02)  # equilibrium 0.02 / 0.05 = 0.4 rad
    path = []
    for dt in (1e-4, 0.01, 0.3, 10.0, 1000.0):
        w.advance(w.t + dt)
        path.append(w.alpha[0])
    assert np.all(np.diff(path) > 0) and path[-1] == pytest.approx(0.4, abs=1e-4) and max(path) <= 0.4
    w.plant.update(w.motors, w.t - 5.0)  # time never runs backward: nothing moves
    assert w.alpha[0] == path[-1]
    w.plant.set_disturbance(0, 0.2)  # equilibrium 4 rad: up against the module stop
    w.step(1.0)
    assert w.alpha[0] == pytest.approx(GEOMETRY.bend_limit_rad)
    assert w.motors[1].read_item("Present_Load") == 0 and w.motors[2].read_item("Present_Load") == 0
    with pytest.raises(ValueError, match="joint_damping"):
        World(joint_damping_nms_per_rad=0.0)


def test_config_ids_and_signs_are_used() -> None:
    base = default_config()
    config = type(base)(
        geometry=base.geometry, cable_left_ids=(21, 3, 5, 7, 9), cable_right_ids=(2, 4, 6, 8, 10),
        roll_ids=(11, 12, 13, 14, 15), signs={21: -1, 11: -1},
    )
    w = World(config)
    assert 21 in w.motors and 1 not in w.motors
    z = w.config.zeros
    assert z is not None
    hold(w.motors[21], z[21] + 130)  # sign -1: increasing ticks pays the cable out
    hold(w.motors[11], z[11] + 4096 * 13)
    w.plant.set_disturbance(0, 0.1)
    w.step(0.5)
    state = w.plant.state
    assert state.cable_left_m[0] == pytest.approx(STRAIGHT_M + 130 * TICK_M)
    assert state.roll_rel_rad[0] == pytest.approx(-2 * math.pi, abs=1e-3)
    assert w.motors[21].read_item("Present_Load") < -10  # taut, reported with the motor's direction sign
    e = w.estimate()  # read as MilrRobot does (sign applied): the left cable is the taut one
    assert e.taut_side[0] == "left" and e.alpha[0] == pytest.approx(state.alpha_rad[0], abs=1e-12)


def run_gait(w: World, name: str, p: kin.GaitParams, *, cycles: float, read_after_s: float = 0.002
             ) -> list[tuple[np.ndarray, np.ndarray, kin.AlphaEstimate]]:
    """The gait loop's write -> read at 100 Hz on the emulated motors (which follow their goals at
    their own speed): Eq. 2's lengths for the wave, read ``read_after_s`` after each write."""
    amp = kin.gait_peak_bends(name, p)
    out = []
    dt = 0.01
    for k in range(round(cycles / p.omega / dt)):
        cmd, _ = kin.gait_angles(name, 2 * math.pi * p.omega * k * dt, p)
        left, right = kin.compliant_cable_lengths(cmd, amp, p.G, GEOMETRY)
        w.goals(np.asarray(left), np.asarray(right), place=(k == 0))
        t0 = w.t
        w.advance(t0 + read_after_s)
        out.append((cmd, w.alpha, w.estimate()))
        w.advance(t0 + dt)
    return out


@pytest.mark.parametrize("name", ["lateral_undulation", "sidewinding"])
def test_g0_every_joint_stays_observable_over_a_gait_cycle(name: str) -> None:
    p = kin.GaitParams(name=name, A=60 * DEG, A_h=60 * DEG, A_v=30 * DEG, xi=1.1, omega=0.2, G=0.0)
    for cmd, truth, e in run_gait(World(), name, p, cycles=1.0):
        assert e.observable.all(), e
        assert np.abs(e.alpha - truth).max() < TOL  # the reading's tick rounding and the spools' lag
        assert np.abs(truth - cmd).max() < 1.0 * DEG


def test_g1_the_measurement_never_pretends() -> None:
    # The case: A = 60 deg, 0.2 Hz, G = 1; the old estimate read 0.0 deg off the command.
    p = kin.GaitParams(A=60 * DEG, xi=1.1, omega=0.2, G=1.0)
    rows = run_gait(World(), "lateral_undulation", p, cycles=2.0)[500:]  # the second cycle
    eps = 0.2 * DEG  # the plant uses the spools' exact angles, the reading whole ticks
    off = unobservable = 0
    for cmd, truth, e in rows:
        assert_honest(e, truth, eps=eps)
        unobservable += int((~e.observable).sum())
        far = np.abs(truth - cmd) > 5 * DEG
        off += int(far.sum())
        # Where the body is far from the command, the measurement says so or says it cannot know.
        assert np.all(~far | ~e.observable | (np.abs(e.alpha - cmd) > 4 * DEG))
    assert off > 0 and unobservable > 0


@settings(max_examples=60, deadline=None)
@given(
    offsets=st.lists(st.tuples(st.integers(-500, 500), st.integers(-500, 500)), min_size=N, max_size=N),
    torques=st.lists(st.floats(-0.15, 0.15), min_size=N, max_size=N),
    steps=st.lists(st.floats(1e-4, 2.0), min_size=1, max_size=12),
)
def test_plant_truth_is_always_inside_the_measured_interval(
    offsets: list[tuple[int, int]], torques: list[float], steps: list[float]
) -> None:
    """Random spool positions (slack, exact or over-tight on either side), disturbances and step
    lengths: at every step the true angle is inside [lo, hi], and an observable estimate is true."""
    w = World()
    z = w.config.zeros
    assert z is not None
    for j, (dl, dr) in enumerate(offsets):
        hold(w.motors[2 * j + 1], z[2 * j + 1] + dl)
        hold(w.motors[2 * j + 2], z[2 * j + 2] + dr)
        w.plant.set_disturbance(j, torques[j])
    for dt in steps:
        w.advance(w.t + dt)
        assert_honest(w.estimate(), w.alpha, eps=1e-9)
