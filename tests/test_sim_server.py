"""The console on the physics twin (``--backend sim``): world truth in the state, the arena API, the
lockstep time base, and the console without MuJoCo.

A real uvicorn serves the app built by ``server.app.build`` (as ``milr serve``) on the MuJoCo twin.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.conftest import emulator_controller, live_server, take_lease, wait_mode, wait_until

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]


def test_the_sim_console_serves_world_truth_and_changes_its_arena_only_when_idle() -> None:
    with emulator_controller(backend="sim") as (_controller, app), live_server(app) as url, \
            httpx.Client(base_url=url, timeout=30) as http:
        assert http.get("/api/health").json()["backend"] == "sim"
        s = wait_until(lambda: (st := http.get("/api/state").json())["world"] and st)
        world = s["world"]
        assert len(world["modules_m"]) == 6 and all(len(p) == 3 for p in world["modules_m"])
        assert len(world["alpha_true_deg"]) == 5 and len(world["beta_true_deg"]) == 5
        assert abs(sum(q * q for q in world["head_quat_wxyz"]) - 1.0) < 1e-6
        # The body lies on the ground, straight along -x from the head's start at the origin.
        assert world["com_m"][0] < -0.2 and abs(world["com_m"][1]) < 0.02
        assert s["arena"]["kind"] == "flat" and http.get("/api/arena").json()["posts_xy_m"] == []

        lease = take_lease(http)
        # Without the lease: refused, and the arena stays flat.
        r = http.put("/api/arena", json={"kind": "lattice"})
        assert r.status_code == 409, r.text
        # A bad value names the field, the bound and the value; nothing changes.
        bad = {"kind": "lattice", "spacing_m": 0.2, "radius_m": 0.15}
        r = http.put("/api/arena", json=bad, headers=lease)
        assert r.status_code == 422, r.text
        assert r.json()["errors"][0]["field"] == "radius_m" and "0.15" in r.text and "0.1" in r.text
        r = http.put("/api/arena", json={"kind": "lattice", "rows": "4"}, headers=lease)
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "rows"
        assert http.get("/api/arena").json()["kind"] == "flat"

        t_before = http.get("/api/state").json()["world"]["sim_time_s"]
        r = http.put("/api/arena", json={"kind": "lattice", "rows": 3, "columns": 4}, headers=lease)
        assert r.status_code == 200, r.text
        # The reply comes from the gait thread's drain; the state shows the new world from that tick's end.
        got = wait_until(lambda: (a := http.get("/api/arena").json())["kind"] == "lattice" and a)
        assert len(got["posts_xy_m"]) == 12
        s = http.get("/api/state").json()
        assert s["arena"]["rows"] == 3 and s["world"]["sim_time_s"] < t_before  # rebuilt: time restarts

        # Moving: the arena cannot change under the body.
        assert http.post("/api/run", headers=lease).status_code == 202
        wait_mode(http, "running")
        r = http.put("/api/arena", json={"kind": "flat"}, headers=lease)
        assert r.status_code == 409 and "running" in r.json()["detail"]
        assert http.get("/api/arena").json()["kind"] == "lattice"
        # The true angles follow the commanded wave: the twin is driven through the same path.
        def bent() -> dict | None:
            st = http.get("/api/state").json()
            return st if max(abs(a) for a in st["world"]["alpha_true_deg"]) > 10 else None

        wait_until(bent, timeout_s=20, what="the true joints to bend under the gait")
        http.post("/api/stop")
        wait_mode(http, "idle")


def test_the_arena_belongs_to_the_twin_only() -> None:
    with emulator_controller() as (_, app), live_server(app) as url, httpx.Client(base_url=url) as http:
        s = http.get("/api/state").json()
        assert s["world"] is None and s["arena"] is None
        r = http.get("/api/arena")
        assert r.status_code == 409 and "--backend sim" in r.json()["detail"]
        r = http.put("/api/arena", json={"kind": "lattice"}, headers=take_lease(http))
        assert r.status_code == 409 and "emulator backend" in r.json()["detail"]


def test_lockstep_runs_one_period_of_physics_per_tick_and_never_skips() -> None:
    with emulator_controller(backend="sim", **{"sim.speed": "max"}) as (controller, _):
        s = wait_until(lambda: (st := controller.snapshot()).tick >= 200 and st, timeout_s=60.0,
                       what="200 lockstep ticks")
        period = 1.0 / controller.config.rate_hz
        assert s.t == pytest.approx(s.tick * period)
        assert s.loop.overruns == 0
        # Physics time and loop time are one clock in lockstep: each read is one period on (connecting and
        # holding the first pose read twice before tick 0, and a tick's read follows its deadline).
        assert s.world is not None and 0 <= s.world.sim_time_s - s.t <= 3 * period + 1e-9


_BLOCK_MUJOCO = "import sys; sys.modules['mujoco'] = None; "


def _milr(code: str) -> subprocess.CompletedProcess[str]:
    # mujoco is installed here: a None entry in sys.modules stands in for a machine without the extra.
    return subprocess.run([sys.executable, "-c", _BLOCK_MUJOCO + code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_without_mujoco_the_console_still_works_and_says_how_to_get_the_twin(tmp_path: Path) -> None:
    out = _milr("from server.cli import main; sys.exit(main(['serve', '--backend', 'sim', '--headless', "
                "'--port', '8999']))")
    assert out.returncode == 2, out.stderr
    assert "morphing-milr[sim]" in out.stderr and "Traceback" not in out.stderr
    out = _milr(
        "from pathlib import Path; from server.app import build; from server.settings import load_settings; "
        f"c = build(load_settings(overrides={{'pacing': False, 'server.data_dir': Path({str(tmp_path)!r})}}),"
        " scene=False); c.start(); "
        "print(c.controller.snapshot().backend, c.controller.snapshot().mode); c.stop()")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["emulator", "idle"]


def test_fuzzed_arena_bodies_on_the_twin_never_5xx_and_a_refusal_changes_nothing() -> None:
    """PUT /api/arena from the live schema (valid and schema-violating bodies, as schemathesis makes them),
    idle with the lease on the twin, where a valid one really rebuilds the world."""
    import schemathesis
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st
    from schemathesis.generation import GenerationMode

    with emulator_controller(backend="sim") as (controller, app), live_server(app) as url:
        lease = controller.acquire_lease("fuzzer").lease_id
        operation = schemathesis.openapi.from_url(f"{url}/openapi.json")["/api/arena"]["PUT"]
        seen: dict[int, int] = {}

        @settings(max_examples=40, deadline=None, phases=[Phase.explicit, Phase.generate],
                  suppress_health_check=list(HealthCheck))
        @given(case=st.one_of(operation.as_strategy(GenerationMode.POSITIVE),
                              operation.as_strategy(GenerationMode.NEGATIVE)))
        def run(case: object) -> None:
            controller.heartbeat(lease)
            before = controller.snapshot().arena
            case.headers = {**(case.headers or {}), "X-Lease": lease}  # type: ignore[attr-defined]
            response = case.call(base_url=url, timeout=30)  # type: ignore[attr-defined]
            seen[response.status_code] = seen.get(response.status_code, 0) + 1
            assert response.status_code < 500, response.text
            if response.status_code >= 400:
                assert "detail" in response.json()
                start = controller.snapshot().tick
                wait_until(lambda: controller.snapshot().tick >= start + 2)
                assert controller.snapshot().arena == before
            else:
                assert response.status_code == 200
                kind = json.loads(response.request.body)["kind"]  # the body sent: the new world has it
                assert controller.robot.arena.kind == kind
                # The reply comes before the next tick's snapshot; a world of the same kind (another
                # open_m) would pass a kind check at once, and the next example would read a stale one.
                wait_until(lambda: controller.snapshot().arena == controller.robot.arena)

        run()
    # Both sides were exercised: rebuilt worlds and refused bodies.
    assert seen.get(200, 0) > 0 and sum(v for k, v in seen.items() if 400 <= k < 500) > 0, seen
