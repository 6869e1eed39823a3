"""A bounded MCAP reader: the records of a trial file in order, with a bound on every allocation and on
the work per file, so that a damaged or hostile file costs little and is named, never a crash.

The ``mcap`` package's stream reader allocates what a record claims (up to 4 GiB) and inflates a chunk in
one C call, to whatever size its data gives; a file cut by a power failure (a zero-filled tail), a chunk
that claims 2**62 bytes or a small chunk that inflates to gigabytes then ends in ``MemoryError``, a
compression error that names no file, or minutes in one call that no signal interrupts. Here:

- a record's declared length and a chunk's declared uncompressed size are checked against
  :class:`Limits` before anything is allocated; a chunk is inflated in pieces of ``STEP_BYTES`` and
  refused as soon as it gives more than it declared;
- the decompressed bytes and the wall time per file are bounded (``Limits.max_total_bytes``,
  ``Limits.max_seconds``), checked between pieces, so a caller (recovery) hears of a signal promptly;
- what cannot be read is :class:`UnreadableError` naming the file, the byte offset and the reason.

The records themselves are decoded by the ``mcap`` package's record classes, from bytes already bounded.
"""

from __future__ import annotations

import io
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import mcap.records as rec
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError

MAGIC = b"\x89MCAP0\r\n"
STEP_BYTES = 1 << 20
"""Largest piece read or inflated in one call, bytes."""

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_DECODE_ERRORS = (McapError, struct.error, ValueError, EOFError, IndexError, KeyError)
"""What the record classes raise on bytes that are not the record they claim to be."""


@dataclass(frozen=True)
class Limits:
    """Bounds for reading one file."""

    max_record_bytes: int = 64 << 20
    """Largest record (its declared length), bytes. The recorder's chunks are under 1 MiB."""
    max_chunk_bytes: int = 64 << 20
    """Largest chunk once inflated (its declared and its real size), bytes."""
    max_total_bytes: int | None = 8 << 30
    """Most bytes inflated from one file, or None (a 10-minute trial is a few hundred MB)."""
    max_seconds: float | None = None
    """Most wall time for one file, s, or None."""


READ_LIMITS = Limits()
"""Reports, CSV exports and replays: no time bound (the report's child has its own)."""
RECOVERY_LIMITS = Limits(max_seconds=120.0)
"""Start-up recovery: two minutes a file at most (a 30-minute trial takes about 20 s)."""


class UnreadableError(ValueError):
    """A file that is not a readable recording: ``path``, where (``offset``, bytes) and ``reason``."""

    def __init__(self, path: Path | str, reason: str, *, offset: int | None = None, budget: bool = False
                 ) -> None:
        self.path = Path(path)
        self.budget = budget
        """True when a bound of the work (time, bytes, a stop request) ended the read, not the data."""
        self.reason = reason if offset is None else f"{reason} (at byte {offset})"
        self.offset = offset
        super().__init__(f"{self.path}: {self.reason}")


