"""The Trials card on a paged listing, in headless Chromium against a real ``milr serve``: the newest page
first, older pages on "Show older trials" (following X-Next-Before) until the oldest, and a damaged
trial listed with its reason."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Page, expect

from tests import trial_fixtures as fx
from tests.e2e.browser import open_console
from tests.e2e.serve import Served, serving

pytestmark = pytest.mark.browser

TRIALS = 120


@pytest.fixture(scope="module")
def served(config: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Served, list[str]]]:
    data_dir = tmp_path_factory.mktemp("trials")
    ids = fx.make_data_dir(data_dir, TRIALS)
    meta = data_dir / ids[0] / "meta.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "status": "damaged",
                                "error": "trial.mcap is not a readable recording: empty file"}))
    with serving(config=config, extra=["--data-dir", str(data_dir)]) as s:
        yield s, ids


def test_the_card_pages_back_to_the_oldest_trial(page: Page, served: tuple[Served, list[str]]) -> None:
    server, ids = served
    open_console(page, server.page_url + "?scene=off", wait_for_panel=False)
    rows = page.locator("#trial-list tbody tr[data-status]")
    older = page.locator("#trial-older")
    expect(rows).to_have_count(50)
    expect(rows.first).to_have_attribute("data-id", ids[-1])
    for shown in (100, TRIALS):
        expect(older).to_be_visible()
        older.click()
        expect(rows).to_have_count(shown)
    expect(older).to_be_hidden()
    expect(rows.last).to_have_attribute("data-id", ids[0])
    expect(rows.last).to_have_attribute("data-status", "damaged")
    expect(rows.last.locator(".c-status")).to_have_attribute(
        "title", "error: trial.mcap is not a readable recording: empty file")
    assert [rows.nth(k).get_attribute("data-id") for k in (0, 49, 50, 119)] == [ids[-1], ids[-50], ids[-51],
                                                                                ids[0]]
