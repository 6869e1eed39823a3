"""The WebSocket hub: states hop from the gait thread onto the event loop, every k-th tick, into
bounded per-client queues where a slow client loses the oldest snapshots (latest wins)."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import pytest

from server.api.telemetry import TelemetryHub, encode_state
from server.core.state import State, user_dict

pytestmark = pytest.mark.unit


def _run_hub(make_controller: Callable[..., tuple[Any, Any]]) -> None:
    controller, _ = make_controller()
    base: State = controller.snapshot()
    subscribers: list[Callable[[State], None]] = []

    def subscribe(cb: Callable[[State], None]) -> Callable[[], None]:
        subscribers.append(cb)
        return lambda: subscribers.remove(cb)

    async def scenario() -> None:
        hub = TelemetryHub(subscribe=subscribe, loop_rate_hz=100.0, ws_rate_hz=20.0, queue_size=2)
        hub.attach(asyncio.get_running_loop())
        fast, slow = hub.add_client(), hub.add_client()
        got_fast: list[int] = []
        consumed = threading.Event()

        def gait_thread() -> None:
            for k in range(0, 60):
                subscribers[0](replace(base, tick=k))
                if k % 5 == 0:
                    # A fast client: it has read each streamed state before the next one comes.
                    assert consumed.wait(timeout=5.0)
                    consumed.clear()

        async def drain_fast() -> None:
            while len(got_fast) < 12:
                got_fast.append(json.loads(await fast.get())["tick"])
                consumed.set()

        reader = asyncio.create_task(drain_fast())
        t = threading.Thread(target=gait_thread)
        t.start()
        await asyncio.to_thread(t.join)
        await asyncio.wait_for(reader, timeout=10)
        # Every 5th tick was streamed (100 Hz loop, 20 Hz stream), none twice, in order.
        assert got_fast == list(range(0, 60, 5))
        # The slow client never read: it holds only the newest two, and the rest were dropped.
        assert slow.qsize() == 2
        kept = [json.loads(slow.get_nowait())["tick"] for _ in range(2)]
        assert kept == [50, 55]
        assert hub.dropped == 10
        hub.detach()
        assert subscribers == []

    asyncio.run(scenario())


def test_slow_client_keeps_only_the_latest(make_controller: Callable[..., tuple[Any, Any]]) -> None:
    _run_hub(make_controller)


def test_state_is_encoded_once_compact_in_user_units(make_controller: Callable[..., tuple[Any, Any]]) -> None:
    controller, _ = make_controller()
    state: State = controller.snapshot()
    text = encode_state(state)
    assert json.loads(text) == user_dict(state) and ", " not in text and ": " not in text
    assert json.loads(text)["gait"]["A_deg"] == pytest.approx(state.gait.A * 180 / 3.141592653589793)
    # NaN is not JSON: a broken value fails loudly instead of reaching the page as a bare NaN.
    with pytest.raises(ValueError):
        encode_state(replace(state, envelope=float("nan")))
