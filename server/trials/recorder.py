"""The recording thread: States and commands in, the trial's MCAP (and the live Foxglove stream) out.

The gait thread's only part is :meth:`TrialRecorder._on_state`: one ``put_nowait`` of the immutable
State onto a bounded queue, a full queue counted as dropped, never a wait. Everything else (JSON,
forward kinematics for ``/tf``, the events, the writer) runs on the recorder's own thread (``trials``).
Chunks are flushed every ``flush_s`` (0.5 s), so a server killed mid-trial loses at most that much.

A write that fails (a full disk, a directory that went away) ends the recording as ``failed`` with the
reason; the robot is not touched, and a new trial may be started at once.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import foxglove

from hardware.os_thread import name_os_thread
from server.core.bounds import gait_to_user
from server.core.controller import CommandEvent, Controller
from server.core.errors import Rejected
from server.core.state import State
from server.trials import channels as ch
from server.trials.frames import frame_transforms
from server.trials.schema import command_schema, event_schema, state_schema
from server.trials.store import MCAP_NAME, Segments, TrialInfo, TrialStore

log = logging.getLogger(__name__)

QUEUE_SIZE = 1000
"""States the queue holds (10 s at 100 Hz) before it drops."""
FLUSH_S = 0.5
"""Longest time between two chunks reaching the disk, s (the issue's bound is 1 s)."""
BATCH_S = 0.1
"""How often the recorder thread takes the queued States, s."""
YIELD_S = 0.0005
"""Pause before each State, s (shortened when a batch is long, so a batch never takes half its period)."""
META_EVERY_S = 1.0
"""How often the recording's ``meta.json`` (duration, segments, dropped) is refreshed, s."""
NAME_CHARS, NOTES_CHARS = 64, 2000

_STOP = object()  # queue marker: everything before it belongs to the trial being stopped


def _schema(schema: Mapping[str, Any]) -> foxglove.Schema:
    return foxglove.Schema(name=str(schema["title"]), encoding="jsonschema",
                           data=json.dumps(schema).encode())


class Channels:
    """The four channels on one Foxglove context (its sinks: a trial's MCAP, the live server)."""

    def __init__(self) -> None:
        self.context = ctx = foxglove.Context()

        def json_channel(topic: str, schema: Mapping[str, Any]) -> foxglove.Channel:
            return foxglove.Channel(topic, schema=_schema(schema), message_encoding="json", context=ctx)

        self.state = json_channel(ch.STATE_TOPIC, state_schema())
        self.commands = json_channel(ch.COMMANDS_TOPIC, command_schema())
        self.events = json_channel(ch.EVENTS_TOPIC, event_schema())
        self.tf = foxglove.channels.FrameTransformsChannel(ch.TF_TOPIC, context=self.context)


def _json(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


@dataclass
class _Session:
    """One recording in progress (recorder thread, under the recorder's lock)."""

    info: TrialInfo
    writer: Any
    dropped_at_start: int
    segments: Segments = field(default_factory=Segments)
    ticks: int = 0
    last_flush: float = 0.0
    last_meta: float = 0.0
    stopping: bool = False
    finished: threading.Event = field(default_factory=threading.Event)


def check_text(value: object, *, name: str, limit: int, required: bool) -> str:
    """A trial's name or notes as given, else ``Rejected("invalid")`` naming the field, bound and value."""
    if not isinstance(value, str):
        raise Rejected("invalid", f"{name} must be a string, got {value!r:.80}", field=name)
    if required and not value.strip():
        raise Rejected("invalid", f"{name} must not be empty", field=name)
    if len(value) > limit:
        raise Rejected("invalid", f"{name} must be at most {limit} characters, got {len(value)}", field=name)
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise Rejected("invalid", f"{name} must be valid Unicode text, got a lone surrogate "
                       f"U+{ord(value[exc.start]):04X} at character {exc.start}", field=name) from None
    if any(ord(c) < 32 and c not in "\n\t" for c in value):
        raise Rejected("invalid", f"{name} must not hold control characters, got {value!r:.80}", field=name)
    return value


class TrialRecorder:
    """Records trials of one controller into ``store``; optionally feeds the live Foxglove server.

    Its thread starts at construction and runs until :meth:`close`. ``metadata`` (settings, calibration,
    software version) is written as MCAP metadata records at the start of every trial, with the trial's
    own record and the gait at its start.
    """

    def __init__(self, controller: Controller, store: TrialStore, *,
                 metadata: Mapping[str, Mapping[str, str]], queue_size: int = QUEUE_SIZE,
                 flush_s: float = FLUSH_S, batch_s: float = BATCH_S) -> None:
        self.controller = controller
        self.store = store
        self.metadata = {k: dict(v) for k, v in metadata.items()}
        self.flush_s = flush_s
        self.batch_s = batch_s
        self.channels = Channels()
        self.dropped = 0
        """States dropped by the full queue since start (written by the gait thread only)."""
        self.last_failure: TrialInfo | None = None
        """The last recording that failed (its ``error`` says why), kept for the user."""
        self._queue: queue.Queue[State | object] = queue.Queue(maxsize=queue_size)
        self._commands: queue.SimpleQueue[CommandEvent] = queue.SimpleQueue()
        self._lock = threading.Lock()  # the session and the writer
        self._session: _Session | None = None
        self._live = 0  # live sinks attached (the Foxglove server)
        self._active = False  # read by the gait thread: queue States only when someone uses them
        self._prev: dict[str, Any] | None = None
        self._seen_ids: dict[int, None] = {}  # command ids told by the observer (insertion-ordered, bounded)
        # Controller clock (time.monotonic in the server) -> Unix time, for the log times.
        self._mono_to_wall_ns = time.time_ns() - round(controller.clock() * 1e9)
        self._tick_to_wall_ns: int | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="trials", daemon=True)
        self._thread.start()
        self._unsubscribe: list[Callable[[], None]] = [controller.subscribe(self._on_state),
                                                       controller.observe_commands(self._on_command)]

    # ------------------------------------------------------------------ gait thread / submitters

    def _on_state(self, state: State) -> None:
        """On the gait thread: hand the State over, never wait."""
        if not self._active:
            return
        try:
            self._queue.put_nowait(state)
        except queue.Full:
            self.dropped += 1

    def _on_command(self, event: CommandEvent) -> None:
        if self._active:
            self._commands.put(event)  # a SimpleQueue never blocks; commands come at human rates

    # ------------------------------------------------------------------ API

    def current(self) -> TrialInfo | None:
        """The trial being recorded, with its live duration, segments and drop count; None if none."""
        with self._lock:
            s = self._session
            if s is None or s.stopping:
                return None
            return self._live_info(s)

    def start(self, name: str, notes: str = "", *, source: str,
              metadata: Mapping[str, dict[str, str]] | None = None) -> TrialInfo:
        """Start recording. ``Rejected("conflict")`` if one is recording, ``Rejected("invalid")`` for a bad
        name or notes; OSError (with the path and the reason) when the data directory cannot take it.
        ``metadata`` adds this trial's own records (a script's text) to the console's; each record a dict,
        as foxglove's ``write_metadata`` takes no other mapping (TypeError)."""
        name = check_text(name, name="name", limit=NAME_CHARS, required=True)
        notes = check_text(notes, name="notes", limit=NOTES_CHARS, required=False)
        with self._lock:
            if self._session is not None:
                raise Rejected("conflict", f"trial {self._session.info.id} is recording; stop it first")
            try:
                info = self.store.create(name, notes, source=source)
            except OSError as exc:
                why = f"cannot record into {self.store.root}: {exc.strerror or exc}"
                log.error("trials: %s (the robot is not affected)", why)
                raise OSError(exc.errno, why) from exc
            path = self.store.mcap_path(info.id)
            try:
                writer = foxglove.open_mcap(path, context=self.channels.context,
                                            writer_options=foxglove.mcap.MCAPWriteOptions(compression_threads=0))
                for record, values in {**self._metadata(info), **(metadata or {})}.items():
                    writer.write_metadata(record, values)
                writer.flush()
            except (OSError, RuntimeError) as exc:
                failed = self._fail_saved(info, f"cannot write {path}: {exc}")
                raise OSError(failed.error) from exc
            self._session = _Session(info, writer, self.dropped, last_flush=time.monotonic(),
                                     last_meta=time.monotonic())
            self._prev = None  # the trial opens with the current mode, gait and issues as "initial"
            self._set_active()
        log.info("trials: recording %s (%s)", info.id, path)
        return info

    def stop(self, *, timeout_s: float = 30.0, tolerance_deg: float | None = None) -> TrialInfo:
        """Stop recording: every State queued before this call is written, the file finished, the report
        computed (at ``tolerance_deg``, default the report's 5 deg) and stored. ``Rejected("conflict")``
        when nothing is recording."""
        with self._lock:
            s = self._session
            if s is None or s.stopping:
                last = self.last_failure
                why = f"; the last one failed: {last.error}" if last is not None else ""
                raise Rejected("conflict", f"no trial is recording{why}")
            s.stopping = True
        self._queue.put(_STOP, timeout=timeout_s)
        if not s.finished.wait(timeout_s):
            raise RuntimeError(f"the recorder thread did not finish trial {s.info.id} within {timeout_s:g} s")
        with self._lock:
            info = s.info
        if info.status == "failed":
            raise OSError(info.error)
        done = self.store.finish(info, status="done", tolerance_deg=tolerance_deg)
        log.info("trials: %s done: %d ticks, %.1f s, verdict %s", done.id, done.ticks, done.duration_s,
                 done.verdict)
        return done

    def attach_live(self) -> None:
        """A live sink is attached to :attr:`channels` (``live.py``): publish every tick from now on."""
        with self._lock:
            self._live += 1
            self._set_active()

    def detach_live(self) -> None:
        with self._lock:
            self._live = max(0, self._live - 1)
            self._set_active()

    def close(self) -> None:
        """Finish a recording in progress (as ``stop``), stop the thread, leave the controller alone."""
        if self.current() is not None:
            try:
                self.stop()
            except (OSError, RuntimeError) as exc:
                log.error("trials: the recording in progress could not be finished: %s", exc)
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._closed.set()
        self._thread.join(timeout=10.0)

    # ------------------------------------------------------------------ recorder thread

    def _set_active(self) -> None:
        self._active = self._session is not None or self._live > 0

    def _run(self) -> None:
        name_os_thread("milr-trials")
        while not self._closed.is_set():
            # Wake a few times a second and take what has queued, rather than once per tick: the gait
            # thread's puts then wake nobody.
            self._closed.wait(self.batch_s)
            items: list[State | object | None] = []
            while True:
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            pause = min(YIELD_S, 0.5 * self.batch_s / max(1, len(items)))
            for item in items or [None]:
                # Between two States the GIL is free: a gait thread waking at its deadline gets it at once
                # instead of after Python's switch interval (bench_server.py --recording: without these
                # pauses p99 lateness rose 1.5 to 1.8 times under WebSocket load, with them not at all).
                time.sleep(pause)
                with self._lock:
                    try:
                        self._handle(item)
                    except Exception as exc:  # the recording fails visibly; the thread (and the robot) go on
                        log.exception("trials: recorder error")
                        self._session_failed(f"recording stopped: {exc}")

    def _handle(self, item: State | object | None) -> None:
        s = self._session
        self._log_commands()
        if item is _STOP:
            if s is not None:
                self._finish_session(s)
            return
        if isinstance(item, State):
            self._log_state(item, s)
        if s is not None and not s.stopping:
            now = time.monotonic()
            if now - s.last_flush >= self.flush_s:
                s.last_flush = now
                try:
                    s.writer.flush()
                except (OSError, RuntimeError) as exc:
                    self._session_failed(f"cannot write {self.store.mcap_path(s.info.id)}: {exc}")
                    return
            if now - s.last_meta >= META_EVERY_S:
                s.last_meta = now
                try:
                    self.store.save(self._live_info(s))
                except OSError as exc:
                    self._session_failed(f"cannot write the trial's metadata: {exc}")

    def _log_commands(self) -> None:
        while True:
            try:
                event = self._commands.get_nowait()
            except queue.Empty:
                return
            if event.seq is not None:
                self._seen_ids[event.seq] = None
                if len(self._seen_ids) > 4096:
                    del self._seen_ids[next(iter(self._seen_ids))]
            self.channels.commands.log(_json(ch.command_message(event)),
                                       log_time=self._mono_to_wall_ns + round(event.t * 1e9))

    def _log_state(self, state: State, s: _Session | None) -> None:
        if self._tick_to_wall_ns is None:
            self._tick_to_wall_ns = time.time_ns() - round(state.t * 1e9)
        t_ns = self._tick_to_wall_ns + round(state.t * 1e9)
        data = ch.state_message(state)
        self.channels.state.log(_json(data), log_time=t_ns)
        self.channels.tf.log(frame_transforms(state, self.controller.geometry, t_ns), log_time=t_ns)
        last = data["last_command"]
        if last is not None and last["id"] not in self._seen_ids:
            # A stop the gait thread made itself (deadman, a lost lease, shutdown): no submit to observe.
            self._seen_ids[last["id"]] = None
            if self._prev is not None:
                self.channels.commands.log(_json(ch.applied_only_message(last)), log_time=t_ns)
        for event in ch.state_events(self._prev, data):
            self.channels.events.log(_json(event), log_time=t_ns)
        self._prev = data
        if s is not None:  # everything queued before the stop marker belongs to the trial
            s.segments.add(data)
            s.ticks += 1

    def _live_info(self, s: _Session) -> TrialInfo:
        return replace(s.info, duration_s=s.segments.duration_s, segments=s.segments.segments(),
                       dropped=self.dropped - s.dropped_at_start, ticks=s.ticks)

    def _finish_session(self, s: _Session) -> None:
        dropped = self.dropped - s.dropped_at_start
        if dropped:
            why = f"{dropped} states dropped by the recorder's full queue"
            note = ch.note_event(self._prev, "dropped", why)
            self.channels.events.log(_json(note), log_time=time.time_ns())
        try:
            s.writer.close()
        except (OSError, RuntimeError) as exc:
            self._session_failed(f"cannot finish {self.store.mcap_path(s.info.id)}: {exc}")
            return
        s.info = self._live_info(s)
        self._session = None
        self._set_active()
        s.finished.set()

    def _session_failed(self, why: str) -> None:
        s = self._session
        if s is None:
            return
        self._session = None
        self._set_active()
        try:
            s.writer.close()  # detach the sink; it raises again for the same failure
        except (OSError, RuntimeError) as exc:
            log.debug("trials: closing the failed writer: %s", exc)
        s.info = self._fail_saved(self._live_info(s), why)
        s.finished.set()

    def _fail_saved(self, info: TrialInfo, why: str) -> TrialInfo:
        failed = replace(info, status="failed", error=why)
        log.error("trials: %s failed: %s (the robot is not affected)", info.id, why)
        try:
            self.store.save(failed)
        except OSError as exc:  # the store keeps it in memory and lists it anyway
            log.error("trials: cannot save the failure of %s either: %s", info.id, exc)
        self.last_failure = failed
        return failed

    def _metadata(self, info: TrialInfo) -> dict[str, dict[str, str]]:
        gait = gait_to_user(self.controller.snapshot().gait)
        out = {"trial": {"id": info.id, "name": info.name, "notes": info.notes, "started_at": info.started_at,
                         "source": info.source, "file": MCAP_NAME}}
        out.update(self.metadata)
        out["gait"] = {k: json.dumps(v) for k, v in gait.items()}
        return out
