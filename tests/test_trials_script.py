"""Scripted trials: the script format and its checks, the shipped examples run headless on the emulator and
pass, an injected speed cap fails the right joint, and ``milr trial`` / ``milr report`` as real commands.

The example runs are real trials: the real runner, recorder, report, MilrRobot, dynamixel-sdk and the
Protocol 2.0 emulator, at the scripts' own (highest feasible) omega, in lockstep with the gait loop (the
servos move one period per tick, so a run takes what the CPU needs, not what the script lasts). The
wall-clock path, the emulator in its own process and paced, is ``test_milr_trial_and_report_as_commands``."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hardware.control_table import XL2430_W250
from hardware.emulator import EmulatedMotor, Emulator
from server.cli.trial import run_report, run_trial
from server.trials.script import (
    ComplianceStep,
    GaitStep,
    MorphologyStep,
    ScriptError,
    StopStep,
    WaitStep,
    load_script,
)
from tests.conftest import TEST_BUS_TOML

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "trials"
IN_PROCESS = {"pacing": False, "emulator_process": False, "lockstep": True}
"""The emulator in this process (faults are injected through ``robot.emulator``), replying at once, in
lockstep with the loop."""


@pytest.fixture
def bus_toml(tmp_path: Path) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(TEST_BUS_TOML)
    return path


def _only_trial(out: Path) -> tuple[dict[str, Any], dict[str, Any], Path]:
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    meta = json.loads((folder / "meta.json").read_text())
    report = json.loads((folder / "report.json").read_text())
    return meta, report, folder


# ---------------------------------------------------------------------------------------------- format


def test_the_examples_parse_to_the_papers_parameters() -> None:
    side = load_script(EXAMPLES / "sidewinding.toml")
    morph, gait = side.steps
    assert isinstance(morph, MorphologyStep) and morph.name == "sidewinding"
    assert [round(math.degrees(b)) for b in morph.beta] == [90, 0, -90, 0, 90]
    assert isinstance(gait, GaitStep) and gait.cycles == 10
    g = gait.gait
    assert (round(math.degrees(g.A_v)), round(math.degrees(g.A_h)), g.xi, g.G) == (30, 60, 1.2, 0.0)
    rolling = load_script(EXAMPLES / "rolling.toml").steps[1]
    assert isinstance(rolling, GaitStep) and rolling.cycles == 10
    assert (round(math.degrees(rolling.gait.A)), rolling.gait.xi, rolling.gait.G) == (60, 1.2, 0.0)
    twist = load_script(EXAMPLES / "twisting.toml").steps
    speeds = [math.degrees(s.gait.roll_speed) for s in twist if isinstance(s, GaitStep)]
    assert speeds and all(5.6 - 1e-9 <= v <= 22.5 for v in speeds)
    env = load_script(EXAMPLES / "environment_transition.toml").steps
    assert [(s.gait.name, s.gait.G) for s in env if isinstance(s, GaitStep)] == [
        ("lateral_undulation", 1.0), ("rolling", 0.0), ("sidewinding", 0.0)]


@pytest.mark.parametrize("name", ["sidewinding", "rolling", "environment_transition"])
def test_each_example_runs_the_highest_feasible_omega(name: str, tmp_path: Path) -> None:
    """One step of 0.001 Hz more is refused by the core, naming the omega the script uses as the bound."""
    path = EXAMPLES / f"{name}.toml"
    text = path.read_text()
    for step in load_script(path).steps:
        if not isinstance(step, GaitStep):
            continue
        omega = f"omega_hz = {step.gait.omega:g}"
        faster = tmp_path / "faster.toml"
        faster.write_text(text.replace(omega, f"omega_hz = {step.gait.omega + 0.001:g}", 1))
        with pytest.raises(ScriptError, match=rf"omega_hz must be <= {step.gait.omega:g} "):
            load_script(faster)


def test_step_kinds_and_settings(tmp_path: Path) -> None:
    path = tmp_path / "kinds.toml"
    path.write_text('name = "kinds"\ntolerance_deg = 4\n[settings]\ntracking_tol_mm = 20\n'
                    '[[step]]\ngait = "lateral_undulation"\nA_deg = 20\nseconds = 2\n'
                    '[[step]]\nG = [0, 0.5, 1, 0.5, 0]\nseconds = 1\n'
                    '[[step]]\nbeta_deg = [0, 45, 90, 45, 0]\ntransition = "compliant"\n'
                    '[[step]]\nwait = 0.5\n[[step]]\nstop = true\n')
    script = load_script(path)
    assert script.tolerance_deg == 4.0
    assert dict(script.settings) == {"tracking_tol_mm": 20, "deadman_s": 0.0}
    gait, g, morph, wait, stop = script.steps
    assert isinstance(gait, GaitStep) and gait.seconds == 2 and gait.gait.omega == 0.2  # the API default
    assert isinstance(g, ComplianceStep) and g.G == (0.0, 0.5, 1.0, 0.5, 0.0)
    assert isinstance(morph, MorphologyStep) and morph.name == "custom" and morph.transition == "compliant"
    assert isinstance(wait, WaitStep) and wait.seconds == 0.5
    assert isinstance(stop, StopStep)


BAD_SCRIPTS = [
    # (steps or top level, the step number (None: top level), words the message must hold)
    ('[[step]]\ngait = "rolling"\nA_deg = 80\ncycles = 1\n', 1, ["A_deg", "<= 70", "80"]),
    ('[[step]]\nwait = 1\n[[step]]\ngait = "sidewinding"\nomega_hz = 4\ncycles = 1\n', 2,
     ["omega_hz must be <= 0.", "got 4"]),
    ('[[step]]\ngait = "twisting"\ncycles = 3\n', 1, ["cycles", "seconds"]),
    ('[[step]]\ngait = "rolling"\n', 1, ["cycles", "seconds"]),
    ('[[step]]\ngait = "rolling"\nA_degs = 30\ncycles = 1\n', 1, ["A_degs", "known keys"]),
    ('[[step]]\ngait = "crawl"\nseconds = 1\n', 1, ["gait must be one of", "crawl"]),
    ('[[step]]\nmorphology = "helix"\n', 1, ["name must be one of", "helix"]),
    ('[[step]]\nbeta_deg = [0, 90]\n', 1, ["beta_deg", "5 entries", "2"]),
    ('[[step]]\nbeta_deg = [0, 0, 200, 0, 0]\n', 1, ["beta_deg[2]", "<= 180", "200"]),
    ('[[step]]\nwait = 1\n[[step]]\nwait = 1\n[[step]]\nG = [0, 1]\n', 3, ["G", "5", "2 entries"]),
    ('[[step]]\nG = 4\n', 1, ["G must be <= 3", "got 4"]),
    ('[[step]]\nG = true\n', 1, ["G must be a number", "True"]),
    ('[[step]]\nwait = -1\n', 1, ["wait must be > 0", "-1"]),
    ('[[step]]\nstop = 1\n', 1, ["stop must be true", "1"]),
    ('[[step]]\ngait = "rolling"\nseconds = 1\ntransition = "fast"\n', 1,
     ["transition must be one of", "fast"]),
    ('[[step]]\ngait = "rolling"\nseconds = 1\nwait = 2\n', 1, ["wait", "does one thing"]),
    ('[settings]\ndeadman_s = 0.5\n[[step]]\nwait = 1\n', None, ["settings.deadman_s", "0.5"]),
    ('[settings]\nrate_hz = 5000\n[[step]]\nwait = 1\n', None, ["settings.rate_hz", "5000"]),
    ('[settings]\nwarp = 1\n[[step]]\nwait = 1\n', None, ["settings.warp", "unknown"]),
    ('tolerance_deg = 0\n[[step]]\nwait = 1\n', None, ["tolerance_deg must be > 0", "0"]),
    ('colour = "red"\n[[step]]\nwait = 1\n', None, ["colour", "known keys"]),
    ('notes = "no steps"\n', None, ["step must be a non-empty array"]),
]


@pytest.mark.parametrize(("body", "step", "words"), BAD_SCRIPTS)
def test_a_bad_script_exits_2_naming_file_step_and_field(
        body: str, step: int | None, words: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\n' + body)
    out = tmp_path / "trials"
    assert run_trial(path, out=out, progress=False, overrides=IN_PROCESS) == 2
    err = capsys.readouterr().err
    assert str(path) in err
    numbered = re.search(rf"{re.escape(str(path))}: step (\d+):", err)
    assert (numbered.group(1) if numbered else None) == (None if step is None else str(step)), err
    for word in words:
        assert word in err, err
    assert not out.exists()  # refused before anything was built or recorded


def test_not_toml_and_missing_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    assert run_trial(bad, progress=False) == 2
    assert f"{bad}: not valid TOML" in capsys.readouterr().err
    bad.write_text("[[step]]\nwait = 1\n")
    assert run_trial(bad, progress=False) == 2
    assert f"{bad}: name must be a string" in capsys.readouterr().err
    assert run_trial(tmp_path / "missing.toml", progress=False) == 2
    assert "cannot read the script" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- the fault


def test_speed_cap_limits_one_motor_and_is_checked() -> None:
    motor = EmulatedMotor(XL2430_W250, 1, position=0.0, operating_mode=4)  # extended position
    motor.write_item("Torque_Enable", 1)
    motor.write_item("Goal_Position", 100_000)
    motor.speed_cap = 0.25
    motor.advance(10.0)
    motor.advance(10.1)
    assert motor.position == pytest.approx(0.25 * XL2430_W250.max_speed_ticks_per_s * 0.1)
    emulator = Emulator({1: XL2430_W250, 2: XL2430_W250}, pacing=False)
    emulator.faults.cap_speed(2, 0.4)
    assert (emulator.motors[1].speed_cap, emulator.motors[2].speed_cap) == (1.0, 0.4)
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(ValueError, match="fraction must be in"):
            emulator.faults.cap_speed(2, bad)
    with pytest.raises(KeyError, match="no motor with ID 9"):
        emulator.faults.cap_speed(9, 0.5)


# ---------------------------------------------------------------------------------------------- trials


@pytest.mark.lockstep
@pytest.mark.parametrize("name", ["sidewinding", "rolling", "environment_transition"])
def test_example_trial_passes_on_the_emulator(name: str, tmp_path: Path, bus_toml: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "trials"
    code = run_trial(EXAMPLES / f"{name}.toml", out=out, config_path=bus_toml, progress=False,
                     overrides=IN_PROCESS)
    printed = capsys.readouterr().out
    meta, report, folder = _only_trial(out)
    assert code == 0, printed
    assert report["verdict"] == "pass" and meta["verdict"] == "pass" and meta["status"] == "done"
    assert "verdict: PASS" in printed and str(folder / "trial.mcap") in printed
    script = load_script(EXAMPLES / f"{name}.toml")
    gaits = [s.gait for s in script.steps if isinstance(s, GaitStep)]
    segments = report["segments"]
    assert [s["gait"]["name"] for s in segments] == [g.name for g in gaits]
    for seg, gait in zip(segments, gaits, strict=True):
        if gait.G == 0:
            assert seg["verdict"] == "pass", seg["failures"]
            amplitudes = [c for c in seg["checks"] if c["check"] == "amplitude"]
            assert len(amplitudes) == 5 and all(c["result"] == "pass" for c in amplitudes)
        else:
            # Compliant lateral undulation: a joint whose cables are both slack cannot be measured. One
            # observable in less than the required share of the segment is "not checkable", never passed.
            # (On the emulator the joints are observable in about 75 to 80 % of a G = 1 segment, right at
            # the report's 80 %, so which joints are checked varies from run to run.)
            need = report["min_observable_share"]
            amplitudes = [c for c in seg["checks"] if c["check"] == "amplitude"]
            assert len(amplitudes) == 5
            for c in amplitudes:
                if c["observable_share"] < need:
                    assert c["result"] == "not_checkable" and "slack" in c["reason"], c
                else:
                    assert c["result"] == "pass", c


@pytest.mark.lockstep
def test_injected_speed_cap_fails_that_joint(tmp_path: Path, bus_toml: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """Joint 2's left cable motor (ID 5) capped at 30 % of its no-load speed cannot keep up with a 60 deg
    wave at 0.222 Hz: its amplitude falls short by more than 5 deg and the report fails joint 2 alone. The
    tracking monitor would (rightly) fault a motor this far off its goal within half a second, so the
    script widens its tolerance: this test is about what the report sees."""
    path = tmp_path / "capped.toml"
    path.write_text('name = "capped"\n[settings]\ntracking_tol_mm = 60\n'
                    '[[step]]\ngait = "lateral_undulation"\nA_deg = 60\nxi = 1.2\nomega_hz = 0.222\n'
                    'cycles = 3\n')
    out = tmp_path / "trials"

    def cap(console: Any) -> None:
        console.controller.robot.emulator.faults.cap_speed(5, 0.3)

    code = run_trial(path, out=out, config_path=bus_toml, progress=False, overrides=IN_PROCESS, on_start=cap)
    printed = capsys.readouterr().out
    _, report, folder = _only_trial(out)
    assert code == 1, printed
    assert report["verdict"] == "fail"
    amplitudes = [c for c in report["segments"][0]["checks"] if c["check"] == "amplitude"]
    failed = [c for c in amplitudes if c["result"] == "fail"]
    assert [c["joint"] for c in failed] == [2], amplitudes
    (joint2,) = failed
    assert joint2["measured"] < joint2["commanded"] - 5.0
    assert joint2["reason"].startswith("joint 2 amplitude")
    assert "verdict: FAIL" in printed
    # milr report on the same file: the same failure, exit 1.
    assert run_report(folder / "trial.mcap") == 1
    assert "joint 2 amplitude" in capsys.readouterr().out


def test_milr_trial_and_report_as_commands(tmp_path: Path, bus_toml: Path) -> None:
    """``python -m server.cli trial`` in a subprocess (the emulator in its own process, paced, as ``milr``
    runs it), then ``milr report`` on the file it recorded, with ``--html``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = tmp_path / "trials"
    trial = subprocess.run(
        [sys.executable, "-m", "server.cli", "trial", str(EXAMPLES / "twisting.toml"), "--out", str(out),
         "--config", str(bus_toml)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=300,
    )
    assert trial.returncode == 0, trial.stdout + trial.stderr
    assert "deadman off" in trial.stdout and "verdict: PASS" in trial.stdout
    assert "step 1/2 twisting" in trial.stderr and "step 2/2 twisting" in trial.stderr  # the progress bars
    meta, report, folder = _only_trial(out)
    speeds = [c for s in report["segments"] for c in s["checks"] if c["check"] == "roll_speed"]
    assert len(speeds) == 10 and all(c["result"] == "pass" for c in speeds)
    assert meta["source"] == "script"

    html = tmp_path / "report.html"
    shown = subprocess.run(
        [sys.executable, "-m", "server.cli", "report", str(folder / "trial.mcap"), "--html", str(html)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=120,
    )
    assert shown.returncode == 0, shown.stdout + shown.stderr
    assert "roll_speed" in shown.stdout and "verdict: PASS" in shown.stdout
    page = html.read_text()
    assert page.startswith("<!DOCTYPE html>") and "<svg" in page
    tighter = subprocess.run(
        [sys.executable, "-m", "server.cli", "report", str(folder / "trial.mcap"), "--tolerance-deg", "2.5"],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=120,
    )
    assert tighter.returncode == 0 and "+- 2.5" in tighter.stdout and "+- 5 " not in tighter.stdout
