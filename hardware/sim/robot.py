"""SimRobot: the MuJoCo twin behind :class:`hardware.interface.Robot`, with the semantics of MilrRobot.

The servos are modelled where the physics cannot see them: each spool is a position servo whose
position (the cable length its encoder reads) moves toward its goal at no more than the 2XL430's
no-load speed, and each rolling base's reference moves toward its goal at the XC330's speed over the
1:13 gear. A cable pulls the joint through a one-sided tendon actuator whose rest length is the spool's
length less the pretension stretch; when the cable pulls harder than the spool's stall torque allows,
the spool is back-driven (it pays out, and its encoder reads the longer cable). E-stopped, a spool is
limp: it pulls nothing and turns only when a taut cable drags it round.

Every call takes bounded time: a read steps at most :data:`MAX_STEPS_PER_READ` physics steps (the loop
counts steps, never waits for a time to come round), settling is a fixed count, and a world that blew up
(non-finite or absurd state, or a MuJoCo instability warning) is a :class:`SimDivergedError` at once and
at every read after it, until ``reconnect()`` or ``set_arena()`` builds a clean one. MuJoCo's automatic
reset is off (hardware/sim/model.py): it used to put a blown-up body back at its model pose with time 0,
and a world that blew up again on the next step never reached the read's target time, so the gait thread
stepped for ever.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hardware.arenas import FLAT, Arena
from hardware.config import RobotConfig
from hardware.control_table import TICKS_PER_REV
from hardware.errors import PortLostError
from hardware.interface import FloatArray, MeasuredState, MotorStatus, WorldTruth
from hardware.sim import require_mujoco
from hardware.sim.divergence import SimDivergedError, blown_up, dof_names, route_mujoco_warnings, why
from hardware.sim.model import DEFAULT_PARAMS, SimParams, build_model, model_index, start_height_m
from kinematics.cables import cable_lengths
from kinematics.motors import MOTOR_MAX_SPEED_RAD_S

MAX_CATCH_UP_S = 0.25
"""Most physics time one read() steps in real-time mode, s; the rest is dropped (``lag_dropped_s``)."""
MAX_LOCKSTEP_S = 1.0
"""Longest physics time one lockstep read() may advance, s: the loop's period at its lowest rate (1 Hz)."""
MAX_STEPS_PER_READ = 500
"""Most physics steps one read() takes, whatever the time base asks (1 s of physics at the 2 ms step; a
real-time read takes at most 125, a 100 Hz lockstep read 5). At about 0.1 ms a step (0.6 ms a tick in a
2500-post lattice, measured) a read is bounded by some 50 ms."""
MAX_SETTLE_STEPS = 500
"""Most physics steps the start pose settles for (``SimParams.settle_s`` is 0.1 s: 50 steps)."""
INTERRUPT_EVERY_STEPS = 5
"""A read calls its interrupt hook (the gait loop's e-stop check) every this many steps: an e-stop that
arrives during a long catch-up waits for 10 ms of physics, not the whole read."""
SEED_YAW_DEG = 0.5
"""A seed turns the start pose by up to this about z, degrees (seeds differ, each stays deterministic)."""
SEED_FRICTION_JITTER = 0.02
"""... and scales the ground friction by up to 1 +- this."""

MOTOR_TEMPERATURE_C = 32.0
"""Present Temperature every simulated motor reports, degrees C (plausible and constant)."""
SUPPLY_VOLTAGE_V = 12.0
"""Present Input Voltage every simulated motor reports, V (paper Table I: 12 V)."""

_LIMP_SLACK_M = 1.0
"""Rest length added to a limp cable: far longer than the body, so it never pulls."""


