"""The API's pydantic models: request bodies, answers, and the documented State JSON.

The gait bodies are generated from the bounds table (``server.core.bounds.PARAM_BOUNDS``), so a new
gait parameter needs no edit here. They check structure and types only, strictly (a string or a
bool for a number is refused, not coerced): ranges, finiteness, morphology names and beta lengths
are the core's to check (``Controller.submit``), so every front end gets the same message for the
same input. The ranges are still documented on each field.

The State models are generated from the State's field plan (``server.core.state_schema``: each field's
``user`` name, unit and description, from the dataclasses' metadata), the plan ``user_dict`` follows,
so /docs describes exactly the JSON it produces.
"""

from __future__ import annotations

import functools
import inspect
import operator
import re
import types
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationInfo,
    WithJsonSchema,
    create_model,
    model_validator,
)

import kinematics as kin
from hardware.arenas import ARENA_BOUNDS, Arena
from server.core import state as core_state
from server.core import state_schema
from server.core.bounds import BETA_BOUND, GAIT_NAMES, GAIT_OPTIONS, PARAM_BOUNDS, Bound
from server.core.commands import PatchGait, SetArena, SetGait, SetMorphology
from server.core.errors import Rejected as CoreRejected
from server.core.validate import gait_from_user, user_changes

# ---------------------------------------------------------------------------------------------
# Request bodies


class _Body(BaseModel):
    """Structure and types only: unknown fields and coercions (``"3"`` or ``true`` for 3) are refused."""

    model_config = ConfigDict(extra="forbid", strict=True)


def _param_doc(b: Bound) -> str:
    unit = f" {b.unit}" if b.unit else ""
    each = " One number for every joint, or a list with one per joint." if b.per_joint else ""
    return f"{b.description} Range [{b.lo:g}, {b.hi:g}]{unit}.{each}"


def _param_field(b: Bound, *, default: float | None) -> Any:
    # The range is documented (minimum/maximum) but deliberately not enforced here: see the module doc.
    return Field(
        default=default, description=_param_doc(b), examples=[b.default],
        json_schema_extra={"minimum": b.lo, "maximum": b.hi},
    )


def _registered_gait(value: str, info: ValidationInfo) -> str:
    # The registry, not a Literal: a gait registered after import (kinematics.register_gait) is accepted.
    if value not in GAIT_NAMES:
        raise ValueError(f"{info.field_name} must be one of {', '.join(GAIT_NAMES)}, got {value!r}")
    return value


def _gait_enum(schema: dict[str, Any]) -> None:
    # Called when the schema is generated (an app's first /openapi.json): the gaits registered by then.
    schema["enum"] = list(GAIT_NAMES)
    schema["description"] = f"Gait name: one of {', '.join(GAIT_NAMES)}."


GaitName = Annotated[str, AfterValidator(_registered_gait)]
"""A registered gait's name (``kinematics.gait_names()``); /docs lists the names as an enum."""


def _transition_field() -> Any:
    return Field(
        default=None, examples=["compliant"],
        description="If this needs other bending planes, how to reorient (paper Sec. IV-C): `home` "
        "straightens at the current G, confirms the joints straight from the measurement, then homes and "
        "rolls; `compliant` raises G to transition_G first and reorients without forcing the joints "
        "straight. Omitted: the configured `transition_mode`.",
    )


class GaitRequestBase(_Body):
    """The gait name; the parameters are added from the bounds table."""

    name: GaitName = Field(
        description=f"Gait name: one of {', '.join(GAIT_NAMES)}.", examples=["sidewinding"],
        json_schema_extra=_gait_enum,
    )
    transition: str | None = _transition_field()

    def to_command(self) -> SetGait:
        # GaitParams itself refuses a negative amplitude or a non-finite value with a plain ValueError: the
        # core's patch check names the field, the bound and the value (Rejected).
        gait = gait_from_user(self.name, {k: getattr(self, k) for k in (*PARAM_BOUNDS, *GAIT_OPTIONS)})
        return SetGait(gait, transition=self.transition)


class MotionRequest(_Body):
    """Optional body of ``POST /api/run`` and ``POST /api/home``."""

    transition: str | None = _transition_field()


