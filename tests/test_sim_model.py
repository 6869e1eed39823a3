"""The physics twin's model and its robot backend: the MuJoCo chain is kinematics.forward, its cables are
paper Eq. 1, loads read like the emulator's Present Load, e-stop makes the cables limp, arenas rebuild,
the time base steps as documented, and ``import hardware.sim`` works without MuJoCo."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest

import kinematics as kin
from hardware.arenas import FLAT, Arena
from hardware.config import default_config
from hardware.interface import Robot
from hardware.sim import MUJOCO_MISSING, SimRobot
from hardware.sim.model import build_model, model_index

pytestmark = pytest.mark.integration

CFG = default_config()
GEO = CFG.geometry
DEG = math.pi / 180
DT = 0.01


def _posed(alpha: np.ndarray, beta_rel: np.ndarray) -> tuple[object, object, object]:
    model = build_model(GEO)
    data = mujoco.MjData(model)
    idx = model_index(model, GEO.n_joints)
    data.qpos[idx.root_qpos:idx.root_qpos + 7] = (0.3, -0.2, 0.5, 0.8, 0.1, -0.3, 0.5)  # any head pose
    data.qpos[list(idx.bend_qpos)] = alpha
    data.qpos[list(idx.roll_qpos)] = beta_rel
    mujoco.mj_forward(model, data)
    return model, data, idx


def test_body_frames_are_forward_kinematics() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        alpha = rng.uniform(-GEO.bend_limit_rad, GEO.bend_limit_rad, GEO.n_joints)
        beta = rng.uniform(-math.pi, math.pi, GEO.n_joints)
        _, data, idx = _posed(alpha, kin.relative_roll(beta))
        head = idx.module_bodies[0]
        r0, p0 = data.xmat[head].reshape(3, 3), data.xpos[head]
        frames = kin.forward_kinematics(alpha, beta, GEO)
        for k, body in enumerate(idx.module_bodies):
            # The MuJoCo frame in the head frame must be the chain's T_k.
            rot = r0.T @ data.xmat[body].reshape(3, 3)
            pos = r0.T @ (data.xpos[body] - p0)
            np.testing.assert_allclose(rot, frames[k, :3, :3], atol=1e-9)
            np.testing.assert_allclose(pos, frames[k, :3, 3], atol=1e-9)


def test_tendon_lengths_are_eq_1() -> None:
    alpha = np.linspace(-GEO.bend_limit_rad, GEO.bend_limit_rad, GEO.n_joints)
    _, data, idx = _posed(alpha, np.array([0.3, -1.0, 2.0, 0.0, 0.7]))
    left, right = kin.cable_lengths(alpha, GEO)
    np.testing.assert_allclose(data.ten_length[list(idx.tendons_left)], left, atol=1e-12)
    np.testing.assert_allclose(data.ten_length[list(idx.tendons_right)], right, atol=1e-12)
    assert data.ten_length[idx.tendons_right[-1]] < data.ten_length[idx.tendons_left[-1]]  # alpha > 0


def test_module_size_and_mass_are_the_papers() -> None:
    model = build_model(GEO)
    assert model.body_subtreemass[1] == pytest.approx(1.5)  # six modules of 0.25 kg (Table I)
    radii = [model.geom_size[model.geom(f"g{k}").id][0] for k in range(GEO.n_joints + 1)]
    assert radii == pytest.approx([GEO.diameter_m / 2] * (GEO.n_joints + 1))


def _robot(**kw: object) -> SimRobot:
    robot = SimRobot(CFG, lockstep_s=DT, **kw)  # type: ignore[arg-type]
    robot.connect()
    return robot


def _settle(robot: SimRobot, left: np.ndarray, right: np.ndarray, roll: np.ndarray | None = None,
            seconds: float = 1.0) -> object:
    roll = np.zeros(GEO.n_joints) if roll is None else roll
    state = None
    for _ in range(round(seconds / DT)):
        robot.command(left, right, roll)
        state = robot.read()
    return state


def test_it_is_a_robot_and_starts_straight_at_the_origin() -> None:
    robot = _robot()
    assert isinstance(robot, Robot)
    s = robot.read()
    w = s.world
    assert w is not None
    print(f"\nstart: head origin {np.round(w.head_origin_m, 4)}, heading {math.degrees(w.heading_rad):.2f} "
          f"deg, sim time {w.sim_time_s:.3f} s")
    assert np.allclose(w.head_origin_m[:2], 0.0, atol=2e-3)
    assert w.head_origin_m[2] == pytest.approx(GEO.diameter_m / 2, abs=2e-3)  # on the ground
    assert abs(w.heading_rad) < 1 * DEG
    xs = [m[0] for m in w.modules_m]
    assert xs == sorted(xs, reverse=True) and xs[-1] < -0.5  # tail toward -x
    assert w.sim_time_s == pytest.approx(DT)
    assert len(s.motors) == len(CFG.all_ids) and {m.model for m in s.motors} == {"2XL430-W250", "XC330-T288"}
    assert robot.close() is True


def test_taut_cables_read_pretension_and_a_slack_one_reads_zero() -> None:
    robot = _robot()
    straight = kin.cable_lengths(np.zeros(GEO.n_joints), GEO)
    taut = _settle(robot, *straight)
    # A small torque (as the emulator's disturbance) presses every joint onto its right cable while it
    # bends to 30 deg; then 3 mm of slack on every left cable: the right cables alone hold the joints.
    robot.data.qfrc_applied[list(robot._idx.bend_qvel)] = -0.1  # N m, toward straight
    alpha = np.full(GEO.n_joints, 30 * DEG)
    left, right = kin.cable_lengths(alpha, GEO)
    _settle(robot, left, right)
    slack = _settle(robot, left + 0.003, right, seconds=2.0)
    est = kin.estimate_alpha(slack.cable_left_m, slack.cable_right_m, slack.load_left, slack.load_right,
                             geometry=GEO)
    print(f"\n{'':>12}{'load left %':>28}{'load right %':>28}")
    print(f"{'both taut':>12}{taut.load_left!s:>28}{taut.load_right!s:>28}")
    print(f"{'left slack':>12}{slack.load_left!s:>28}{slack.load_right!s:>28}")
    print(f"true alpha {np.degrees(slack.world.alpha_true_rad).round(2)} deg, measured "
          f"{np.degrees(est.alpha).round(2)} ({est.taut_side[0]} taut)")
    threshold = kin.DEFAULT_THRESHOLDS.taut_load_pct
    # Two taut cables pull against each other with the 0.5 N pretension: 0.33 %, read as 0.3 %.
    assert taut.load_left == taut.load_right == (0.3,) * GEO.n_joints
    assert max(map(abs, slack.load_left)) <= 0.05
    assert min(slack.load_right) >= threshold + 0.1 - 1e-9
    assert est.taut_side == ("right",) * GEO.n_joints
    np.testing.assert_allclose(est.alpha, slack.world.alpha_true_rad, atol=0.2 * DEG)


def test_a_bend_is_held_and_measured() -> None:
    robot = _robot()
    alpha = np.array([30, -20, 45, 0, -60]) * DEG
    s = _settle(robot, *kin.cable_lengths(alpha, GEO), seconds=2.0)
    est = kin.estimate_alpha(s.cable_left_m, s.cable_right_m, s.load_left, s.load_right, geometry=GEO)
    print(f"\ncommanded {np.degrees(alpha).round(1)}\ntrue      {np.degrees(s.world.alpha_true_rad).round(2)}"
          f"\nmeasured  {np.degrees(est.alpha).round(2)}")
    np.testing.assert_allclose(s.world.alpha_true_rad, alpha, atol=1 * DEG)
    np.testing.assert_allclose(est.alpha, alpha, atol=0.5 * DEG)


def test_estop_makes_the_cables_limp_and_enable_holds_the_present_pose() -> None:
    robot = _robot()
    alpha = np.full(GEO.n_joints, 40 * DEG)
    roll = np.array([0.2, 0.0, -0.2, 0.0, 0.1])
    bent = _settle(robot, *kin.cable_lengths(alpha, GEO), roll, seconds=2.0)
    robot.estop()
    assert robot.estopped
    limp = _settle(robot, *kin.cable_lengths(np.zeros(GEO.n_joints), GEO), np.zeros(GEO.n_joints))
    assert robot.ignored_commands == round(1.0 / DT)
    print(f"\nbent: loads {bent.load_left} / {bent.load_right}\nlimp: loads {limp.load_left} / "
          f"{limp.load_right}, alpha {np.degrees(limp.world.alpha_true_rad).round(1)} deg")
    assert max(map(abs, limp.load_left + limp.load_right)) == 0.0
    # The worm gears hold the planes; the limp spools only pay out, dragged by a cable the body pulls taut,
    # so the readings still bound the joints (paper Eq. 1 inverted on each cable).
    np.testing.assert_allclose(limp.roll_rel_rad, roll, atol=0.01)
    assert np.all(np.array(limp.cable_left_m) >= np.array(bent.cable_left_m) - 2e-5)
    assert np.all(np.array(limp.cable_right_m) >= np.array(bent.cable_right_m) - 2e-5)
    hi = kin.alpha_from_cable(limp.cable_left_m, "left", GEO)
    lo = kin.alpha_from_cable(limp.cable_right_m, "right", GEO)
    true = np.asarray(limp.world.alpha_true_rad)
    assert np.all((lo - 0.2 * DEG <= true) & (true <= hi + 0.2 * DEG))
    robot.enable()
    assert not robot.estopped
    held = robot.read()
    np.testing.assert_allclose(held.cable_left_m, limp.cable_left_m, atol=2e-5)  # hold, no snap back
    np.testing.assert_allclose(held.roll_rel_rad, roll, atol=0.01)


def test_roll_bases_follow_at_the_xc330_speed_and_report_current() -> None:
    robot = _robot()
    goal = np.array([90, 0, -90, 0, 90]) * DEG
    straight = kin.cable_lengths(np.zeros(GEO.n_joints), GEO)
    half = _settle(robot, *straight, goal, seconds=1.0)
    assert np.all(np.abs(half.roll_rel_rad) <= 0.58 + 0.01)  # 71 rpm / 13 = 0.57 rad/s
    done = _settle(robot, *straight, goal, seconds=3.0)
    np.testing.assert_allclose(done.roll_rel_rad, goal, atol=1 * DEG)
    np.testing.assert_allclose(done.world.beta_true_rad, np.cumsum(goal), atol=1 * DEG)
    assert len(done.roll_current_a) == GEO.n_joints


def test_set_arena_rebuilds_with_posts_and_restarts() -> None:
    robot = _robot()
    _settle(robot, *kin.cable_lengths(np.full(GEO.n_joints, 30 * DEG), GEO))
    lattice = Arena(kind="lattice")
    robot.set_arena(lattice)
    assert robot.arena is lattice
    posts = [robot.model.geom(f"post{k}") for k in range(len(lattice.posts_xy()))]
    centres = [tuple(robot.data.geom_xpos[p.id][:2]) for p in posts]
    assert np.allclose(centres, lattice.posts_xy())
    assert robot.model.geom_size[posts[0].id][0] == pytest.approx(lattice.radius_m)
    s = robot.read()
    assert s.world.sim_time_s == pytest.approx(DT)
    np.testing.assert_allclose(s.world.alpha_true_rad, 0.0, atol=0.5 * DEG)
    robot.set_arena(FLAT)
    assert robot.model.ngeom == GEO.n_joints + 2  # the ground and the modules
    inside = Arena(kind="lattice", start_m=-0.6, columns=4, spacing_m=0.25)  # the body starts among posts
    robot.set_arena(inside)
    assert min(robot.data.geom_xpos[robot.model.geom("post0").id][:2]) < -0.3
    with pytest.raises(ValueError, match=r"arena: post 2 at \(-0.6, 0\) m stands on the robot's start pose"):
        robot.set_arena(Arena(kind="lattice", start_m=-0.6, columns=5, spacing_m=0.25))
    assert robot.arena is inside


def test_reboot_reconnect_close() -> None:
    robot = _robot()
    hooks: list[str] = []
    robot.on_close.append(lambda: hooks.append("closed"))
    with pytest.raises(ValueError, match=r"motor_id: 99 is not in the robot's ID plan \[1, 2"):
        robot.reboot(99)
    bent = _settle(robot, *kin.cable_lengths(np.full(GEO.n_joints, 30 * DEG), GEO), seconds=0.5)
    robot.reboot(CFG.roll_ids[0])
    assert robot.read().world.sim_time_s > bent.world.sim_time_s  # a reboot keeps the physics
    robot.reconnect()
    after = robot.read()
    # Reconnect is close and connect: a clean world, straight at the start pose, time restarted.
    assert after.world.sim_time_s == pytest.approx(DT)
    np.testing.assert_allclose(after.world.alpha_true_rad, 0.0, atol=0.5 * DEG)
    assert min(bent.world.alpha_true_rad) > 20 * DEG
    assert robot.emulator is None
    assert robot.close() is True and robot.close() is True and hooks == ["closed"]


def test_lockstep_is_deterministic_and_the_seed_perturbs() -> None:
    def run(seed: int) -> tuple[float, ...]:
        robot = _robot(seed=seed)
        alpha = np.array([40, -40, 40, -40, 40]) * DEG
        return _settle(robot, *kin.cable_lengths(alpha, GEO), seconds=0.5).world.com_m

    assert run(1) == run(1)
    assert run(1) != run(2)


class _Clock:
    def __init__(self) -> None:
        self.now = 50.0

    def __call__(self) -> float:
        return self.now


def test_real_time_follows_the_clock_and_drops_a_long_lag() -> None:
    clock = _Clock()
    robot = SimRobot(CFG, clock=clock, speed=2.0)
    robot.connect()
    clock.now += 0.05
    assert robot.read().world.sim_time_s == pytest.approx(0.1, abs=0.002)  # 2x the clock
    clock.now += 1.0  # 2 s of physics due: at most 0.25 s is stepped, the rest is dropped
    assert robot.read().world.sim_time_s == pytest.approx(0.35, abs=0.002)
    assert robot.lag_dropped_s == pytest.approx(1.75, abs=0.002)
    clock.now += 0.05
    assert robot.read().world.sim_time_s == pytest.approx(0.45, abs=0.002)


def test_import_without_mujoco_gives_the_install_message() -> None:
    # A None entry in sys.modules makes `import mujoco` raise ImportError: MuJoCo "not installed".
    code = textwrap.dedent("""
        import sys
        sys.modules["mujoco"] = None
        import hardware, hardware.sim
        from hardware.config import default_config
        assert hardware.sim.SIM_AVAILABLE is False
        try:
            hardware.sim.SimRobot(default_config())
        except ImportError as exc:
            print(exc)
        else:
            raise SystemExit("SimRobot was built without MuJoCo")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == MUJOCO_MISSING
    assert "pip install 'morphing-milr[sim]'" in MUJOCO_MISSING


def test_motor_power_counts_the_work_of_every_step_and_nothing_while_still() -> None:
    robot = _robot()
    straight = kin.cable_lengths(np.zeros(GEO.n_joints), GEO)
    still = [_settle(robot, *straight, seconds=DT).world.motor_power_w for _ in range(50)]
    moving = []
    for k in range(round(4.0 / DT)):  # one 0.25 Hz wave of 40 deg on every joint, dragged over the ground
        alpha = np.full(GEO.n_joints, 40 * DEG * math.sin(2 * math.pi * 0.25 * k * DT))
        robot.command(*kin.cable_lengths(alpha, GEO), np.zeros(GEO.n_joints))
        moving.append(robot.read().world.motor_power_w)
    print(f"\nmotor power: still max {max(still):.2e} W, moving mean {np.mean(moving):.3f} W, "
          f"max {max(moving):.3f} W")
    assert max(still) < 1e-3
    # Dragging 1.5 kg against friction 0.6 takes a good fraction of a watt; the spools reach each tick's
    # goal within a step or two, so a power sampled once at the end of the tick would read almost 0.
    assert np.mean(moving) > 0.05
    assert min(moving) >= 0.0