class SimRobot:
    """The physics twin behind :class:`hardware.interface.Robot` (see the module docstring)."""

    def __init__(
        self,
        config: RobotConfig,
        *,
        arena: Arena = FLAT,
        speed: float = 1.0,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        lockstep_s: float | None = None,
        params: SimParams = DEFAULT_PARAMS,
    ) -> None:
        if isinstance(speed, bool) or not (isinstance(speed, int | float) and math.isfinite(speed)
                                           and speed > 0):
            raise ValueError(f"speed must be a finite number > 0, got {speed!r}")
        if lockstep_s is not None and not (isinstance(lockstep_s, int | float) and not isinstance(
                lockstep_s, bool) and 0 < lockstep_s <= MAX_LOCKSTEP_S):
            raise ValueError(f"lockstep_s must be a number in (0, {MAX_LOCKSTEP_S:g}] s (the loop's period "
                             f"at 1 Hz or faster) or None, got {lockstep_s!r}")
        if not 0 < params.timestep_s <= 0.01:
            raise ValueError(f"params.timestep_s must be in (0, 0.01] s (one 100 Hz tick at most), got "
                             f"{params.timestep_s!r}")
        self._mj = require_mujoco()
        route_mujoco_warnings(self._mj)
        self.config = config
        self.geometry = config.geometry
        self.n_joints = config.n_joints
        self.speed = float(speed)
        self.seed = int(seed)
        self.clock = clock
        self.lockstep_s = lockstep_s
        self.params = params
        self.connected = False
        """True between connect() and close()."""
        self.ignored_commands = 0
        """command() calls made while e-stopped (they move nothing)."""
        self.lag_dropped_s = 0.0
        """Physics time skipped because a read() came more than MAX_CATCH_UP_S late, s (real-time mode)."""
        self.on_close: list[Callable[[], None]] = []
        """Callables run by close() (as on MilrRobot)."""
        self.emulator: object | None = None
        """Always None: there is no bus emulator behind the twin."""
        self._estopped = False
        self._diverged: tuple[str, str] | None = None  # (message, attempted) of the blow-up
        self._between: Callable[[], None] | None = None  # see interrupt_with
        rng = np.random.default_rng(self.seed)
        self._yaw0 = math.radians(SEED_YAW_DEG) * float(rng.uniform(-1.0, 1.0))
        self._friction_scale = 1.0 + SEED_FRICTION_JITTER * float(rng.uniform(-1.0, 1.0))
        g = self.geometry
        self._straight_m = float(cable_lengths(0.0, g)[0])
        self._tick_m = 2.0 * math.pi / TICKS_PER_REV * g.pulley_radius_m
        self._roll_tick = 2.0 * math.pi / (TICKS_PER_REV * g.roll_gear_ratio)
        cable_model = config.model_of(config.cable_left_ids[0]).name
        roll_model = config.model_of(config.roll_ids[0]).name
        self._spool_speed_m_s = MOTOR_MAX_SPEED_RAD_S.get(cable_model, MOTOR_MAX_SPEED_RAD_S["2XL430-W250"]) \
            * g.pulley_radius_m
        self._roll_speed = MOTOR_MAX_SPEED_RAD_S.get(roll_model, MOTOR_MAX_SPEED_RAD_S["XC330-T288"]) \
            / g.roll_gear_ratio
        self._f_stall = params.stall_force_n(g)
        self._k = params.cable_stiffness_n_per_m
        self._pre_m = params.pretension_n / self._k
        self._motors = tuple(
            MotorStatus(motor_id=mid, model=config.model_of(mid).name, temperature_c=MOTOR_TEMPERATURE_C,
                        voltage_v=SUPPLY_VOLTAGE_V)
            for mid in config.all_ids
        )
        self._arena = arena
        self.model: Any = None
        """The compiled ``mujoco.MjModel`` (rebuilt by set_arena)."""
        self.data: Any = None
        """The ``mujoco.MjData`` (None until connect())."""
        self._build(arena)

    # --- properties --------------------------------------------------------------------------------
    @property
    def estopped(self) -> bool:
        """True from estop() until enable(): commands are ignored (and counted) meanwhile."""
        return self._estopped

    @property
    def arena(self) -> Arena:
        """The arena the model was built on."""
        return self._arena

    @property
    def diverged(self) -> str | None:
        """Why the physics blew up, or None: every read raises until reconnect() or set_arena()."""
        return None if self._diverged is None else self._diverged[0]

    @property
    def sim_time_s(self) -> float:
        """Physics time since the model was built (0 before connect()), s."""
        return 0.0 if self.data is None else float(self.data.time)

    # --- the model ---------------------------------------------------------------------------------
    def _check_clear(self, arena: Arena) -> None:
        """Refuse an arena with a post on the straight start pose (the body would start inside it)."""
        g = self.geometry
        clear = 0.5 * g.diameter_m + arena.radius_m
        for k, (x, y) in enumerate(arena.posts_xy()):
            # Distance from the post's axis to the body's axis, the segment x in [-body length, 0] at y = 0.
            dx = x - min(max(x, -g.body_length_m), 0.0)
            if math.hypot(dx, y) < clear:
                raise ValueError(f"arena: post {k} at ({x:g}, {y:g}) m stands on the robot's start pose (the "
                                 f"straight body on y = 0 from x = {-g.body_length_m:g} to 0 m); move the "
                                 f"columns off y = 0 (an even number of columns) or the rows ahead of x = 0")

    def _build(self, arena: Arena) -> None:
        self._check_clear(arena)
        p = self.params
        params = dataclasses.replace(p, ground_friction_scale=p.ground_friction_scale * self._friction_scale)
        self.model = build_model(self.geometry, arena, params=params)
        n = self.n_joints
        self._idx = idx = model_index(self.model, n)
        # The cables are tendons and actuators 0 .. 2N-1 (left, right per joint): one contiguous slice.
        inter = tuple(x for pair in zip(idx.tendons_left, idx.tendons_right, strict=True) for x in pair)
        acts = tuple(x for pair in zip(idx.spools_left, idx.spools_right, strict=True) for x in pair)
        cables = tuple(range(2 * n))
        if inter != cables or acts != cables or idx.bases != tuple(range(2 * n, 3 * n)):
            raise RuntimeError("the twin's model lists its cables out of order")
        self._roll_q = np.array(idx.roll_qpos)
        self._roll_v = np.array(idx.roll_qvel)
        self._bend_q = np.array(idx.bend_qpos)
        self._sites = np.array(idx.centre_sites)
        self._dof_names = dof_names(self._mj, self.model)
        self.data = None
        self._diverged = None

    def _reset_pose(self) -> None:
        """Straight at the start pose, head end at the origin, tail toward -x, resting on the ground."""
        mj = self._mj
        self.data = d = mj.MjData(self.model)
        n = self.n_joints
        q = self._idx.root_qpos
        # The head frame's x points to the tail: a half turn about z (plus the seed's small yaw).
        yaw = math.pi + self._yaw0
        d.qpos[q:q + 3] = (0.0, 0.0, start_height_m(self.geometry))
        d.qpos[q + 3:q + 7] = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        straight = self._straight_m
        self._spool = np.full(2 * n, straight)
        self._spool_prev = self._spool.copy()
        self._work_j = self._work_s = 0.0
        self._goal = np.full(2 * n, straight)
        self._roll_ref = np.zeros(n)
        self._roll_goal = np.zeros(n)
        self._diverged = None
        mj.mj_forward(self.model, d)
        self._apply_controls()
        # Let the body settle into its ground contacts (a fixed count of steps), then start the clock at 0.
        for _ in range(min(round(self.params.settle_s / self.model.opt.timestep), MAX_SETTLE_STEPS)):
            self._step()
            if blown_up(self.data):
                break
        self._check_diverged("settle the start pose")
        d.time = 0.0
        self._work_j = self._work_s = 0.0
        self._target_s = 0.0
        self.lag_dropped_s = 0.0
        self._t0 = self.clock()

    def _apply_controls(self) -> None:
        d = self.data
        n2 = 2 * self.n_joints
        if self._estopped:
            d.ctrl[:n2] = self._spool + _LIMP_SLACK_M
        else:
            d.ctrl[:n2] = self._spool - self._pre_m
        d.ctrl[n2:] = self._roll_ref

    def _step(self) -> None:
        """One physics step with the servos moved first (the spools and the roll references)."""
        d = self.data
        dt = self.model.opt.timestep
        n2 = 2 * self.n_joints
        spool = self._spool
        self._spool_prev[:] = spool
        length = d.ten_length[:n2]
        if self._estopped:
            # Limp: a slack cable leaves the spool where it is; a taut one drags it round.
            np.maximum(spool, length, out=spool)
        else:
            vmax = self._spool_speed_m_s * dt
            spool += np.clip(self._goal - spool, -vmax, vmax)
            # Back-driven: past its stall torque a spool pays out until the cable holds only that much.
            np.maximum(spool, length + self._pre_m - self._f_stall / self._k, out=spool)
        rmax = self._roll_speed * dt
        self._roll_ref += np.clip(self._roll_goal - self._roll_ref, -rmax, rmax)
        self._apply_controls()
        self._mj.mj_step(self.model, d)
        # Motor work, step by step: a spool reaches its goal within a step or two of a tick, so a power
        # sampled once per read would almost always see it at rest.
        tension = -d.actuator_force[:n2]
        reel_in = (self._spool_prev - spool) / dt
        power = (float(np.maximum(tension * reel_in, 0.0).sum())
                 + float(np.maximum(d.actuator_force[n2:] * d.qvel[self._roll_v], 0.0).sum()))
        self._work_j += power * dt
        self._work_s += dt

    def _advance(self) -> None:
        """Step the physics up to the time base's present: a counted number of steps, never a wait."""
        d = self.data
        if self.lockstep_s is not None:
            self._target_s += self.lockstep_s
        else:
            target = (self.clock() - self._t0) * self.speed - self.lag_dropped_s
            behind = target - d.time
            if behind > MAX_CATCH_UP_S:
                self.lag_dropped_s += behind - MAX_CATCH_UP_S
                target = d.time + MAX_CATCH_UP_S
            self._target_s = max(self._target_s, target)
        dt = self.model.opt.timestep
        # As many steps as reach the target within half a step (the count a loop on d.time would take).
        due = math.ceil((self._target_s - 0.5 * dt - d.time) / dt)
        between = self._between
        steps = 0 if blown_up(self.data) else min(max(due, 0), MAX_STEPS_PER_READ)
        for k in range(steps):
            if between is not None and k and k % INTERRUPT_EVERY_STEPS == 0:
                between()
            self._step()
            if blown_up(self.data):
                break  # no more steps of a blown-up world: it only gets worse
        self._check_diverged("step the physics")

    def _check_diverged(self, attempted: str) -> None:
        """Raise (and remember) SimDivergedError if the world blew up; the message names where."""
        wrong = why(self._mj, self.model, self.data, self._dof_names)
        if wrong is None:
            return
        self._diverged = (f"physics diverged: {wrong}, at t = {self.data.time:.3f} s of the twin; reconnect "
                          f"to rebuild the world, then reset", attempted)
        raise SimDivergedError(self._diverged[0], attempted=attempted)

    # --- lifecycle ---------------------------------------------------------------------------------
    def connect(self) -> None:
        """Build the data, place the robot straight at the start pose, start the time base."""
        self._reset_pose()
        self.connected = True

    def close(self) -> bool:
        """Stop; safe to call twice. Always True: a simulated torque off cannot fail."""
        self.connected = False
        hooks, self.on_close = self.on_close, []
        for hook in hooks:
            hook()
        return True

    def reconnect(self) -> None:
        """Close and connect again: a clean world (the model recompiled on the same arena, the robot
        straight at the start pose, time 0). The twin's "port" is its world, so this is what recovers a
        diverged one; the e-stop latch is kept, as on MilrRobot."""
        self.connected = False
        self._build(self._arena)
        self.connect()

    def set_arena(self, arena: Arena) -> None:
        """Rebuild the model on ``arena``; the robot starts again at the start pose.

        Refused with ValueError (the old world kept) if a post stands on the start pose; if the new world
        blows up while settling, the old arena is rebuilt (a clean start) and SimDivergedError raised."""
        old = self._arena
        self._build(arena)  # raises (keeping the old model) if a post stands on the start pose
        self._arena = arena
        if not self.connected:
            return
        try:
            self._reset_pose()
        except SimDivergedError:
            self._build(old)
            self._arena = old
            self._reset_pose()
            raise

    # --- motion ------------------------------------------------------------------------------------
    def command(self, cable_left_m: FloatArray, cable_right_m: FloatArray, roll_rel_rad: FloatArray) -> None:
        """Goals of every spool and rolling base. Ignored (counted) while e-stopped."""
        n = self.n_joints
        left = np.asarray(cable_left_m, dtype=np.float64)
        right = np.asarray(cable_right_m, dtype=np.float64)
        roll = np.asarray(roll_rel_rad, dtype=np.float64)
        for name, arr in (("cable_left_m", left), ("cable_right_m", right), ("roll_rel_rad", roll)):
            if arr.shape != (n,):
                raise ValueError(f"{name}: expected {n} values, got shape {arr.shape}")
        if self._estopped:
            self.ignored_commands += 1
            return
        self._goal[0::2] = left
        self._goal[1::2] = right
        self._roll_goal[:] = roll

    def estop(self) -> None:
        """Cable torque off at once: the spools go limp (the worm-geared rolling bases hold)."""
        self._estopped = True
        if self.data is not None:
            self._apply_controls()

    def enable(self) -> None:
        """Hold the present positions and torque every motor on."""
        if self.data is not None:
            self._goal[:] = self._spool
            self._roll_goal[:] = self._roll_ref
        self._estopped = False
        if self.data is not None:
            self._apply_controls()

    def interrupt_with(self, hook: Callable[[], None] | None) -> None:
        """Call ``hook`` every :data:`INTERRUPT_EVERY_STEPS` physics steps of :meth:`read` (on the gait
        thread), so an e-stop acts within 10 ms of physics of a long catch-up read; None: stop."""
        self._between = hook

    def reboot(self, motor_id: int) -> None:
        """A no-op that keeps every position (a simulated motor latches no error)."""
        if motor_id not in self.config.all_ids:
            raise ValueError(
                f"motor_id: {motor_id} is not in the robot's ID plan {list(self.config.all_ids)}"
            )

    # --- sensing -----------------------------------------------------------------------------------
    def read(self) -> MeasuredState:
        """Advance the physics (lockstep or the clock), then every motor's state and the ground truth."""
        if self.data is None or not self.connected:
            raise PortLostError("the physics twin is not connected", attempted="read present state")
        if self._diverged is not None:  # no stepping of a blown-up world: at once, the same fault every time
            raise SimDivergedError(self._diverged[0], attempted=self._diverged[1])
        self._advance()
        mj, m, d = self._mj, self.model, self.data
        n2 = 2 * self.n_joints
        # Positions of bodies and sites for the state after the last step (mj_step leaves them one behind).
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        straight, tick = self._straight_m, self._tick_m
        # Encoder: whole ticks of the spool from the straight length, as MilrRobot decodes them.
        cables = straight - np.round((straight - self._spool) / tick) * tick
        tension = -d.actuator_force[:n2]
        # Present Load counts 0.1 % of stall torque: tension x spool radius / stall torque, in permille.
        permille = 1000.0 * self.geometry.pulley_radius_m / self.params.cable_stall_torque_nm
        load = np.round(tension * permille) / 10.0 + 0.0  # + 0.0: no -0.0 readings
        roll_q = d.qpos[self._roll_q]
        roll = np.round(roll_q / self._roll_tick) * self._roll_tick
        roll_torque = d.actuator_force[n2:]
        current = np.round(roll_torque / (self.geometry.roll_gear_ratio * self.params.roll_kt_nm_per_a), 3)
        return MeasuredState(
            timestamp=self.clock(),
            cable_left_m=tuple(cables[0::2].tolist()),
            cable_right_m=tuple(cables[1::2].tolist()),
            load_left=tuple(load[0::2].tolist()),
            load_right=tuple(load[1::2].tolist()),
            roll_rel_rad=tuple(roll.tolist()),
            roll_current_a=tuple(current.tolist()),
            motors=self._motors,
            world=self._truth(roll_q),
        )

    def _truth(self, roll_q: FloatArray) -> WorldTruth:
        d = self.data
        head = self._idx.module_bodies[0]
        centres = d.site_xpos[self._sites]
        # The mean positive power over the steps since the last read (see _step).
        power = self._work_j / self._work_s if self._work_s > 0 else 0.0
        self._work_j = self._work_s = 0.0
        return WorldTruth(
            sim_time_s=float(d.time),
            com_m=tuple(d.subtree_com[head].tolist()),
            modules_m=tuple(tuple(c) for c in centres.tolist()),
            head_origin_m=tuple(d.xpos[head].tolist()),
            head_quat_wxyz=tuple(d.xquat[head].tolist()),
            heading_rad=body_heading(centres),
            alpha_true_rad=tuple(d.qpos[self._bend_q].tolist()),
            beta_true_rad=tuple(np.cumsum(roll_q).tolist()),
            motor_power_w=power,
        )


def body_heading(centres: FloatArray) -> float:
    """Direction of the body's mean axis in the ground plane, tail to head, rad (from +x toward +y).

    The principal axis of the module centres' ground projection, signed so that it points from the tail
    half toward the head half: a travelling wave does not swing it the way the head module's axis swings.
    """
    xy = np.asarray(centres, dtype=np.float64)[:, :2]
    rel = xy - xy.mean(axis=0)
    cov = rel.T @ rel
    _, vecs = np.linalg.eigh(cov)
    axis = vecs[:, 1]
    half = len(xy) // 2
    toward_head = xy[:half].mean(axis=0) - xy[-half:].mean(axis=0)
    if float(axis @ toward_head) < 0:
        axis = -axis
    return math.atan2(float(axis[1]), float(axis[0]))
