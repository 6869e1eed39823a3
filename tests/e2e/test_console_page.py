"""The console page without the 3D view (``?scene=off``), and with auth on, in headless Chromium.

Against a real ``milr serve`` on the emulator; effects are checked through the REST API.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, Request, Route, expect

from tests.conftest import wait_until
from tests.e2e.browser import ensure_idle, open_console
from tests.e2e.serve import Served, serving, start_serve, stop_serve

pytestmark = pytest.mark.browser

BLOCK_MAIN_THREAD_JS = "ms => { const end = performance.now() + ms; while (performance.now() < end) {} }"
SET_VISIBILITY_JS = """state => {
    Object.defineProperty(document, "visibilityState", {configurable: true, get: () => state});
    Object.defineProperty(document, "hidden", {configurable: true, get: () => state === "hidden"});
    document.dispatchEvent(new Event("visibilitychange"));
}"""


HEADLESS = ["--headless"]


@pytest.fixture(scope="module")
def served(config: Path) -> Iterator[Served]:
    # A 2 s deadman: the page's own heartbeat has to keep the lease. Not the default 0.5 s: the page's
    # worker beats every 200 ms, and on a loaded 2-core machine a beat can come later than 0.5 s, which
    # is the deadman working, not the page failing.
    # Headless (no scene process): these tests open the page with ?scene=off, and a scene process nobody
    # views still costs the parallel suite a share of its two cores.
    with serving(config=config, extra=["--deadman-s", "2", *HEADLESS]) as s:
        yield s


# Not the default plan (left 2i+1, right 2i+2, roll 2N+1+i): a page guessing IDs shows the wrong ones.
SWAPPED_IDS_TOML = """
[motors]
cable_left_ids = [2, 4, 6, 8, 10]
cable_right_ids = [1, 3, 5, 7, 9]
roll_ids = [15, 14, 13, 12, 11]
"""


@pytest.fixture
def served_swapped_ids(config: Path, tmp_path: Path) -> Iterator[Served]:
    # One test's server: stopped after it, not kept running beside the others until the module ends.
    path = tmp_path / "robot.toml"
    path.write_text(config.read_text() + SWAPPED_IDS_TOML)
    with serving(config=path, extra=HEADLESS) as s:
        yield s


def limits(served: Served) -> dict[str, Any]:
    with served.http() as http:
        r = http.get("/api/limits")
        r.raise_for_status()
        return r.json()


def holder(served: Served) -> str | None:
    return (served.state()["lease"] or {}).get("holder")


def page_log(page: Page) -> str:
    return page.locator("#log").inner_text()


def take_control(page: Page, served: Served, name: str) -> str:
    """Take the lease with the L key; returns the id the page holds."""
    page.locator("#lease-name").fill(name)
    page.locator("body").click(position={"x": 5, "y": 200})
    page.keyboard.press("l")
    wait_until(lambda: holder(served) == name, what="L to take the lease")
    expect(page.locator("#lease-text")).to_contain_text("you hold control")
    lease = page.evaluate("window.milrConsole.ui.lease")
    assert isinstance(lease, str) and lease
    return lease


def run(page: Page, served: Served) -> None:
    page.keyboard.press("r")
    try:
        wait_until(lambda: served.state()["mode"] == "running", what="R to run")
    except AssertionError as exc:
        state = served.state()
        raise AssertionError(f"{exc}; mode={state['mode']} faults={state['faults']} "
                             f"warnings={state['warnings']}; page log: {page_log(page)!r}") from exc


@pytest.fixture
def release_after(page: Page, served: Served) -> Iterator[None]:
    """Give back a lease the page still holds when a test ends, failed or not, so the next one starts free."""
    yield
    lease = page.evaluate("window.milrConsole && window.milrConsole.ui.lease")
    if lease:
        with served.http() as http:
            http.post("/api/stop")
            http.delete("/api/lease", headers={"X-Lease": lease})


def select_gait(page: Page, served: Served, name: str) -> None:
    key = str(limits(served)["gaits"].index(name) + 1)
    page.keyboard.press(key)
    try:
        wait_until(lambda: served.state()["gait"]["name"] == name, what=f"{key} to select {name}")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; page log: {page_log(page)!r}; server: {served.log_tail()}") from exc


def set_param(page: Page, served: Served, field: str, value: float) -> None:
    """Type a value into the page's control for ``field`` and commit it with Enter."""
    box = page.locator(f"#param-{field}")
    box.fill(f"{value:g}")
    box.press("Enter")
    try:
        wait_until(lambda: served.state()["gait"][field] == pytest.approx(value),
                   what=f"the {field} control to set {value:g}")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; page log: {page_log(page)!r}") from exc
    page.locator("body").click(position={"x": 5, "y": 200})  # leave the field: the keys are shortcuts again


