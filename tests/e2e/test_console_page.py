"""The console page without the 3D view (``?scene=off``), and with auth on, in headless Chromium.

Against a real ``milr serve`` on the emulator; effects are checked through the REST API.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.e2e.browser import ensure_idle, open_console
from tests.e2e.serve import Served, serving, start_serve, stop_serve
from tests.e2e.stack import wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def served(config: Path) -> Iterator[Served]:
    # Default deadman (0.5 s): the page's own heartbeat has to keep the lease.
    with serving(config=config) as s:
        yield s


def test_shortcuts_lease_and_heartbeat(page: Page, served: Served) -> None:
    ensure_idle(served)
    open_console(page, served.page_url + "?scene=off", wait_for_panel=False)
    page.locator("#lease-name").fill("e2e-operator")
    page.locator("body").click(position={"x": 5, "y": 200})
    page.keyboard.press("l")
    wait_until(lambda: (served.state()["lease"] or {}).get("holder") == "e2e-operator",
               what="L to take the lease")
    expect(page.locator("#lease-text")).to_contain_text("you hold control")
    page.keyboard.press("4")
    try:
        wait_until(lambda: served.state()["gait"]["name"] == "twisting", what="4 to select twisting")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; page log: {page.locator('#log').inner_text()!r}; "
                             f"server: {served.log_tail()}") from exc
    page.keyboard.press("r")
    wait_until(lambda: served.state()["mode"] == "running", what="R to run")
    # Three deadman periods later the page's heartbeat has kept the lease and the robot moving.
    page.wait_for_timeout(3 * served.state()["deadman_s"] * 1000 + 200)
    state = served.state()
    assert state["mode"] == "running" and state["lease"]["holder"] == "e2e-operator"
    expect(page.locator("#log")).to_contain_text("idle → running")
    page.keyboard.press("s")
    wait_until(lambda: served.state()["mode"] == "idle", timeout_s=15, what="S to stop")
    page.keyboard.press("Shift+L")
    wait_until(lambda: served.state()["lease"] is None, what="Shift+L to release the lease")


def test_the_console_shows_a_lost_server_and_reconnects(page: Page, config: Path) -> None:
    with serving(config=config) as first:
        port = first.port
        open_console(page, first.page_url + "?scene=off", wait_for_panel=False)
        stop_serve(first)
        expect(page.locator("#offline")).to_be_visible(timeout=10_000)
        expect(page.locator("#conn")).to_have_attribute("data-state", "offline")
        again = start_serve(port=port, config=config)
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
            open_console(page, s.page_url, wait_for_panel=False)
        page.locator("#estop").click()
        wait_until(lambda: s.state()["mode"] == "estop", what="the e-stop to work with auth on")
