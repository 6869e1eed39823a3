"""Fixtures of the browser tests: one headless Debian Chromium per module, fresh profiles per page."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, Playwright, sync_playwright

from tests.e2e.browser import VIEWPORT, PageErrors
from tests.e2e.serve import CHROMIUM, CHROMIUM_ARGS, write_test_config


@pytest.fixture(scope="session")
def config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_test_config(tmp_path_factory.mktemp("e2e-config"))


# Module scope, not session: the sync Playwright API keeps an asyncio loop running on the main thread
# while it is open, and tests of other modules call asyncio.run().
@pytest.fixture(scope="module")
def playwright() -> Iterator[Playwright]:
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def browser(playwright: Playwright) -> Iterator[Browser]:
    b = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
    yield b
    b.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    """A fresh page in a fresh profile (no cookies, no storage); fails on uncaught page errors."""
    context = browser.new_context(viewport=VIEWPORT)
    p = context.new_page()
    errs = PageErrors(p)
    yield p
    context.close()
    assert not errs.errors, f"uncaught errors in the page: {errs.errors}"
