"""One State schema: the field plan (``server.core.state_schema``) and everything derived from it.

Two halves. Today's outputs are unchanged: the CSV columns and rows, the replay's columns, the MCAP
schema and the OpenAPI models still say what the hand-kept lists said before they were derived (the
lists are copied here as the reference). And one edit shows everywhere: a variant of the State with one
new field per level (a tick scalar, a per-joint list) has that field in the OpenAPI model, the MCAP
schema, the CSV columns and rows, and what the replay reads back, without touching anything else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Any

import jsonschema
import pytest

import kinematics as kin
from hardware.arenas import Arena
from server.api.schemas import StateModel, state_model
from server.core import state_schema as ss
from server.core.bounds import PARAM_BOUNDS
from server.core.state import (
    CommandRecord,
    Issue,
    JointsState,
    LeaseState,
    LoopState,
    MorphologyState,
    MotorState,
    State,
    TransitionState,
    WorldState,
    from_user_dict,
    user_dict,
)
from server.scene.replay_player import joint_columns, load_recording
from server.trials import mcapio
from server.trials.channels import state_message
from server.trials.schema import state_schema
from tests.trial_fixtures import write_trial_mcap

pytestmark = pytest.mark.unit

N = 5


def _joints(cls: type[JointsState] = JointsState, **extra: Any) -> JointsState:
    return cls(
        alpha_cmd=(0.1, -0.2, 0.3, 0.0, 0.05), beta_cmd=(0.2,) * N, cable_left_cmd=(0.03,) * N,
        cable_right_cmd=(0.04,) * N, alpha_meas=(0.1, None, 0.2, 0.3, -0.1), alpha_meas_lo=(0.0,) * N,
        alpha_meas_hi=(0.5,) * N, observable=(True, False, True, True, True), beta_meas=(0.2,) * N,
        cable_left_meas=(0.031,) * N, cable_right_meas=(0.041,) * N, load_left=(1.5,) * N,
        load_right=(-2.0,) * N, taut_side=("left", "none", "right", "both", "left"), measured_fresh=True,
        measured_age_s=0.01, cable_left_ids=(1, 2, 3, 4, 5), cable_right_ids=(6, 7, 8, 9, 10),
        roll_ids=(11, 12, 13, 14, 15), **extra)


def _state(cls: type[State] = State, joints: JointsState | None = None, **extra: Any) -> State:
    """A State with every optional part set (world, arena, lease, transition, last command, issues)."""
    gait = kin.GaitParams(name="sidewinding")
    world = WorldState(sim_time_s=1.0, com_m=(0.1, 0.2, 0.0), modules_m=((0.0, 0.0, 0.0),) * (N + 1),
                       head_origin_m=(0.0, 0.0, 0.01), head_quat_wxyz=(1.0, 0.0, 0.0, 0.0), heading=0.5,
                       alpha_true=(0.1,) * N, beta_true=(0.2,) * N, motor_power_w=1.5)
    return cls(
        mode="motion", motion="running", safety="ok", backend="sim", gait=gait,
        gait_effective=kin.GaitParams(name="sidewinding", A_h=math.radians(12.0)),
        morphology=MorphologyState("planar", (0.0,) * N),
        t=1.25, tick=125, joints=joints or _joints(), motors=(MotorState(1, "2XL430-W250", 40.0, 11.9, 0),),
        loop=LoopState(100.0, 99.5, 0.001, 0.002, 0.003, 1, 0.0025),
        faults=(Issue("motor_timeout", "motor 3 timed out", 3),), warnings=(Issue("deadman", "x"),),
        lease=LeaseState("ann", 0.5), transition=TransitionState("home", 0.5, 2.0, (0.1,) * N, True),
        last_command=CommandRecord(7, "SetGait", "api:x", 1.0, 120, 1.01), envelope=0.75, phase_rad=1.0,
        roll_angle_rad=0.2, deadman_s=2.0, world=world, arena=Arena(kind="lattice"), **extra)


# ------------------------------------------------------------------ today's outputs, unchanged

OLD_TICK_COLUMNS = ("time_s", "log_time_ns", "tick", "mode", "motion", "safety", "gait", "morphology",
                    "envelope", "phase_rad", "measured_fresh", *(f"gait_{k}" for k in PARAM_BOUNDS))
"""The hand-kept list of before (``mcapio.TICK_COLUMNS``), copied as the reference."""
OLD_JOINT_COLUMNS = ("alpha_cmd_deg", "alpha_meas_deg", "observable", "beta_cmd_deg", "beta_meas_deg",
                     "cable_left_cmd_mm", "cable_right_cmd_mm", "cable_left_meas_mm", "cable_right_meas_mm")
OLD_REPLAY = (("alpha_cmd", "beta_cmd", "cable_left_cmd", "cable_right_cmd"),
              ("alpha_meas", "alpha_meas_lo", "alpha_meas_hi", "beta_meas", "cable_left_meas",
               "cable_right_meas", "load_left", "load_right"))


def _old_row(log_time_ns: int, s: dict[str, Any]) -> list[Any]:
    """The hand-written CSV row of before (``mcapio.csv_row``), values before formatting."""
    j, eff = s["joints"], s["gait_effective"]
    head = [s["t"], log_time_ns, s["tick"], s["mode"], s["motion"], s["safety"], s["gait"]["name"],
            s["morphology"]["name"], s["envelope"], s["phase_rad"], j["measured_fresh"],
            *(eff.get(k) for k in PARAM_BOUNDS)]
    joints = []
    for i in range(N):
        for key in OLD_JOINT_COLUMNS:
            v = j[key][i]
            joints.append(None if key == "alpha_meas_deg" and not j["observable"][i] else v)
    return head + joints


def test_csv_columns_and_rows_are_todays() -> None:
    assert mcapio.TICK_COLUMNS == OLD_TICK_COLUMNS
    per_joint = [f"{c}_{i}" for i in range(N) for c in OLD_JOINT_COLUMNS]
    assert mcapio.csv_columns(N) == [*OLD_TICK_COLUMNS, *per_joint]
    msg = user_dict(_state())
    row = mcapio.csv_row(42, msg, N)
    assert row == [mcapio._cell(v) for v in _old_row(42, msg)]
    # the contract: alpha_meas is empty where the joint is not observable, the rest written as recorded
    assert row[mcapio.csv_columns(N).index("alpha_meas_deg_1")] == ""
    a_h = row[mcapio.csv_columns(N).index("gait_A_h_deg")]  # the effective gait's, not the target's
    assert float(a_h) == pytest.approx(12.0) and a_h == repr(msg["gait_effective"]["A_h_deg"])


def test_replay_columns_are_todays() -> None:
    assert joint_columns() == OLD_REPLAY


def test_mcap_schema_is_strict_and_matches_the_message() -> None:
    msg = state_message(_state())
    assert msg == user_dict(_state())
    jsonschema.Draft202012Validator(state_schema()).validate(msg)
    schema = state_schema()
    assert schema["title"] == "milr.State" and schema["required"] == list(msg)
    joints = schema["properties"]["joints"]
    assert joints["required"] == list(msg["joints"]) and joints["additionalProperties"] is False
    assert joints["properties"]["alpha_meas_deg"] == {
        "anyOf": [{"type": "array", "items": {"anyOf": [{"type": "number"}, {"type": "null"}]}},
                  {"type": "null"}]}
    with pytest.raises(jsonschema.ValidationError, match="extra"):
        jsonschema.validate({**msg, "extra": 1}, schema)


def test_openapi_model_matches_the_message() -> None:
    msg = user_dict(_state())
    schema = StateModel.model_json_schema()
    defs = schema["$defs"]
    assert list(schema["properties"]) == list(msg)
    for name, key in (("JointsState", "joints"), ("LoopState", "loop"), ("WorldState", "world"),
                      ("Arena", "arena"), ("TransitionState", "transition")):
        assert list(defs[name]["properties"]) == list(msg[key]), name
    undocumented = [f"{n}.{p}" for n, d in (("State", schema), *defs.items())
                    for p, ps in d.get("properties", {}).items() if not ps.get("description")]
    assert undocumented == []
    # the unit of the JSON, not the SI one of the dataclass, and JSON's null for None
    joints = defs["JointsState"]["properties"]
    assert joints["alpha_cmd_deg"]["description"] == "Commanded bend angle, degrees."
    assert "null before the first read" in joints["alpha_meas_deg"]["description"]
    StateModel.model_validate(msg)


def test_every_state_field_is_described_and_round_trips() -> None:
    for cls in ss.records(State):
        if cls is Arena:  # from hardware/: described by the arena request body (see the API schemas)
            continue
        missing = [f.attr for f in ss.field_plan(cls) if not f.doc]
        assert missing == [], cls.__name__
    s = _state()
    assert from_user_dict(State, user_dict(s)) == s


def test_no_source_is_parsed() -> None:
    """A dataclass made at run time has no source file: its model and schema come from metadata alone."""
    cls = make_dataclass("Made", [("speed", float, field(metadata=ss.meta("Speed, m.", user="speed_mm",
                                                                             scale=1e-3)))])
    assert cls.__module__ == "types"  # no module source to read
    props = state_model(cls).model_json_schema()["properties"]
    assert props["speed_mm"]["description"] == "Speed, millimetres."
    assert state_schema(cls)["properties"] == {"speed_mm": {"type": "number"}}


def test_a_bad_plan_is_named() -> None:
    tied = make_dataclass("Tied", [("a", float, field(metadata=ss.meta("A.", csv=ss.Csv(3)))),
                                   ("b", float, field(metadata=ss.meta("B.", csv=ss.Csv(3))))])
    with pytest.raises(ValueError, match="'a' and 'b' share rank 3"):
        ss.csv_plan(tied)
    with pytest.raises(TypeError, match="set"):
        ss.node(set[int])
    with pytest.raises(TypeError, match="not a dataclass"):
        ss.field_plan(int)


# ------------------------------------------------------------------ one edit shows everywhere


@dataclass(frozen=True)
class StretchJoints(JointsState):
    """Joints with one more per-joint field."""

    stretch: tuple[float, ...] | None = field(default=None, metadata=ss.meta(
        "Cable stretch, m.", user="stretch_mm", scale=1e-3, csv=ss.Csv(9)))


@dataclass(frozen=True)
class BatteryState(State):
    """The State with one more tick field, and the joints above."""

    joints: StretchJoints = field(metadata=ss.meta("Per-joint values, with the stretch."))
    battery: float = field(default=0.0, metadata=ss.meta("Battery voltage, V.", user="battery_v",
                                                          csv=ss.Csv(12)))


def _variant() -> BatteryState:
    stretch = (0.5, -0.25, 0.0, 1.0, 0.125)
    state = _state(BatteryState, joints=_joints(StretchJoints, stretch=stretch), battery=11.5)
    assert isinstance(state, BatteryState)
    return state


def test_one_edit_reaches_the_api_mcap_csv_and_replay(tmp_path: Path) -> None:
    state = _variant()
    msg = user_dict(state)
    assert msg["battery_v"] == 11.5 and msg["joints"]["stretch_mm"] == [500.0, -250.0, 0.0, 1000.0, 125.0]

    # the OpenAPI model
    schema = state_model(BatteryState).model_json_schema()
    assert schema["properties"]["battery_v"]["description"] == "Battery voltage, V."
    joints = schema["$defs"]["StretchJoints"]["properties"]
    assert joints["stretch_mm"]["description"] == "Cable stretch, millimetres."
    state_model(BatteryState).model_validate(msg)
    assert "battery_v" not in StateModel.model_json_schema()["properties"]  # the real State's is its own

    # the MCAP schema: strict, so the message validates only with the new fields in it
    mcap = state_schema(BatteryState)
    assert mcap["properties"]["battery_v"] == {"type": "number"}
    assert "stretch_mm" in mcap["properties"]["joints"]["required"]
    jsonschema.Draft202012Validator(mcap).validate(msg)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(msg, state_schema())

    # the CSV: the tick column after the last of today's, the joint one after each joint's others
    columns = mcapio.csv_columns(N, cls=BatteryState)
    assert columns[:len(OLD_TICK_COLUMNS) + 1] == [*OLD_TICK_COLUMNS, "battery_v"]
    assert columns[len(OLD_TICK_COLUMNS) + 1:][:len(OLD_JOINT_COLUMNS) + 1] == [
        *(f"{c}_0" for c in OLD_JOINT_COLUMNS), "stretch_mm_0"]
    row = dict(zip(columns, mcapio.csv_row(7, msg, N, cls=BatteryState), strict=True))
    assert row["battery_v"] == "11.5" and row["stretch_mm_1"] == "-250.0" and row["tick"] == "125"

    # the replay reader: the message back into the variant, and a recording's frames
    assert from_user_dict(BatteryState, msg) == state
    path = tmp_path / "trial.mcap"
    write_trial_mcap(path, recorded=[msg, {**msg, "t": 1.5, "tick": 150}])
    recording = load_recording(path, rate_hz=None, joints_cls=StretchJoints)
    assert joint_columns(StretchJoints) == (OLD_REPLAY[0], (*OLD_REPLAY[1], "stretch"))
    frame = recording.joints(1)
    assert isinstance(frame, StretchJoints)
    assert frame.stretch == pytest.approx(state.joints.stretch)
    assert frame.alpha_meas == state.joints.alpha_meas  # None where not observable, as recorded
