"""Bus benchmark: one full write of all targets + one full read of all state, 15 motors, 1 Mbps.

Runs the MILR emulator in a subprocess (EmulatorProcess), paced at the wire speed, so its CPU and GIL
do not mix with the measured process. Compares DynamixelBus (blocking port, one Sync Write + one Sync
Read for the 2XL430s + one Fast Sync Read for the XC330s) against a plain dynamixel-sdk loop as the
ROBOTIS examples write it (stock PortHandler, GroupSyncWrite, one GroupSyncRead per model group).
Prints figures; it is not a pass/fail test.

    .venv/bin/python tests/benchmarks/bench_bus.py [--seconds 3] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import dynamixel_sdk as sdk
from dynamixel_sdk.robotis_def import COMM_RX_TIMEOUT, COMM_SUCCESS

from hardware import protocol
from hardware.bus import STATE_ADDRESS, STATE_LENGTH, DynamixelBus
from hardware.config import load_config
from hardware.emulator import EmulatorProcess
from hardware.errors import CommError, MotorTimeoutError
from hardware.factory import EMULATOR_MARGIN_MS, emulator_bus_options
from hardware.port import sdk_packet_timeout_ms
from hardware.robot import MilrRobot, make_bus

BAUD = 1_000_000
CONFIG = load_config(None)
CABLE_IDS = CONFIG.cable_ids
ROLL_IDS = CONFIG.roll_ids
ALL_IDS = CONFIG.all_ids

TARGET_RATE_VS_SDK = 0.9
TARGET_CPU_VS_SDK = 1 / 3
TARGET_WIRE_FRACTION = 0.6


@dataclass
class Result:
    name: str
    iterations: int
    wall_s: float
    cpu_s: float
    times_s: list[float]
    wire_bytes: int
    failures: int = 0
    """Transactions that failed (timeout or corrupt reply); they count in the time, not the rate."""

    @property
    def rate(self) -> float:
        return (self.iterations - self.failures) / self.wall_s

    @property
    def cpu_per_tx(self) -> float:
        return self.cpu_s / self.iterations

    @property
    def wire_limit(self) -> float:
        return BAUD / (10 * self.wire_bytes)

    def pct(self, q: float) -> float:
        xs = sorted(self.times_s)
        return xs[min(len(xs) - 1, int(q * len(xs)))]


def measure(name: str, step: Callable[[], bool], *, seconds: float, wire_bytes: int) -> Result:
    for _ in range(20):
        step()  # warm-up
    times: list[float] = []
    failures = 0
    c0, t0 = time.process_time(), time.perf_counter()
    deadline = t0 + seconds
    while True:
        s = time.perf_counter()
        ok = step()
        e = time.perf_counter()
        times.append(e - s)
        failures += not ok
        if e >= deadline:
            break
    return Result(name, len(times), time.perf_counter() - t0, time.process_time() - c0, times, wire_bytes,
                  failures)


def wire_bytes(*, fast_roll: bool) -> int:
    """Exact bytes on the wire for one write + one read of every motor (instruction and status packets)."""
    goals = {mid: (2048).to_bytes(4, "little", signed=True) for mid in ALL_IDS}
    write = len(protocol.encode_instruction(
        protocol.BROADCAST_ID, protocol.Instruction.SYNC_WRITE, protocol.sync_write_params(116, 4, goals)))
    status = 11 + STATE_LENGTH

    def sync_read(ids: tuple[int, ...], fast: bool) -> int:
        inst = protocol.Instruction.FAST_SYNC_READ if fast else protocol.Instruction.SYNC_READ
        req = len(protocol.encode_instruction(
            protocol.BROADCAST_ID, inst, protocol.sync_read_params(STATE_ADDRESS, STATE_LENGTH, ids)))
        reply = 7 + protocol.fast_status_length([STATE_LENGTH] * len(ids)) if fast else status * len(ids)
        return req + reply

    return write + sync_read(CABLE_IDS, False) + sync_read(ROLL_IDS, fast_roll)


# --- the loops ---------------------------------------------------------------------------------------

def ours_step(bus: DynamixelBus, goals: dict[int, int]) -> Callable[[], bool]:
    def step() -> bool:
        bus.write_goals(goals)
        try:
            state = bus.read_state()
        except (MotorTimeoutError, CommError):
            return False
        return len(state) == len(ALL_IDS)

    return step


def robot_step(robot: MilrRobot) -> Callable[[], bool]:
    first = robot.read()
    left, right, roll = first.cable_left_m, first.cable_right_m, first.roll_rel_rad

    def step() -> bool:
        robot.command(left, right, roll)  # type: ignore[arg-type]
        try:
            robot.read()
        except (MotorTimeoutError, CommError):
            return False
        return True

    return step


class PlainSdk:
    """The ROBOTIS-example way: stock port, GroupSyncWrite, one GroupSyncRead per model group."""

    def __init__(self, device: str) -> None:
        self.port = sdk.PortHandler(device)
        if not self.port.openPort() or not self.port.setBaudRate(BAUD):
            raise RuntimeError(f"cannot open {device}")
        self.ph = sdk.PacketHandler(2.0)
        self.write = sdk.GroupSyncWrite(self.port, self.ph, 116, 4)
        self.reads = []
        for ids in (CABLE_IDS, ROLL_IDS):
            g = sdk.GroupSyncRead(self.port, self.ph, STATE_ADDRESS, STATE_LENGTH)
            for mid in ids:
                g.addParam(mid)
            self.reads.append((g, ids))

    def step_for(self, goals: dict[int, int]) -> Callable[[], bool]:
        def step() -> bool:
            self.write.clearParam()
            for mid, v in goals.items():
                self.write.addParam(mid, list(int(v).to_bytes(4, "little", signed=True)))
            if self.write.txPacket() != COMM_SUCCESS:
                raise RuntimeError("sync write failed")
            ok = True
            for g, ids in self.reads:
                if g.txRxPacket() != COMM_SUCCESS:
                    ok = False
                    continue
                for mid in ids:
                    if not g.isAvailable(mid, 132, 4):
                        raise RuntimeError(f"no data for {mid}")
                    g.getData(mid, 132, 4)
                    g.getData(mid, 128, 4)
                    g.getData(mid, 126, 2)
            return ok

        return step

    def close(self) -> None:
        self.port.closePort()


def missing_motor_figures(rounds: int) -> list[str]:
    """Elapsed time to a timeout for a dropped motor: our bus vs the stock SDK (same emulator)."""
    lines = []
    with EmulatorProcess(baud=BAUD, extra_args=("--drop-motor", "5")) as emu:
        bus = make_bus(CONFIG, device=emu.device_path, baud=BAUD)
        bus.open()
        bus.retries = 0
        ours_ping, ours_read = [], []
        c_ours = time.process_time()
        for _ in range(rounds):
            t = time.perf_counter()
            try:
                bus.ping(5)
            except MotorTimeoutError:
                ours_ping.append(time.perf_counter() - t)
        ping_deadline = bus.last_failed_timeout_ms
        bus.motors = {mid: CONFIG.model_of(mid) for mid in CABLE_IDS}
        bus.firmware = {}
        bus._build_groups()  # no model check (motor 5 is gone on purpose)
        for _ in range(rounds):
            t = time.perf_counter()
            try:
                bus.read_state()
            except MotorTimeoutError:
                ours_read.append(time.perf_counter() - t)
        read_deadline = bus.last_failed_timeout_ms
        c_ours = time.process_time() - c_ours
        bus.close()
        plain = PlainSdk(emu.device_path)
        sdk_ping, sdk_read = [], []
        c_sdk = time.process_time()
        for _ in range(rounds):
            t = time.perf_counter()
            _, result, _ = plain.ph.ping(plain.port, 5)
            assert result == COMM_RX_TIMEOUT
            sdk_ping.append(time.perf_counter() - t)
        for _ in range(rounds):
            t = time.perf_counter()
            result = plain.reads[0][0].txRxPacket()
            assert result != COMM_SUCCESS
            sdk_read.append(time.perf_counter() - t)
        c_sdk = time.process_time() - c_sdk
        plain.close()
    med = statistics.median
    lines.append(f"Missing motor (ID 5 dropped), median of {rounds}, no retries:")
    lines.append(f"  ping:            ours {med(ours_ping) * 1e3:6.2f} ms (deadline {ping_deadline:.2f} ms) "
                 f"stock SDK {med(sdk_ping) * 1e3:6.2f} ms (its own computed deadline "
                 f"{sdk_packet_timeout_ms(baud=BAUD, packet_length=11):.2f} ms)")
    lines.append(f"  sync read 1..10: ours {med(ours_read) * 1e3:6.2f} ms (deadline {read_deadline:.2f} ms) "
                 f"stock SDK {med(sdk_read) * 1e3:6.2f} ms (its own computed deadline "
                 f"{sdk_packet_timeout_ms(baud=BAUD, packet_length=21 * 10):.2f} ms)")
    n = 2 * rounds
    lines.append(f"  CPU while waiting for those timeouts: ours {c_ours / n * 1e3:.2f} ms per "
                 f"{(sum(ours_ping) + sum(ours_read)) / n * 1e3:.2f} ms wall (poll() in the kernel);  "
                 f"stock SDK {c_sdk / n * 1e3:.2f} ms per {(sum(sdk_ping) + sum(sdk_read)) / n * 1e3:.2f} ms "
                 "wall (busy polling, on a box where other jobs compete for the cores)")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0, help="measuring time per loop and round")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of each loop")
    args = ap.parse_args()

    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, Python "
          f"{platform.python_version()}, dynamixel-sdk {getattr(sdk, '__version__', '4.1.0')}, load "
          f"{os.getloadavg()[0]:.2f}")
    ours_wire = wire_bytes(fast_roll=True)
    sdk_wire = wire_bytes(fast_roll=False)
    results: dict[str, list[Result]] = {"ours": [], "robot": [], "sdk": []}
    with EmulatorProcess(baud=BAUD) as emu:
        print(f"emulator: {emu.banner}")
        # The emulator's slack (a Python process on a shared, loaded box); it only matters when a
        # reply is late, so it does not change the throughput figures.
        slack = emulator_bus_options(CONFIG)
        bus = make_bus(slack, device=emu.device_path, baud=BAUD)
        bus.open()
        bus.check_models()
        bus.configure()
        start = bus.read_state()
        zeros = {mid: s.position for mid, s in start.items()}  # the emulated robot starts straight
        goals = dict(zeros)
        bus.close()
        print(f"groups: {bus.groups}")
        for _ in range(args.rounds):
            bus.open()
            bus.check_models()
            results["ours"].append(measure("DynamixelBus", ours_step(bus, goals), seconds=args.seconds,
                                           wire_bytes=ours_wire))
            bus.close()
            robot = MilrRobot(slack.with_zeros(zeros), device=emu.device_path, baud=BAUD)
            robot.connect()
            results["robot"].append(measure("MilrRobot", robot_step(robot), seconds=args.seconds,
                                            wire_bytes=ours_wire))
            robot.close()
            plain = PlainSdk(emu.device_path)
            results["sdk"].append(measure("plain SDK", plain.step_for(goals), seconds=args.seconds,
                                          wire_bytes=sdk_wire))
            plain.close()

    def merge(rs: list[Result]) -> Result:
        return Result(rs[0].name, sum(r.iterations for r in rs), sum(r.wall_s for r in rs),
                      sum(r.cpu_s for r in rs), [t for r in rs for t in r.times_s], rs[0].wire_bytes)

    ours, robot_r, plain_r = merge(results["ours"]), merge(results["robot"]), merge(results["sdk"])
    print()
    print("One transaction = write all 15 goals + read 126..135 of all 15 motors, 1 Mbps, emulator paced.")
    print(f"{'loop':<28}{'tx/s':>8}{'CPU ms/tx':>11}{'p50 ms':>9}{'p99 ms':>9}{'wire B':>8}"
          f"{'wire limit/s':>14}{'of limit':>10}{'failed':>8}")
    for r, label in ((ours, "DynamixelBus (ours)"), (robot_r, "MilrRobot (ours, +mapping)"),
                     (plain_r, "plain dynamixel-sdk")):
        print(f"{label:<28}{r.rate:>8.1f}{r.cpu_per_tx * 1e3:>11.3f}{r.pct(0.5) * 1e3:>9.2f}"
              f"{r.pct(0.99) * 1e3:>9.2f}{r.wire_bytes:>8d}{r.wire_limit:>14.1f}"
              f"{r.rate / r.wire_limit:>10.0%}{r.failures:>5d}/{r.iterations}")
    print()
    rate_ratio = ours.rate / plain_r.rate
    cpu_ratio = ours.cpu_per_tx / plain_r.cpu_per_tx
    wire_frac = ours.rate / ours.wire_limit

    def verdict(ok: bool) -> str:
        return "meets target" if ok else "MISSES target"

    print(f"rate vs plain SDK:     {rate_ratio:5.2f}x   (target >= {TARGET_RATE_VS_SDK:.2f}x)  "
          f"{verdict(rate_ratio >= TARGET_RATE_VS_SDK)}")
    print(f"CPU/tx vs plain SDK:   {cpu_ratio:5.2f}x   (target <= {TARGET_CPU_VS_SDK:.2f}x)  "
          f"{verdict(cpu_ratio <= TARGET_CPU_VS_SDK)}")
    print(f"of wire-time limit:    {wire_frac:5.0%}    (target >= {TARGET_WIRE_FRACTION:.0%})  "
          f"{verdict(wire_frac >= TARGET_WIRE_FRACTION)}")
    print("(tx/s counts successful transactions; CPU/tx and p50/p99 are over all of them)")
    print("(DynamixelBus and plain SDK loops run with torque off, MilrRobot with torque on: the emulator then"
          " integrates motion and its plant, and answers later)")
    print(f"(wire limit = {BAUD} bit/s / (10 bits x {ours.wire_bytes} bytes) for ours; "
          f"{plain_r.wire_bytes} bytes for the plain SDK, which has no Fast Sync Read)")
    print(f"(deadline margin: {EMULATOR_MARGIN_MS} ms in the loops above, as the emulator backend uses; "
          f"{CONFIG.bus.timeout_margin_ms} ms, the real-hardware default, below)")
    print()
    for line in missing_motor_figures(rounds=10):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