class GaitPatchBase(_Body):
    """Every parameter optional (added from the bounds table); at least one set."""

    @model_validator(mode="after")
    def _at_least_one(self) -> GaitPatchBase:
        if not self.model_dump(exclude_none=True):
            raise ValueError(f"body must set at least one of {', '.join(PARAM_BOUNDS)}")
        return self

    def to_command(self) -> PatchGait:
        return PatchGait(user_changes(self.model_dump(exclude_none=True)))


def _number_or_list(field: str) -> Any:
    """Strict: a JSON number, or a list of JSON numbers (never a bool or a string), for ``field``."""
    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool)

    def check(value: Any) -> Any:
        if number(value) or (isinstance(value, list) and all(number(v) for v in value)):
            return value
        raise ValueError(f"{field} must be a valid number or a list of numbers (one per joint), "
                         f"got {value!r:.80}")

    return Annotated[
        Any, BeforeValidator(check),
        WithJsonSchema({"anyOf": [{"type": "number"}, {"type": "array", "items": {"type": "number"}}]}),
    ]


def _param_type(b: Bound) -> Any:
    # A per-joint parameter (G: Eq. 2's G_i) takes one number for every joint or a list, one per joint;
    # one validator, so a wrong type is one error naming the field (not one per member of a union).
    return _number_or_list(b.field) if b.per_joint else float


# mypy checks fields unpacked from a dict against every keyword of pydantic's create_model overloads
# (__doc__, __base__ ...), which no field definition matches (here and below).
GaitRequest = create_model(  # type: ignore[call-overload]
    "GaitRequest",
    __base__=GaitRequestBase,
    __doc__="``PUT /api/gait``: the whole gait. Omitted parameters take their documented default.",
    **{k: (_param_type(b), _param_field(b, default=b.default)) for k, b in PARAM_BOUNDS.items()},
    **{k: (bool, Field(default=False, description=d)) for k, d in GAIT_OPTIONS.items()},
)

GaitPatch = create_model(  # type: ignore[call-overload]
    "GaitPatch",
    __base__=GaitPatchBase,
    __doc__="``PATCH /api/gait``: change some parameters of the current gait, live. At least one field.",
    **{k: (_param_type(b) | None, _param_field(b, default=None)) for k, b in PARAM_BOUNDS.items()},
    **{k: (bool | None, Field(default=None, description=d)) for k, d in GAIT_OPTIONS.items()},
)


_BetaEntry = Annotated[float, Field(json_schema_extra={"minimum": BETA_BOUND.lo, "maximum": BETA_BOUND.hi})]


class MorphologyRequest(_Body):
    """``PUT /api/morphology``: a named morphology, or a custom ``beta_deg`` list (one per joint)."""

    name: str | None = Field(
        default=None, description="Named morphology (see GET /api/morphologies).", examples=["sidewinding"]
    )
    beta_deg: list[_BetaEntry] | None = Field(
        default=None,
        description=f"{BETA_BOUND.description} Each in [{BETA_BOUND.lo:g}, {BETA_BOUND.hi:g}] deg; "
        "exactly one entry per bending joint.",
        examples=[[90, 0, -90, 0, 90]],
    )

    transition: str | None = _transition_field()

    @model_validator(mode="after")
    def _one_of(self) -> MorphologyRequest:
        if (self.name is None) == (self.beta_deg is None):
            raise ValueError("body must set exactly one of name or beta_deg")
        return self

    def to_command(self) -> SetMorphology:
        if self.beta_deg is None:
            assert self.name is not None
            # The core resolves (and checks) the name.
            return SetMorphology(name=self.name, transition=self.transition)
        beta = tuple(BETA_BOUND.to_si(b) for b in self.beta_deg)
        return SetMorphology(name="custom", beta=beta, transition=self.transition)


