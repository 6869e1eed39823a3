"""The page's State declarations (web/state.d.ts) are the ones server.core.state_ts generates from the
State dataclasses, and the generator follows the dataclasses: a field renamed, added or given another user
name changes its output."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

import kinematics as kin
from server.core import state_ts
from server.core.bounds import PARAM_BOUNDS
from server.core.state import Issue, LeaseState, State

pytestmark = pytest.mark.unit

CHECKED_IN = Path(__file__).resolve().parents[1] / "web" / "state.d.ts"


def test_the_checked_in_declarations_are_the_generated_ones() -> None:
    assert state_ts.DEFAULT_PATH == CHECKED_IN
    assert CHECKED_IN.read_text(encoding="utf-8") == state_ts.declarations(), (
        "web/state.d.ts is stale: run .venv/bin/python -m server.core.state_ts --write")
    assert state_ts.stale(CHECKED_IN) is None


def test_every_state_field_is_declared_under_its_user_name() -> None:
    text = state_ts.declarations()
    assert "export interface State {" in text
    assert "  lease: LeaseState | null;\n" in text
    assert "  alpha_cmd_deg: number[];\n" in text  # the user name (degrees), not the SI attribute
    assert "  alpha_cmd:" not in text
    assert "  alpha_meas_deg: (number | null)[] | null;\n" in text
    assert "  lateness_p50_ms: number;\n" in text
    assert '  kind: "flat" | "lattice" | "transition";\n' in text
    gait = text.split("export interface Gait {")[1].split("}")[0]
    for key, b in PARAM_BOUNDS.items():
        assert f"  {key}: {'number | number[]' if b.per_joint else 'number'};" in gait, key
    assert "  name: GaitName;" in gait


@dataclass(frozen=True)
class _Probe:
    """A throwaway State-like dataclass."""

    count: int
    angle: float = field(metadata={"user": "angle_deg", "scale": 0.0174})
    issue: Issue | None = None
    pair: tuple[float, str] = (0.0, "")
    gait: kin.GaitParams | None = None


@dataclass(frozen=True)
class _ProbeRenamed:
    """The probe with `count` renamed."""

    total: int
    angle: float = field(metadata={"user": "angle_deg", "scale": 0.0174})
    issue: Issue | None = None
    pair: tuple[float, str] = (0.0, "")
    gait: kin.GaitParams | None = None


@dataclass(frozen=True)
class _ProbeAdded:
    """The probe with a field more."""

    count: int
    angle: float = field(metadata={"user": "angle_deg", "scale": 0.0174})
    issue: Issue | None = None
    pair: tuple[float, str] = (0.0, "")
    gait: kin.GaitParams | None = None
    holder: LeaseState | None = None


@dataclass(frozen=True)
class _ProbeUnit:
    """The probe with another user name for `angle`."""

    count: int
    angle: float = field(metadata={"user": "angle_mrad", "scale": 0.001})
    issue: Issue | None = None
    pair: tuple[float, str] = (0.0, "")
    gait: kin.GaitParams | None = None


def _interface(text: str, name: str) -> str:
    return text.split(f"export interface {name} {{\n")[1].split("\n}")[0]


def test_the_output_follows_the_dataclass() -> None:
    probe = state_ts.declarations(_Probe)
    assert _interface(probe, "_Probe").splitlines() == [
        "  count: number;",
        "  angle_deg: number;",
        "  issue: Issue | null;",
        "  pair: [number, string];",
        "  gait: Gait | null;",
    ]
    assert "export interface Issue {" in probe and "export interface Gait {" in probe
    assert "export interface State {" not in probe, "only what the root reaches"

    renamed = state_ts.declarations(_ProbeRenamed)
    assert "  total: number;" in renamed and "  count: number;" not in renamed
    added = state_ts.declarations(_ProbeAdded)
    assert "  holder: LeaseState | null;" in added and "export interface LeaseState {" in added
    unit = state_ts.declarations(_ProbeUnit)
    assert "  angle_mrad: number;" in unit and "angle_deg" not in unit
    assert len({probe, renamed, added, unit}) == 4


def test_check_names_the_difference_and_write_fixes_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "state.d.ts"
    assert state_ts.main(["--check", "--path", str(path)]) == 1
    assert "does not exist" in capsys.readouterr().err
    stale = state_ts.declarations().replace("  heartbeat_age_s: number;", "  heartbeat_age: number;")
    path.write_text(stale, encoding="utf-8")
    assert state_ts.main(["--check", "--path", str(path)]) == 1
    err = capsys.readouterr().err
    assert "is stale" in err and "--write" in err
    assert "-  heartbeat_age: number;" in err and "+  heartbeat_age_s: number;" in err
    assert state_ts.main(["--write", "--path", str(path)]) == 0
    assert path.read_text(encoding="utf-8") == state_ts.declarations()
    assert state_ts.main(["--check", "--path", str(path)]) == 0


def test_a_type_with_no_json_is_refused_naming_the_field() -> None:
    @dataclass(frozen=True)
    class Bad:
        when: complex

    with pytest.raises(TypeError, match=r"Bad\.when"):
        state_ts.declarations(Bad)
    with pytest.raises(TypeError, match="must be a dataclass"):
        state_ts.declarations(int)


def test_the_root_is_the_state() -> None:
    assert state_ts.declarations() == state_ts.declarations(State)
