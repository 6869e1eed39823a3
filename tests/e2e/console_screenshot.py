"""Regenerate docs/console.png: the console on the emulator with a gait running.

    .venv/bin/python -m tests.e2e.console_screenshot [docs/console.png]

Not a test (pytest does not collect it). Starts ``milr serve``, takes the lease through the API,
runs lateral undulation, opens the console in headless
Chromium and saves one screenshot.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from playwright.sync_api import expect, sync_playwright

from tests.conftest import wait_until
from tests.e2e.browser import open_console
from tests.e2e.serve import CHROMIUM, CHROMIUM_ARGS, serving, write_test_config
from tests.serve_process import ROOT


def main(out: Path) -> int:
    with tempfile.TemporaryDirectory() as tmp, serving(config=write_test_config(Path(tmp)),
                                                       extra=["--deadman-s", "0"]) as served:
        with served.http() as http:
            lease = http.post("/api/lease", json={"name": "researcher"}).json()["lease"]
            gait = {**served.state()["gait"], "name": "lateral_undulation", "A_deg": 40.0, "xi": 1.1,
                    "omega_hz": 0.2, "G": 0.0}
            r = http.put("/api/gait", json=gait, headers={"X-Lease": lease})
            assert r.status_code == 202, r.text
            http.post("/api/run", headers={"X-Lease": lease}).raise_for_status()
            wait_until(lambda: served.state()["mode"] == "running", what="the gait to run")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            scene = open_console(page, served.page_url)
            expect(scene.locator("canvas[data-engine]")).to_be_visible()
            page.wait_for_timeout(6000)  # plots fill, the wave travels
            # viser warns about software WebGL (this headless box has no GPU); close that toast.
            close = scene.locator(".mantine-Notification-closeButton")
            if close.count():
                close.first.click()
            page.wait_for_timeout(500)
            page.screenshot(path=str(out))
            browser.close()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "console.png"))
