"""The console page's markup for assistive technology: every banner is an alert, and the values that
change under the operator (connection, mode, lease, gait, morphology, transition, problems) are live
regions, while the ones that change every frame (time, loop rate) are not, so a screen reader is told
what matters and is not flooded."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

PAGE = Path(__file__).resolve().parents[1] / "web" / "index.html"


class _Attrs(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.by_id: dict[str, dict[str, str | None]] = {}

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if a.get("id"):
            self.by_id[str(a["id"])] = {"tag": tag, **a}


def _page() -> dict[str, dict[str, str | None]]:
    parser = _Attrs()
    parser.feed(PAGE.read_text(encoding="utf-8"))
    return parser.by_id


def test_every_banner_is_an_alert() -> None:
    page = _page()
    banners = [i for i in page if i.endswith("banner") or i == "offline"]
    assert {"estop-banner", "background-banner", "scene-banner", "offline"} <= set(banners)
    assert {i: page[i].get("role") for i in banners} == dict.fromkeys(banners, "alert")


def test_values_that_change_under_the_operator_are_live_regions_and_per_frame_ones_are_not() -> None:
    page = _page()

    def live(i: str) -> bool:
        a = page[i]
        return a.get("role") in {"status", "alert", "log"} or a.get("aria-live") in {"polite", "assertive"}

    for i in ("conn", "mode", "lease-text", "st-gait", "st-morph", "st-trans", "problems", "log"):
        assert live(i), i
    for i in ("st-time", "st-loop"):
        assert not live(i), i