def unicode_problem(value: str) -> str | None:
    """Why ``value`` is not valid Unicode text (a lone surrogate, which no UTF-8 can carry), or None."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        return f"a lone surrogate U+{ord(value[exc.start]):04X} at character {exc.start}"
    return None


def _valid_unicode(value: str, info: ValidationInfo) -> str:
    problem = unicode_problem(value)
    if problem is not None:
        # Stored, it would make every later listing or state answer fail to encode (a 500 for everyone).
        raise ValueError(f"{info.field_name} must be valid Unicode text, got {problem}")
    return value


Text = Annotated[str, AfterValidator(_valid_unicode)]
"""A string that is valid Unicode (JSON's ``"\\ud800"`` escapes decode to lone surrogates: refused, 422)."""


class LeaseRequest(_Body):
    """``POST /api/lease``: ask for the control lease."""

    name: Text = Field(description="Operator name shown to other clients, 1 to 64 characters of valid "
                       "Unicode.")
    takeover: bool = Field(
        default=False,
        description="Take the lease from a holder silent (no heartbeat) for longer than the stale time; "
        "refused (409, naming the holder and how long ago they were heard) while the holder is alive. "
        "Logged and shown to everyone; a moving robot makes a controlled stop.",
    )


def _arena_field(name: str, what: str) -> Any:
    """An optional arena field, its range and reason documented from ``hardware.arenas.ARENA_BOUNDS`` (the
    range is left to the Arena's own check, which names the field, the bound and the value)."""
    b = ARENA_BOUNDS[name]
    return Field(default=None, description=f"{what}; in [{b.lo:g}, {b.hi:g}] ({b.why}).")


class ArenaRequest(_Body):
    """``PUT /api/arena``: the twin's arena (``hardware.arenas.Arena``); fields left out take its defaults."""

    kind: Literal["flat", "lattice", "transition"] = Field(
        description="flat ground, a post lattice, or the environment-transition course (lattice, then open "
        "ground).", examples=["lattice"])
    friction: float | None = _arena_field("friction", "Body-ground sliding friction")
    post_friction: float | None = _arena_field("post_friction", "Body-post sliding friction")
    spacing_m: float | None = _arena_field("spacing_m", "Post centre-to-centre spacing, m")
    radius_m: float | None = _arena_field("radius_m", "Post radius, m (and < spacing_m / 2)")
    rows: int | None = _arena_field("rows", "Rows of posts along +x")
    columns: int | None = _arena_field("columns", "Posts per row")
    start_m: float | None = _arena_field("start_m", "Head start to the first row along +x, m; negative: the "
                                         "body starts inside the lattice")
    height_m: float | None = _arena_field("height_m", "Post height, m")
    open_m: float | None = _arena_field("open_m", "transition only: open ground after the posts, m")

    def to_command(self) -> SetArena:
        given = {k: v for k, v in self.model_dump().items() if v is not None}
        try:
            arena = Arena(**given)
        except ValueError as exc:
            # Arena names the field in its message ("arena.radius_m must be ...").
            message = str(exc)
            name = message.split(" ", 1)[0].removeprefix("arena.")
            raise CoreRejected("invalid", message, field=name if name in given else "body") from None
        return SetArena(arena)


class TrialRequest(_Body):
    """``POST /api/trials``: start recording a trial."""

    name: Text = Field(description="Trial name, 1 to 64 characters of valid Unicode; its slug ends the "
                       "trial id.", examples=["sidewinding A_V 30"])
    notes: Text = Field(default="", description="Free notes, at most 2000 characters of valid Unicode.")


# ---------------------------------------------------------------------------------------------
# Answers


class Accepted(BaseModel):
    """A command queued for the next tick."""

    command_id: int = Field(
        description="Sequence number; the state's last_command.id reaches it when applied."
    )
    mode: str = Field(description="Mode when the command was accepted.")


class Done(BaseModel):
    """A command the gait thread has executed."""

    command_id: int = Field(description="Sequence number of the command (as in the state's last_command.id).")
    mode: str = Field(description="Mode after the command ran.")


class LeaseGranted(BaseModel):
    """The control lease, granted."""

    lease: str = Field(description="Secret lease id: send it as X-Lease with every motion command.")
    holder: str = Field(description="Operator name, shown to everyone.")
    deadman_s: float = Field(
        description="Send POST /api/lease/heartbeat at least this often, s (0: no deadman)."
    )


class LeaseStatus(BaseModel):
    """Who holds the lease, and whether it belongs to this console session."""

    holder: str | None = Field(description="Current holder's name, or null when nobody holds it.")
    yours: bool = Field(description="Whether this browser session holds the lease (page and 3D panel alike).")
    lease: str | None = Field(
        description="The lease id when this session holds it (so a reloaded page resumes control), else null."
    )
    deadman_s: float = Field(description="Heartbeat timeout, s (0: no deadman).")


class HeartbeatAck(BaseModel):
    """A heartbeat counted."""

    holder: str | None = Field(description="Current lease holder.")


class Released(BaseModel):
    """The lease given back."""

    released: str = Field(description="Name of the former holder.")


class Geometry(BaseModel):
    """The robot's geometry in API units (``kinematics.RobotGeometry``; Table I of the paper, and the
    cable geometry to calibrate)."""

    n_joints: int = Field(description="Bending joints N (modules - 1).")
    module_length_mm: float = Field(description="Length of one module, mm.")
    diameter_mm: float = Field(description="Body diameter, mm.")
    cable_offset_mm: float = Field(description="Cable offset from the body axis Lc, mm.")
    joint_offset_mm: float = Field(description="Joint offset Lj, mm.")
    pulley_radius_mm: float = Field(description="Spool pulley radius, mm.")
    slack_mm_per_rad: float = Field(description="Slack l0 per radian of compliance band (Eq. 2), mm/rad.")
    bend_limit_deg: float = Field(description="Bend limit of each joint, degrees.")
    roll_gear_ratio: float = Field(description="Rolling base gear ratio (worm, 1:13).")


class MotorPlan(BaseModel):
    """Which Dynamixel ID drives what, per joint i = 0..N-1 from the head."""

    cable_left: list[int] = Field(description="Motor ID spooling joint i's left cable.")
    cable_right: list[int] = Field(description="Motor ID spooling joint i's right cable.")
    roll: list[int] = Field(description="Motor ID of joint i's rolling base.")


class RobotInfo(BaseModel):
    """``GET /api/robot``: what a client needs to draw the body."""

    geometry: Geometry = Field(description="Dimensions and limits, in millimetres and degrees.")
    backend: str = Field(description="emulator, dynamixel or sim.")
    motor_ids: MotorPlan | None = Field(description="The ID plan, or null for a backend without one.")


class Health(BaseModel):
    """The server answers."""

    status: str = Field(description="Always ok while the server answers.", examples=["ok"])
    backend: str = Field(description="Robot backend: emulator or dynamixel.", examples=["emulator"])


class Rejected(BaseModel):
    """The body of a refused command (409: conflict with the mode or the lease; 404: no such motor;
    504: the gait thread did not run it in time); nothing changed."""

    detail: str = Field(description="Why, naming the mode, the lease holder or the motor.")
    holder: str | None = Field(default=None, description="Current lease holder, on lease conflicts.")


class FieldProblem(BaseModel):
    """One invalid field of a 422."""

    field: str = Field(description="The offending field, e.g. A_deg or beta_deg[4]; body for the whole body.")
    message: str = Field(description="The field, the bound (with its reason) and the value sent.")


class Invalid(BaseModel):
    """A request refused as invalid (422); nothing changed."""

    detail: str = Field(description="Every problem joined with '; ': field, bound and value.")
    errors: list[FieldProblem] = Field(default_factory=list, description="One entry per invalid field.")


class TrialSegment(BaseModel):
    """A stretch of a trial with one commanded gait."""

    gait: dict[str, Any] = Field(description="The gait target, user units (as in the state's gait).")
    t_start_s: float = Field(description="Trial time of its first tick, s (0: the first recorded tick).")
    t_end_s: float = Field(description="Trial time of its last tick, s.")


class TrialInfo(BaseModel):
    """One trial (docs/trials.md)."""

    id: str = Field(description="UTC start and a slug of the name, e.g. 20260101T120000Z-sidewinding.")
    name: str = Field(description="The name it was started with.")
    notes: str = Field(description="The notes it was started with (a scripted trial adds how it ended).")
    status: Literal["recording", "done", "recovered", "failed", "damaged"] = Field(
        description="recovered: the server died while recording and the file was rebuilt at the next start; "
        "damaged: its file cannot be read (error says why; it has no report).")
    started_at: str = Field(description="UTC start, ISO 8601.")
    duration_s: float = Field(description="From the first to the last recorded tick, s.")
    segments: list[TrialSegment] = Field(description="One per run of the same gait target, in order.")
    verdict: str | None = Field(description="The report's verdict: pass, fail or not_checkable; null while "
                                            "recording or without a report.")
    error: str | None = Field(description="Why the recording failed (failed) or cannot be read (damaged); "
                              "for recovered, what of its file could not be read; else null.")
    dropped: int = Field(description="States the recorder's full queue dropped (the robot's loop is never "
                                     "held up).")
    ticks: int = Field(description="States recorded.")
    source: str = Field(description="Who started it: api:<client>, script, ...")
    report_error: str | None = Field(description="Why no report could be computed, else null.")


class TrialDetail(TrialInfo):
    """A trial and its report."""

    report: dict[str, Any] | None = Field(description="The report JSON (docs/trials.md), null without one.")


# ---------------------------------------------------------------------------------------------
# The State JSON, generated from the State's field plan (server.core.state_schema) for /docs (never
# used to validate: the JSON is built by user_dict and sent as is).

_USER_UNITS: dict[str, str] = {"_deg": "degrees", "_mm": "millimetres", "_ms": "milliseconds (ms)"}
"""User-name suffix -> unit word, for the fields whose metadata scales them from SI."""

_SI_UNIT = re.compile(r", (rad|m|s)\b(?=[.\s(]|$)")
"""The SI unit in a State field's description (``Commanded bend angle, rad.``), replaced by the user's."""


def _json_doc(doc: str) -> str:
    return re.sub(r"\bNone\b", "null", doc.replace("``", ""))  # JSON's word for it


def _user_doc(doc: str, user_name: str) -> str:
    unit = next((w for suffix, w in _USER_UNITS.items() if user_name.endswith(suffix)), None)
    if unit is None:
        return doc
    converted, n = _SI_UNIT.subn(f", {unit}", doc, count=1)
    return converted if n else f"{doc} Unit: {unit}."


def _gait_model() -> type[BaseModel]:
    # mypy checks the unpacked fields against create_model's own keywords too (see GaitRequest).
    return create_model(  # type: ignore[call-overload]
        "GaitState",
        __doc__="A gait in user units (the bounds table's fields).",
        name=(str, Field(description=f"Gait name: one of {', '.join(GAIT_NAMES)}.")),
        **{k: (float | list[float] if b.per_joint else float, Field(description=_param_doc(b)))
           for k, b in PARAM_BOUNDS.items()},
        **{k: (bool, Field(description=d)) for k, d in GAIT_OPTIONS.items()},
    )


def _borrowed_docs(cls: type) -> dict[str, str]:
    """Descriptions of a dataclass from outside the State, which carries none in its metadata: the
    twin's arena has the request body's (the same fields, ``PUT /api/arena``)."""
    if cls is Arena:
        return {k: f.description or "" for k, f in ArenaRequest.model_fields.items()}
    return {}


def _json_type(n: state_schema.Node, models: dict[type, type[BaseModel]]) -> Any:
    """The JSON-side type of a State field's type tree: tuples become lists, records models."""
    if isinstance(n, state_schema.Nullable):
        return _json_type(n.inner, models) | None
    if isinstance(n, state_schema.OneOf):
        return functools.reduce(operator.or_, (_json_type(o, models) for o in n.options))
    if isinstance(n, state_schema.Array):
        # list[T] with T known only at run time (mypy refuses a subscript with a computed type)
        return types.GenericAlias(list, (_json_type(n.item, models),))
    if isinstance(n, state_schema.Fixed):
        return types.GenericAlias(tuple, tuple(_json_type(o, models) for o in n.items))
    if isinstance(n, state_schema.Choice):
        return Literal.__getitem__(n.values)
    if isinstance(n, state_schema.Gait):
        if kin.GaitParams not in models:
            models[kin.GaitParams] = _gait_model()
        return models[kin.GaitParams]
    if isinstance(n, state_schema.Record):
        return _record_model(n.cls, models)
    if isinstance(n, state_schema.Scalar):
        return n.py
    return Any


def _record_model(cls: type, models: dict[type, type[BaseModel]]) -> type[BaseModel]:
    if cls not in models:
        borrowed = _borrowed_docs(cls)
        spec: dict[str, Any] = {}
        for f in state_schema.field_plan(cls):
            description = _user_doc(_json_doc(f.doc or borrowed.get(f.attr, "")), f.user)
            spec[f.user] = (_json_type(f.node, models), Field(description=description))
        models[cls] = create_model(cls.__name__, __doc__=inspect.cleandoc(cls.__doc__ or ""), **spec)
    return models[cls]


def state_model(cls: type = core_state.State) -> type[BaseModel]:
    """The pydantic model of the JSON of the State dataclass ``cls`` (a variant of it: a fresh model)."""
    return _record_model(cls, {})


StateModel: type[BaseModel] = state_model()
"""The documented shape of ``GET /api/state`` and of each WebSocket state message."""

Morphologies = dict[str, list[float]]
"""``GET /api/morphologies``: name -> beta per joint, degrees."""
