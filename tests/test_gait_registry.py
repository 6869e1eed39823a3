"""A gait is one module: the toy standing wave of tests/toy_gait.py, registered, runs through the API on the
emulator, the 3D panel and a recorded trial whose report runs the toy's own checks; unregistered, the
registry is the paper's four again. And the registry refuses a taken name; the API an unknown one (422)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

import kinematics as kin
from kinematics.gaits import SerpenoidGait, standard
from server.core.bounds import GAIT_NAMES, PARAM_BOUNDS, limits_dict
from server.core.errors import Rejected
from server.core.validate import check_gait, gait_from_user
from server.trials import report as trial_report
from tests import toy_gait
from tests.conftest import TEST_BUS_TOML, emulator_controller, take_lease, wait_until

DEG = math.pi / 180
TOY = toy_gait.NAME


@pytest.fixture
def toy() -> Iterator[toy_gait.StandingWave]:
    """The toy gait registered for one test; afterwards the registry is exactly the paper's four again."""
    assert kin.gait_names() == kin.GAITS
    gait = toy_gait.register()
    try:
        yield gait
    finally:
        toy_gait.unregister()
    assert kin.gait_names() == kin.GAITS
    assert TOY not in GAIT_NAMES and toy_gait.CHECK not in trial_report.check_families()


# ---------------------------------------------------------------------------------------------- unit


@pytest.mark.unit
def test_a_second_registration_under_a_taken_name_is_refused(toy: toy_gait.StandingWave) -> None:
    with pytest.raises(ValueError, match=f"gait name '{TOY}' is already registered .*unregister it first"):
        kin.register_gait(toy_gait.StandingWave())
    impostor = SerpenoidGait(name="sidewinding", equations="x", params=standard("A"), morphology="planar")
    with pytest.raises(ValueError, match="gait name 'sidewinding' is already registered"):
        kin.register_gait(impostor)
    assert kin.get_gait("sidewinding") is not impostor  # the paper's is still there
    assert kin.gait_names() == (*kin.GAITS, TOY)
    with pytest.raises(ValueError, match=f"report check '{toy_gait.CHECK}' is already registered"):
        trial_report.register_check(toy_gait.CHECK, toy_gait.standing_wave_checks)


@pytest.mark.unit
def test_a_declaration_outside_the_table_is_refused() -> None:
    wide = kin.ParamRange("A", 0.0, 90 * DEG, "a", "b")
    with pytest.raises(ValueError, match=r"range of A must lie within \[0, 1.22173\]"):
        kin.register_gait(SerpenoidGait(name="wide", equations="x", params=(wide,), morphology="planar"))
    odd = kin.ParamRange("speed", 0, 1, "", "")
    with pytest.raises(ValueError, match=r"params must name fields of .*got 'speed'"):
        kin.register_gait(SerpenoidGait(name="odd", equations="x", params=(odd,), morphology="planar"))
    with pytest.raises(ValueError, match="gait name must be an identifier"):
        kin.register_gait(SerpenoidGait(name="two words", equations="x", params=(), morphology="planar"))
    assert kin.gait_names() == kin.GAITS


@pytest.mark.unit
def test_an_unknown_or_unregistered_gait_is_refused_naming_the_known_ones(toy: toy_gait.StandingWave) -> None:
    assert kin.GaitParams(name=TOY).name == TOY
    with pytest.raises(ValueError, match=r"name must be one of \['lateral_undulation', .*'toy_standing'\], "
                                         r"got 'slithering'"):
        kin.GaitParams(name="slithering")
    with pytest.raises(ValueError, match="default gait"):
        kin.unregister_gait("lateral_undulation")