@pytest.mark.usefixtures("release_after")
def test_shortcuts_lease_and_heartbeat(page: Page, served: Served) -> None:
    ensure_idle(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    take_control(page, served, "e2e-operator")
    select_gait(page, served, "twisting")
    run(page, served)
    # Three deadman periods later the page's heartbeat has kept the lease and the robot moving.
    page.wait_for_timeout(3 * served.state()["deadman_s"] * 1000 + 200)
    state = served.state()
    assert state["mode"] == "running" and state["lease"]["holder"] == "e2e-operator"
    expect(page.locator("#log")).to_contain_text("idle → running")
    page.keyboard.press("s")
    wait_until(lambda: served.state()["mode"] == "idle", timeout_s=15, what="S to stop")
    page.keyboard.press("Shift+L")
    wait_until(lambda: served.state()["lease"] is None, what="Shift+L to release the lease")


@pytest.mark.usefixtures("release_after")
def test_heartbeats_come_from_the_worker_while_the_main_thread_is_blocked(page: Page, served: Served) -> None:
    ensure_idle(served)
    requests: list[Request] = []
    page.on("request", requests.append)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    assert any("link.worker.js" in w.url for w in page.workers), [w.url for w in page.workers]
    lease = take_control(page, served, "e2e-blocked")
    run(page, served)
    deadman_s = served.state()["deadman_s"]
    assert deadman_s > 0, "this test needs the deadman on"
    # Three deadman periods without a single task on the page's main thread.
    page.evaluate(BLOCK_MAIN_THREAD_JS, 3 * deadman_s * 1000)
    state = served.state()
    assert state["lease"] is not None and state["lease"]["holder"] == "e2e-blocked", state["warnings"]
    assert state["mode"] == "running", (state["mode"], state["warnings"])
    assert state["lease"]["heartbeat_age_s"] < deadman_s, state["lease"]
    urls = [r.url for r in requests]
    assert not [u for u in urls if "/lease/heartbeat" in u], "the page still heartbeats with fetch"
    assert not [u for u in urls if lease in u], "a lease id went into a URL"
    page.keyboard.press("s")
    wait_until(lambda: served.state()["mode"] == "idle", timeout_s=15, what="S to stop")
    page.keyboard.press("Shift+L")
    wait_until(lambda: served.state()["lease"] is None, what="Shift+L to release the lease")


@pytest.mark.usefixtures("release_after")
def test_a_rejected_heartbeat_drops_the_lease(page: Page, served: Served) -> None:
    ensure_idle(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    lease = take_control(page, served, "e2e-dropped")
    # Released behind the page's back: its next heartbeat is answered with an error on the socket.
    with served.http() as http:
        assert http.delete("/api/lease", headers={"X-Lease": lease}).status_code == 200
    expect(page.locator("#log")).to_contain_text("lost control: ", timeout=5_000)
    expect(page.locator("#lease-text")).to_have_text("control: free")
    assert page.evaluate("window.milrConsole.ui.lease") is None


@pytest.mark.usefixtures("release_after")
def test_the_page_adopts_a_lease_this_browser_took_elsewhere(page: Page, served: Served) -> None:
    ensure_idle(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    # Another client (its own session) taking control is not ours to adopt.
    with served.http() as http:
        foreign = http.post("/api/lease", json={"name": "e2e-someone-else"}).json()["lease"]
        expect(page.locator("#lease-text")).to_have_text("control: e2e-someone-else")
        assert page.evaluate("window.milrConsole.ui.lease") is None
        http.delete("/api/lease", headers={"X-Lease": foreign})
    expect(page.locator("#lease-text")).to_have_text("control: free")
    # page.request shares the browser context's cookies: the same session, like the embedded 3D panel.
    r = page.request.post(served.base_url + "/api/lease", data={"name": "e2e-same-browser"})
    assert r.ok, r.text()
    ours = r.json()["lease"]
    expect(page.locator("#lease-text")).to_have_text("you hold control (e2e-same-browser)")
    assert page.evaluate("window.milrConsole.ui.lease") == ours
    # Adopted means heartbeated: the lease outlives several deadman periods with nobody else beating.
    page.wait_for_timeout(3 * served.state()["deadman_s"] * 1000 + 200)
    assert holder(served) == "e2e-same-browser"
    page.locator("body").click(position={"x": 5, "y": 200})
    page.keyboard.press("Shift+L")
    wait_until(lambda: served.state()["lease"] is None, what="Shift+L to release the adopted lease")


def test_gait_parameter_controls_come_from_the_limits(page: Page, served: Served) -> None:
    ensure_idle(served)
    table = limits(served)
    assert "offset_deg" in table["params"]
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    expect(page.locator("#gait-buttons button")).to_have_count(len(table["gaits"]))
    assert page.locator("#gait-buttons button").evaluate_all(
        "bs => bs.map(b => b.dataset.gait)") == table["gaits"]
    fields = page.locator("#params input").evaluate_all("xs => xs.map(x => x.dataset.field)")
    assert fields == list(table["params"]), "controls not in the table's order"
    for field, p in table["params"].items():
        box = page.locator(f"#param-{field}")
        assert float(box.get_attribute("min") or "nan") == p["lo"], field
        assert float(box.get_attribute("max") or "nan") == p["hi"], field
        assert float(box.get_attribute("step") or "nan") == p["step"], field
        expect(page.locator(f'label[for="param-{field}"]')).to_contain_text(p["label"])
    # Each control shows the gait's current target.
    gait = served.state()["gait"]
    assert float(page.locator("#param-offset_deg").input_value()) == pytest.approx(gait["offset_deg"])
    expect(page.locator("#keys")).to_contain_text(table["params"]["offset_deg"]["label"])


def test_a_parameter_new_to_the_limits_appears_without_a_page_change(page: Page, served: Served) -> None:
    probe = {"field": "zz_probe_mm", "lo": -3.0, "hi": 7.0, "default": 0.0, "step": 0.25, "unit": "mm",
             "label": "probe parameter", "description": "not a real parameter", "why_lo": "test",
             "why_hi": "test", "gaits": ["lateral_undulation"]}

    def add_probe(route: Route) -> None:
        response = route.fetch()
        body = response.json()
        body["params"]["zz_probe_mm"] = probe
        route.fulfill(response=response, body=json.dumps(body))

    page.route("**/api/limits", add_probe)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    box = page.locator("#param-zz_probe_mm")
    expect(box).to_have_attribute("min", "-3")
    expect(box).to_have_attribute("max", "7")
    expect(box).to_have_attribute("step", "0.25")
    expect(page.locator("#params")).to_contain_text("probe parameter")
    expect(page.locator("#params")).to_contain_text("mm")


def test_the_motor_table_follows_the_id_plan_of_the_state(page: Page, served_swapped_ids: Served) -> None:
    served = served_swapped_ids
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    state = served.state()
    assert state["joints"]["cable_left_ids"] == [2, 4, 6, 8, 10], "the server ignored the test's ID plan"
    joints, motors = state["joints"], {m["motor_id"]: m for m in state["motors"]}
    plan = [(i, drive, ids[i]) for i in range(len(joints["cable_left_ids"]))
            for drive, ids in (("left", joints["cable_left_ids"]), ("right", joints["cable_right_ids"]),
                               ("roll", joints["roll_ids"]))]
    outside = [m for m in motors if m not in {mid for _, _, mid in plan}]
    rows = page.locator("#motors tbody tr")
    expect(rows).to_have_count(len(plan) + len(outside))
    shown = rows.evaluate_all(
        "rs => rs.map(r => [r.dataset.joint, r.dataset.drive, Number(r.dataset.motorId),"
        " r.cells[2].textContent, r.cells[3].textContent])")
    for (i, drive, mid), (joint_s, drive_s, id_s, id_text, model) in zip(plan, shown, strict=False):
        assert (joint_s, drive_s, id_s, id_text) == (str(i), drive, mid, str(mid))
        assert model == motors[mid]["model"], (mid, model)


@pytest.mark.usefixtures("release_after")
def test_arrow_keys_steer_by_the_offset_step_clamped_and_show_refusals(page: Page, served: Served) -> None:
    ensure_idle(served)
    table = limits(served)
    p = table["params"]["offset_deg"]
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    lease = take_control(page, served, "e2e-steer")
    select_gait(page, served, "lateral_undulation")
    start = served.state()["gait"]
    set_param(page, served, "offset_deg", 0.0)

    def offset() -> float:
        return float(served.state()["gait"]["offset_deg"])

    page.keyboard.press("ArrowRight")
    wait_until(lambda: offset() == pytest.approx(p["step"]), what="→ to add one offset step")
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("ArrowLeft")
    wait_until(lambda: offset() == pytest.approx(-p["step"]), what="← ← to take two offset steps off")

    # At the top of the range → asks for the top again, not one step past it.
    set_param(page, served, "A_deg", 0.0)
    set_param(page, served, "offset_deg", p["hi"])
    with page.expect_request(lambda r: r.method == "PATCH" and r.url.endswith("/api/gait")) as sent:
        page.keyboard.press("ArrowRight")
    assert json.loads(sent.value.post_data or "{}") == {"offset_deg": p["hi"]}
    assert sent.value.headers.get("x-lease") == lease

    # A refusal shows the server's own reason: with A at the bend limit there is no room to turn.
    # (A slow wave first: the motor-speed check would refuse that amplitude at the default omega.)
    set_param(page, served, "offset_deg", 0.0)
    set_param(page, served, "omega_hz", 0.05)
    set_param(page, served, "A_deg", table["bend_limit_deg"])
    with served.http() as http:
        r = http.patch("/api/gait", json={"offset_deg": p["step"]}, headers={"X-Lease": lease})
    assert r.status_code == 422, r.text
    page.keyboard.press("ArrowRight")
    expect(page.locator("#controls-hint")).to_contain_text(r.json()["detail"])
    expect(page.locator("#log")).to_contain_text(r.json()["detail"])
    assert offset() == 0.0
    set_param(page, served, "A_deg", start["A_deg"])
    set_param(page, served, "omega_hz", start["omega_hz"])
    expect(page.locator("#keys")).to_contain_text("←")
    expect(page.locator("#keys")).to_contain_text("→")
    page.keyboard.press("Shift+L")
    wait_until(lambda: served.state()["lease"] is None, what="Shift+L to release the lease")


@pytest.mark.usefixtures("release_after")
def test_a_hidden_tab_holding_control_says_the_deadman_will_stop_the_robot(
    page: Page, served: Served
) -> None:
    ensure_idle(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    title = page.title()
    banner = page.locator("#background-banner")
    deadman = f"{served.state()['deadman_s']:g} s"
    # Without the lease a background tab stops nothing.
    page.evaluate(SET_VISIBILITY_JS, "hidden")
    expect(banner).to_be_hidden()
    page.evaluate(SET_VISIBILITY_JS, "visible")
    take_control(page, served, "e2e-hidden")
    expect(banner).to_be_hidden()
    page.evaluate(SET_VISIBILITY_JS, "hidden")
    expect(banner).to_be_visible()
    expect(banner).to_contain_text("background")
    expect(banner).to_contain_text(f"deadman makes a controlled stop of the robot within {deadman}")
    assert deadman in page.title() and page.title() != title
    page.evaluate(SET_VISIBILITY_JS, "visible")
    expect(banner).to_be_hidden()
    assert page.title() == title
    page.keyboard.press("Shift+L")
    wait_until(lambda: served.state()["lease"] is None, what="Shift+L to release the lease")


def test_the_console_shows_a_lost_server_and_reconnects(page: Page, config: Path) -> None:
    with serving(config=config, extra=HEADLESS) as first:
        port = first.port
        open_console(page, first.page_url + "?scene=off", wait_for_panel=False)
        stop_serve(first)
        expect(page.locator("#offline")).to_be_visible(timeout=10_000)
        expect(page.locator("#conn")).to_have_attribute("data-state", "offline")
        again = start_serve(port=port, config=config, extra=HEADLESS)
        try:
            expect(page.locator("#conn")).to_have_text("connected", timeout=30_000)
            expect(page.locator("#offline")).to_be_hidden()
            expect(page.locator("#log")).to_contain_text("connection lost")
        finally:
            stop_serve(again)


def test_with_auth_on_the_page_needs_the_token(page: Page, config: Path) -> None:
    # A non-loopback bind turns the token on; we still connect through 127.0.0.1.
    with serving(config=config, host="0.0.0.0") as s:
        assert s.token, "milr serve printed no token for a 0.0.0.0 bind"
        refused = page.goto(s.base_url + "/")
        assert refused is not None and refused.status == 401
        assert "token" in (page.content()).lower()
        assert httpx.get(s.base_url + "/viser/").status_code == 401
        assert httpx.get(s.base_url + "/api/state").status_code == 401
        # ?token= -> cookie -> the viser client's socket (its URL drops the query) is let through.
        with page.expect_console_message(lambda m: "Connected!" in m.text and "/viser" in m.text,
                                         timeout=60_000):
            # Waiting for the panel also lets the scene finish its first, heavy draw (software WebGL): a
            # click sent while it draws can wait on a blocked renderer longer than the click's timeout.
            open_console(page, s.page_url)
        # The state link is the worker's: its socket got through with the token too.
        expect(page.locator("#mode")).not_to_have_text("mode: –")
        page.locator("#estop").click(timeout=60_000)
        wait_until(lambda: s.state()["mode"] == "estop", what="the e-stop to work with auth on")


def restore_defaults(served: Served, page: Page | None = None) -> None:
    """Default gait (G = 0, no offset) and planar planes, so a test starts from the usual robot whatever
    the one before left; first gives back a lease ``page`` still holds."""
    with served.http() as http:
        lease = page.evaluate("window.milrConsole && window.milrConsole.ui.lease") if page else None
        if lease:
            page.evaluate("window.milrConsole.actions.release()")  # type: ignore[union-attr]
            wait_until(lambda: served.state()["lease"] is None, what="the page to release its lease")
        http.post("/api/stop")
        wait_until(lambda: served.state()["motion"] == "idle", timeout_s=20, what="the robot to stop")
        # The lease is held (and beaten) until the planes arrive: giving it back mid-transition halts the
        # transition where it is, and the next test would start from a body between two morphologies.
        lease = http.post("/api/lease", json={"name": "e2e-restore"}).json()["lease"]
        held = {"X-Lease": lease}
        try:
            r = http.put("/api/gait", json={"name": "lateral_undulation"}, headers=held)
            assert r.status_code == 202, r.text
            r = http.put("/api/morphology", json={"name": "planar"}, headers=held)
            assert r.status_code == 202, r.text

            def arrived() -> bool:
                assert http.post("/api/lease/heartbeat", headers=held).status_code == 200
                s = served.state()
                planar = s["morphology"]["name"] == "planar"
                return s["motion"] == "idle" and s["transition"] is None and planar

            wait_until(arrived, timeout_s=60, what="the planes back to planar")
        finally:
            http.delete("/api/lease", headers=held)


INTERVAL = re.compile(r"^– not observable \((-?\d+)…(-?\d+)°\)$")


@pytest.mark.usefixtures("release_after")
def test_the_joints_card_shows_not_observable_with_the_interval(page: Page, served: Served) -> None:
    """A joint with observable=false shows "not observable" and its interval, read field by field."""
    ensure_idle(served)
    restore_defaults(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    # The formatter on a state it did not come from: null alpha, the interval, observable false.
    rows = page.evaluate("""async () => {
        const { renderJoints } = await import("./joints.js");
        const table = document.createElement("table");
        table.createTBody();
        renderJoints(table, { safety: "ok", joints: {
            alpha_cmd_deg: [10, 20], alpha_meas_deg: [9.5, null], alpha_meas_lo_deg: [9.5, 12.2],
            alpha_meas_hi_deg: [9.5, 31.4], observable: [true, false], taut_side: ["left", "none"],
            beta_meas_deg: [0, 0] } });
        return [...table.tBodies[0].rows].map(r => [...r.cells].map(c => [c.textContent, c.title]));
    }""")
    assert rows[0][2] == ["9.5°", ""]
    assert rows[1][2][0] == "– not observable (12…31°)"
    assert "both cables" in rows[1][2][1] and "slack" in rows[1][2][1]
    assert rows[1][3][0] == "both slack"
    # The real robot at G = 1 with a slow wave: slack joints appear, and the page says so.
    take_control(page, served, "e2e-observe")
    try:
        set_param(page, served, "A_deg", 60.0)
        set_param(page, served, "omega_hz", 0.05)
        set_param(page, served, "G", 1.0)
        run(page, served)
        hidden = page.locator('#joints tbody tr[data-observable="false"]')
        expect(hidden.first).to_be_visible(timeout=30_000)
        cell = hidden.first.locator("td").nth(2)
        expect(cell).to_have_text(INTERVAL)
        assert "cannot tell" in (cell.get_attribute("title") or "")
        # An interval, lo <= hi, within the bend limit.
        lo, hi = (int(v) for v in INTERVAL.match(cell.inner_text()).groups())  # type: ignore[union-attr]
        assert -71 <= lo <= hi <= 71
        # Observable joints show a number, never the interval: each row's flag and text read in one go,
        # polled, since the table is redrawn at 20 Hz (one CI run saw a flagged row with the other text).
        def rows_agree() -> list[list[str]] | None:
            rows = page.evaluate("""() => [...document.querySelectorAll('#joints tbody tr')].map(
                tr => [tr.dataset.observable, tr.cells[2].innerText])""")
            ok = all(re.fullmatch(r"-?\d+\.\d°", text) for flag, text in rows if flag == "true") and all(
                INTERVAL.match(text) for flag, text in rows if flag == "false")
            return rows if ok else None

        wait_until(rows_agree, timeout_s=5.0, what="every observable joint showing a number")
    finally:
        restore_defaults(served, page)


@pytest.mark.usefixtures("release_after")
def test_the_transition_mode_control_sends_the_chosen_mode(page: Page, served: Served) -> None:
    ensure_idle(served)
    restore_defaults(served)
    sent: list[dict[str, Any]] = []
    page.on("request", lambda r: sent.append(json.loads(r.post_data or "null") or {})
            if r.url.endswith("/api/morphology") and r.method == "PUT" else None)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    take_control(page, served, "e2e-transition")
    try:
        page.locator("#transition-mode").select_option("compliant")
        page.locator('#morph-buttons button[data-morphology="sidewinding"]').click()
        tr = wait_until(lambda: served.state()["transition"], what="the transition to start")
        assert tr["mode"] == "compliant"
        expect(page.locator("#st-trans")).to_contain_text("compliant")
        assert sent[-1] == {"name": "sidewinding", "transition": "compliant"}
        wait_until(lambda: served.state()["transition"] is None, timeout_s=30, what="the transition to end")
        # "default" sends no mode: the server's setting decides.
        page.locator("#transition-mode").select_option("")
        page.locator('#morph-buttons button[data-morphology="planar"]').click()
        wait_until(lambda: served.state()["transition"] is not None or served.state()["morphology"]["name"]
                   == "planar", what="the move back to planar")
        assert sent[-1] == {"name": "planar"}
        wait_until(lambda: served.state()["transition"] is None, timeout_s=30, what="the transition to end")
    finally:
        restore_defaults(served, page)


@pytest.mark.usefixtures("release_after")
def test_a_per_joint_g_is_shown_per_joint_and_one_number_sets_every_joint(page: Page, served: Served) -> None:
    ensure_idle(served)
    restore_defaults(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    take_control(page, served, "e2e-perjoint")
    try:
        lease = page.evaluate("window.milrConsole.ui.lease")
        with served.http() as http:
            r = http.patch("/api/gait", json={"G": [0, 0.5, 1, 1.5, 2]}, headers={"X-Lease": lease})
            assert r.status_code == 202, r.text
        line = page.locator('#params .param[data-field="G"] .perjoint')
        expect(line).to_be_visible()
        expect(line).to_contain_text("0.00 · 0.50 · 1.00 · 1.50 · 2.00")
        expect(page.locator("#param-G")).to_have_attribute("placeholder", "per joint")
        set_param(page, served, "G", 0.5)
        expect(line).to_be_hidden()
    finally:
        restore_defaults(served, page)
