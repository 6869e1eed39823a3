"""Every reliance of ``hardware/`` on dynamixel-sdk beyond its documented calls, in one place.

Checked on dynamixel-sdk 4.1.0 (:data:`CHECKED_ON`); ``tests/test_compat_dynamixel.py`` fails, naming the
installed version and what moved, when an upgrade changes any of these. The SDK documents its calls
(``openPort``, ``readTxRx``, the group classes' ``addParam``/``txRxPacket``, ...) but not the state they
keep or which method calls which, and the bus leans on both:

- **module constants**: ``port_handler.LATENCY_TIMER`` (the stock deadline's fixed part, so the bus can
  say what the stock port would have waited) and ``protocol2_packet_handler.PKT_LENGTH_L``/``_H`` (where
  ``addStuffing`` finds the LENGTH field of the packet it is handed);
- **the packet deadline**: ``PortHandler.packet_start_time`` and ``packet_timeout`` (ms), which the
  SDK's ``isPacketTimeout`` compares and zeroes once it fires; :class:`hardware.port.BlockingPortHandler`
  sets them itself and blocks in ``poll()`` until that deadline (:func:`start_deadline`,
  :func:`deadline_ms`);
- **the busy flag**: ``PortHandler.is_using``, which the packet handler sets around a transaction and
  leaves set when our port raises in the middle of one (:func:`release`);
- **a Sync Write's cache**: ``GroupSyncWrite.is_param_changed``, without which ``txPacket`` resends the
  parameters it built before (:func:`mark_params_changed`);
- **a Sync Read's results**: ``GroupSyncRead.data_dict`` (ID -> bytes, what ``getData`` reads),
  ``data_length`` and ``last_result``, which :class:`hardware.bus_groups.CheckedSyncRead` fills itself
  (:func:`read_results`, :func:`read_length`, :func:`set_read_ok`);
- **subclass hooks** (:data:`HOOKS`): the SDK calls the methods our subclasses override from its own
  code, and our overrides are only reached through those calls: ``setPacketTimeout`` from the packet
  handler's ``txRxPacket``, ``readTx`` and ``syncReadTx``, ``addStuffing`` from ``txPacket`` (which
  uses the list in place and drops the return value), ``rxPacket`` from ``GroupSyncRead.txRxPacket``
  and ``fastSyncReadRxPacket`` from ``fastSyncRead``; the packet handler reads
  ``port.tx_time_per_byte``, which our ``setupPort`` sets.

``getTxRxResult``'s strings are only shown in error messages (with ``result N`` when one is empty), so
no code matches on them; the test still checks the results the bus names have one.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

import dynamixel_sdk as sdk

CHECKED_ON = "4.1.0"
"""The dynamixel-sdk version these reliances were read from."""


def installed_version() -> str:
    """The installed dynamixel-sdk's version, for messages ("unknown" when its metadata is missing)."""
    try:
        return metadata.version("dynamixel-sdk")
    except metadata.PackageNotFoundError:
        return "unknown"


SDK_LATENCY_TIMER_MS: float = sdk.port_handler.LATENCY_TIMER
"""The stock SDK's fixed latency constant (16 ms in 4.1.0)."""

PKT_LENGTH_L: int = sdk.protocol2_packet_handler.PKT_LENGTH_L
PKT_LENGTH_H: int = sdk.protocol2_packet_handler.PKT_LENGTH_H
"""Where a Protocol 2.0 instruction packet's LENGTH field sits (little endian)."""

HOOKS: dict[type[Any], tuple[str, ...]] = {
    sdk.PortHandler: ("setupPort", "closePort", "clearPort", "getCFlagBaud", "getCurrentTime",
                      "setPacketTimeout", "setPacketTimeoutMillis", "getBytesAvailable", "writePort",
                      "readPort"),
    sdk.Protocol2PacketHandler: ("addStuffing",),
    sdk.GroupSyncRead: ("rxPacket", "fastSyncReadRxPacket"),
}
"""The SDK methods ``hardware/port.py`` and ``hardware/bus_groups.py`` override, by base class."""


def start_deadline(port: sdk.PortHandler, msec: float) -> None:
    """Start ``port``'s packet deadline now, ``msec`` ms long (what ``isPacketTimeout`` checks)."""
    port.packet_start_time = port.getCurrentTime()
    port.packet_timeout = msec


def deadline_ms(port: sdk.PortHandler) -> float:
    """When ``port``'s current packet deadline passes, on its ``getCurrentTime`` clock (ms)."""
    return float(port.packet_start_time + port.packet_timeout)


def release(port: sdk.PortHandler) -> None:
    """Clear the SDK's busy flag: a transaction interrupted by an exception leaves it set."""
    port.is_using = False


def mark_params_changed(group: sdk.GroupSyncWrite) -> None:
    """Make ``group.txPacket`` rebuild its parameters from the ones added since the last send."""
    group.is_param_changed = True


def read_results(group: sdk.GroupSyncRead) -> dict[int, Any]:
    """A Sync Read's data per ID, as ``getData`` reads it (the dict itself, to fill in place)."""
    data: dict[int, Any] = group.data_dict
    return data


def read_length(group: sdk.GroupSyncRead) -> int:
    """The bytes a Sync Read reads from each servo."""
    return int(group.data_length)


def set_read_ok(group: sdk.GroupSyncRead, ok: bool) -> None:
    """Mark a Sync Read's data valid (or not) for ``isAvailable``/``getData``."""
    group.last_result = ok