class BoundedReader:
    """The records of one MCAP file in file order (the records of each chunk in place of the chunk).

    Iteration ends at the end of the data section, or where the file stops: a file merely cut short
    (its writer killed) sets ``cut`` and ends quietly. Data that is not MCAP (no magic, a zero-filled
    tail, a record over a bound, a chunk that does not inflate to what it declared, a bad CRC) is
    :class:`UnreadableError`, raised when reached (``damage`` holds it too), after the records before it.
    ``chunks=False`` skips chunk contents (metadata reads). ``should_stop()`` is asked between steps;
    when it answers true the read ends as :class:`UnreadableError` ("stopped").
    """

    def __init__(self, f: IO[bytes], *, path: Path | str, limits: Limits = READ_LIMITS, chunks: bool = True,
                 should_stop: Callable[[], bool] | None = None, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self._f = f
        self.path = Path(path)
        self.limits = limits
        self._chunks = chunks
        self._should_stop = should_stop
        self._clock = clock
        self._deadline = None if limits.max_seconds is None else clock() + limits.max_seconds
        self.offset = 0
        """Bytes of the file consumed so far."""
        self.inflated = 0
        """Bytes inflated from chunks so far."""
        self.cut = False
        """True when the file stopped before its end (mid-record, or before the data end record)."""
        self.damage: UnreadableError | None = None

    # ------------------------------------------------------------------ steps

    def _fail(self, reason: str, offset: int | None, *, budget: bool = False) -> UnreadableError:
        self.damage = UnreadableError(self.path, reason, offset=offset, budget=budget)
        return self.damage

    def _check_budget(self) -> None:
        if self._should_stop is not None and self._should_stop():
            raise self._fail("reading stopped: the server is shutting down", self.offset, budget=True)
        if self._deadline is not None and self._clock() > self._deadline:
            raise self._fail(f"reading took longer than the bound of {self.limits.max_seconds:g} s a file",
                             self.offset, budget=True)

    def _read(self, n: int) -> bytes:
        """Up to ``n`` bytes, in pieces of at most STEP_BYTES (fewer only at the end of the file)."""
        parts: list[bytes] = []
        left = n
        while left > 0:
            self._check_budget()
            part = self._f.read(min(left, STEP_BYTES))
            if not part:
                break
            parts.append(part)
            left -= len(part)
        data = b"".join(parts)
        self.offset += len(data)
        return data

    def _inflate(self, compression: str, data: bytes, size: int, at: int) -> bytes:
        if compression == "":
            out = data
        elif compression in ("zstd", "lz4"):
            out = self._inflate_stream(compression, data, size, at)
        else:
            raise self._fail(f"chunk compressed with unknown {compression[:20]!r}", at)
        if len(out) != size:
            raise self._fail(f"chunk inflates to {len(out)} bytes, not the {size} it declares", at)
        return out

    def _inflate_stream(self, compression: str, data: bytes, size: int, at: int) -> bytes:
        parts: list[bytes] = []
        got = 0
        try:
            if compression == "zstd":
                import zstandard

                reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
                read_part: Callable[[], bytes] = lambda: reader.read(STEP_BYTES)  # noqa: E731
            else:
                import lz4.frame

                dec = lz4.frame.LZ4FrameDecompressor()
                fed = [False]

                def read_part() -> bytes:
                    if dec.eof:
                        return b""
                    if not fed[0]:
                        fed[0] = True
                        return bytes(dec.decompress(data, max_length=STEP_BYTES))
                    if dec.needs_input:  # every byte given and the frame not ended: cut short
                        return b""
                    return bytes(dec.decompress(b"", max_length=STEP_BYTES))

            while True:
                self._check_budget()
                part = read_part()
                if not part:
                    break
                got += len(part)
                if got > size:
                    raise self._fail(f"chunk inflates past the {size} bytes it declares", at)
                self._count_inflated(len(part), at)
                parts.append(part)
        except UnreadableError:
            raise
        except Exception as exc:  # zstd.ZstdError, RuntimeError from lz4: damaged compressed data
            raise self._fail(f"chunk does not decompress ({compression}: {exc})", at) from None
        return b"".join(parts)

    def _count_inflated(self, n: int, at: int) -> None:
        self.inflated += n
        cap = self.limits.max_total_bytes
        if cap is not None and self.inflated > cap:
            raise self._fail(f"the file inflates to more than the bound of {cap} bytes", at, budget=True)

    # ------------------------------------------------------------------ records

    def __iter__(self) -> Iterator[rec.McapRecord]:
        magic = self._read(len(MAGIC))
        if magic != MAGIC:
            why = "empty file" if not magic else "not an MCAP file (no MCAP magic at its start)"
            raise self._fail(why, None)
        limit = self.limits.max_record_bytes
        while True:
            at = self.offset
            head = self._read(9)
            if len(head) < 9:
                self.cut = True
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode == 0:
                raise self._fail("invalid record opcode 0x00 (a zero-filled tail?)", at)
            if length > limit:
                raise self._fail(f"record 0x{opcode:02x} claims {length} bytes, over the bound of {limit}",
                                 at)
            if opcode == _OP_CHUNK and not self._chunks:
                self._skip(length)
                continue
            body = self._read(length)
            if len(body) < length:
                self.cut = True
                return
            if opcode == _OP_CHUNK:
                yield from self._chunk_records(body, at)
            elif opcode in (_OP_DATA_END, _OP_FOOTER):
                return  # the summary repeats what the data section held
            else:
                record = self._decode(opcode, body, at)
                if record is not None:
                    yield record

    def _skip(self, length: int) -> None:
        start = self._f.tell()
        end = self._f.seek(0, io.SEEK_END)
        if start + length > end:
            self.cut = True
            self._f.seek(end)
            self.offset += end - start
            return
        self._f.seek(start + length)
        self.offset += length

    def _decode(self, opcode: int, body: bytes, at: int) -> rec.McapRecord | None:
        stream = ReadDataStream(io.BytesIO(body))
        try:
            if opcode == _OP_SCHEMA:
                return rec.Schema.read(stream)
            if opcode == _OP_CHANNEL:
                return rec.Channel.read(stream)
            if opcode == _OP_MESSAGE:
                if len(body) < 22:
                    raise ValueError("shorter than a message header")
                return rec.Message.read(stream, len(body))
            if opcode == _OP_METADATA:
                return rec.Metadata.read(stream)
            if opcode == _OP_HEADER:
                return rec.Header.read(stream)
        except _DECODE_ERRORS as exc:
            raise self._fail(f"record 0x{opcode:02x} is malformed ({type(exc).__name__}: {exc})"[:300],
                             at) from None
        return None  # indexes, statistics, attachments and unknown records: not needed here

    def _chunk_records(self, body: bytes, at: int) -> Iterator[rec.McapRecord]:
        try:
            _start, _end, size, crc, n = struct.unpack_from("<QQQII", body, 0)
            if 32 + n + 8 > len(body):
                raise ValueError(f"compression name of {n} bytes")
            compression = body[32:32 + n].decode("utf-8")
            (records_len,) = struct.unpack_from("<Q", body, 32 + n)
        except (struct.error, ValueError) as exc:
            raise self._fail(f"chunk header is malformed ({exc})", at) from None
        start = 32 + n + 8
        if records_len > len(body) - start:
            raise self._fail(f"chunk claims {records_len} bytes of records, more than its record holds", at)
        if size > self.limits.max_chunk_bytes:
            raise self._fail(f"chunk claims {size} bytes inflated, over the bound of "
                             f"{self.limits.max_chunk_bytes}", at)
        data = self._inflate(compression, body[start:start + records_len], size, at)
        if compression == "":
            self._count_inflated(len(data), at)
        if crc != 0 and zlib.crc32(data) != crc:
            raise self._fail("chunk fails its CRC check", at)
        pos = 0
        while pos < len(data):
            if pos + 9 > len(data):
                raise self._fail("chunk ends inside a record header", at)
            opcode, length = struct.unpack_from("<BQ", data, pos)
            if length > len(data) - pos - 9:
                raise self._fail(f"record 0x{opcode:02x} in a chunk claims {length} bytes, past the chunk's "
                                 f"end", at)
            record = self._decode(opcode, data[pos + 9:pos + 9 + length], at)
            pos += 9 + length
            if record is not None:
                yield record


def records(path: Path, *, limits: Limits = READ_LIMITS, chunks: bool = True) -> Iterator[rec.McapRecord]:
    """The records of the file at ``path`` (see :class:`BoundedReader`); OSError when it cannot be opened."""
    with open(path, "rb") as f:
        yield from BoundedReader(f, path=path, limits=limits, chunks=chunks)


def is_complete(path: Path) -> bool:
    """Whether ``path`` ends as a finished MCAP does: a footer record, then the magic."""
    tail_len = 9 + 20 + len(MAGIC)
    try:
        with open(path, "rb") as f:
            end = f.seek(0, io.SEEK_END)
            if end < len(MAGIC) + tail_len:
                return False
            f.seek(end - tail_len)
            tail = f.read(tail_len)
    except OSError:
        return False
    opcode, length = struct.unpack_from("<BQ", tail, 0)
    return tail.endswith(MAGIC) and opcode == _OP_FOOTER and length == 20
