"""The MJCF model of the physics twin, generated from the robot's geometry and an arena.

The module chain mirrors ``kinematics.forward`` body for body: module 0 (the head) floats on a free joint;
joint i is a "rolling base" body at (l, 0, 0) in module i's frame with a hinge about x (beta_rel_i), and
module i+1 hangs from it at (0, 0, 0) on a hinge about z (alpha_i). Every module frame therefore sits at
its module's head end with x toward the tail, exactly as
``T_(i+1) = T_i Trans(l) Rx(beta_rel_i) Rz(alpha_i)``.

Each joint carries two straight spatial tendons (the cables of paper Eq. 1), from (-Lj, +-Lc, 0) on the
rolling base to (+Lj, +-Lc, 0) on module i+1, right cable on +y; their length is Eq. 1's exactly. A
cable pulls through a one-sided tendon position actuator (see :class:`SimParams` and docs/twin.md).

Plain strings and numbers only; MuJoCo itself is imported by :func:`build_model`, so the module imports
without the ``sim`` extra.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hardware.arenas import FLAT, Arena
from kinematics.geometry import RobotGeometry
from kinematics.locomotion import MODULE_MASS_KG

G_ACCEL = 9.81
"""Gravity of the twin's world, m/s^2. Not kinematics.GRAVITY_M_S2 (9.80665, the report's): the twin's
results and tests were made at 9.81, and its lattice runs are chaotic enough that 0.02 % more gravity
moves a contact-driven sample past a tolerance (tests/test_sim_physics.py Q4)."""


@dataclass(frozen=True)
class SimParams:
    """Every chosen (not measured) constant of the twin; docs/twin.md gives the reason for each value."""

    timestep_s: float = 0.002
    """Physics step, s: five steps per 10 ms controller tick."""
    module_mass_kg: float = MODULE_MASS_KG
    """Mass of one module, kg (paper Table I: 0.25 kg, 1.5 kg for six)."""
    base_mass_kg: float = 0.02
    """Part of a module's mass carried by its rolling base body (the turning housing), kg."""
    cable_stiffness_n_per_m: float = 200_000.0
    """Axial stiffness of a cable between its spool and its anchor, N/m."""
    cable_damping_ns_per_m: float = 200.0
    """Axial damping of a taut cable, N s/m (MuJoCo treats it implicitly)."""
    pretension_n: float = 0.5
    """Tension of a taut cable at its commanded length, N (as the emulator: it reads 0.3 % load)."""
    cable_stall_torque_nm: float = 1.5
    """2XL430-W250 stall torque at 12 V, N m: the largest spool torque before it is back-driven."""
    bend_damping_nms: float = 0.01
    """Viscous damping of a bending joint, N m s/rad (the emulator's value)."""
    bend_stiffness_nm: float = 0.05
    """Passive stiffness of a bending joint toward straight, N m/rad (the emulator's value)."""
    bend_armature: float = 1e-4
    """Added rotational inertia of a bending joint, kg m^2 (numerical stability of the stiff cables)."""
    stop_timeconst_s: float = 0.004
    """Time constant of the +-70 deg bend stop (modules colliding), s: two steps, MuJoCo's stiffest stable
    setting, so a post pushing a joint into its stop overshoots it by a fraction of a degree."""
    roll_stall_torque_nm: float = 0.92
    """XC330-T288 stall torque, N m (at the motor, before the 1:13 worm gear)."""
    roll_kp_nm_per_rad: float = 200.0
    """Stiffness of a rolling base's position servo at its output, N m/rad."""
    roll_kv_nms: float = 3.0
    """Damping of a rolling base's position servo at its output, N m s/rad (about critical)."""
    roll_armature: float = 0.01
    """Reflected inertia of the XC330 and the worm gear at the rolling base's output, kg m^2."""
    roll_kt_nm_per_a: float = 1.0
    """XC330 torque constant used to turn its torque into Present Current, N m/A."""
    ground_friction_scale: float = 1.0
    """Factor on the arena's ground friction (the seed's jitter)."""
    solver_iterations: int = 50
    """Newton solver iterations per step (it converges in a few)."""
    settle_s: float = 0.1
    """Physics time the start pose settles onto the ground before the clock starts, s."""

    def stall_force_n(self, geometry: RobotGeometry) -> float:
        """Largest cable tension the spool holds, N: stall torque over the spool radius."""
        return self.cable_stall_torque_nm / geometry.pulley_radius_m


DEFAULT_PARAMS = SimParams()


def _f(x: float) -> str:
    return f"{x:.9g}"