@pytest.mark.unit
def test_the_toy_wave_is_its_own_and_the_tables_follow_its_declaration(toy: toy_gait.StandingWave) -> None:
    p = kin.GaitParams(name=TOY, A=40 * DEG, xi=1.0, omega=0.5)
    shape = 40 * DEG * np.cos(2 * math.pi * np.arange(5) / 5)
    for phase in (0.3, 1.7, 4.0):
        alpha, beta = kin.gait_angles(TOY, phase, p)
        np.testing.assert_allclose(alpha, shape * math.sin(phase), atol=1e-12)  # a standing wave
        np.testing.assert_array_equal(beta, np.zeros(5))
        lu, _ = kin.gait_angles("lateral_undulation", phase, p)
        assert not np.allclose(alpha, lu)
    np.testing.assert_allclose(kin.gait_amplitudes(TOY, p), np.abs(shape))
    assert kin.gait_morphology(TOY) == "planar"
    # Feasibility works on its own wave: cable speed scales with omega.
    cable, roll = kin.peak_motor_speeds(TOY, p)
    assert cable > 0 and roll == 0.0
    assert kin.peak_motor_speeds(TOY, kin.GaitParams(name=TOY, A=40 * DEG, xi=1.0, omega=1.0))[0] == \
        pytest.approx(2 * cable)
    # The bounds table: which gaits show a parameter, and the toy's own range of A.
    assert TOY in PARAM_BOUNDS["A_deg"].gaits and TOY in PARAM_BOUNDS["G"].gaits
    assert TOY not in PARAM_BOUNDS["A_h_deg"].gaits and TOY not in PARAM_BOUNDS["offset_deg"].gaits
    limits = limits_dict(5)
    assert TOY in limits["gaits"]
    assert limits["gait_params"][TOY]["A_deg"] == {"lo": 0.0, "hi": toy_gait.A_MAX_DEG}
    assert set(limits["gait_params"][TOY]) == {"A_deg", "xi", "omega_hz", "G"}
    assert limits["gait_params"]["lateral_undulation"]["A_deg"]["hi"] == 70.0
    # Validation reads the declaration: 50 deg is fine for lateral undulation, not for the toy.
    geometry = kin.RobotGeometry()
    check_gait(gait_from_user("lateral_undulation", {"A_deg": 50, "omega_hz": 0.05}), geometry=geometry,
               speed_margin=0.5)
    with pytest.raises(Rejected) as refused:
        check_gait(gait_from_user(TOY, {"A_deg": 50, "omega_hz": 0.05}), geometry=geometry, speed_margin=0.5)
    assert refused.value.field == "A_deg"
    assert refused.value.message == "A_deg must be <= 45 (the toy gait's own limit), got 50"
    # Not a travelling wave: xi cannot be read back from its phases.
    with pytest.raises(ValueError, match=r"gait must be one of \['lateral_undulation', 'sidewinding', "
                                         r"'rolling'\], got 'toy_standing'"):
        kin.fit_spatial_frequency([0.0, 0.1, 0.2, 0.3, 0.4], TOY)


# ---------------------------------------------------------------------------------------------- API


def _settled(client: TestClient, gait: str) -> dict[str, Any]:
    def ok() -> dict[str, Any] | None:
        s = client.get("/api/state").json()
        done = s["mode"] == "running" and s["gait"]["name"] == gait and s["envelope"] == 1.0
        return s if done and s["gait_effective"] == s["gait"] else None

    return wait_until(ok, timeout_s=30.0, what=f"{gait} running at full amplitude")


@pytest.mark.integration
def test_the_toy_gait_runs_through_the_api_on_the_emulator(toy: toy_gait.StandingWave) -> None:
    with emulator_controller() as (_, app), TestClient(app) as client:
        schema = client.get("/openapi.json").json()["components"]["schemas"]["GaitRequest"]
        assert schema["properties"]["name"]["enum"] == [*kin.GAITS, TOY]
        assert TOY in client.get("/api/limits").json()["gaits"]
        lease = take_lease(client)
        r = client.put("/api/gait", json={"name": "slithering"}, headers=lease)
        assert r.status_code == 422
        (err,) = r.json()["errors"]
        assert err["field"] == "name"
        assert err["message"] == ("name must be one of lateral_undulation, sidewinding, rolling, twisting, "
                                  f"{TOY}, got 'slithering'")
        r = client.put("/api/gait", json={"name": TOY, "A_deg": 50}, headers=lease)
        assert r.status_code == 422 and r.json()["errors"] == [
            {"field": "A_deg", "message": "A_deg must be <= 45 (the toy gait's own limit), got 50"}]

        body = {"name": TOY, "A_deg": 30, "xi": 1.1, "omega_hz": 0.2}
        r = client.put("/api/gait", json=body, headers=lease)
        assert r.status_code == 202, r.text
        assert client.post("/api/run", headers=lease).status_code == 202
        first = _settled(client, TOY)
        params = kin.GaitParams(name=TOY, A=30 * DEG, xi=1.1, omega=0.2)
        phases = set()
        for _ in range(5):
            s = wait_until(lambda: (x := client.get("/api/state").json())["phase_rad"] not in phases and x,
                           what="the wave to advance")
            phases.add(s["phase_rad"])
            want, _ = kin.gait_angles(TOY, s["phase_rad"], params)
            np.testing.assert_allclose(s["joints"]["alpha_cmd_deg"], np.degrees(want), atol=1e-3)
            np.testing.assert_allclose(s["joints"]["beta_cmd_deg"], 0.0, atol=1e-9)
        assert first["morphology"]["name"] == "planar" and len(phases) == 5
        # It moves: the measured bends follow the commanded standing wave on the emulator's cables.
        s = wait_until(lambda: (x := client.get("/api/state").json())["joints"]["measured_fresh"] and x)
        assert np.max(np.abs(np.array(s["joints"]["alpha_meas_deg"]) - s["joints"]["alpha_cmd_deg"])) < 10.0
        assert client.post("/api/stop", headers=lease).status_code == 202


