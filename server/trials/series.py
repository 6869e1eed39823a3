"""A recorded trial as per-tick numpy arrays in SI, and its gait segments.

The input is what the recorder stores for every tick: ``server.core.state.user_dict(state)``, the JSON of
``GET /api/state`` (degrees, unit in every key). Angles here are radians.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

import kinematics as kin
from server.core.bounds import GAIT_OPTIONS, PARAM_BOUNDS

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

_DEG = math.pi / 180.0

SETTLE_CYCLES = 0.25
"""Share of a wave cycle dropped at the start of each segment (see :meth:`TrialSeries.segments`)."""
SETTLE_S = 0.5
"""Seconds dropped at the start of a segment with no wave period (twisting, omega = 0)."""


def gait_from_user(gait: Mapping[str, Any]) -> kin.GaitParams:
    """The SI gait of a state's ``gait`` dict (user units, the bounds table's names)."""
    try:
        values: dict[str, Any] = {"name": gait["name"]}
        for b in PARAM_BOUNDS.values():
            v = gait[b.field]
            values[b.attr] = b.to_si(v)
        for k in GAIT_OPTIONS:
            values[k] = bool(gait.get(k, False))
    except KeyError as exc:
        raise ValueError(f"gait is missing the field {exc.args[0]!r}: got keys {sorted(gait)}") from None
    return kin.GaitParams(**values)


def _frozen(a: npt.ArrayLike, dtype: Any) -> Any:
    arr = np.array(a, dtype=dtype)
    arr.flags.writeable = False
    return arr


def _angles(values: Any, n: int, what: str, tick: Any) -> list[float]:
    """Degrees (None for unknown) -> radians (NaN); a missing list is all NaN."""
    if values is None:
        return [math.nan] * n
    if len(values) != n:
        raise ValueError(f"tick {tick}: joints.{what} has {len(values)} entries, expected {n}")
    return [math.nan if v is None else float(v) * _DEG for v in values]


def _key(value: Mapping[str, Any]) -> str:
    return repr(sorted(value.items()))


@dataclass(frozen=True)
class Segment:
    """One gait segment: a maximal run of ticks where the body runs one target gait steadily."""

    index: int
    """Position among the trial's segments, from 0."""
    start: int
    """First tick of the run (an index into the series' arrays)."""
    settled: int
    """First tick the checks use: ``start`` plus the settling time."""
    stop: int
    """One past the last tick of the run."""
    gait: Mapping[str, Any]
    """The target gait, user units (the state's ``gait``)."""
    params: kin.GaitParams
    """The same gait in SI."""
    morphology: Mapping[str, Any]
    """The planes it ran in: ``{"name", "beta_deg"}``."""


def json_number(x: float | None, digits: int = 4) -> float | None:
    """A number for the report's JSON, rounded (NaN and inf are not JSON: None; + 0.0: no "-0")."""
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits) + 0.0


@dataclass(frozen=True, eq=False)
class WorldSeries:
    """Per-tick ground truth of a physics backend (the states' ``world``), SI; NaN on a tick without it."""

    present: BoolArray
    """Whether the tick carried ground truth."""
    sim_time: FloatArray
    """Physics time, s."""
    com: FloatArray
    """Centre of mass, (T, 3), metres."""
    modules: FloatArray
    """Module centres, head first, (T, N+1, 3), metres."""
    head_origin: FloatArray
    """Origin of the head module's frame (its head end), (T, 3), metres."""
    heading: FloatArray
    """Direction of the body's mean axis (tail to head) from +x toward +y, rad."""
    alpha_true: FloatArray
    """True bend of each joint, (T, N), rad."""
    beta_true: FloatArray
    """True absolute bending plane of each joint, (T, N), rad."""
    motor_power: FloatArray
    """Positive mechanical power of all motors, W."""


def _vector(values: Any, size: int, what: str, tick: Any) -> list[float]:
    if values is None or len(values) != size:
        got = "null" if values is None else f"{len(values)} entries"
        raise ValueError(f"tick {tick}: world.{what} has {got}, expected {size}")
    return [math.nan if v is None else float(v) for v in values]


