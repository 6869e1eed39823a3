"""DynamixelBus is a composition of parts (link, sync groups, health, maintenance) behind the API its
callers use; what a caller sets on the bus reaches the part that acts on it. No wire: the port is
never opened."""

from __future__ import annotations

import pytest

from hardware.bus import DynamixelBus
from hardware.bus_health import BusHealth
from hardware.bus_link import BusLink
from hardware.bus_maintenance import BusMaintenance
from hardware.bus_sync import SyncGroups
from hardware.config import load_config
from hardware.port import BlockingPortHandler

pytestmark = pytest.mark.unit

CONFIG = load_config(None)

CALLER_API = (
    # hardware/robot.py, tools.py, calibration.py, the tests and benchmarks
    "open", "close", "is_open", "check_models", "configure", "configure_motor", "read_health",
    "torque_on", "torque_off", "check_torque_off", "set_watchdog", "check_watchdog", "write_goals",
    "read_state", "health_step", "status_version", "health", "alerts", "motors", "read_named", "reboot",
    "broadcast_ping", "port", "ph", "baud", "retries", "groups", "ping", "read_item", "write_item",
    "sync_read_values", "clear_multi_turn", "last_failed_timeout_ms", "firmware", "watchdog_ms",
    "fast_sync_read", "_build_groups",
)


def _bus() -> DynamixelBus:
    ids = CONFIG.all_ids
    return DynamixelBus(device="/dev/null", baud=1_000_000, motors={m: CONFIG.model_of(m) for m in ids},
                        retries=1)


def test_the_bus_holds_its_parts_and_inherits_none() -> None:
    bus = _bus()
    assert DynamixelBus.__mro__ == (DynamixelBus, object)
    assert isinstance(bus.link, BusLink) and isinstance(bus.sync, SyncGroups)
    assert isinstance(bus.monitor, BusHealth) and isinstance(bus.maintenance, BusMaintenance)
    missing = [name for name in CALLER_API if not hasattr(bus, name)]
    assert not missing, f"DynamixelBus lost what its callers use: {missing}"


def test_what_a_caller_sets_reaches_the_link_and_the_groups() -> None:
    bus = _bus()
    bus.retries = 0
    assert bus.link.retries == 0
    other = BlockingPortHandler("/dev/null-too")
    bus.port = other
    assert bus.link.port is other
    # A smaller plan and its firmware, then the groups (as the fuzz harness and bench_bus do).
    bus.motors = {mid: CONFIG.model_of(mid) for mid in CONFIG.cable_ids}
    bus.firmware = {mid: model.firmware_version for mid, model in bus.motors.items()}
    bus._build_groups()
    assert [ids for _, ids, _ in bus.groups] == [tuple(sorted(CONFIG.cable_ids))]
    assert all(g.state.port is other for g in bus.sync.read_groups), "groups built on the old port"


def test_a_bad_option_names_the_field_and_builds_nothing() -> None:
    with pytest.raises(ValueError, match=r"retries: must be in 0\.\.5, got 9"):
        DynamixelBus(device="/dev/null", baud=1_000_000, retries=9)
    with pytest.raises(ValueError, match="fast_sync_read: must be one of"):
        DynamixelBus(device="/dev/null", baud=1_000_000, fast_sync_read="fast")  # type: ignore[arg-type]


def test_groups_are_empty_until_built_and_reads_say_so() -> None:
    from hardware.errors import PortLostError

    bus = _bus()
    assert bus.groups == []
    with pytest.raises(PortLostError, match="call check_models first"):
        bus.read_state()
    with pytest.raises(PortLostError, match="call check_models first"):
        bus.write_goals({1: 0})


class _TricklePort:
    """A port whose reads return ``chunk`` bytes ``calls`` times (then nothing: the line is quiet), each read
    taking ``step_s`` of a fake clock: what _drain sees after a failed exchange, without a wire or a wait."""

    def __init__(self, clock: list[float], *, chunk: int, calls: int | None, step_s: float) -> None:
        self.clock, self.chunk, self.left, self.step_s = clock, chunk, calls, step_s
        self.cleared = False

    def extra_latency_ms(self) -> float:
        return 10.0

    def setPacketTimeoutMillis(self, ms: float) -> None:  # the SDK's names, as the link calls them
        pass

    def readPort(self, length: int) -> bytes:
        self.clock[0] += self.step_s
        if self.left is not None:
            if self.left == 0:
                return b""
            self.left -= 1
        return b"\xff" * self.chunk

    def clearPort(self) -> None:
        self.cleared = True


def _drain_with(monkeypatch: pytest.MonkeyPatch, **port: object) -> _TricklePort:
    import hardware.bus_link as bus_link

    clock = [0.0]
    monkeypatch.setattr(bus_link.time, "monotonic", lambda: clock[0])
    link = BusLink(device="/dev/null-milr-test", baud=1_000_000)
    fake = _TricklePort(clock, **port)  # type: ignore[arg-type]
    link.port = fake  # type: ignore[assignment]
    link._drain()
    return fake


def test_late_replies_trickling_past_200_ms_are_dropped_not_a_fault(monkeypatch: pytest.MonkeyPatch) -> None:
    # A starved sender's late Sync Read replies: 60 reads of 20 bytes, 5 ms apart, 0.3 s in all, 1200 bytes.
    port = _drain_with(monkeypatch, chunk=20, calls=60, step_s=0.005)
    assert port.left == 0 and port.cleared


def test_a_babbling_line_is_a_comm_fault_after_200_ms(monkeypatch: pytest.MonkeyPatch) -> None:
    from hardware.errors import CommError

    with pytest.raises(CommError, match=r"never went quiet: \d+ bytes arrived in 0\.20 s") as err:
        _drain_with(monkeypatch, chunk=640, calls=None, step_s=0.005)  # 128 kB/s, without end
    dropped = int(str(err.value).split("quiet: ")[1].split()[0])
    assert dropped > 4096


def test_a_trickle_that_never_ends_is_a_comm_fault_after_1_s(monkeypatch: pytest.MonkeyPatch) -> None:
    from hardware.errors import CommError

    with pytest.raises(CommError, match=r"never went quiet: \d+ bytes arrived in 1\.00 s"):
        _drain_with(monkeypatch, chunk=2, calls=None, step_s=0.005)  # 400 B/s, without end


def test_an_urgent_write_goes_out_before_a_retry_not_after_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """A read that failed once: the hook (an e-stop's torque off) runs on the drained line, before the retry,
    and once per retry only; a read that succeeds at once never calls it."""
    from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS

    link = BusLink(device="/dev/null-milr-test", baud=1_000_000, retries=2)
    events: list[str] = []
    monkeypatch.setattr(link, "_begin", lambda: events.append("begin"))
    monkeypatch.setattr(link, "_drain", lambda: events.append("drain"))
    results = iter([COMM_RX_TIMEOUT, COMM_RX_TIMEOUT, COMM_SUCCESS])

    def call() -> int:
        events.append("read")
        return next(results)

    assert link.attempt(call, between_tries=lambda: events.append("torque off")) == COMM_SUCCESS
    assert events == ["begin", "read", "drain", "torque off", "begin", "read", "drain", "torque off",
                      "begin", "read"]
    events.clear()
    hook = lambda: events.append("torque off")  # noqa: E731
    assert link.attempt(lambda: COMM_SUCCESS, between_tries=hook) == COMM_SUCCESS
    assert events == ["begin"]