# ---------------------------------------------------------------------------------------------- scene


@pytest.mark.integration
def test_the_panel_has_a_button_for_the_toy_gait_and_it_selects_it(toy: toy_gait.StandingWave) -> None:
    from tests.e2e.stack import open_wire_client, running_stack, take_in_panel

    with running_stack() as stack:
        panel = stack.scene.panel
        assert list(panel.gait_buttons) == [*kin.GAITS, TOY]
        assert panel.gait_buttons[TOY].label == "toy standing"
        client, cid = open_wire_client(stack)
        try:
            take_in_panel(stack, client, cid)
            client.click(panel.gait_buttons[TOY])
            wait_until(lambda: stack.controller.snapshot().gait.name == TOY, what="the toy gait selected")
            wait_until(lambda: panel.gait_buttons[TOY].color == "blue", what="the toy's button to light")
            # Its own parameters are shown, the others hidden.
            sliders = panel.sliders
            wait_until(lambda: not sliders["A_h_deg"].visible and not sliders["offset_deg"].visible,
                       what="the sliders of other gaits to hide")
            assert panel.sliders["A_deg"].visible and panel.sliders["xi"].visible
        finally:
            client.close()


# ---------------------------------------------------------------------------------------------- trial


@pytest.mark.integration
@pytest.mark.lockstep
def test_a_recorded_toy_trial_is_judged_by_the_toys_own_checks(toy: toy_gait.StandingWave,
                                                                tmp_path: Path) -> None:
    from server.cli.trial import run_trial

    bus_toml = tmp_path / "robot.toml"
    bus_toml.write_text(TEST_BUS_TOML)
    script = tmp_path / "toy.toml"
    script.write_text(f'name = "toy"\n[[step]]\ngait = "{TOY}"\nA_deg = 30\nxi = 1.1\nomega_hz = 0.2\n'
                      'cycles = 3\n')
    out = tmp_path / "trials"
    code = run_trial(script, out=out, config_path=bus_toml, progress=False,
                     overrides={"pacing": False, "emulator_process": False, "lockstep": True})
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    import json

    report = json.loads((folder / "report.json").read_text())
    assert code == 0, report["failures"]
    (seg,) = report["segments"]
    assert seg["gait"]["name"] == TOY and seg["verdict"] == "pass", seg["failures"]
    kinds = [c["check"] for c in seg["checks"]]
    # The toy's own family (amplitude per joint, then "standing"), then the paper's plane check; none of
    # the travelling-wave checks (spatial frequency, phase drift) a paper gait gets.
    assert kinds == ["amplitude"] * 5 + ["standing"] + ["beta"] * 5
    amplitudes = [c for c in seg["checks"] if c["check"] == "amplitude"]
    want = [abs(30 * math.cos(2 * math.pi * 1.1 * j / 5)) for j in range(5)]
    assert [c["commanded"] for c in amplitudes] == pytest.approx(want, abs=0.5)
    assert all(c["result"] == "pass" for c in seg["checks"])
    assert seg["cycles"] >= 2.0
