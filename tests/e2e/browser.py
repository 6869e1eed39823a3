"""Helpers for the console's browser tests: page error capture, opening the console, settling the robot."""

from __future__ import annotations

import time

from playwright.sync_api import FrameLocator, Page, expect

from tests.conftest import wait_until
from tests.e2e.serve import Served

VIEWPORT = {"width": 1400, "height": 860}
PANEL_PX = 330  # the docked viser control panel (server/scene/server.py)


class PageErrors:
    """Uncaught page errors, checked at teardown."""

    def __init__(self, page: Page) -> None:
        self.errors: list[str] = []
        self.console: list[str] = []
        page.on("pageerror", lambda e: self.errors.append(str(e)))
        page.on("console", lambda m: self.console.append(m.text))


def ensure_idle(served: Served) -> None:
    """Leave estop (or a fault) and check the lease is free, so each test starts from an idle robot."""
    with served.http() as http:
        for _ in range(3):
            state = wait_until(lambda: (s := served.state())["mode"] in ("idle", "estop", "fault") and s,
                               timeout_s=20, what="the robot to settle")
            if state["mode"] == "idle":
                break
            lease = http.post("/api/lease", json={"name": "test-reset"}).json()["lease"]
            r = http.post("/api/reset", headers={"X-Lease": lease})
            http.delete("/api/lease", headers={"X-Lease": lease})
            assert r.status_code in (200, 202), r.text
            deadline = time.monotonic() + 5.0
            while served.state()["mode"] != "idle" and time.monotonic() < deadline:
                time.sleep(0.05)
    state = served.state()
    assert state["mode"] == "idle" and state["lease"] is None, (
        f"not idle with a free lease: mode={state['mode']} lease={state['lease']} faults={state['faults']}"
    )


def open_console(page: Page, url: str, *, wait_for_panel: bool = True) -> FrameLocator:
    response = page.goto(url)
    assert response is not None and response.status == 200
    expect(page.locator("#conn")).to_have_text("connected", timeout=20_000)
    scene = page.frame_locator("#viser")
    if wait_for_panel:
        expect(scene.get_by_role("button", name="E-STOP", exact=True)).to_be_visible(timeout=60_000)
    return scene


