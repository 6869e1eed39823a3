"""`milr trial --backend sim`: every shipped example runs on the twin, records its ground truth, and the
recording validates against the published schema."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from server.cli.trial import run_trial
from server.trials.mcapio import read_states
from server.trials.schema import state_schema

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples" / "trials").glob("*.toml"))


def _only_trial(out: Path) -> tuple[dict[str, Any], Path]:
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    return json.loads((folder / "meta.json").read_text()), folder


@pytest.mark.lockstep
@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.stem)
def test_every_shipped_example_runs_on_the_twin(example: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "trials"
    code = run_trial(example, backend="sim", out=out, progress=False, sim={"sim.speed": math.inf})
    printed = capsys.readouterr().out
    meta, folder = _only_trial(out)
    assert code == 0, printed
    assert meta["status"] == "done" and meta["verdict"] == "pass", meta
    states = [s for _, s in read_states(folder / "trial.mcap")]
    assert states and all(s["backend"] == "sim" for s in states)
    # Every tick carries the twin's ground truth, and physics time advances with the loop (lockstep).
    assert all(s["world"] is not None and len(s["world"]["alpha_true_deg"]) == 5 for s in states)
    sim_t = [s["world"]["sim_time_s"] for s in states]
    assert all(b > a for a, b in itertools.pairwise(sim_t))
    assert sim_t[-1] - sim_t[0] == pytest.approx(states[-1]["t"] - states[0]["t"], abs=0.05)
    # The schema checked once, then one validator (jsonschema.validate checks the schema at every call).
    schema = state_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    for s in states[:: max(1, len(states) // 20)]:
        validator.validate(s)


def test_milr_trial_on_the_twin_at_four_times_real_time(tmp_path: Path) -> None:
    out = tmp_path / "trials"
    script = ROOT / "examples" / "trials" / "twisting.toml"
    run = subprocess.run(
        [sys.executable, "-m", "server.cli", "trial", str(script), "--backend", "sim", "--sim-speed", "4",
         "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    meta, folder = _only_trial(out)
    states = [s for _, s in read_states(folder / "trial.mcap")]
    trial_s = states[-1]["t"] - states[0]["t"]
    # At 4x the loop ticks up to 400 times a wall second, which is at most 100 Hz in loop time (what it
    # reports; a wall-time rate would read up to 400 Hz), and physics time keeps pace with loop time.
    rate = states[-1]["loop"]["rate_hz"]
    assert 0 < rate <= 1.1 * states[-1]["loop"]["nominal_rate_hz"], rate
    sim_s = states[-1]["world"]["sim_time_s"] - states[0]["world"]["sim_time_s"]
    assert sim_s == pytest.approx(trial_s, rel=0.1)
    assert meta["verdict"] == "pass"


@pytest.mark.parametrize("bad", [["--sim-speed", "0"], ["--sim-speed", "fast"], ["--arena", "maze"],
                                 ["--sim-seed", "-1"]])
def test_bad_sim_flags_exit_2_naming_the_flag(bad: list[str]) -> None:
    run = subprocess.run([sys.executable, "-m", "server.cli", "trial", "x.toml", "--backend", "sim", *bad],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert bad[0] in run.stderr and bad[1] in run.stderr