def _world_row(world: Mapping[str, Any] | None, n: int, tick: Any) -> dict[str, Any]:
    """One tick's ground truth in SI (all NaN without it). Raises ValueError naming a missing field."""
    if world is None:
        return {"present": False, "sim_time": math.nan, "com": [math.nan] * 3,
                "modules": [[math.nan] * 3] * (n + 1), "head_origin": [math.nan] * 3, "heading": math.nan,
                "alpha_true": [math.nan] * n, "beta_true": [math.nan] * n, "motor_power": math.nan}
    try:
        modules = world["modules_m"]
        if len(modules) != n + 1:
            raise ValueError(f"tick {tick}: world.modules_m has {len(modules)} entries, expected {n + 1}")
        return {
            "present": True, "sim_time": float(world["sim_time_s"]),
            "com": _vector(world["com_m"], 3, "com_m", tick),
            "modules": [_vector(m, 3, "modules_m", tick) for m in modules],
            "head_origin": _vector(world["head_origin_m"], 3, "head_origin_m", tick),
            "heading": float(world["heading_deg"]) * _DEG,
            "alpha_true": _angles(world["alpha_true_deg"] or None, n, "world.alpha_true_deg", tick),
            "beta_true": _angles(world["beta_true_deg"] or None, n, "world.beta_true_deg", tick),
            "motor_power": float(world["motor_power_w"]),
        }
    except KeyError as exc:
        raise ValueError(f"tick {tick}: the state's world has no field {exc.args[0]!r}") from None


def _world_series(rows: list[dict[str, Any]]) -> WorldSeries:
    def col(k: str, dtype: Any = np.float64) -> Any:
        return _frozen([r[k] for r in rows], dtype)

    return WorldSeries(present=col("present", np.bool_), sim_time=col("sim_time"), com=col("com"),
                       modules=col("modules"), head_origin=col("head_origin"), heading=col("heading"),
                       alpha_true=col("alpha_true"), beta_true=col("beta_true"),
                       motor_power=col("motor_power"))


