"""Controller.submit under concurrency: the e-stop never queues behind a gait request's
validation, command ids stay unique across threads, and the API validates off the event loop.
Real MilrRobot + dynamixel-sdk + emulator; only the core's feasibility check is wrapped (a blocking
stand-in, or a spy that calls through)."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from typing import Any

import pytest

import server.core.validate as validate_mod
from server.core import EStop, PatchGait, Rejected, Stop
from tests.conftest import take_lease, wait_until

pytestmark = pytest.mark.unit


def test_estop_is_queued_while_a_gait_request_holds_the_submit_lock(
    controller_app: tuple[Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    controller, _ = controller_app
    entered, release = threading.Event(), threading.Event()

    def slow_check(*args: Any, **kwargs: Any) -> tuple[str, str] | None:
        entered.set()
        release.wait(30.0)
        return None

    monkeypatch.setattr(validate_mod, "feasibility_problem", slow_check)
    lease = controller.acquire_lease("alice").lease_id
    before = controller.snapshot().gait
    patch_result: list[Any] = []

    def patch() -> None:
        try:
            patch_result.append(controller.submit(PatchGait((("A", 0.1),)), source="test", lease_id=lease))
        except Rejected as exc:
            patch_result.append(exc)

    patcher = threading.Thread(target=patch, name="slow-patch")
    patcher.start()
    try:
        assert entered.wait(10.0), "the PATCH never reached its feasibility check"
        estop_ids: list[int] = []
        stopper = threading.Thread(target=lambda: estop_ids.append(controller.submit(EStop(), source="bob")))
        stopper.start()
        stopper.join(10.0)  # a deadlock guard, not a timing claim
        assert not stopper.is_alive() and estop_ids, "the e-stop waited for the gait request's validation"
        wait_until(lambda: controller.snapshot().mode == "estop", what="estop while the PATCH is validating")
    finally:
        release.set()
        patcher.join(10.0)
    # The PATCH was checked in idle but queued after the e-stop: dropped, gait and latch unchanged.
    wait_until(lambda: any(w.code == "command_dropped" for w in controller.snapshot().warnings),
             what="the late PATCH to be dropped")
    s = controller.snapshot()
    assert s.mode == "estop" and s.gait == before
    assert isinstance(patch_result[0], int) and patch_result[0] > estop_ids[0]


def test_command_ids_are_unique_across_threads(controller_app: tuple[Any, Any]) -> None:
    controller, _ = controller_app
    ids: list[list[int]] = [[] for _ in range(4)]

    def submitter(out: list[int]) -> Callable[[], None]:
        def run() -> None:
            for _ in range(300):
                out.append(controller.submit(Stop(), source="test"))
        return run

    threads = [threading.Thread(target=submitter(out)) for out in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    flat = [i for out in ids for i in out]
    assert len(flat) == 1200 and len(set(flat)) == 1200


def test_api_validates_gait_requests_off_the_event_loop(
    client: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The feasibility check costs milliseconds of numpy: the handlers must run it in the thread
    pool, where no asyncio loop is running, never on the loop that serves every WebSocket."""
    on_loop: list[bool] = []
    real = validate_mod.feasibility_problem

    def spy(*args: Any, **kwargs: Any) -> tuple[str, str] | None:
        try:
            asyncio.get_running_loop()
            on_loop.append(True)
        except RuntimeError:
            on_loop.append(False)
        return real(*args, **kwargs)

    monkeypatch.setattr(validate_mod, "feasibility_problem", spy)
    headers = take_lease(client)
    r = client.put("/api/gait", json={"name": "lateral_undulation", "A_deg": 20}, headers=headers)
    assert r.status_code == 202, r.text
    assert client.patch("/api/gait", json={"A_deg": 25}, headers=headers).status_code == 202
    assert on_loop == [False, False]
