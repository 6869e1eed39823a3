"""schemathesis against the live OpenAPI schema of a console on the fake robot, every endpoint.

Two runs, each on its own console served by a real uvicorn (so header and body parsing are uvicorn's,
as under ``milr serve``):

- **without a lease**: nobody holds a valid lease id, so every motion command must be refused; stop and
  e-stop (no lease needed) and taking the lease may be accepted.
- **with the lease**: every request carries the holder's ``X-Lease``, so the fuzzer reaches the core's
  value checks and the commands it accepts really move the (fake) robot.

In both: no 5xx, no hang (each request has a timeout), and a 4xx leaves the state's gait, morphology,
motion, safety and last command as they were. A command the gait thread applies at the next tick would
show only then, so "after" is read two ticks after the answer; and since accepted commands do change
the state (a stop ramps down, a morphology moves), "before" is read only once the robot has settled.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode

from server.core import Controller
from server.core.commands import Reset, Run, Stop
from server.core.state import State
from tests.conftest import fake_controller, live_server, wait_until

pytestmark = pytest.mark.integration

EXAMPLES_PER_ENDPOINT = int(os.environ.get("MILR_FUZZ_EXAMPLES", "8"))
"""Per endpoint and run; bounded so the runs over every endpoint take well under a minute on a loaded
2-core box. Raise it (``MILR_FUZZ_EXAMPLES=200``) for a deeper run."""

REQUEST_TIMEOUT_S = 30.0
"""A request not answered in this long is a hang (the slowest legitimate one, reset, waits at most
``command_timeout_s`` = 5 s)."""

SETTLE_TIMEOUT_S = 30.0
"""Longest wait for a transition or a stop to finish before a request (transitions take seconds)."""

TRANSIENT_MOTIONS = frozenset({"stopping", "transitioning"})

LEASED_ROUTES = frozenset({
    ("PUT", "/api/gait"), ("PATCH", "/api/gait"), ("PUT", "/api/morphology"), ("POST", "/api/run"),
    ("POST", "/api/home"), ("POST", "/api/reset"), ("POST", "/api/reconnect"),
    ("POST", "/api/motors/{motor_id}/reboot"), ("POST", "/api/lease/heartbeat"), ("DELETE", "/api/lease"),
    ("POST", "/api/trials"), ("POST", "/api/trials/current/stop"), ("PUT", "/api/arena"),
})
"""Routes that need a valid lease id: without one they must never be accepted."""

WITH_INPUT = frozenset({("PUT", "/api/gait"), ("PATCH", "/api/gait"), ("PUT", "/api/morphology"),
                        ("POST", "/api/motors/{motor_id}/reboot"), ("POST", "/api/lease"),
                        ("POST", "/api/trials"), ("GET", "/api/trials/{trial_id}"),
                        ("GET", "/api/trials/{trial_id}/mcap"), ("GET", "/api/trials/{trial_id}/csv"),
                        ("GET", "/api/trials/{trial_id}/report.html"), ("PUT", "/api/arena")})
"""Routes with a body or a path parameter."""

TIMED_OUT_OK = frozenset({("POST", "/api/reset"), ("POST", "/api/reconnect"),
                          ("POST", "/api/motors/{motor_id}/reboot")})
"""Routes whose documented 504 means the gait thread did not start the command in time (withdrawn)."""

FUZZ_SETTINGS = settings(
    max_examples=EXAMPLES_PER_ENDPOINT,
    deadline=None,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: a failure is reported with its request
    suppress_health_check=list(HealthCheck),
    database=None,
)


@dataclass
class Fuzzed:
    """One console under fuzzing: the in-process controller (for exact state reads) and its URL."""

    controller: Controller
    url: str
    lease_id: str | None = None
    dirty: bool = True
    """Whether a command may have been accepted since the state was last seen settled."""


def quiet_fields(state: State) -> tuple[Any, ...]:
    """What a refused request must not change."""
    last = state.last_command
    return (state.gait, state.morphology, state.motion, state.safety, last.id if last else None)


def after_ticks(controller: Controller, n: int = 2) -> State:
    """The first state published ``n`` ticks after now: anything queued by then has been applied."""
    start = controller.snapshot().tick
    return wait_until(lambda: (s := controller.snapshot()).tick >= start + n and s,
                      what=f"{n} ticks after tick {start}")


def settled(fuzzed: Fuzzed) -> State:
    """Wait until no accepted command is still changing the state (keeping the lease alive)."""
    controller = fuzzed.controller
    if fuzzed.lease_id is not None:
        controller.heartbeat(fuzzed.lease_id)
    if not fuzzed.dirty:
        return controller.snapshot()

    def check() -> State | None:
        if fuzzed.lease_id is not None:
            # The deadman is off, but a lease unheard for lease_stale_s may be taken over.
            controller.heartbeat(fuzzed.lease_id)
        s = after_ticks(controller, 1)
        return s if s.motion not in TRANSIENT_MOTIONS else None

    state = wait_until(check, timeout_s=SETTLE_TIMEOUT_S, interval_s=0.05,
                       what=lambda: f"the robot to settle (motion {controller.snapshot().motion})")
    fuzzed.dirty = False
    return state


def describe(case: Any, response: Any) -> str:
    body = response.text[:2000]
    return (f"{case.method} {case.formatted_path} headers={case.headers!r} query={case.query!r} "
            f"body={getattr(case, 'body', None)!r} -> {response.status_code} {body}")


def check_call(fuzzed: Fuzzed, case: Any, *, leased: bool) -> Any:
    """Send ``case``; assert no 5xx and, for a 4xx, no state change. Returns the response."""
    before = settled(fuzzed)
    if leased:
        assert fuzzed.lease_id is not None
        case.headers = {**(case.headers or {}), "X-Lease": fuzzed.lease_id}
    fuzzed.dirty = True  # until the answer says it was refused
    response = case.call(base_url=fuzzed.url, timeout=REQUEST_TIMEOUT_S)
    status = response.status_code
    route = (case.method.upper(), case.path)
    if status == 504 and route in TIMED_OUT_OK:
        return response  # documented: withdrawn, not started (a starved gait thread, not a bug)
    assert status < 500, describe(case, response)
    after = after_ticks(fuzzed.controller)
    if 400 <= status < 500:
        assert quiet_fields(after) == quiet_fields(before), (
            f"a rejected request changed the state: {describe(case, response)}\n"
            f"before: {quiet_fields(before)}\nafter:  {quiet_fields(after)}"
        )
        # Nothing changed, and the wait above let anything queued be applied: still settled.
        fuzzed.dirty = after.motion in TRANSIENT_MOTIONS
    return response


@pytest.fixture(scope="class")
def fuzzed() -> Iterator[Fuzzed]:
    """A console of its own per run (the runs leave the robot latched, faulted or holding a lease)."""
    with fake_controller() as (controller, app), live_server(app) as url:
        yield Fuzzed(controller=controller, url=url)


ROUTES = (
    ("GET", "/api/health"), ("GET", "/api/state"), ("GET", "/api/limits"), ("GET", "/api/morphologies"),
    ("PUT", "/api/gait"), ("PATCH", "/api/gait"), ("PUT", "/api/morphology"), ("POST", "/api/run"),
    ("POST", "/api/stop"), ("POST", "/api/estop"), ("POST", "/api/home"), ("POST", "/api/reset"),
    ("POST", "/api/reconnect"), ("POST", "/api/motors/{motor_id}/reboot"), ("POST", "/api/lease"),
    ("GET", "/api/lease"), ("DELETE", "/api/lease"), ("POST", "/api/lease/heartbeat"),
    ("POST", "/api/trials"), ("POST", "/api/trials/current/stop"), ("GET", "/api/trials"),
    ("GET", "/api/trials/{trial_id}"), ("GET", "/api/trials/{trial_id}/mcap"),
    ("GET", "/api/trials/{trial_id}/csv"), ("GET", "/api/trials/{trial_id}/report.html"),
    ("GET", "/api/arena"), ("PUT", "/api/arena"), ("GET", "/api/robot"), ("GET", "/api/scene"),
)
"""Every operation of the schema; ``test_every_endpoint_is_fuzzed`` keeps the list complete."""


@pytest.fixture(scope="class")
def api_schema(fuzzed: Fuzzed) -> Any:
    """The live schema, as a client would fetch it."""
    return schemathesis.openapi.from_url(f"{fuzzed.url}/openapi.json")


def fuzz(schema: Any, route: tuple[str, str], body: Callable[[Any], None], *,
         max_examples: int = EXAMPLES_PER_ENDPOINT) -> None:
    """Run ``body`` on valid and on schema-violating requests to ``route``."""
    method, path = route
    operation = schema[path][method]
    cases = st.one_of(operation.as_strategy(GenerationMode.POSITIVE),
                      operation.as_strategy(GenerationMode.NEGATIVE))

    @settings(FUZZ_SETTINGS, max_examples=max_examples)
    @given(case=cases)
    def run(case: Any) -> None:
        body(case)

    run()


def test_every_endpoint_is_fuzzed(api_schema: Any) -> None:
    served = {(op.ok().method.upper(), op.ok().path) for op in api_schema.get_all_operations()}
    assert served == set(ROUTES)


class TestWithoutLease:
    """Nobody holds a valid lease id: every motion command is refused, cleanly."""

    @pytest.mark.parametrize("route", ROUTES, ids=" ".join)
    def test_no_5xx_and_refusals_change_nothing(self, route: tuple[str, str], fuzzed: Fuzzed,
                                                api_schema: Any) -> None:
        def body(case: Any) -> None:
            response = check_call(fuzzed, case, leased=False)
            if route in LEASED_ROUTES:
                assert response.status_code >= 400, f"accepted without a lease: {describe(case, response)}"

        fuzz(api_schema, route, body)


class TestWithLease:
    """Every request carries the holder's lease id, so values reach the core's checks; each endpoint is
    fuzzed with the robot idle and with it running a gait."""

    @pytest.mark.parametrize("motion", ["idle", "running"])
    @pytest.mark.parametrize("route", ROUTES, ids=" ".join)
    def test_no_5xx_and_refusals_change_nothing(self, route: tuple[str, str], motion: str, fuzzed: Fuzzed,
                                                api_schema: Any) -> None:
        def body(case: Any) -> None:
            prepare_leased(fuzzed, motion)
            check_call(fuzzed, case, leased=True)

        # With the lease header set here, a route without a body or path parameter has nothing left to
        # vary: a few examples say all (and home while running is a transition of seconds each).
        n = EXAMPLES_PER_ENDPOINT if route in WITH_INPUT else min(3, EXAMPLES_PER_ENDPOINT)
        fuzz(api_schema, route, body, max_examples=n)


def prepare_leased(fuzzed: Fuzzed, motion: str) -> None:
    """Hold the lease, leave any e-stop or fault, and bring the robot to ``motion`` (idle or running),
    so the next request can be accepted."""
    controller = fuzzed.controller
    if fuzzed.lease_id is None or controller.lease_holder() != "fuzzer":
        # The last request gave the lease back (DELETE /api/lease): take it again.
        fuzzed.lease_id = controller.acquire_lease("fuzzer").lease_id
    state = settled(fuzzed)
    if state.safety != "ok":
        reset = Reset()
        controller.submit(reset, source="fuzzer", lease_id=fuzzed.lease_id)
        controller.wait_done(reset)
        fuzzed.dirty = True
        state = settled(fuzzed)
    if state.motion != motion:
        controller.submit(Run() if motion == "running" else Stop(), source="fuzzer", lease_id=fuzzed.lease_id)
        fuzzed.dirty = True
        wait_until(lambda: settled(fuzzed).motion == motion, what=f"motion {motion}")
