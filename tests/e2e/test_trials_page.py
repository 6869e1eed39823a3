"""The console's trial panel (web/trials.js) in headless Chromium, against a real ``milr serve``.

The server binds 0.0.0.0, so the token is on: the page gets the ``milr_token`` cookie from its first
load, and the downloads and the report must work with that cookie alone (no token in any URL).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.conftest import wait_until
from tests.e2e.browser import ensure_idle, open_console
from tests.e2e.serve import Served, serving

pytestmark = pytest.mark.browser

MARKUP_NAME = "<img src=x onerror=window.__pwned=1> e2e"
MCAP_MAGIC = b"\x89MCAP0\r\n"
VERDICT_TEXT = {"pass": "✓ pass", "fail": "✗ fail", "not_checkable": "? not checkable"}


@pytest.fixture(scope="module")
def served(config: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    data_dir = tmp_path_factory.mktemp("trials")
    # A 2 s deadman, as the console tests have: the page's worker beats every 200 ms, and in a clean CI
    # run's first test (a cold browser on a loaded machine) a beat came later than the default 0.5 s,
    # which is the deadman working (it released the lease), not the Trials card failing.
    with serving(config=config, host="0.0.0.0",
                 extra=["--data-dir", str(data_dir), "--deadman-s", "2"]) as s:
        assert s.token, "milr serve printed no token for a 0.0.0.0 bind"
        yield s


def trials(served: Served) -> list[dict[str, Any]]:
    with served.http() as http:
        r = http.get("/api/trials")
        r.raise_for_status()
        return list(r.json())


@pytest.fixture
def robot_stopped_after(page: Page, served: Served) -> Iterator[None]:
    """Whatever happens, end the recording, stop the robot and give back the page's lease."""
    yield
    lease = page.evaluate("window.milrConsole && window.milrConsole.ui.lease")
    with served.http() as http:
        if lease:
            http.post("/api/trials/current/stop", headers={"X-Lease": lease})
        http.post("/api/stop")
        if lease:
            http.delete("/api/lease", headers={"X-Lease": lease})


@pytest.mark.usefixtures("robot_stopped_after")
def test_record_a_trial_from_the_page_and_get_its_files_and_report(page: Page, served: Served) -> None:
    ensure_idle(served)
    open_console(page, served.page_url + "&scene=off", wait_for_panel=False)
    panel = page.locator("#trials-card")
    start, stop = page.locator("#trial-start"), page.locator("#trial-stop")
    # Without the lease the panel cannot record, and says why.
    expect(start).to_be_disabled()
    expect(page.locator("#trial-hint")).to_contain_text("Take control")

    page.locator("#lease-take").click()
    # Wait for the lease on the server and in the page (as the console tests do), then the card's answer.
    wait_until(lambda: (served.state()["lease"] or {}).get("holder") == "console", what="the page's lease")
    expect(page.locator("#lease-text")).to_contain_text("you hold control", timeout=20_000)
    expect(start).to_be_enabled(timeout=20_000)
    page.keyboard.press("r")  # a gait to record (the console's shortcut; the body has focus)
    wait_until(lambda: served.state()["mode"] == "running", what="R to run the gait")

    # Keyboard only: the name, Enter starts; focus moves to Stop.
    page.locator("#trial-name").fill(MARKUP_NAME)
    page.locator("#trial-notes").fill("<b>notes</b>")
    page.locator("#trial-name").press("Enter")
    row = page.locator("#trial-list tbody tr[data-status]").first
    expect(row).to_have_attribute("data-status", "recording")
    expect(row.locator(".t-name")).to_have_text(MARKUP_NAME)
    expect(page.locator("#trial-live")).to_contain_text(f"recording: {MARKUP_NAME}")
    expect(page.locator("#trial-live")).to_have_text(re.compile(r"\d+(\.\d)? s, dropped \d+$"))
    expect(stop).to_be_focused()
    (recording,) = [t for t in trials(served) if t["status"] == "recording"]
    assert recording["name"] == MARKUP_NAME and recording["notes"] == "<b>notes</b>"
    t0 = served.state()["t"]
    wait_until(lambda: served.state()["t"] > t0 + 1.5, what="1.5 s of gait time recorded")

    page.keyboard.press("Enter")  # Stop, focused
    expect(row).to_have_attribute("data-status", "done", timeout=30_000)
    expect(page.locator("#trial-live")).to_be_hidden()
    trial_id = row.get_attribute("data-id")
    with served.http() as http:
        r = http.get(f"/api/trials/{trial_id}")
        r.raise_for_status()
        info = r.json()
    assert info["status"] == "done" and info["verdict"] in VERDICT_TEXT
    assert info["report"]["segments"], "a gait ran while recording: the report has a segment"
    expect(row.locator(".verdict")).to_have_text(VERDICT_TEXT[info["verdict"]])
    # The stopped trial's per-segment summary opens by itself, one line per segment of the report.
    detail = page.locator("#trial-list tr.detail").first
    expect(detail).to_be_visible()
    expect(detail.locator(".segments > li")).to_have_count(len(info["report"]["segments"]))
    expect(detail).to_contain_text("notes: <b>notes</b>")

    # Markup in user strings stayed text.
    assert panel.locator("img, b").count() == 0
    assert page.evaluate("window.__pwned") is None

    # Downloads: plain same-origin links (no token in them), answered with the page's cookie.
    base = f"/api/trials/{trial_id}"
    links = row.locator(".trial-links a")
    assert [links.nth(i).get_attribute("href") for i in range(3)] == [f"{base}/mcap", f"{base}/csv",
                                                                     f"{base}/report.html"]
    for path, kind in ((f"{base}/mcap", "application/"), (f"{base}/csv", "text/csv"),
                       (f"{base}/report.html", "text/html")):
        answer = page.request.get(served.base_url + path)
        assert answer.status == 200, (path, answer.status, answer.text()[:200])
        assert answer.headers["content-type"].startswith(kind), (path, answer.headers["content-type"])
        assert httpx.get(served.base_url + path).status_code == 401, f"{path} answered without the token"
    with page.expect_download() as download:
        links.nth(0).click()
    assert Path(download.value.path()).read_bytes()[:8] == MCAP_MAGIC
    with page.expect_download() as download:
        links.nth(1).click()
    csv_lines = Path(download.value.path()).read_text().splitlines()
    assert len(csv_lines) > 1 and "," in csv_lines[0]

    # The report opens in a new tab, a page of its own; the name is text there too.
    with page.expect_popup() as popup_info:
        links.nth(2).click()
    report = popup_info.value
    report.wait_for_load_state()
    assert report.url == served.base_url + f"{base}/report.html"
    assert report.evaluate("performance.getEntriesByType('navigation')[0].responseStatus") == 200
    assert report.locator("body").inner_text().strip()
    assert report.evaluate("window.__pwned") is None
    report.close()
