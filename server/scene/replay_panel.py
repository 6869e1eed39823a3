"""The Replay widgets (pick a recorded trial, play, pause, speed, a time slider, back to live) and the
:class:`ReplayDriver` that draws the replay into the robot view from its own thread.

Shared by every viewer of the panel, like the layer toggles (viser's scene is one for all). They act
only on the :class:`~server.scene.replay.ReplayDriver` and its player: nothing here submits a command or
reads the bus, so live control, the E-STOP included, is the same during a replay. In the console only
clients of the proxy act (``authorised``); ``milr replay`` has no robot, so every client may.
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import viser

from server.scene.props import Shown
from server.scene.replay_player import (
    DRAW_RATE_HZ,
    Clock,
    Recording,
    ReplayError,
    ReplayFrame,
    ReplayPlayer,
    load_recording,
)
from server.scene.view import RobotView
from server.trials.store import TrialStore

log = logging.getLogger(__name__)

SPEEDS: dict[str, float] = {"0.1×": 0.1, "0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0,
                            "10×": 10.0}
"""The speed dropdown's choices, times real time."""
AsyncCallback = Callable[[viser.GuiEvent], Coroutine[Any, Any, None]]
NO_TRIALS = "(no recorded trials)"
SEEK_GAP_S = 2.0
"""Recorded time between two drawn frames beyond which the replay counts a seek (10x at 30 frames/s
steps a third of a second)."""


@dataclass(frozen=True)
class TrialChoice:
    """One recorded trial the panel offers."""

    label: str
    path: Path


REPLAY_CHOICES = 100
"""How many of the newest trials the Replay tab offers (a data directory may hold thousands)."""


def list_trials(root: Path, *, limit: int = REPLAY_CHOICES) -> list[TrialChoice]:
    """The newest ``limit`` recordings of the data directory ``root`` (one page of ``TrialStore``'s
    index, newest first), each labelled with its status and length; a trial whose MCAP is missing is
    left out."""
    store = TrialStore(root)
    out: list[TrialChoice] = []
    infos, _ = store.page(limit=limit)
    for info in infos:
        path = store.mcap_path(info.id)
        if path.is_file():
            out.append(TrialChoice(label=f"{info.id} ({info.status}, {info.duration_s:.0f} s)", path=path))
    return out