@dataclass(frozen=True, eq=False)
class TrialSeries:
    """Per-tick arrays (SI) of a recorded trial, in recording order. Per-joint arrays have shape (T, N)."""

    t: FloatArray
    """Gait-loop time, s."""
    tick: IntArray
    """Tick index."""
    motion: npt.NDArray[np.str_]
    """idle, running, transitioning or stopping."""
    safety: npt.NDArray[np.str_]
    """ok, estop or fault."""
    alpha_cmd: FloatArray
    """Commanded bend, rad."""
    alpha_meas: FloatArray
    """Measured bend, rad; NaN where the state had null (not observable) or no reading yet."""
    observable: BoolArray
    """Whether the joint's bend was known from a taut cable."""
    beta_cmd: FloatArray
    """Commanded absolute plane, rad."""
    beta_meas: FloatArray
    """Measured absolute plane, rad; NaN before the first reading."""
    envelope: FloatArray
    """Start/stop ramp, 0..1."""
    measured_fresh: BoolArray
    """Whether this tick's read succeeded (else the measured values are an older read's)."""
    gait_id: IntArray
    """Index of each tick's target gait in ``gaits``."""
    effective_id: IntArray
    """Index of each tick's effective gait (slewed, ramped) in ``gaits``."""
    gaits: tuple[Mapping[str, Any], ...]
    """The distinct gait dicts seen (user units), target and effective alike."""
    morph_beta: FloatArray
    """The morphology's absolute planes, rad."""
    morph_name: npt.NDArray[np.str_]
    """The morphology's name."""
    transition: BoolArray
    """Whether a morphology transition was in progress."""
    alpha_meas_lo: FloatArray
    """Smallest bend the two cable readings allow, rad; NaN where the state had none."""
    alpha_meas_hi: FloatArray
    """Largest bend the two cable readings allow, rad; NaN where the state had none."""
    world: WorldSeries | None = None
    """Ground truth of a physics backend; None when no state carried any (the robot, the emulator)."""
    arena: Mapping[str, Any] | None = None
    """The physics backend's arena (the first state's that has one, user dict of ``hardware.arenas.Arena``),
    or None."""

    @classmethod
    def from_states(cls, states: Iterable[Mapping[str, Any]]) -> TrialSeries:
        """Build the arrays from recorded state dicts (``user_dict(state)``), in order. Raises ValueError
        naming the tick and the field when a state lacks a field or a per-joint list has the wrong length.
        No states give an empty series (no ticks, no joints)."""
        cols: dict[str, list[Any]] = {k: [] for k in (
            "t", "tick", "motion", "safety", "alpha_cmd", "alpha_meas", "observable", "beta_cmd", "beta_meas",
            "envelope", "fresh", "gait", "eff", "morph_beta", "morph_name", "transition", "alpha_lo",
            "alpha_hi")}
        # (tick, world) per state; turned into arrays only if some state has ground truth, so a recording
        # from the robot or the emulator pays nothing for it
        worlds: list[tuple[Any, Mapping[str, Any] | None]] = []
        arena: Mapping[str, Any] | None = None
        gaits: dict[str, int] = {}
        gait_list: list[Mapping[str, Any]] = []

        def gait_index(g: Mapping[str, Any]) -> int:
            k = _key(g)
            if k not in gaits:
                gaits[k] = len(gait_list)
                gait_list.append(dict(g))
            return gaits[k]

        n: int | None = None
        for s in states:
            tick = s.get("tick")
            try:
                j = s["joints"]
                cmd = j["alpha_cmd_deg"]
                n = len(cmd) if n is None else n
                cols["t"].append(float(s["t"]))
                cols["tick"].append(int(s["tick"]))
                cols["motion"].append(str(s["motion"]))
                cols["safety"].append(str(s["safety"]))
                cols["alpha_cmd"].append(_angles(cmd, n, "alpha_cmd_deg", tick))
                cols["alpha_meas"].append(_angles(j.get("alpha_meas_deg"), n, "alpha_meas_deg", tick))
                obs = j.get("observable")
                cols["observable"].append([False] * n if obs is None else [bool(o) for o in obs])
                if len(cols["observable"][-1]) != n:
                    raise ValueError(f"tick {tick}: joints.observable has {len(obs)} entries, expected {n}")
                cols["beta_cmd"].append(_angles(j["beta_cmd_deg"], n, "beta_cmd_deg", tick))
                cols["beta_meas"].append(_angles(j.get("beta_meas_deg"), n, "beta_meas_deg", tick))
                cols["envelope"].append(float(s["envelope"]))
                cols["fresh"].append(bool(j.get("measured_fresh", False)))
                cols["gait"].append(gait_index(s["gait"]))
                cols["eff"].append(gait_index(s["gait_effective"]))
                morph = s["morphology"]
                cols["morph_beta"].append(_angles(morph["beta_deg"], n, "morphology.beta_deg", tick))
                cols["morph_name"].append(str(s["morphology"]["name"]))
                cols["transition"].append(s.get("transition") is not None)
                cols["alpha_lo"].append(_angles(j.get("alpha_meas_lo_deg"), n, "alpha_meas_lo_deg", tick))
                cols["alpha_hi"].append(_angles(j.get("alpha_meas_hi_deg"), n, "alpha_meas_hi_deg", tick))
                worlds.append((tick, s.get("world")))
                if arena is None and s.get("arena") is not None:
                    arena = dict(s["arena"])
            except KeyError as exc:
                raise ValueError(f"tick {tick}: the state has no field {exc.args[0]!r}") from None
        n = n or 0
        arrays: dict[str, npt.ArrayLike] = dict(cols)
        for k in ("alpha_cmd", "alpha_meas", "observable", "beta_cmd", "beta_meas", "morph_beta", "alpha_lo",
                  "alpha_hi"):
            if not cols[k]:
                arrays[k] = np.zeros((0, n))  # an empty recording: shape (0, 0), no ticks and no joints
        return cls(
            t=_frozen(arrays["t"], np.float64),
            tick=_frozen(arrays["tick"], np.int64),
            motion=_frozen(arrays["motion"], np.str_),
            safety=_frozen(arrays["safety"], np.str_),
            alpha_cmd=_frozen(arrays["alpha_cmd"], np.float64),
            alpha_meas=_frozen(arrays["alpha_meas"], np.float64),
            observable=_frozen(arrays["observable"], np.bool_),
            beta_cmd=_frozen(arrays["beta_cmd"], np.float64),
            beta_meas=_frozen(arrays["beta_meas"], np.float64),
            envelope=_frozen(arrays["envelope"], np.float64),
            measured_fresh=_frozen(arrays["fresh"], np.bool_),
            gait_id=_frozen(arrays["gait"], np.int64),
            effective_id=_frozen(arrays["eff"], np.int64),
            gaits=tuple(gait_list),
            morph_beta=_frozen(arrays["morph_beta"], np.float64),
            morph_name=_frozen(arrays["morph_name"], np.str_),
            transition=_frozen(arrays["transition"], np.bool_),
            alpha_meas_lo=_frozen(arrays["alpha_lo"], np.float64),
            alpha_meas_hi=_frozen(arrays["alpha_hi"], np.float64),
            world=(_world_series([_world_row(w, n, k) for k, w in worlds])
                   if any(w is not None for _, w in worlds) else None),
            arena=arena,
        )

    @property
    def n_joints(self) -> int:
        return int(self.alpha_cmd.shape[1])

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def alpha_observed(self) -> FloatArray:
        """The measured bend that counts, rad: NaN where the joint was not observable or the read stale."""
        ok = self.observable & self.measured_fresh[:, None] & np.isfinite(self.alpha_meas)
        return np.where(ok, self.alpha_meas, np.nan)

    def beta_observed(self) -> FloatArray:
        """The measured planes that count, rad: NaN where the read was stale."""
        return np.where(self.measured_fresh[:, None], self.beta_meas, np.nan)

    def steady(self) -> BoolArray:
        """Ticks where the body runs its target gait steadily: running, safety ok, no transition, the
        start ramp done (envelope 1) and the slew finished (effective gait = target)."""
        return (
            (self.motion == "running")
            & (self.safety == "ok")
            & ~self.transition
            & (self.envelope >= 1.0 - 1e-9)
            & (self.gait_id == self.effective_id)
        )

    def segments(
        self, *, settle_cycles: float = SETTLE_CYCLES, settle_s: float = SETTLE_S
    ) -> tuple[Segment, ...]:
        """The gait segments: maximal runs of :meth:`steady` ticks with one target gait and one morphology.

        The body follows the command with a delay (the spools' tracking lag), so the first instants of a run
        still show the ramp or the slew before it. The checks skip the first ``settle_cycles`` of a wave
        period (``settle_s`` for twisting or omega = 0): ``Segment.settled``.
        """
        if not (settle_cycles >= 0 and settle_s >= 0):
            raise ValueError(f"settle_cycles and settle_s must be >= 0, got {settle_cycles!r}, {settle_s!r}")
        steady = self.steady()
        morph = [f"{name}|{np.round(b, 9).tolist()}" for name, b in zip(self.morph_name, self.morph_beta,
                                                                          strict=True)]
        out: list[Segment] = []
        i, total = 0, len(self)
        while i < total:
            if not steady[i]:
                i += 1
                continue
            j = i + 1
            while j < total and steady[j] and self.gait_id[j] == self.gait_id[i] and morph[j] == morph[i]:
                j += 1
            gait = self.gaits[int(self.gait_id[i])]
            params = gait_from_user(gait)
            periodic = kin.get_gait(params.name).wave and params.omega != 0  # Gait.wave: cycles to settle in
            wait = settle_cycles / abs(params.omega) if periodic else settle_s
            settled = int(np.searchsorted(self.t[i:j], self.t[i] + wait - 1e-9)) + i
            out.append(Segment(
                index=len(out), start=i, settled=settled, stop=j, gait=gait, params=params,
                morphology={"name": str(self.morph_name[i]),
                            "beta_deg": [round(math.degrees(b), 6) for b in self.morph_beta[i]]},
            ))
            i = j
        return tuple(out)
