"""Regenerate the console screenshots in docs/.

    .venv/bin/python -m tests.e2e.console_screenshot [docs/console.png]
    .venv/bin/python -m tests.e2e.console_screenshot --unobservable [docs/unobservable.png]

Not a test (pytest does not collect it). Starts ``milr serve``, takes the lease through the API,
runs lateral undulation, opens the console in headless Chromium and saves one screenshot. The default
is G = 0 (every joint observable); ``--unobservable`` runs G = 1 at A = 60 deg and 0.05 Hz and waits
until joints go slack, so the 3D view shows their sweeps and the page their intervals.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

from playwright.sync_api import expect, sync_playwright

from tests.conftest import wait_until
from tests.e2e.browser import open_console
from tests.e2e.serve import CHROMIUM, CHROMIUM_ARGS, Served, serving, write_test_config
from tests.serve_process import ROOT

OBSERVABLE_GAIT = {"name": "lateral_undulation", "A_deg": 40.0, "xi": 1.1, "omega_hz": 0.2, "G": 0.0}
UNOBSERVABLE_GAIT = {"name": "lateral_undulation", "A_deg": 60.0, "xi": 1.1, "omega_hz": 0.05, "G": 1.0}


def _hidden(served: Served) -> tuple[int, ...]:
    """The joints that are not observable now."""
    obs = served.state()["joints"]["observable"]
    return () if obs is None else tuple(i for i, o in enumerate(obs) if not o)


def main(out: Path, *, unobservable: bool = False) -> int:
    gait: dict[str, Any] = UNOBSERVABLE_GAIT if unobservable else OBSERVABLE_GAIT
    # The docs show the view as a lab sees it: at 100 Hz, with the sun's shadows.
    extra = ["--deadman-s", "0", "--rate", "100", "--scene-shadows"]
    with tempfile.TemporaryDirectory() as tmp, \
            serving(config=write_test_config(Path(tmp)), extra=extra) as served:
        with served.http() as http:
            lease = http.post("/api/lease", json={"name": "researcher"}).json()["lease"]
            r = http.put("/api/gait", json={**served.state()["gait"], **gait}, headers={"X-Lease": lease})
            assert r.status_code == 202, r.text
            http.post("/api/run", headers={"X-Lease": lease}).raise_for_status()
            wait_until(lambda: served.state()["mode"] == "running", what="the gait to run")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            # The smaller shot keeps docs/unobservable.png under 400 KB.
            size = {"width": 1440, "height": 900} if unobservable else {"width": 1600, "height": 1000}
            page = browser.new_page(viewport=size)
            scene = open_console(page, served.page_url)
            expect(scene.locator("canvas[data-engine]")).to_be_visible()
            page.wait_for_timeout(6000)  # plots fill, the wave travels
            # viser warns about software WebGL (this headless box has no GPU); close that toast.
            close = scene.locator(".mantine-Notification-closeButton")
            if close.count():
                close.first.click()
            if unobservable:
                # Closer in, so the sweeps read; the plots tab shows the bands. Then wait for two slack
                # joints at once (it happens twice a period): the picture shows what both views say.
                box = page.locator("#viser").bounding_box()
                assert box is not None
                page.mouse.move(box["x"] + 0.36 * box["width"], box["y"] + 0.5 * box["height"])
                for _ in range(2):
                    page.mouse.wheel(0, -250)
                    page.wait_for_timeout(150)
                scene.get_by_role("tab", name="Plots").click()
                for _ in range(20):
                    before = wait_until(lambda: len(h := _hidden(served)) >= 2 and h, timeout_s=60,
                                        interval_s=0.05, what="two joints not observable")
                    page.wait_for_timeout(400)  # a slack spell lasts a second or more: let WebGL catch up
                    page.screenshot(path=str(out))
                    if _hidden(served) == before:
                        break  # the same joints before and after: the page and the view agree
            else:
                page.wait_for_timeout(500)
                page.screenshot(path=str(out))
            browser.close()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    args = sys.argv[1:]
    flag = "--unobservable" in args
    paths = [a for a in args if not a.startswith("--")]
    default = ROOT / "docs" / ("unobservable.png" if flag else "console.png")
    sys.exit(main(Path(paths[0]) if paths else default, unobservable=flag))