class ReplayDriver:
    """Draws a player's frame into ``view`` from its own thread, at most ``rate_hz``, while active.

    ``lock`` is held around each drawing; the console's scene holds the same lock around its live
    drawing and skips it while a replay is active, so the two never interleave. The REPLAY label in the
    scene shows while active. ``on_gui(frame)`` is called at ``gui_rate_hz`` (the panel's controls).
    """

    def __init__(self, view: RobotView, *, rate_hz: float = DRAW_RATE_HZ, gui_rate_hz: float = 10.0,
                 lock: threading.Lock | None = None) -> None:
        if not (rate_hz > 0 and gui_rate_hz > 0):
            raise ValueError(f"rates must be > 0, got rate_hz={rate_hz}, gui_rate_hz={gui_rate_hz}")
        self.view = view
        self.lock = lock or threading.Lock()
        self.on_gui: Callable[[ReplayFrame], None] | None = None
        self._period_s = 1.0 / rate_hz
        self._gui_period_s = 1.0 / gui_rate_hz
        self._player: ReplayPlayer | None = None
        self._active = False
        self._drawn_index: int | None = None
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_drawn = 0
        """Replay frames pushed to viser so far (tests)."""
        self.label = view.server.scene.add_label(
            "/replay_label", "REPLAY", position=(0.0, 0.0, 0.35 * view.geometry.body_length_m),
            anchor="bottom-center", font_screen_scale=1.6, visible=False,
        )

    @property
    def active(self) -> bool:
        """Whether the view shows the recording (read under ``lock`` to pair it with a drawing)."""
        return self._active

    @property
    def player(self) -> ReplayPlayer | None:
        return self._player

    def start(self, player: ReplayPlayer, *, title: str) -> None:
        """Show ``player``'s recording in the view from now on (replacing any replay shown)."""
        with self.lock:
            self._player, self._active, self._drawn_index = player, True, None
            self.label.text = f"REPLAY · {title}"
            self.label.visible = True
        self.draw_once()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="scene-replay", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop showing the recording; the next live State is drawn again."""
        with self.lock:
            self._active = False
            self.label.visible = False
        self.view.clear_trail()  # the live trail starts again, not from where the replay was

    def draw_once(self) -> ReplayFrame | None:
        """Draw the player's current frame if it changed; the frame (None while inactive)."""
        with self.lock:
            player = self._player
            if not self._active or player is None:
                return None
            frame = player.frame()
            if frame.index != self._drawn_index:
                rec = player.recording
                if rec.world_present is not None and self._seeked(rec, frame.index):
                    self.view.clear_trail()  # a trail across a seek would be a path never crawled
                self.view.draw(rec.pose(frame.index), arena=rec.arena(frame.index))
                self._drawn_index = frame.index
                self.frames_drawn += 1
            return frame

    def _seeked(self, rec: Recording, index: int) -> bool:
        """Whether frame ``index`` is not the next frames of the one drawn (a start, or a seek)."""
        last = self._drawn_index
        return last is None or index < last or rec.times_s[index] - rec.times_s[last] > SEEK_GAP_S

    def _run(self) -> None:
        next_gui = 0.0
        while not self._closed.wait(self._period_s):
            try:
                frame = self.draw_once()
                now = time.monotonic()
                if frame is not None and self.on_gui is not None and now >= next_gui:
                    next_gui = now + self._gui_period_s
                    self.on_gui(frame)
            except Exception:
                # One bad frame must not end the replay; the traceback goes to the log.
                log.exception("scene replay: frame failed")

    def close(self) -> None:
        self.stop()
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)


def _banner(title: str, live: str | None) -> str:
    lines = [f"<b>REPLAY</b>: the 3D view shows the recording <b>{html.escape(title)}</b>, not the robot."]
    if live is not None:
        lines.append(f"Live robot: mode <b>{html.escape(live.upper())}</b>. E-STOP and the controls act on "
                     "the live robot; <i>Back to live</i> (Replay tab) returns the view.")
    else:
        lines.append("No robot is connected.")
    return ('<div style="background: #fff3bf; border-left: 4px solid #f08c00; padding: 0.3rem 0.5rem; '
            'font-size: 0.875rem; line-height: 1.4;">' + "<br>".join(lines) + "</div>")


