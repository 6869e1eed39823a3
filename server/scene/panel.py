"""The viser GUI panel: E-STOP, run controls, gait and morphology editors, status and plots.

Every callback builds a core command (``server.core.commands``) and hands it to ``controller.submit``;
nothing else. Slider and number ranges, steps, defaults and labels come from ``server.core.bounds``,
but they only guide the user: a client can send any value over viser's WebSocket, and the core is what
refuses it. When it does, the clicking client sees the core's message next to the widget and the
widget snaps back to the state. Widgets follow the published State (``sync``, from the scene's updater
thread), so another client, a transition or the deadman moves them too; a widget the user just touched
is left alone for ``touch_hold_s`` so a drag does not fight the echo, and a value a client has sent is
never written over before its callback has read it (:class:`~server.scene.props.Shown`).

A command is a REST call to the console, so it never runs on viser's event loop: the panel's commands
run on one lane (a worker thread of their own, :mod:`server.scene.callbacks`), in the order they were
sent, so the updates of one drag reach the core in order; the E-STOP has a lane of its own and never
waits behind them. What a callback reads from its event (a slider's value, the β editors) is read on
the loop when it arrives. A failing callback is logged as that callback's failure.

Only clients that came through the console's proxy act (:mod:`server.scene.access`): the gate drops what
any other client sends before viser applies it, and every callback checks again.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

import kinematics as kin
from server.core.bounds import BETA_BOUND, GAIT_NAMES, PARAM_BOUNDS
from server.core.commands import Command, EStop, Home, PatchGait, Reset, Run, SetGait, SetMorphology, Stop
from server.core.config import TRANSITION_MODES
from server.core.errors import Rejected
from server.core.state import State
from server.scene.access import ProxyGate
from server.scene.callbacks import AsyncCallback, Lane, local
from server.scene.operators import SESSION_HEADER, Area, Operators, Placement, plain_html
from server.scene.plots import Plots
from server.scene.props import Shown, assign
from server.scene.replay_panel import ReplayControls, ReplayDriver, list_trials
from server.scene.status import (
    MEASURED_LABEL,
    MEASURED_SIM_LABEL,
    g_values,
    gait_label,
    sim_legend_html,
    slider_label,
    status_html,
)
from server.scene.view import Layer, RobotView

log = logging.getLogger(__name__)

SOURCE = "viser"
"""Command source recorded by the controller (``viser:<client id>``)."""

BLOCKED_MODES = ("estop", "fault")
"""Modes in which the motion controls are disabled (the status says why)."""

DEFAULT_TRANSITION = "default"
"""The transition dropdown's choice that sends no mode: the core's configured ``transition_mode``."""
TRANSITION_CHOICES = (DEFAULT_TRANSITION, *TRANSITION_MODES)


class ControlPanel:
    """Every shared widget, created once; ``sync`` makes them follow the State.

    Per-client widgets (control line, Take/Release, refusal lines) belong to :attr:`operators`.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        controller: Any,
        *,
        view: RobotView,
        gate: ProxyGate,
        plot_window_s: float = 10.0,
        touch_hold_s: float = 1.0,
        session_header: str = SESSION_HEADER,
        console_url: str | None = None,
        replay: ReplayDriver | None = None,
        data_dir: Path | None = None,
    ) -> None:
        self.server = server
        self.controller = controller
        self.view = view
        self.n = int(controller.geometry.n_joints)
        self.touch_hold_s = touch_hold_s
        # Widget key -> when the user last touched it (monotonic s); single dict writes and reads from
        # viser's loop and the updater thread, which the GIL keeps whole.
        self._touched: dict[str, float] = {}
        self._shown = Shown()
        """What sync last put in the sliders and the per-joint editors."""
        self._last_status = ""
        self.lane = Lane("scene-commands")
        """Every command but the E-STOP, in arrival order, off viser's loop."""
        self.estop_lane = Lane("scene-estop")
        """The E-STOP's own: never behind a command that waits for the console."""
        gui = server.gui

        self.estop = gui.add_button(
            "E-STOP", color="red", icon=viser.Icon.HAND_STOP, hint="Cable torque off now, latched"
        )
        self.estop.on_click(self._command_cb(EStop, area="control", what="E-STOP", lane=self.estop_lane))
        self.status = gui.add_html(plain_html("mode: –"))
        # Under the E-STOP, always in sight: says REPLAY while the view shows a recording.
        self.replay_banner = gui.add_html("", visible=False)

        self.control_folder = gui.add_folder("Control")
        with self.control_folder:
            self.run = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.run.on_click(self._command_cb(lambda: Run(transition=self.transition_mode()),
                                               area="control", what="Run"))
            self.stop = gui.add_button("Stop", color="yellow", icon=viser.Icon.PLAYER_STOP)
            self.stop.on_click(self._command_cb(Stop, area="control", what="Stop"))
            self.home = gui.add_button("Home", icon=viser.Icon.HOME)
            self.home.on_click(self._command_cb(lambda: Home(transition=self.transition_mode()),
                                                area="control", what="Home"))
            self.transition = gui.add_dropdown(
                "transition", TRANSITION_CHOICES, initial_value=DEFAULT_TRANSITION,
                hint="How Home, a gait or a morphology that needs other planes reorients: home straightens, "
                "confirms straight from the measurement, then rolls; compliant raises G first and rolls "
                "without forcing the joints straight; default: the server's transition_mode setting.",
            )
            self.reset = gui.add_button("Reset e-stop / fault", visible=False)
            self.reset.on_click(self.lane.callback(self._on_reset, what="Reset"))

        # Everything else sits in a tabbed panel docked under the main one, so the main panel stays
        # short and the E-STOP never scrolls out of view.
        self.tabs = gui.add_panel()
        self.tabs.dock_below(gui.main_panel)

        self.gait_tab = self.tabs.add_tab("Gait", viser.Icon.WAVE_SINE)
        with self.gait_tab:
            self.gait_buttons: dict[str, viser.GuiButtonHandle] = {}
            for name in GAIT_NAMES:  # the registry (kinematics.gait_names()): a registered gait gets a button
                b = gui.add_button(gait_label(name))
                b.on_click(self._gait_clicked(name))
                self.gait_buttons[name] = b
            self.sliders: dict[str, viser.GuiSliderHandle[float]] = {}
            for key, bound in PARAM_BOUNDS.items():
                s = gui.add_slider(
                    slider_label(key), min=bound.lo, max=bound.hi, step=bound.step,
                    initial_value=float(bound.default), hint=bound.description,
                )
                s.on_update(self._slider_moved(key))
                self.sliders[key] = s
            g = PARAM_BOUNDS["G"]
            self.g_folder = gui.add_folder("G per joint", expand_by_default=False)
            with self.g_folder:
                self.g_inputs: list[viser.GuiNumberHandle[float]] = [
                    gui.add_number(f"G{i}", float(g.default), min=g.lo, max=g.hi, step=g.step,
                                   hint=f"{g.description} Joint {i} (0 = head).")
                    for i in range(self.n)
                ]
                for i, h in enumerate(self.g_inputs):
                    h.on_update(self._g_edited(i))
                self.g_apply = gui.add_button("Apply per-joint G")
                self.g_apply.on_click(local(self._on_g_apply, what="Apply per-joint G"))

        with self.tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = Plots(gui, n_joints=self.n, window_s=plot_window_s,
                               bend_limit_deg=float(np.degrees(controller.geometry.bend_limit_rad)))

        self.morphology_tab = self.tabs.add_tab("Morphology", viser.Icon.ROTATE_360)
        with self.morphology_tab:
            gui.add_markdown(
                "β is the **absolute** bending-plane angle in the head frame; the rolling bases are "
                "commanded relative: β_rel_i = β_i − β_(i−1)."
            )
            self.morph_buttons: dict[str, viser.GuiButtonHandle] = {}
            for name in kin.MORPHOLOGIES:
                beta_deg = np.degrees(kin.morphology_beta(name, self.n))
                b = gui.add_button(f"{name}  β=[{', '.join(f'{v:g}' for v in beta_deg)}]")
                b.on_click(self._morph_clicked(name))
                self.morph_buttons[name] = b
            unit = BETA_BOUND.unit
            self.beta_inputs: list[viser.GuiNumberHandle[float]] = [
                gui.add_number(
                    f"β{i} ({unit})", float(BETA_BOUND.default), min=BETA_BOUND.lo, max=BETA_BOUND.hi,
                    step=BETA_BOUND.step, hint=BETA_BOUND.description,
                )
                for i in range(self.n)
            ]
            for i, h in enumerate(self.beta_inputs):
                h.on_update(self._beta_edited(i))
            self.beta_apply = gui.add_button("Apply custom β")
            self.beta_apply.on_click(local(self._on_beta_apply, what="Apply custom β"))

        with self.tabs.add_tab("Display", viser.Icon.EYE):
            self.layer_boxes: dict[Layer, viser.GuiCheckboxHandle] = {}
            layers: tuple[tuple[Layer, str], ...] = (
                ("measured", MEASURED_LABEL), ("commanded", "commanded ghost"),
                ("cables", "cables (colour = load, grey = slack)"),
            )
            window_s = view.trail_style.window_s
            # The physics twin's layers: shown only while the view draws a twin's State.
            sim_layers: tuple[tuple[Layer, str], ...] = (
                ("true", "true body (physics twin)"), ("arena", "arena (posts, open ground)"),
                ("trail", f"head trail (last {window_s:g} s)"),
            )
            for layer, label in (*layers, *sim_layers):
                c = gui.add_checkbox(label, view.layer_visible(layer), visible=(layer, label) in layers)
                c.on_update(self._layer_toggled(layer))
                self.layer_boxes[layer] = c
            self.follow_box = gui.add_checkbox(
                "follow the body", view.follow, visible=False,
                hint="Keep the body's centre of mass over the scene's origin (the world moves under it; "
                "your camera is never moved). Off: world coordinates, the origin at the head's start.",
            )
            self.follow_box.on_update(local(self._on_follow, what="follow the body"))
            self.sim_legend = gui.add_html(sim_legend_html(window_s), visible=False)
            self._sim_widgets: list[Any] = [*(self.layer_boxes[k] for k, _ in sim_layers), self.follow_box,
                                            self.sim_legend]
            self._sim_shown = False

        self.replay: ReplayControls | None = None
        """The Replay tab (a recorded trial in the view; never a command), with a replay driver."""
        if replay is not None:
            with self.tabs.add_tab("Replay", viser.Icon.PLAYER_TRACK_NEXT):
                self.replay = ReplayControls(
                    gui, replay, banner=self.replay_banner,
                    trials=lambda: [] if data_dir is None else list_trials(data_dir),
                    authorised=lambda cid: self.operators.authorised(cid),
                )

        self._motion_widgets: list[Any] = [
            self.run, self.home, *self.gait_buttons.values(), *self.sliders.values(),
            *self.morph_buttons.values(), *self.beta_inputs, self.beta_apply, *self.g_inputs, self.g_apply,
        ]
        last_slider = list(self.sliders.values())[-1]
        self.operators = Operators(
            server, controller, gate=gate, session_header=session_header, console_url=console_url,
            lane=self.lane,
            # The control line and Take/Release above Run; each refusal line under its widgets.
            lease_at=Placement(self.control_folder, self.run.order - 0.5),
            notes_at={
                "control": Placement(self.control_folder, self.reset.order + 0.5),
                "gait": Placement(self.gait_tab, last_slider.order + 0.5),
                "morphology": Placement(self.morphology_tab, self.beta_apply.order + 0.5),
            },
        )
        self.sync(controller.snapshot())

    # ----------------------------------------------------------------- submitting

    def submit(self, command: Command, *, client_id: int | None, area: Area, what: str) -> bool:
        """Submit ``command`` as viser client ``client_id``; True when the core accepted it.

        A refusal is shown to that client under ``area`` (and logged); an acceptance clears it. A client
        that did not come through the proxy submits nothing (the E-STOP included).
        """
        if not self.operators.authorised(client_id):
            log.warning("viser client %s: %s ignored: view-only client", client_id, what)
            return False
        try:
            self.controller.submit(command, source=f"{SOURCE}:{client_id}",
                                   lease_id=self.operators.lease_id(client_id))
        except Rejected as exc:
            log.info("viser client %s: %s refused: %s", client_id, what, exc.message)
            self.operators.refuse(client_id, area, what, exc)
            return False
        self.operators.clear_note(client_id, area)
        return True

    def _command_cb(self, make: Callable[[], Command], *, area: Area, what: str,
                    lane: Lane | None = None) -> AsyncCallback:
        def handler(event: viser.GuiEvent) -> None:
            self.submit(make(), client_id=event.client_id, area=area, what=what)

        return (lane or self.lane).callback(handler, what=what)

    def _on_reset(self, event: viser.GuiEvent) -> None:
        # The console answers once the gait thread acknowledged the reset (torque back on).
        command = Reset()
        if not self.submit(command, client_id=event.client_id, area="control", what="Reset"):
            return
        try:
            self.controller.wait_done(command)
        except Rejected as exc:
            log.info("viser client %s: Reset failed: %s", event.client_id, exc.message)
            self.operators.refuse(event.client_id, "control", "Reset", exc)

    def transition_mode(self) -> str | None:
        """The dropdown's transition mode, or None for the server's default."""
        value = str(self.transition.value)
        return value if value in TRANSITION_MODES else None

    def _gait_clicked(self, name: str) -> AsyncCallback:
        what = f"Gait {gait_label(name)}"

        def handler(event: viser.GuiEvent) -> None:
            gait = dataclasses.replace(self.controller.snapshot().gait, name=name)
            self.submit(SetGait(gait, transition=self.transition_mode()), client_id=event.client_id,
                        area="gait", what=what)

        return self.lane.callback(handler, what=what)

    def _slider_moved(self, key: str) -> AsyncCallback:
        bound = PARAM_BOUNDS[key]

        def arrived(event: viser.GuiEvent) -> None:
            if event.client is None:
                return  # our own sync() or snap-back wrote it: not a user action
            self._touched[key] = time.monotonic()
            self._shown.take(key, event.target.value)
            value = float(event.target.value)  # as sent: a later update of the drag may follow
            self.lane.submit(lambda e: patch(e, value), event, what=bound.label)

        def patch(event: viser.GuiEvent, value: float) -> None:
            command = PatchGait(((bound.attr, bound.to_si(value)),))
            if not self.submit(command, client_id=event.client_id, area="gait", what=bound.label):
                self._touched.pop(key, None)
                self._shown.put(key, self.sliders[key], self._slider_value(key, self.controller.snapshot()))

        return local(arrived, what=bound.label)

    def _morph_clicked(self, name: str) -> AsyncCallback:
        return self._command_cb(lambda: SetMorphology(name=name, transition=self.transition_mode()),
                                area="morphology", what=f"Morphology {name}")

    def _beta_edited(self, i: int) -> AsyncCallback:
        def touched(event: viser.GuiEvent) -> None:
            if event.client is not None:
                # Keep an edit on screen while the user types the other angles (up to a minute).
                self._touched[f"beta{i}"] = time.monotonic() + 60.0
                self._shown.take(f"beta{i}", event.target.value)

        return local(touched, what=f"β{i} editor")

    def _on_beta_apply(self, event: viser.GuiEvent) -> None:
        # The editors as they are at the click; the command itself on the lane.
        beta = tuple(BETA_BOUND.to_si(float(h.value)) for h in self.beta_inputs)
        self.lane.submit(lambda e: self._apply_beta(e, beta), event, what="Custom β")

    def _apply_beta(self, event: viser.GuiEvent, beta: tuple[float, ...]) -> None:
        ok = self.submit(SetMorphology(name="custom", beta=beta, transition=self.transition_mode()),
                         client_id=event.client_id, area="morphology", what="Custom β")
        for i in range(self.n):
            self._touched.pop(f"beta{i}", None)
        if not ok:
            self._sync_beta(self.controller.snapshot())

    def _g_edited(self, i: int) -> AsyncCallback:
        def touched(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self._touched[f"G{i}"] = time.monotonic() + 60.0  # as the beta editor: kept while typing
                self._shown.take(f"G{i}", event.target.value)

        return local(touched, what=f"G{i} editor")

    def _on_g_apply(self, event: viser.GuiEvent) -> None:
        values = tuple(float(h.value) for h in self.g_inputs)
        self.lane.submit(lambda e: self._apply_g(e, values), event, what="G per joint")

    def _apply_g(self, event: viser.GuiEvent, values: tuple[float, ...]) -> None:
        ok = self.submit(PatchGait((("G", PARAM_BOUNDS["G"].to_si(values)),)), client_id=event.client_id,
                         area="gait", what="G per joint")
        for i in range(self.n):
            self._touched.pop(f"G{i}", None)
        if not ok:
            self._sync_g(self.controller.snapshot())

    def _sync_g(self, state: State) -> None:
        for i, v in enumerate(g_values(state.gait, self.n)):
            if self._fresh(f"G{i}"):
                self._shown.show(f"G{i}", self.g_inputs[i], v)

    def _layer_toggled(self, layer: Layer) -> AsyncCallback:
        def toggled(event: viser.GuiEvent) -> None:
            if self.operators.authorised(event.client_id):  # shared by every viewer
                self.view.set_layer_visible(layer, bool(event.target.value))

        return local(toggled, what=f"the {layer} layer")

    def _on_follow(self, event: viser.GuiEvent) -> None:
        if self.operators.authorised(event.client_id):  # shared, like the layers
            self.view.set_follow(bool(event.target.value))

    def _sync_sim(self, state: State) -> None:
        """Show the twin's layers and legend while the view draws a twin (live, or a replay of one)."""
        sim = state.world is not None or self.view.shows_world()
        if sim == self._sim_shown:
            return
        self._sim_shown = sim
        for w in self._sim_widgets:
            w.visible = sim
        self.layer_boxes["measured"].label = MEASURED_SIM_LABEL if sim else MEASURED_LABEL

    def release_leases(self) -> None:
        """Give back every lease the panel took (at shutdown); no command runs after it."""
        self.lane.close()
        self.estop_lane.close()
        self.operators.release_all()

    def keep_leases_alive(self) -> None:
        """Heartbeat the leases of connected operators (from the scene's updater thread)."""
        self.operators.keep_alive()

    # ----------------------------------------------------------------- following the State

    def _fresh(self, key: str) -> bool:
        return time.monotonic() - self._touched.get(key, -1e9) > self.touch_hold_s

    @staticmethod
    def _slider_value(key: str, state: State) -> float:
        """The state's target of a gait parameter in the slider's unit, within the table's range."""
        bound = PARAM_BOUNDS[key]
        value = getattr(state.gait, bound.attr)
        if isinstance(value, tuple | list):  # per-joint G: the one slider shows their mean
            value = sum(value) / len(value)
        return min(max(bound.from_si(float(value)), bound.lo), bound.hi)

    def _sync_beta(self, state: State) -> None:
        beta = state.morphology.beta
        for i, h in enumerate(self.beta_inputs):
            if self._fresh(f"beta{i}") and i < len(beta):
                self._shown.show(f"beta{i}", h, BETA_BOUND.from_si(float(beta[i])))

    def sync(self, state: State) -> None:
        """Make every widget show ``state`` (called at the GUI rate from the updater thread)."""
        gait = state.gait
        blocked = state.mode in BLOCKED_MODES
        with self.server.atomic():
            for key, s in self.sliders.items():
                if self._fresh(key):
                    self._shown.show(key, s, self._slider_value(key, state))
                assign(s, "visible", gait.name in PARAM_BOUNDS[key].gaits)
            for name, b in self.gait_buttons.items():
                assign(b, "color", "blue" if name == gait.name else "gray")
            for name, b in self.morph_buttons.items():
                assign(b, "color", "blue" if name == state.morphology.name else "gray")
            self._sync_beta(state)
            self._sync_g(state)
            assign(self.g_folder, "visible", gait.name in PARAM_BOUNDS["G"].gaits)
            self._sync_sim(state)
            for w in self._motion_widgets:
                assign(w, "disabled", blocked)
            assign(self.reset, "visible", blocked)
            status = status_html(state)
            if status != self._last_status:
                self._last_status = status
                self.status.content = status
            self.plots.push()
            if self.replay is not None:
                self.replay.sync_live(state.mode)
        self.operators.sync(state)

    def record(self, state: State) -> None:
        """Append one snapshot to the plot history (called for every drawn frame)."""
        self.plots.record(state)
