"""The API end to end: TestClient over the app over the Controller over the in-memory fake robot
(``hardware.fake.FakeRobot``: its motors follow their goals at the datasheet speed, so a Run that moves
nothing, or moves it wrong, still fails here). The wire under the same app is tests/test_robot_emulator.py's
and the fault matrix's subject. No mocks of the core or the app."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

import kinematics as kin
from server.api.auth import SESSION_COOKIE
from server.core.bounds import PARAM_BOUNDS
from tests.conftest import FAKE, take_lease, wait_mode, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture
def controller_defaults() -> Mapping[str, Any]:
    """Every controller here (``client``, ``controller_app``, ``make_controller``) is on the fake robot."""
    return FAKE

DEG = math.pi / 180


def _params(g: dict[str, Any]) -> Any:
    return kin.GaitParams(
        name=g["name"], A=g["A_deg"] * DEG, xi=g["xi"], omega=g["omega_hz"], G=g["G"], A_h=g["A_h_deg"] * DEG,
        A_v=g["A_v_deg"] * DEG, roll_speed=g["roll_speed_deg_s"] * DEG, offset=g["offset_deg"] * DEG,
    )


def _raw(client: TestClient, method: str, path: str, body: bytes, lease: dict[str, str]) -> Any:
    """A request with a literal JSON body (NaN is not something ``json=`` would send)."""
    return client.request(method, path, content=body, headers={**lease, "content-type": "application/json"})


def _settled(client: TestClient, gait: str) -> dict[str, Any]:
    """A running state of ``gait`` whose ramp is complete and parameters reached their targets."""
    def ok() -> dict[str, Any] | None:
        s = client.get("/api/state").json()
        done = s["mode"] == "running" and s["gait"]["name"] == gait and s["envelope"] == 1.0
        return s if done and s["gait_effective"] == s["gait"] else None

    return wait_until(ok, timeout_s=20.0, what=f"{gait} running at full amplitude")


def test_health(client: TestClient) -> None:
    r = client.get("/api/health")
    assert r.status_code == 200 and r.json() == {"status": "ok", "backend": "fake"}


def test_state_has_every_documented_field(client: TestClient) -> None:
    s = client.get("/api/state").json()
    assert s["mode"] == "idle" and s["motion"] == "idle" and s["safety"] == "ok"
    assert set(s["gait"]) == {"name", "A_deg", "xi", "omega_hz", "G", "A_h_deg", "A_v_deg",
                              "roll_speed_deg_s", "offset_deg", "flip_compensation"}
    assert set(s["gait_effective"]) == set(s["gait"])
    assert set(s["morphology"]) == {"name", "beta_deg"} and len(s["morphology"]["beta_deg"]) == 5
    for key in ("alpha_cmd_deg", "alpha_meas_deg", "beta_cmd_deg", "beta_meas_deg", "cable_left_cmd_mm",
                "cable_right_cmd_mm", "cable_left_meas_mm", "cable_right_meas_mm", "load_left", "load_right"):
        assert len(s["joints"][key]) == 5, key
    assert s["joints"]["measured_fresh"] is True
    ids = s["joints"]["cable_left_ids"] + s["joints"]["cable_right_ids"] + s["joints"]["roll_ids"]
    assert sorted(ids) == list(range(1, 16))
    assert sorted(m["motor_id"] for m in s["motors"]) == list(range(1, 16))
    assert {"motor_id", "model", "temperature_c", "voltage_v", "error_bits", "alert"} <= set(s["motors"][0])
    assert {"rate_hz", "lateness_p50_ms", "lateness_p99_ms", "overruns"} <= set(s["loop"])
    assert s["faults"] == [] and s["lease"] is None and s["world"] is None
    assert isinstance(s["t"], float) and isinstance(s["tick"], int)
    # The fake robot starts straight with its planes aligned; the server measures that.
    assert np.allclose(s["joints"]["alpha_meas_deg"], 0.0, atol=1.0)
    assert np.allclose(s["joints"]["beta_meas_deg"], 0.0, atol=1.0)


@pytest.mark.parametrize("gait", ["lateral_undulation", "sidewinding", "rolling", "twisting"])
def test_every_gait_runs_and_commands_the_paper_angles(client: TestClient, gait: str) -> None:
    lease = take_lease(client)
    body = {"name": gait, "A_deg": 25.0, "xi": 1.1, "omega_hz": 0.15, "G": 0.0,
            "A_h_deg": 20.0, "A_v_deg": 25.0, "roll_speed_deg_s": 8.0}
    assert client.put("/api/gait", json=body, headers=lease).status_code == 202
    assert client.post("/api/run", headers=lease).status_code == 202
    s = _settled(client, gait)
    want_morph = kin.gait_morphology(gait)
    beta0 = np.radians(s["morphology"]["beta_deg"])
    if want_morph is not None:
        assert s["morphology"]["name"] == want_morph
        assert np.allclose(beta0, kin.morphology_beta(want_morph, 5), atol=1e-9)
    p = _params(s["gait"])
    # The loop integrates the phase; at that phase the command is the paper's template.
    if gait == "twisting":
        t = s["roll_angle_rad"] / p.roll_speed
        assert t > 0
    else:
        t = s["phase_rad"] / (2 * math.pi * p.omega)
    alpha, beta = kin.joint_angles(gait, t, p, 5, beta0=beta0)
    assert np.allclose(s["joints"]["alpha_cmd_deg"], np.degrees(alpha), atol=1e-6)
    if gait == "twisting":
        assert np.allclose(np.radians(s["joints"]["beta_cmd_deg"]), beta, atol=1e-6)
    else:
        assert np.allclose(np.radians(s["joints"]["beta_cmd_deg"]), beta, atol=1e-9)
    # Cable commands are paper Eq. 2 of those angles.
    left, right = kin.compliant_cable_lengths(alpha, kin.gait_amplitudes(gait, p), p.G, kin.RobotGeometry())
    assert np.allclose(s["joints"]["cable_left_cmd_mm"], left * 1e3, atol=1e-6)
    assert np.allclose(s["joints"]["cable_right_cmd_mm"], right * 1e3, atol=1e-6)
    # The robot follows: measured within the paper's +-5 deg criterion (polled, since a read taken
    # while the loaded box starved the gait thread can lag a little).
    errors: list[tuple[float, float]] = []

    def tracking() -> bool:
        x = client.get("/api/state").json()
        if not x["joints"]["measured_fresh"]:
            return False
        j = x["joints"]
        errors.append((float(np.abs(np.subtract(j["alpha_meas_deg"], j["alpha_cmd_deg"])).max()),
                       float(np.abs(np.subtract(j["beta_meas_deg"], j["beta_cmd_deg"])).max())))
        return errors[-1][0] < 5.0 and errors[-1][1] < 5.0

    wait_until(tracking, timeout_s=5.0, what=lambda: f"measured within 5 deg (errors seen {errors[-5:]})")
    # And a controlled stop brings it back to idle, straight.
    assert client.post("/api/stop").status_code == 202
    s = wait_mode(client, "idle")
    assert np.allclose(s["joints"]["alpha_cmd_deg"], 0.0, atol=1e-9)


@pytest.mark.parametrize("mode", ["home", "compliant"])
def test_gait_change_needing_another_morphology_transitions_and_arrives(
    client: TestClient, mode: str
) -> None:
    lease = take_lease(client)
    assert client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 20, "omega_hz": 0.2},
                      headers=lease).status_code == 202
    assert client.post("/api/run", headers=lease).status_code == 202
    _settled(client, "lateral_undulation")
    r = client.put("/api/gait", json={"name": "sidewinding", "A_h_deg": 15, "A_v_deg": 20, "omega_hz": 0.2,
                                      "G": 0.0, "transition": mode}, headers=lease)
    assert r.status_code == 202
    s = wait_mode(client, "transitioning", timeout_s=5)
    assert s["transition"]["target_beta_deg"] == [90.0, 0.0, -90.0, 0.0, 90.0]
    assert s["transition"]["resume"] is True and s["transition"]["mode"] == mode
    seen: list[dict[str, Any]] = []

    def arrived() -> dict[str, Any] | None:
        x = client.get("/api/state").json()
        seen.append(x)
        return x if x["mode"] == "running" else None

    s = wait_until(arrived, timeout_s=30, what="running again after the transition")
    rolling = [x for x in seen if (x["transition"] or {}).get("phase") == "roll"]
    assert rolling, "never saw the roll phase"
    during = [x["gait_effective"]["G"] for x in seen if x["transition"]]
    if mode == "home":
        # The paper's sequence with clearance: the planes turn only while the joints are straight, and
        # compliance is never raised.
        for x in rolling:
            assert np.allclose(x["joints"]["alpha_cmd_deg"], 0.0, atol=1e-9)
        assert max(during) == 0.0
    else:
        # Among obstacles: G is raised to the transition's compliance first and held while rolling.
        assert all(x["gait_effective"]["G"] >= 0.99 for x in rolling)
    assert s["morphology"] == {"name": "sidewinding", "beta_deg": [90.0, 0.0, -90.0, 0.0, 90.0]}
    # ... and the measured planes arrived.
    s = wait_until(lambda: (x := client.get("/api/state").json())["joints"]["measured_fresh"] and x)
    assert np.allclose(s["joints"]["beta_meas_deg"], [90, 0, -90, 0, 90], atol=5.0)
    # G is restored to the gait's value after the transition (by the slew limiter).
    s = _settled(client, "sidewinding")
    assert s["gait_effective"]["G"] == 0.0


def test_an_unknown_transition_mode_is_refused_naming_the_choices(client: TestClient) -> None:
    lease = take_lease(client)
    r = client.put("/api/morphology", json={"name": "sidewinding", "transition": "teleport"}, headers=lease)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "transition"
    assert "home, compliant" in r.json()["detail"] and "teleport" in r.json()["detail"]
    assert client.get("/api/state").json()["mode"] == "idle"


def test_custom_morphology_is_accepted(client: TestClient) -> None:
    lease = take_lease(client)
    beta = [30.0, -45.0, 10.0, 0.0, 60.0]
    assert client.put("/api/morphology", json={"beta_deg": beta}, headers=lease).status_code == 202
    wait_mode(client, "transitioning", timeout_s=5)
    s = wait_mode(client, "idle", timeout_s=30)
    assert s["morphology"]["name"] == "custom"
    assert np.allclose(s["morphology"]["beta_deg"], beta)
    s = wait_until(lambda: (x := client.get("/api/state").json())["joints"]["measured_fresh"] and x)
    assert np.allclose(s["joints"]["beta_meas_deg"], beta, atol=5.0)


def test_omega_change_keeps_phase_continuous(client: TestClient) -> None:
    lease = take_lease(client)
    client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 20, "omega_hz": 0.1}, headers=lease)
    client.post("/api/run", headers=lease)
    before = _settled(client, "lateral_undulation")
    assert client.patch("/api/gait", json={"omega_hz": 0.3}, headers=lease).status_code == 202
    after = wait_until(
        lambda: (x := client.get("/api/state").json())["gait_effective"]["omega_hz"] == 0.3 and x
    )
    # The phase advanced by about omega*dt over the elapsed time; it did not restart at omega*t.
    dt = after["t"] - before["t"]
    dphi = (after["phase_rad"] - before["phase_rad"]) % (2 * math.pi)
    assert dphi <= 2 * math.pi * 0.3 * dt + 1e-6
    assert dphi >= 2 * math.pi * 0.1 * dt - 1e-6


def test_amplitude_change_ramps(client: TestClient) -> None:
    lease = take_lease(client)
    client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 10, "omega_hz": 0.1}, headers=lease)
    client.post("/api/run", headers=lease)
    _settled(client, "lateral_undulation")
    client.patch("/api/gait", json={"A_deg": 60, "omega_hz": 0.05}, headers=lease)
    s = wait_until(lambda: (x := client.get("/api/state").json())["gait"]["A_deg"] == 60 and x)
    # 50 deg at the default 60 deg/s takes ~0.8 s: a state right after shows a value in between.
    mid = [client.get("/api/state").json()["gait_effective"]["A_deg"] for _ in range(3)]
    assert any(10 < a < 60 for a in mid) or s["gait_effective"]["A_deg"] < 60
    _settled(client, "lateral_undulation")


def test_estop_from_a_non_holder_latches_until_reset(client: TestClient) -> None:
    lease = take_lease(client, "alice")
    client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 20}, headers=lease)
    client.post("/api/run", headers=lease)
    wait_mode(client, "running")
    r = client.post("/api/estop")  # no lease: anyone watching may e-stop
    assert r.status_code == 202
    s = wait_mode(client, "estop")
    assert s["last_command"]["kind"] == "EStop"
    # Run while in estop is impossible: 409 with the reason, mode unchanged.
    r = client.post("/api/run", headers=lease)
    assert r.status_code == 409 and "e-stop" in r.json()["detail"]
    assert client.get("/api/state").json()["mode"] == "estop"
    # Reset needs the lease, and brings it back to idle.
    assert client.post("/api/reset").status_code == 409
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 200 and r.json()["mode"] == "idle"
    assert client.post("/api/run", headers=lease).status_code == 202
    wait_mode(client, "running")


def test_stop_needs_no_lease(client: TestClient) -> None:
    lease = take_lease(client, "alice")
    client.post("/api/run", headers=lease)
    wait_mode(client, "running")
    assert client.post("/api/stop").status_code == 202
    wait_mode(client, "idle")


def test_lease_conflicts_give_409_naming_the_holder(
    client: TestClient, controller_app: tuple[Any, Any]
) -> None:
    r = client.post("/api/run")
    assert r.status_code == 409 and "nobody" in r.json()["detail"]
    lease = take_lease(client, "alice")
    bob = TestClient(controller_app[1])  # another browser: its own cookie jar, so its own session
    r = bob.post("/api/lease", json={"name": "bob"})
    assert r.status_code == 409 and "alice" in r.json()["detail"] and r.json()["holder"] == "alice"
    for method, path, body in (("post", "/api/run", None), ("put", "/api/gait", {"name": "sidewinding"}),
                               ("patch", "/api/gait", {"A_deg": 10}), ("post", "/api/home", None),
                               ("put", "/api/morphology", {"name": "sidewinding"}),
                               ("post", "/api/reset", None), ("post", "/api/motors/3/reboot", None),
                               ("post", "/api/reconnect", None)):
        r = client.request(method, path, json=body, headers={"X-Lease": "bogus"})
        assert r.status_code == 409 and "alice" in r.json()["detail"], (path, r.text)
    assert client.get("/api/state").json()["mode"] == "idle"
    # The snapshot is published by the next tick: wait for it rather than race a loaded gait thread.
    wait_until(lambda: (client.get("/api/state").json()["lease"] or {}).get("holder") == "alice",
             what="the lease to show alice")
    assert client.request("DELETE", "/api/lease", headers=lease).json() == {"released": "alice"}
    wait_until(lambda: client.get("/api/state").json()["lease"] is None, what="the lease to show as free")
    take_lease(bob, "bob")


@pytest.mark.parametrize("stale_s", [1000.0, 0.05])
def test_a_silent_holders_lease_can_be_taken_over(make_controller: Any, stale_s: float) -> None:
    _, app = make_controller(lease_stale_s=stale_s)
    with TestClient(app) as alice, TestClient(app) as bob:
        take_lease(alice, "alice")  # and never heard from again
        assert bob.post("/api/lease", json={"name": "bob"}).status_code == 409  # no takeover asked
        assert bob.post("/api/lease", json={"name": "bob", "takeover": "yes"}).status_code == 422  # strict
        if stale_s > 100:
            r = bob.post("/api/lease", json={"name": "bob", "takeover": True})
            assert r.status_code == 409 and r.json()["holder"] == "alice", r.text
            return
        r = wait_until(lambda: (x := bob.post("/api/lease", json={"name": "bob", "takeover": True})
                                ).status_code == 200 and x, what="alice to go stale")
        assert r.json()["holder"] == "bob"
        assert bob.get("/api/lease").json()["yours"] is True
        assert alice.get("/api/lease").json()["yours"] is False

        def warned() -> bool:
            return any(w["code"] == "lease_takeover" for w in bob.get("/api/state").json()["warnings"])

        wait_until(warned, what="the takeover warning")


BAD_INPUTS = [
    ("put", "/api/gait", {"name": "lateral_undulation", "A_deg": 85}, "A_deg",
     ["A_deg", "70", "85", "bend limit"]),
    ("put", "/api/gait", {"name": "lateral_undulation", "A_deg": 80}, "A_deg", ["A_deg", "<= 70", "got 80"]),
    # A negative amplitude cannot even be built into a gait value: still the bound's message.
    ("put", "/api/gait", {"name": "rolling", "A_deg": -7}, "A_deg", ["A_deg", ">= 0", "magnitude", "got -7"]),
    ("patch", "/api/gait", {"A_deg": 85}, "A_deg", ["A_deg", "70", "85"]),
    ("patch", "/api/gait", {"xi": -0.5}, "xi", ["xi", ">= 0", "-0.5"]),
    ("patch", "/api/gait", {"xi": -7}, "xi", ["xi", ">= 0", "got -7"]),
    ("patch", "/api/gait", {"G": 7}, "G", ["G", "<= 3", "7"]),
    ("patch", "/api/gait", {"G": 1000}, "G", ["G", "<= 3", "got 1000"]),
    ("patch", "/api/gait", {"G": -1}, "G", ["G", ">= 0", "-1"]),
    ("patch", "/api/gait", {"offset_deg": 71}, "offset_deg", ["offset_deg", "<= 70", "got 71"]),
    # The turning offset shares the bend limit with the amplitude (default A 30 deg).
    ("patch", "/api/gait", {"offset_deg": 50}, "offset_deg", ["|A_deg| + |offset_deg|", "70", "80"]),
    ("patch", "/api/gait", {"A_deg": 40, "offset_deg": -40}, "offset_deg", ["offset_deg", "70", "80"]),
    # Strict types: a string or a bool is not a number, even one that looks like it.
    ("patch", "/api/gait", {"A_deg": "lots"}, "A_deg", ["A_deg", "lots"]),
    ("patch", "/api/gait", {"A_deg": "20"}, "A_deg", ["A_deg", "valid number", "'20'"]),
    ("patch", "/api/gait", {"G": True}, "G", ["G", "valid number", "True"]),
    ("put", "/api/morphology", {"beta_deg": [0, 0, "0", 0, 0]}, "beta_deg[2]", ["beta_deg[2]", "'0'"]),
    ("patch", "/api/gait", {}, "body", ["at least one"]),
    ("patch", "/api/gait", {"name": "sidewinding"}, "name", ["name", "not a known field"]),
    ("put", "/api/gait", {"name": "slithering"}, "name", ["name", "slithering", "sidewinding"]),
    ("put", "/api/gait", {"A_deg": 20}, "name", ["name", "required"]),
    ("put", "/api/morphology", {"beta_deg": [0, 0, 0]}, "beta_deg", ["beta_deg", "5", "got 3"]),
    ("put", "/api/morphology", {"beta_deg": [0, 0, 0, 0, 0, 0]}, "beta_deg", ["beta_deg", "5", "got 6"]),
    ("put", "/api/morphology", {"beta_deg": [0, 0, 0, 0, 400]}, "beta_deg[4]", ["beta_deg[4]", "180", "400"]),
    ("put", "/api/morphology", {"name": "pretzel"}, "name", ["name", "pretzel", "planar"]),
    ("put", "/api/morphology", {}, "body", ["exactly one of name or beta_deg"]),
    ("put", "/api/morphology", {"name": "planar", "beta_deg": [0, 0, 0, 0, 0]}, "body", ["exactly one of"]),
    # The paper's "4 Hz" at 60 deg is beyond the spool motors: refused, naming the feasible bound.
    ("put", "/api/gait", {"name": "rolling", "A_deg": 60, "xi": 1.2, "omega_hz": 4}, "omega_hz",
     ["omega_hz must be <=", "got 4", "2XL430"]),
    ("patch", "/api/gait", {"omega_hz": 4.5}, "omega_hz", ["omega_hz", "got 4.5"]),
    ("patch", "/api/gait", {"omega_hz": 9}, "omega_hz", ["omega_hz", "<= 5", "9"]),
    ("patch", "/api/gait", {"roll_speed_deg_s": 59}, None, []),  # twisting is not running: only bounds apply
    ("patch", "/api/gait", {"A_deg": 20, "G": 1}, None, []),  # JSON integers are numbers
]


@pytest.mark.parametrize(("method", "path", "body", "field", "needles"), BAD_INPUTS)
def test_bad_input_gets_422_naming_field_bound_value_and_changes_nothing(
    client: TestClient, method: str, path: str, body: dict[str, Any], field: str | None, needles: list[str]
) -> None:
    lease = take_lease(client)
    before = client.get("/api/state").json()
    r = client.request(method, path, json=body, headers=lease)
    if not needles:  # the control case: an in-range value is accepted
        assert r.status_code == 202, r.text
        return
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    for needle in needles:
        assert needle in detail, (needle, detail)
    assert r.json()["errors"][0]["field"] == field, r.json()
    assert "/api" not in detail and "422" not in detail  # plain words, no URL, no status code
    after = client.get("/api/state").json()
    assert after["gait"] == before["gait"] and after["morphology"] == before["morphology"]
    assert after["mode"] == before["mode"] and after["last_command"] == before["last_command"]


@pytest.mark.parametrize(("method", "path", "body", "field"), [
    ("patch", "/api/gait", b'{"G": NaN}', "G"),
    ("patch", "/api/gait", b'{"A_deg": NaN}', "A_deg"),
    ("patch", "/api/gait", b'{"omega_hz": Infinity}', "omega_hz"),
    ("put", "/api/gait", b'{"name": "sidewinding", "A_v_deg": NaN}', "A_v_deg"),
    ("put", "/api/morphology", b'{"beta_deg": [0, 0, NaN, 0, 0]}', "beta_deg[2]"),
])
def test_non_finite_values_are_refused_by_the_core(
    client: TestClient, method: str, path: str, body: bytes, field: str
) -> None:
    lease = take_lease(client)
    before = client.get("/api/state").json()
    r = _raw(client, method, path, body, lease)
    assert r.status_code == 422, r.text
    assert r.json()["errors"] == [{"field": field, "message": r.json()["detail"]}]
    assert r.json()["detail"].startswith(f"{field} must be a finite number")
    after = client.get("/api/state").json()
    assert after["gait"] == before["gait"] and after["morphology"] == before["morphology"]
    assert after["last_command"] == before["last_command"]


def test_malformed_bodies_get_422_on_the_body(client: TestClient) -> None:
    lease = take_lease(client)
    for body, needle in ((b"{bad", "not valid JSON"), (b"[1, 2]", "JSON object")):
        r = _raw(client, "patch", "/api/gait", body, lease)
        assert r.status_code == 422, r.text
        assert r.json()["errors"][0]["field"] == "body" and needle in r.json()["detail"]


def test_offset_is_patched_live_and_shows_in_the_state(client: TestClient) -> None:
    lease = take_lease(client)
    assert client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 20, "omega_hz": 0.1},
                      headers=lease).status_code == 202
    assert client.post("/api/run", headers=lease).status_code == 202
    _settled(client, "lateral_undulation")
    assert client.patch("/api/gait", json={"offset_deg": 15}, headers=lease).status_code == 202
    s = wait_until(lambda: (x := client.get("/api/state").json())["gait"]["offset_deg"] == 15 and x)
    assert s["gait"]["A_deg"] == 20  # a patch changes only what it names
    s = _settled(client, "lateral_undulation")
    assert s["gait_effective"]["offset_deg"] == 15
    # The wave is Eq. 4 plus the offset on every joint.
    p = _params(s["gait"])
    t = s["phase_rad"] / (2 * math.pi * p.omega)
    straight, _ = kin.joint_angles("lateral_undulation", t, replace(p, offset=0.0), 5)
    assert np.allclose(np.subtract(s["joints"]["alpha_cmd_deg"], np.degrees(straight)), 15.0, atol=1e-6)


def test_put_leaves_out_parameters_at_their_defaults(client: TestClient) -> None:
    lease = take_lease(client)
    assert client.patch("/api/gait", json={"offset_deg": 10, "G": 1.5}, headers=lease).status_code == 202
    assert client.put("/api/gait", json={"name": "sidewinding"}, headers=lease).status_code == 202
    g = wait_until(lambda: (x := client.get("/api/state").json()["gait"])["name"] == "sidewinding" and x)
    assert g == {"name": "sidewinding", **{k: b.default for k, b in PARAM_BOUNDS.items()},
                 "flip_compensation": False}


def test_limits_come_from_the_bounds_table(client: TestClient) -> None:
    limits = client.get("/api/limits").json()
    assert list(limits["params"]) == list(PARAM_BOUNDS)
    off = limits["params"]["offset_deg"]
    assert (off["lo"], off["hi"], off["default"], off["unit"]) == (-70, 70, 0, "deg")
    assert off["gaits"] == ["lateral_undulation"]
    assert limits["beta_deg"]["lo"] == -180 and limits["bend_limit_deg"] == 70
    assert limits["morphologies"]["sidewinding"] == [90.0, 0.0, -90.0, 0.0, 90.0]
    assert set(limits["gaits"]) == set(kin.GAITS)


@pytest.mark.parametrize(("name", "needle"), [("", "1 to 64"), ("x" * 65, "1 to 64"), (3, "valid string")])
def test_a_bad_operator_name_gets_no_lease(client: TestClient, name: Any, needle: str) -> None:
    r = client.post("/api/lease", json={"name": name})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "name" and needle in r.json()["detail"]
    assert client.get("/api/lease").json()["holder"] is None


def test_session_cookie_ties_the_lease_to_one_browser(
    client: TestClient, controller_app: tuple[Any, Any]
) -> None:
    r = client.get("/api/health")
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{SESSION_COOKIE}=") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    session = client.cookies[SESSION_COOKIE]
    assert "set-cookie" not in client.get("/api/health").headers  # set once, then carried
    free = {"holder": None, "yours": False, "lease": None, "deadman_s": 0.0}
    assert client.get("/api/lease").json() == free
    lease = take_lease(client, "alice")["X-Lease"]
    other = TestClient(controller_app[1])  # another browser: its own cookie jar
    assert client.get("/api/lease").json() == {"holder": "alice", "yours": True, "lease": lease,
                                               "deadman_s": 0.0}
    assert other.get("/api/lease").json() == {"holder": "alice", "yours": False, "lease": None,
                                              "deadman_s": 0.0}
    assert other.cookies[SESSION_COOKIE] != session
    # The same session asking again gets its own grant back (the page and the 3D panel are one operator).
    r = client.post("/api/lease", json={"name": "alice"})
    assert r.status_code == 200 and r.json()["lease"] == lease
    r = other.post("/api/lease", json={"name": "bob"})
    assert r.status_code == 409 and r.json()["holder"] == "alice"
    # A cookie that is not a session id the server issued is replaced, never trusted.
    forged = TestClient(controller_app[1])
    assert forged.get("/api/lease", headers={"cookie": f"{SESSION_COOKIE}=x"}).json()["yours"] is False
    assert forged.cookies[SESSION_COOKIE] not in ("x", session)
    client.request("DELETE", "/api/lease", headers={"X-Lease": lease})
    assert client.get("/api/lease").json()["lease"] is None


def test_commands_impossible_in_the_mode_get_409(client: TestClient) -> None:
    lease = take_lease(client)
    r = client.post("/api/reset", headers=lease)
    assert r.status_code == 409 and "idle" in r.json()["detail"]
    client.post("/api/run", headers=lease)
    wait_mode(client, "running")
    r = client.post("/api/motors/3/reboot", headers=lease)
    assert r.status_code == 409 and "running" in r.json()["detail"]
    assert client.get("/api/state").json()["mode"] == "running"


def test_websocket_streams_state_and_accepts_heartbeats(client: TestClient) -> None:
    lease = take_lease(client)
    with client.websocket_connect("/ws") as ws:
        first = ws.receive_json()
        assert first["mode"] == "idle" and "joints" in first
        assert set(first) == set(client.get("/api/state").json())  # the same JSON as GET /api/state
        ticks = [ws.receive_json()["tick"] for _ in range(5)]
        assert ticks == sorted(ticks) and ticks[-1] > first["tick"]
        ws.send_json({"type": "heartbeat", "lease": lease["X-Lease"]})
        ws.send_json({"type": "heartbeat", "lease": "wrong"})
        msgs = [ws.receive_json() for _ in range(30)]
        errors = [m for m in msgs if m.get("type") == "error"]
        assert len(errors) == 1 and "tester" in errors[0]["detail"]


def test_websocket_answers_bad_messages_and_stays_open(client: TestClient) -> None:
    lease = take_lease(client)
    with client.websocket_connect(f"/ws?lease={lease['X-Lease']}") as ws:
        ws.receive_json()
        bad: list[tuple[str | bytes, str]] = [
            ("not json", "not JSON"),
            (json.dumps([1, 2]), "unknown message"),
            (json.dumps({"type": "dance"}), "unknown message"),
            # The lease comes from the message, never from the URL.
            (json.dumps({"type": "heartbeat"}), "lease"),
            (json.dumps({"type": "heartbeat", "lease": 7}), "lease"),
            (b"\x00binary", "text frame"),
        ]
        for frame, needle in bad:
            if isinstance(frame, bytes):
                ws.send_bytes(frame)
            else:
                ws.send_text(frame)
            error = wait_until(lambda: (m := ws.receive_json()).get("type") == "error" and m,
                             what=f"the error answer to {frame!r}")
            assert needle in error["detail"], (frame, error)
        # Still open and streaming.
        assert "tick" in ws.receive_json()


def test_openapi_documents_units(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    props = spec["components"]["schemas"]["GaitRequest"]["properties"]
    assert "degrees" in props["A_deg"]["description"] and props["A_deg"]["maximum"] == 70
    assert "Hz" in props["omega_hz"]["description"]
    assert "/api/motors/{motor_id}/reboot" in spec["paths"]
    # The state's fields are documented too, with units.
    schemas = spec["components"]["schemas"]
    joints = schemas["JointsState"]["properties"]
    assert "millimetres" in joints["cable_left_cmd_mm"]["description"]
    assert "degrees" in joints["alpha_meas_deg"]["description"]
    assert "ms" in schemas["LoopState"]["properties"]["lateness_p99_ms"]["description"]
    undocumented = [f"{name}.{prop}" for name, sch in schemas.items()
                    for prop, ps in sch.get("properties", {}).items() if not ps.get("description")]
    assert undocumented == []
    # The error bodies documented are the ones sent: {detail, errors[{field, message}]} and {detail, holder}.
    patch = spec["paths"]["/api/gait"]["patch"]["responses"]
    assert patch["422"]["content"]["application/json"]["schema"]["$ref"].endswith("/Invalid")
    assert patch["409"]["content"]["application/json"]["schema"]["$ref"].endswith("/Rejected")
    assert set(schemas["Invalid"]["properties"]) == {"detail", "errors"}
    assert set(schemas["FieldProblem"]["properties"]) == {"field", "message"}
    body = client.patch("/api/gait", json={"G": 7}, headers=take_lease(client)).json()
    assert set(body) == {"detail", "errors"} and set(body["errors"][0]) == {"field", "message"}
    # The generated gait bodies follow the bounds table, ranges documented but left to the core.
    for name in ("GaitRequest", "GaitPatch"):
        props = schemas[name]["properties"]
        for key, b in PARAM_BOUNDS.items():
            assert (props[key]["minimum"], props[key]["maximum"]) == (b.lo, b.hi), (name, key)
            assert b.description in props[key]["description"]
    assert schemas["GaitRequest"]["properties"]["offset_deg"]["default"] == 0
    assert schemas["GaitRequest"]["required"] == ["name"]
    assert "offset_deg" in schemas["GaitState"]["properties"]
    # The State schema describes the JSON actually sent, field for field.
    state = client.get("/api/state").json()
    assert set(schemas["State"]["properties"]) == set(state)
    assert set(schemas["JointsState"]["properties"]) == set(state["joints"])
    assert set(schemas["MotorState"]["properties"]) == set(state["motors"][0])
    assert set(schemas["LoopState"]["properties"]) == set(state["loop"])
    state_ref = spec["paths"]["/api/state"]["get"]["responses"]["200"]["content"]["application/json"]
    assert state_ref["schema"]["$ref"].endswith("/State")
    reboot = spec["paths"]["/api/motors/{motor_id}/reboot"]["post"]["parameters"]
    assert all(p.get("description") for p in reboot)


def test_console_page_is_served_at_root(client: TestClient) -> None:
    r = client.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert client.get("/api/health").json()["status"] == "ok"  # the mount does not shadow the API


def test_per_joint_compliance_is_one_number_or_one_per_joint(client: TestClient) -> None:
    """Eq. 2's G_i: the same G everywhere, or one per joint (the cables of each joint follow their own)."""
    lease = take_lease(client)
    r = client.patch("/api/gait", json={"G": [0.0, 0.5, 1.0, 1.5, 0.0]}, headers=lease)
    assert r.status_code == 202, r.text
    s = wait_until(lambda: (x := client.get("/api/state").json())["gait_effective"]["G"]
                   == [0.0, 0.5, 1.0, 1.5, 0.0] and x, what="the per-joint G to ramp in")
    assert s["gait"]["G"] == [0.0, 0.5, 1.0, 1.5, 0.0]
    # Idle and straight: the G = 0 joints' cables are exact (Eq. 1), the G = 1.5 joint's both slack.
    left = s["joints"]["cable_left_cmd_mm"]
    assert left[0] == pytest.approx(left[4]) and left[3] > left[0] + 1.0
    before = s["gait"]
    for body, field, text in (
        ({"G": [0.0, 1.0]}, "G", "a list of 5 (one per joint), got 2"),
        ({"G": [0.0, 1.0, 9.0, 0.0, 0.0]}, "G[2]", "G[2] must be <= 3"),
        ({"G": [0.0, 1.0, "x", 0.0, 0.0]}, "G", ""),
    ):
        r = client.patch("/api/gait", json=body, headers=lease)
        assert r.status_code == 422, (body, r.text)
        assert r.json()["errors"][0]["field"].startswith(field) and text in r.json()["detail"], r.text
    assert client.get("/api/state").json()["gait"] == before
    r = client.patch("/api/gait", json={"G": 0.25}, headers=lease)  # one number again: every joint
    assert r.status_code == 202
    wait_until(lambda: client.get("/api/state").json()["gait"]["G"] == 0.25, what="G back to one number")


