"""Emulator figures: pacing accuracy against the wire-time model, CPU idle and under a 100 Hz loop,
and in-process vs subprocess round trips with the stock dynamixel-sdk.

Run: .venv/bin/python tests/benchmarks/bench_emulator.py
"""

from __future__ import annotations

import os
import select
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import psutil
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from hardware import protocol as p
from hardware.emulator import EmulatorProcess, milr_emulator, wire_time_s

BAUD = 1_000_000


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def raw_round_trip(path: str, packet: bytes, expect: int) -> float:
    """Write a packet to the pty with plain os calls and wait (select) for ``expect`` bytes."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        import tty

        tty.setraw(fd)
        t0 = time.monotonic()
        os.write(fd, packet)
        got = b""
        while len(got) < expect:
            ready, _, _ = select.select([fd], [], [], 1.0)
            if not ready:
                raise TimeoutError("no reply")
            got += os.read(fd, expect - len(got))
        return time.monotonic() - t0
    finally:
        os.close(fd)


def pacing_accuracy(n: int = 300) -> None:
    print("== pacing: measured round trip minus the wire-time model (raw pty host, no SDK)")
    with EmulatorProcess(baud=BAUD) as proc:
        ids = list(range(1, 16))
        cases = [
            ("ping", p.encode_instruction(1, p.Instruction.PING), 14, 1),
            ("sync read 15x4 B", p.encode_instruction(p.BROADCAST_ID, p.Instruction.SYNC_READ,
                                                      p.sync_read_params(132, 4, ids)), 15 * 15, 15),
        ]
        for name, packet, expect, _ in cases:
            model = wire_time_s(len(packet) + expect, BAUD)
            extra = [raw_round_trip(proc.device_path, packet, expect) - model for _ in range(n)]
            print(f"  {name:18s} model {model * 1e6:7.0f} us   excess p50 {pct(extra, 0.5) * 1e6:6.0f} us"
                  f"   p99 {pct(extra, 0.99) * 1e6:6.0f} us   (n={n})")


def cpu_figures(seconds: float = 3.0) -> None:
    print("== emulator process CPU (psutil, % of one core)")
    with EmulatorProcess(baud=BAUD) as proc:
        assert proc.proc is not None
        child = psutil.Process(proc.proc.pid)
        time.sleep(1.0)  # let start-up finish
        child.cpu_percent(None)
        time.sleep(seconds)
        print(f"  idle:                          {child.cpu_percent(None):5.1f} %")
        port = PortHandler(proc.device_path)
        port.openPort()
        port.setBaudRate(BAUD)
        ph = PacketHandler(2.0)
        reader = GroupSyncRead(port, ph, 132, 4)
        writer = GroupSyncWrite(port, ph, 116, 4)
        for i in range(1, 16):
            reader.addParam(i)
        reader.txRxPacket()
        for i in range(1, 16):
            writer.addParam(i, list(reader.getData(i, 132, 4).to_bytes(4, "little")))
        child.cpu_percent(None)
        t_end = time.monotonic() + seconds
        period, k, t0 = 0.01, 0, time.monotonic()
        ok = 0
        while time.monotonic() < t_end:
            writer.txPacket()
            ok += reader.txRxPacket() == COMM_SUCCESS
            k += 1
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        print(f"  100 Hz sync write + read (15): {child.cpu_percent(None):5.1f} %   ({ok}/{k} reads ok)")
        port.closePort()


def sdk_round_trips(n: int = 200) -> None:
    print("== stock SDK sync read of 15 motors, in-process emulator vs EmulatorProcess")

    def measure(path: str) -> list[float]:
        port = PortHandler(path)
        port.openPort()
        port.setBaudRate(BAUD)
        reader = GroupSyncRead(port, PacketHandler(2.0), 132, 4)
        for i in range(1, 16):
            reader.addParam(i)
        times = []
        failed = 0
        for _ in range(n):
            t0 = time.monotonic()
            if reader.txRxPacket() == COMM_SUCCESS:
                times.append(time.monotonic() - t0)
            else:
                failed += 1  # a timeout (34 ms floor) on a loaded machine
        port.closePort()
        if failed:
            print(f"  ({failed}/{n} reads failed on {path})")
        return times

    model = wire_time_s(14 + 15 + 15 * 15, BAUD)
    emu = milr_emulator(baud=BAUD)
    try:
        inproc = measure(emu.device_path)
    finally:
        emu.stop()
    with EmulatorProcess(baud=BAUD) as proc:
        sub = measure(proc.device_path)
    for name, t in (("in-process", inproc), ("subprocess", sub)):
        print(f"  {name:11s} p50 {statistics.median(t) * 1e3:6.2f} ms   p99 {pct(t, 0.99) * 1e3:6.2f} ms"
              f"   (wire model {model * 1e3:.2f} ms, n={n})")
    print(f"  ratio in-process/subprocess p50: {statistics.median(inproc) / statistics.median(sub):.2f}")


if __name__ == "__main__":
    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, {sys.platform}, Python {sys.version.split()[0]}, "
          f"load average {load:.1f}")
    pacing_accuracy()
    cpu_figures()
    sdk_round_trips()