def _vec(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def model_xml(geometry: RobotGeometry, arena: Arena = FLAT, *, params: SimParams = DEFAULT_PARAMS) -> str:
    """The MJCF text of the robot on ``arena`` (the start pose is set by the robot, not here)."""
    g, p = geometry, params
    n = g.n_joints
    ell = g.module_length_m
    rad = 0.5 * g.diameter_m
    lc, lj = g.cable_offset_m, g.joint_offset_m
    limit = g.bend_limit_rad
    f_stall = p.stall_force_n(g)
    roll_stall = p.roll_stall_torque_nm * g.roll_gear_ratio
    mu = arena.friction * p.ground_friction_scale
    body_mass = p.module_mass_kg - p.base_mass_kg
    # A thin disc for the rolling base: its own inertia is tiny next to the joint armature.
    base_i = 0.5 * p.base_mass_kg * rad * rad
    lines: list[str] = [
        '<mujoco model="morphing_milr">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(p.timestep_s)}" integrator="implicitfast" cone="elliptic" '
        f'solver="Newton" iterations="{p.solver_iterations}" gravity="0 0 {_f(-G_ACCEL)}">',
        # No automatic reset on a blown-up state: MuJoCo's would put the body back at qpos0 and time at 0
        # without a word (and a world that blows up again at once never reaches a read's target time).
        # The robot sees the bad state and faults instead (SimRobot, "physics diverged").
        '    <flag autoreset="disable"/>',
        '  </option>',
        '  <visual><global offwidth="640" offheight="480"/></visual>',
        "  <worldbody>",
        # Ground and posts take priority, so their friction (not the body's) sets each contact's.
        f'    <geom name="ground" type="plane" size="0 0 0.05" priority="1" condim="3" '
        f'friction="{_vec(mu, 0.005, 0.0001)}" rgba="0.8 0.8 0.75 1"/>',
    ]
    for k, (x, y) in enumerate(arena.posts_xy()):
        lines.append(
            f'    <geom name="post{k}" type="cylinder" pos="{_vec(x, y, 0.5 * arena.height_m)}" '
            f'size="{_vec(arena.radius_m, 0.5 * arena.height_m)}" priority="1" condim="3" '
            f'friction="{_vec(arena.post_friction, 0.005, 0.0001)}" rgba="0.45 0.45 0.5 1"/>'
        )
    indent = "    "
    lines.append(f'{indent}<body name="m0">')
    lines.append(f'{indent}  <freejoint name="root"/>')

    def module(k: int, pad: str) -> None:
        mass = p.module_mass_kg if k == n else body_mass
        lines.append(
            f'{pad}<geom name="g{k}" type="capsule" fromto="{_vec(rad, 0, 0, ell - rad, 0, 0)}" '
            f'size="{_f(rad)}" mass="{_f(mass)}" condim="3" rgba="0.2 0.45 0.8 1"/>'
        )
        lines.append(f'{pad}<site name="centre{k}" pos="{_vec(0.5 * ell, 0, 0)}" size="0.005"/>')

    pad = indent + "  "
    module(0, pad)
    for i in range(n):
        lines.append(f'{pad}<body name="rb{i}" pos="{_vec(ell, 0, 0)}">')
        pad += "  "
        lines.append(f'{pad}<inertial pos="0 0 0" mass="{_f(p.base_mass_kg)}" '
                     f'diaginertia="{_vec(base_i, 0.5 * base_i, 0.5 * base_i)}"/>')
        lines.append(f'{pad}<joint name="roll{i}" type="hinge" axis="1 0 0" '
                     f'armature="{_f(p.roll_armature)}"/>')
        lines.append(f'{pad}<site name="c{i}l_a" pos="{_vec(-lj, -lc, 0)}" size="0.003"/>')
        lines.append(f'{pad}<site name="c{i}r_a" pos="{_vec(-lj, lc, 0)}" size="0.003"/>')
        lines.append(f'{pad}<body name="m{i + 1}" pos="0 0 0">')
        pad += "  "
        lines.append(
            f'{pad}<joint name="bend{i}" type="hinge" axis="0 0 1" range="{_vec(-limit, limit)}" '
            f'damping="{_f(p.bend_damping_nms)}" stiffness="{_f(p.bend_stiffness_nm)}" '
            f'armature="{_f(p.bend_armature)}" solreflimit="{_vec(p.stop_timeconst_s, 1.0)}" '
            f'solimplimit="0.99 0.999 0.001"/>'
        )
        module(i + 1, pad)
        lines.append(f'{pad}<site name="c{i}l_b" pos="{_vec(lj, -lc, 0)}" size="0.003"/>')
        lines.append(f'{pad}<site name="c{i}r_b" pos="{_vec(lj, lc, 0)}" size="0.003"/>')
    for _ in range(2 * n):
        pad = pad[:-2]
        lines.append(f"{pad}</body>")
    lines.append(f"{indent}</body>")
    lines.append("  </worldbody>")
    # Neighbouring modules overlap at their joint by design; MuJoCo only skips parent-child pairs, and the
    # rolling base sits between them. Modules further apart still collide, as on the robot.
    lines.append("  <contact>")
    for i in range(n):
        lines.append(f'    <exclude body1="m{i}" body2="m{i + 1}"/>')
        lines.append(f'    <exclude body1="m{i}" body2="rb{i}"/>')
    lines.append("  </contact>")
    lines.append("  <tendon>")
    for i in range(n):
        for side in ("l", "r"):
            lines.append(f'    <spatial name="c{i}{side}" width="0.001">'
                         f'<site site="c{i}{side}_a"/><site site="c{i}{side}_b"/></spatial>')
    lines.append("  </tendon>")
    lines.append("  <actuator>")
    # Cables first (left, right per joint), then the rolling bases: the robot indexes them so.
    k_c, c_c = p.cable_stiffness_n_per_m, p.cable_damping_ns_per_m
    for i in range(n):
        for side in ("l", "r"):
            # One-sided: force = k (rest - length) - c velocity, clipped to [-F_stall, 0] (a cable only pulls,
            # and no harder than its spool's stall torque allows).
            lines.append(
                f'    <position name="spool{i}{side}" tendon="c{i}{side}" kp="{_f(k_c)}" kv="{_f(c_c)}" '
                f'forcerange="{_vec(-f_stall, 0)}"/>'
            )
    for i in range(n):
        lines.append(
            f'    <position name="base{i}" joint="roll{i}" kp="{_f(p.roll_kp_nm_per_rad)}" '
            f'kv="{_f(p.roll_kv_nms)}" forcerange="{_vec(-roll_stall, roll_stall)}"/>'
        )
    lines.append("  </actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class ModelIndex:
    """Where each part of the robot lives in the compiled model's arrays."""

    root_qpos: int
    """qpos address of the free joint (3 position + 4 quaternion)."""
    root_qvel: int
    """qvel address of the free joint (6)."""
    roll_qpos: tuple[int, ...]
    roll_qvel: tuple[int, ...]
    bend_qpos: tuple[int, ...]
    bend_qvel: tuple[int, ...]
    module_bodies: tuple[int, ...]
    """Body id of each module, head first."""
    centre_sites: tuple[int, ...]
    """Site id of each module's centre."""
    tendons_left: tuple[int, ...]
    tendons_right: tuple[int, ...]
    spools_left: tuple[int, ...]
    """Actuator id of each joint's left spool."""
    spools_right: tuple[int, ...]
    bases: tuple[int, ...]
    """Actuator id of each rolling base."""


def model_index(model: Any, n_joints: int) -> ModelIndex:
    """Look up every address :class:`SimRobot` needs by name."""
    mj = _mujoco()

    def jid(name: str) -> int:
        return int(mj.mj_name2id(model, mj.mjtObj.mjOBJ_JOINT, name))

    def oid(kind: Any, name: str) -> int:
        out = int(mj.mj_name2id(model, kind, name))
        if out < 0:
            raise KeyError(f"the twin's model has no {name!r}")
        return out

    act, ten, body, site = (mj.mjtObj.mjOBJ_ACTUATOR, mj.mjtObj.mjOBJ_TENDON, mj.mjtObj.mjOBJ_BODY,
                            mj.mjtObj.mjOBJ_SITE)
    joints = range(n_joints)
    root = jid("root")
    return ModelIndex(
        root_qpos=int(model.jnt_qposadr[root]),
        root_qvel=int(model.jnt_dofadr[root]),
        roll_qpos=tuple(int(model.jnt_qposadr[jid(f"roll{i}")]) for i in joints),
        roll_qvel=tuple(int(model.jnt_dofadr[jid(f"roll{i}")]) for i in joints),
        bend_qpos=tuple(int(model.jnt_qposadr[jid(f"bend{i}")]) for i in joints),
        bend_qvel=tuple(int(model.jnt_dofadr[jid(f"bend{i}")]) for i in joints),
        module_bodies=tuple(oid(body, f"m{k}") for k in range(n_joints + 1)),
        centre_sites=tuple(oid(site, f"centre{k}") for k in range(n_joints + 1)),
        tendons_left=tuple(oid(ten, f"c{i}l") for i in joints),
        tendons_right=tuple(oid(ten, f"c{i}r") for i in joints),
        spools_left=tuple(oid(act, f"spool{i}l") for i in joints),
        spools_right=tuple(oid(act, f"spool{i}r") for i in joints),
        bases=tuple(oid(act, f"base{i}") for i in joints),
    )


def _mujoco() -> Any:
    from hardware.sim import require_mujoco

    return require_mujoco()


def build_model(geometry: RobotGeometry, arena: Arena = FLAT, *, params: SimParams = DEFAULT_PARAMS) -> Any:
    """Compile the twin's model (a ``mujoco.MjModel``)."""
    return _mujoco().MjModel.from_xml_string(model_xml(geometry, arena, params=params))


def start_height_m(geometry: RobotGeometry) -> float:
    """Height of the body axis when the straight body rests on the ground, m."""
    return 0.5 * geometry.diameter_m


def yaw_quat_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    """Unit quaternion of a turn by ``yaw_rad`` about world z."""
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))