def test_flip_compensation_is_a_gait_switch_at_the_api(client: TestClient) -> None:
    """The paper's sidewinding planes read as absolute flip joint 2's bend; the switch negates it."""
    lease = take_lease(client)
    assert client.get("/api/state").json()["gait"]["flip_compensation"] is False
    assert "flip_compensation" in client.get("/api/limits").json()["options"]
    r = client.patch("/api/gait", json={"flip_compensation": "yes"}, headers=lease)
    assert r.status_code == 422
    r = client.patch("/api/gait", json={"flip_compensation": True}, headers=lease)
    assert r.status_code == 202, r.text
    wait_until(lambda: client.get("/api/state").json()["gait"]["flip_compensation"] is True,
               what="the switch in the state")


def test_no_route_dependency_runs_in_the_thread_pool() -> None:
    """FastAPI runs a plain ``def`` dependency in its thread pool: a hop there and back per dependency
    per request, which an e-stop paid three times. Every dependency of every route is ``async def``."""
    import inspect

    from fastapi.dependencies.models import Dependant
    from fastapi.routing import APIRoute, APIWebSocketRoute

    from server.api import routes as api_routes
    from server.api.viser_proxy import viser_proxy_router

    def calls(d: Dependant) -> list[Any]:
        return [c for sub in d.dependencies for c in (sub.call, *calls(sub))]

    routers = [getattr(api_routes, m).router for m in ("state", "gait", "motion", "motors", "lease", "trials",
                                                       "arena", "ws")]
    from server.api import scene_link

    routers.append(scene_link.router)

    class _Scene:
        secret = "s"

        def endpoint(self) -> tuple[int, str]:
            return 1, "s"

        def status(self) -> Any:
            return None

    routers.append(viser_proxy_router(scene=_Scene(), token=None))
    routes = [r for router in routers for r in router.routes if isinstance(r, APIRoute | APIWebSocketRoute)]
    deps = {c for r in routes for c in calls(r.dependant)}
    assert len(routes) > 20 and len(deps) >= 5
    sync = sorted(getattr(c, "__qualname__", repr(c)) for c in deps if not inspect.iscoroutinefunction(c))
    assert sync == [], f"dependencies that hop to the thread pool: {sync}"