class ReplayControls:
    """The replay widgets (created once, in the caller's GUI container) and what they drive.

    ``trials`` lists the recordings to pick from (the console); without it the recording is given to
    :meth:`open` (``milr replay``) and there is no picker and no *Back to live*. ``banner`` is an HTML
    widget the caller placed where it is always seen (under the E-STOP in the console).
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        driver: ReplayDriver,
        *,
        banner: viser.GuiHtmlHandle,
        clock: Clock = time.monotonic,
        trials: Callable[[], list[TrialChoice]] | None = None,
        authorised: Callable[[int | None], bool] = lambda _cid: True,
        touch_hold_s: float = 1.0,
    ) -> None:
        self.driver = driver
        self.banner = banner
        self._clock = clock
        self._trials = trials
        self._authorised = authorised
        self._touch_hold_s = touch_hold_s
        self._touched = -math.inf
        # What sync() last put in the time slider: another value there is a client's move whose callback
        # has not run yet, and sync() leaves it be (else the callback would seek to sync's value).
        self._shown = Shown()
        self._title = ""
        self._live_mode: str | None = None
        self._choices: dict[str, Path] = {}
        self.trial: viser.GuiDropdownHandle[str] | None = None
        self.refresh_button: viser.GuiButtonHandle | None = None
        self.load_button: viser.GuiButtonHandle | None = None
        self.live_button: viser.GuiButtonHandle | None = None
        if trials is not None:
            self.trial = gui.add_dropdown("trial", (NO_TRIALS,), hint="A recorded trial in the data dir")
            self.refresh_button = gui.add_button("Refresh list", icon=viser.Icon.REFRESH)
            self.refresh_button.on_click(self._on_refresh)
            self.load_button = gui.add_button("Replay this trial", icon=viser.Icon.PLAYER_PLAY)
            self.load_button.on_click(self._on_load)  # a plain def: viser runs it on its thread pool
        self.info = gui.add_html('<div style="font-size: 0.875rem;">No recording loaded.</div>')
        self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        self.play_button.on_click(self._guarded(lambda _e: self._player().play()))
        self.pause_button = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE, disabled=True)
        self.pause_button.on_click(self._guarded(lambda _e: self._player().pause()))
        self.speed = gui.add_dropdown("speed", tuple(SPEEDS), initial_value="1×", hint="Times real time")
        self.speed.on_update(self._on_speed)
        self.time = gui.add_slider("time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True,
                                   hint="Seconds from the start of the recording")
        self.time.on_update(self._on_time)
        if trials is not None:
            self.live_button = gui.add_button("Back to live", color="green", icon=viser.Icon.ARROW_BACK_UP,
                                              disabled=True)
            self.live_button.on_click(self._guarded(lambda _e: self.close_replay()))
            self.refresh()
        driver.on_gui = self.sync

    # ----------------------------------------------------------------- opening and closing

    def refresh(self) -> None:
        """Re-read the list of recordings (the choice stays if it is still listed)."""
        if self._trials is None or self.trial is None:
            return
        choices = self._trials()
        self._choices = {c.label: c.path for c in choices}
        self.trial.options = tuple(self._choices) or (NO_TRIALS,)

    def open(self, recording: Recording, *, title: str) -> ReplayPlayer:
        """Show ``recording`` from its start, playing at the chosen speed."""
        player = ReplayPlayer(recording, clock=self._clock, speed=SPEEDS.get(str(self.speed.value), 1.0))
        self._title = title
        self.time.max = max(recording.duration_s, 0.01)
        self._shown.put("time", self.time, 0.0)
        for w in (self.play_button, self.pause_button, self.time, self.live_button):
            if w is not None:
                w.disabled = False
        # The banner first: once the driver starts, the view draws the recording at once.
        self.banner.content = _banner(title, self._live_mode)
        self.banner.visible = True
        self.driver.start(player, title=title)
        player.play()
        self.sync(player.frame())
        return player

    def open_choice(self, label: str) -> ReplayPlayer:
        """Load and show the listed trial ``label`` (ReplayError if it is not listed or unreadable)."""
        path = self._choices.get(label)
        if path is None:
            listed = ", ".join(self._choices) or "none"
            raise ReplayError(f"trial must be one of the listed recordings ({listed}), got {label!r}")
        self.info.content = f'<div style="font-size: 0.875rem;">Loading {html.escape(label)} …</div>'
        recording = load_recording(path, geometry=self.driver.view.geometry)
        return self.open(recording, title=label)

    def close_replay(self) -> None:
        """Back to live: the view draws the robot again."""
        self.driver.stop()
        self.banner.visible = False
        for w in (self.play_button, self.pause_button, self.time, self.live_button):
            if w is not None:
                w.disabled = True
        self.info.content = '<div style="font-size: 0.875rem;">Live: the view shows the robot.</div>'

    # ----------------------------------------------------------------- callbacks

    def _player(self) -> ReplayPlayer:
        player = self.driver.player
        if player is None or not self.driver.active:
            raise ReplayError("no recording is being replayed: pick a trial and press 'Replay this trial'")
        return player

    def _refuse(self, event: viser.GuiEvent, what: str, exc: ReplayError) -> None:
        log.info("viser client %s: replay %s refused: %s", event.client_id, what, exc)
        if event.client is not None:
            event.client.add_notification(f"Replay: {what} refused", str(exc), auto_close_seconds=6.0,
                                          color="red")

    def _allowed(self, event: viser.GuiEvent, what: str) -> bool:
        if event.client is None:
            return False  # our own assignment (sync), not a user action
        if not self._authorised(event.client_id):
            log.warning("viser client %s: replay %s ignored: view-only client", event.client_id, what)
            return False
        return True

    def _guarded(self, act: Callable[[viser.GuiEvent], Any]) -> AsyncCallback:
        # On viser's event loop, so the clicks of one client apply in order; the driver's thread draws.
        async def cb(event: viser.GuiEvent) -> None:
            if self._allowed(event, "control"):
                try:
                    act(event)
                except ReplayError as exc:
                    self._refuse(event, "control", exc)

        return cb

    def _on_refresh(self, event: viser.GuiEvent) -> None:
        if self._allowed(event, "refresh"):
            self.refresh()

    def _on_load(self, event: viser.GuiEvent) -> None:
        if not self._allowed(event, "load") or self.trial is None:
            return
        try:
            self.open_choice(str(self.trial.value))
        except ReplayError as exc:
            self._refuse(event, "load", exc)
            self.info.content = plain_error(str(exc))

    async def _on_speed(self, event: viser.GuiEvent) -> None:
        if not self._allowed(event, "speed"):
            return
        label = str(event.target.value)
        speed = SPEEDS.get(label)
        try:
            if speed is None:
                raise ReplayError(f"speed must be one of {', '.join(SPEEDS)}, got {label!r}")
            player = self.driver.player
            if player is not None:
                player.set_speed(speed)
        except ReplayError as exc:
            self._refuse(event, "speed", exc)
            player = self.driver.player
            current = player.speed if player is not None else 1.0
            # viser defines value's setter apart from its getter, so mypy sees a read-only property.
            self.speed.value = next(  # type: ignore[misc]
                (k for k, v in SPEEDS.items() if v == current), "1×")

    async def _on_time(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # our own assignment (sync)
        if not self._allowed(event, "seek"):
            self._shown.forget("time")  # a view-only client's move: sync() puts the slider back
            return
        self._touched = time.monotonic()
        value = event.target.value
        try:
            self._player().seek(float(value))
        except (ReplayError, TypeError, ValueError) as exc:
            self._refuse(event, "seek", exc if isinstance(exc, ReplayError) else ReplayError(str(exc)))
            self._touched = -math.inf
            self._shown.forget("time")
        else:
            self._shown.take("time", value)

    # ----------------------------------------------------------------- following the player

    def sync(self, frame: ReplayFrame) -> None:
        """Show where the replay is (the driver calls it at the GUI rate)."""
        if time.monotonic() - self._touched > self._touch_hold_s:
            self._shown.show("time", self.time, round(frame.time_s, 2))
        state = "playing" if frame.playing else "paused"
        player = self.driver.player
        cut = "" if player is None or player.recording.complete else (
            " (file cut short: replaying what was written)")
        self.info.content = (
            f'<div style="font-size: 0.875rem; line-height: 1.5;"><b>{html.escape(self._title)}</b>{cut}<br>'
            f"t = {frame.time_s:.2f} / {frame.duration_s:.2f} s · {state} at {frame.speed:g}×<br>"
            f"recorded: tick {frame.tick} · mode {html.escape(frame.mode)} · gait "
            f"{html.escape(frame.gait.replace('_', ' '))}</div>"
        )

    def sync_live(self, mode: str) -> None:
        """The live robot's mode, for the banner (the console's panel calls it at the GUI rate)."""
        if mode != self._live_mode:
            self._live_mode = mode
            if self.driver.active:
                self.banner.content = _banner(self._title, mode)


def plain_error(text: str) -> str:
    return f'<div style="font-size: 0.875rem; color: #c92a2a;">{html.escape(text)}</div>'
