"""The viser GUI panel: E-STOP, control lease, gait and morphology buttons, sliders, status and plots.

Callbacks only submit commands (``Controller.submit`` / the lease API) and tell the clicking client
when the controller refuses. They never touch the bus or the controller's state. Widgets follow the
published State (``sync``, from the scene's updater thread), so another client, a transition or
the deadman moves them too; a widget the user just touched is left alone for ``touch_hold_s`` so a
drag does not fight the echo. Slider ranges come from ``server.limits``, the bounds the API validates.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

import kinematics as kin
from server.commands import (
    API_TO_SI,
    EStop,
    GaitSetting,
    Home,
    PatchGait,
    Reset,
    Run,
    SetGait,
    SetMorphology,
    Stop,
)
from server.errors import CommandRejected
from server.limits import BETA_BOUND, GAIT_NAMES, PARAM_BOUNDS

if TYPE_CHECKING:
    from server.scene import RobotView

log = logging.getLogger(__name__)

SOURCE = "viser"
"""Command source recorded by the controller (``viser:<client id>``)."""

# Parameters shown for every gait, and the extra ones per gait (the paper's templates).
_COMMON = ("A_deg", "xi", "omega_hz", "G")
_EXTRA = {"sidewinding": ("A_h_deg", "A_v_deg"), "twisting": ("roll_speed_deg_s",)}
_JOINT_COLORS = ("#1d4ed8", "#c2410c", "#15803d", "#7e22ce", "#be123c", "#0e7490", "#a16207")
_BLOCKED_MODES = ("estop", "fault")


def _color(i: int) -> str:
    return _JOINT_COLORS[i % len(_JOINT_COLORS)]


def _gait_label(name: str) -> str:
    return name.replace("_", " ")


def _fmt_issue(issue: Any) -> str:
    who = f" (motor {issue.motor_id})" if issue.motor_id is not None else ""
    return f"`{issue.code}`{who}: {issue.message}"


def gait_from_state(gait: Any, *, name: str | None = None) -> GaitSetting:
    """The published gait (API units) as an internal GaitSetting, optionally renamed."""
    values = {attr: float(getattr(gait, key)) * factor for key, (attr, factor) in API_TO_SI.items()}
    return GaitSetting(name=name or gait.name, **values)


class ControlPanel:
    """Every widget of the panel, created once; ``sync`` makes them follow the State."""

    def __init__(
        self,
        server: viser.ViserServer,
        controller: Any,
        *,
        view: RobotView,
        plot_window_s: float = 10.0,
        touch_hold_s: float = 1.0,
    ) -> None:
        self.server = server
        self.controller = controller
        self.view = view
        self.n = int(controller.geometry.n_joints)
        self.touch_hold_s = touch_hold_s
        self.plot_window_s = plot_window_s
        # Guards the viser-held lease: GUI callbacks (viser's pool) and the updater thread use it.
        self._lease_lock = threading.Lock()
        self._lease_id: str | None = None
        self._lease_client: int | None = None
        self._touched: dict[str, float] = {}
        self._last_status = ""
        self._history: deque[tuple[float, ...]] = deque()
        self.plot_dt_s = 0.04
        """Plot sample spacing in gait time, s (25 Hz keeps the plot messages small)."""
        self.plot_period_s = 0.2
        """How often the plots are re-sent to the clients, s."""
        self._next_plot = 0.0
        self._last_tick = -1
        gui = server.gui

        self.estop = gui.add_button(
            "E-STOP", color="red", icon=viser.Icon.HAND_STOP, hint="Cable torque off now, latched"
        )
        self.estop.on_click(lambda e: self._submit(e, EStop()))
        self.status = gui.add_markdown("**mode:** –")

        with gui.add_folder("Control"):
            self.lease_text = gui.add_markdown("Control lease: free")
            self.take = gui.add_button("Take control", icon=viser.Icon.STEERING_WHEEL)
            self.take.on_click(self._on_take)
            self.release = gui.add_button("Release control", visible=False)
            self.release.on_click(self._on_release)
            self.run = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.run.on_click(lambda e: self._submit(e, Run()))
            self.stop = gui.add_button("Stop", color="yellow", icon=viser.Icon.PLAYER_STOP)
            self.stop.on_click(lambda e: self._submit(e, Stop()))
            self.home = gui.add_button("Home", icon=viser.Icon.HOME)
            self.home.on_click(lambda e: self._submit(e, Home()))
            self.reset = gui.add_button("Reset e-stop / fault", visible=False)
            self.reset.on_click(lambda e: self._submit(e, Reset()))

        # Everything else sits in a tabbed panel docked under the main one, so the main panel stays
        # short and the E-STOP never scrolls out of view.
        self.tabs = gui.add_panel()
        self.tabs.dock_below(gui.main_panel)

        with self.tabs.add_tab("Gait", viser.Icon.WAVE_SINE):
            self.gait_buttons: dict[str, viser.GuiButtonHandle] = {}
            for name in GAIT_NAMES:
                b = gui.add_button(_gait_label(name))
                b.on_click(self._gait_clicked(name))
                self.gait_buttons[name] = b
            self.sliders: dict[str, viser.GuiSliderHandle[float]] = {}
            for key, bound in PARAM_BOUNDS.items():
                unit = f" ({bound.unit})" if bound.unit else ""
                s = gui.add_slider(
                    f"{bound.label}{unit}", min=bound.lo, max=bound.hi, step=bound.step,
                    initial_value=bound.default, hint=bound.description,
                )
                s.on_update(self._slider_moved(key))
                self.sliders[key] = s

        with self.tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plot_alpha = gui.add_uplot(
                data=tuple(np.zeros(1) for _ in range(1 + 2 * self.n)),
                series=(
                    {"label": "t (s)"},
                    *(
                        s
                        for i in range(self.n)
                        for s in (
                            {"label": f"α{i} cmd", "stroke": _color(i), "width": 1, "dash": [4, 3]},
                            {"label": f"α{i} meas", "stroke": _color(i), "width": 2},
                        )
                    ),
                ),
                title="α commanded (dashed) vs measured, deg",
                scales={"x": {"time": False}},
                aspect=1.6,
            )
            self.plot_load = gui.add_uplot(
                data=tuple(np.zeros(1) for _ in range(1 + 2 * self.n)),
                series=(
                    {"label": "t (s)"},
                    *(
                        s
                        for i in range(self.n)
                        for s in (
                            {"label": f"L{i}", "stroke": _color(i), "width": 2},
                            {"label": f"R{i}", "stroke": _color(i), "width": 1, "dash": [4, 3]},
                        )
                    ),
                ),
                title="cable load, % (left solid, right dashed)",
                scales={"x": {"time": False}},
                aspect=1.6,
            )
            self.plot_loop = gui.add_uplot(
                data=(np.zeros(1), np.zeros(1), np.zeros(1)),
                series=(
                    {"label": "t (s)"},
                    {"label": "p50 ms", "stroke": "#15803d", "width": 2},
                    {"label": "p99 ms", "stroke": "#b91c1c", "width": 2},
                ),
                title="loop lateness, ms",
                scales={"x": {"time": False}},
                aspect=2.2,
            )

        with self.tabs.add_tab("Morphology", viser.Icon.ROTATE_360):
            gui.add_markdown(
                "β is the **absolute** bending-plane angle in the head frame; the rolling bases are "
                "commanded relative: β_rel_i = β_i − β_(i−1)."
            )
            self.morph_buttons: dict[str, viser.GuiButtonHandle] = {}
            for name in kin.MORPHOLOGIES:
                b = gui.add_button(f"{name}  β=[{', '.join(f'{v:g}' for v in kin.MORPHOLOGIES[name])}]")
                b.on_click(self._morph_clicked(name))
                self.morph_buttons[name] = b
            self.beta_inputs = [
                gui.add_number(
                    f"β{i} (deg)", 0.0, min=BETA_BOUND.lo, max=BETA_BOUND.hi, step=BETA_BOUND.step
                )
                for i in range(self.n)
            ]
            for i, h in enumerate(self.beta_inputs):
                h.on_update(self._beta_edited(i))
            self.beta_apply = gui.add_button("Apply custom β")
            self.beta_apply.on_click(self._on_beta_apply)

        with self.tabs.add_tab("Display", viser.Icon.EYE):
            self.layer_boxes = {}
            for layer, label in (("measured", "measured body"), ("commanded", "commanded ghost"),
                                 ("cables", "cables (colour = load, grey = slack)")):
                c = gui.add_checkbox(label, view.layer_visible(layer))
                c.on_update(self._layer_toggled(layer))
                self.layer_boxes[layer] = c

        self._motion_widgets: list[Any] = [
            self.run, self.home, *self.gait_buttons.values(), *self.sliders.values(),
            *self.morph_buttons.values(), *self.beta_inputs, self.beta_apply,
        ]
        self.sync(controller.snapshot())

    # ----------------------------------------------------------------- submitting

    def _client_id(self, event: Any) -> int | None:
        return None if event.client is None else int(event.client.client_id)

    def _lease_for(self, client_id: int | None) -> str | None:
        with self._lease_lock:
            return self._lease_id if client_id is not None and client_id == self._lease_client else None

    def submit(self, command: Any, *, client_id: int | None) -> bool:
        """Submit ``command`` as viser client ``client_id``; True when the controller accepted it."""
        try:
            lease_id = self._lease_for(client_id)
            self.controller.submit(command, source=f"{SOURCE}:{client_id}", lease_id=lease_id)
        except CommandRejected as exc:
            log.info("viser client %s: %s refused: %s", client_id, type(command).__name__, exc.message)
            self._notify(client_id, f"{type(command).__name__} refused", exc.message)
            return False
        return True

    def _submit(self, event: Any, command: Any) -> None:
        self.submit(command, client_id=self._client_id(event))

    def _notify(self, client_id: int | None, title: str, body: str) -> None:
        if client_id is None:
            return
        client = self.server.get_clients().get(client_id)
        if client is not None:
            client.add_notification(title, body, auto_close_seconds=6.0, color="red")

    def _gait_clicked(self, name: str) -> Callable[[Any], None]:
        def cb(event: Any) -> None:
            gait = gait_from_state(self.controller.snapshot().gait, name=name)
            self._submit(event, SetGait(gait))

        return cb

    def _slider_moved(self, key: str) -> Callable[[Any], None]:
        attr, factor = API_TO_SI[key]

        def cb(event: Any) -> None:
            if event.client is None:
                return  # our own sync() wrote it: not a user action
            self._touched[key] = time.monotonic()
            if not self.submit(PatchGait(((attr, float(event.target.value) * factor),)),
                               client_id=self._client_id(event)):
                self._touched.pop(key, None)  # refused: snap back to the server's value

        return cb

    def _morph_clicked(self, name: str) -> Callable[[Any], None]:
        def cb(event: Any) -> None:
            beta = tuple(float(b) for b in kin.morphology_beta(name, self.n))
            self._submit(event, SetMorphology(name=name, beta=beta))

        return cb

    def _beta_edited(self, i: int) -> Callable[[Any], None]:
        def cb(event: Any) -> None:
            if event.client is not None:
                # Keep an edit on screen while the user types the other angles (up to a minute).
                self._touched[f"beta{i}"] = time.monotonic() + 60.0

        return cb

    def _on_beta_apply(self, event: Any) -> None:
        beta = tuple(math.radians(float(h.value)) for h in self.beta_inputs)
        if self.submit(SetMorphology(name="custom", beta=beta), client_id=self._client_id(event)):
            for i in range(self.n):
                self._touched.pop(f"beta{i}", None)

    def _layer_toggled(self, layer: str) -> Callable[[Any], None]:
        def cb(event: Any) -> None:
            self.view.set_layer_visible(layer, bool(event.target.value))  # type: ignore[arg-type]

        return cb

    # ----------------------------------------------------------------- lease

    def _on_take(self, event: Any) -> None:
        client_id = self._client_id(event)
        if client_id is None:
            return
        try:
            grant = self.controller.acquire_lease(f"viser client {client_id}")
        except CommandRejected as exc:
            self._notify(client_id, "Take control refused", exc.message)
            return
        with self._lease_lock:
            self._lease_id, self._lease_client = grant.lease_id, client_id

    def _on_release(self, event: Any) -> None:
        client_id = self._client_id(event)
        if client_id is not None and client_id == self._lease_client:
            self.release_lease()

    def release_lease(self) -> None:
        """Give a viser-held lease back (on release, on the holder's disconnect, at shutdown)."""
        with self._lease_lock:
            lease_id, self._lease_id, self._lease_client = self._lease_id, None, None
        if lease_id is None:
            return
        try:
            self.controller.release_lease(lease_id)
        except CommandRejected as exc:
            log.info("viser lease already gone: %s", exc.message)

    def keep_lease_alive(self) -> None:
        """Heartbeat for the viser client holding the lease while it stays connected.

        The deadman then hinges on that client's socket: when it closes, the heartbeat stops and the
        lease is released, so a moving robot makes a controlled stop.
        """
        with self._lease_lock:
            lease_id, client_id = self._lease_id, self._lease_client
        if lease_id is None:
            return
        if client_id not in self.server.get_clients():
            log.info("viser client %s holding the lease disconnected; releasing it", client_id)
            self.release_lease()
            return
        try:
            self.controller.heartbeat(lease_id)
        except CommandRejected as exc:
            log.info("viser lease lost: %s", exc.message)
            with self._lease_lock:
                if self._lease_id == lease_id:
                    self._lease_id, self._lease_client = None, None
            self._notify(client_id, "Control lost", exc.message)

    def lease_client(self) -> int | None:
        """The viser client id holding the lease through this panel, if any."""
        with self._lease_lock:
            return self._lease_client

    # ----------------------------------------------------------------- following the State

    def _fresh(self, key: str) -> bool:
        return time.monotonic() - self._touched.get(key, -1e9) > self.touch_hold_s

    def sync(self, state: Any) -> None:
        """Make every widget show ``state`` (called at the GUI rate from the updater thread)."""
        gait = state.gait
        mode = state.mode
        blocked = mode in _BLOCKED_MODES
        with self.server.atomic():
            for key, s in self.sliders.items():
                if self._fresh(key):
                    value = float(getattr(gait, key))
                    s.value = min(max(value, s.min), s.max)
                s.visible = key in _COMMON or key in _EXTRA.get(gait.name, ())
            for name, b in self.gait_buttons.items():
                b.color = "blue" if name == gait.name else "gray"
            for name, b in self.morph_buttons.items():
                b.color = "blue" if name == state.morphology.name else "gray"
            for i, h in enumerate(self.beta_inputs):
                if self._fresh(f"beta{i}") and i < len(state.morphology.beta_deg):
                    h.value = float(state.morphology.beta_deg[i])
            for w in self._motion_widgets:
                w.disabled = blocked
            self.reset.visible = blocked
            holder = None if state.lease is None else state.lease.holder
            mine = self.lease_client()
            self.take.visible = mine is None
            self.take.disabled = holder is not None
            self.release.visible = mine is not None
            lease_md = (
                f"Control lease: **{holder}**" + (" (this panel)" if mine is not None else "")
                if holder else "Control lease: free. Take control to run gaits from this panel."
            )
            if self.lease_text.content != lease_md:
                self.lease_text.content = lease_md
            status = self._status_markdown(state, holder)
            if status != self._last_status:
                self._last_status = status
                self.status.content = status
            self._push_plots()

    def _status_markdown(self, state: Any, holder: str | None) -> str:
        loop = state.loop
        lines = [
            f"**mode: {state.mode.upper()}** · gait **{_gait_label(state.gait.name)}** · "
            f"morphology **{state.morphology.name}**",
            f"loop {loop.rate_hz:.0f} Hz · lateness p99 {loop.lateness_p99_ms:.1f} ms · "
            f"overruns {loop.overruns} · lease: {holder or 'free'}",
        ]
        if state.mode == "estop":
            lines.append("**E-STOP latched**: cable torque off; motion controls disabled until *Reset*.")
        elif state.mode == "fault":
            lines.append("**FAULT**: motion controls disabled until the fault is cleared and *Reset*.")
        if state.transition is not None:
            tr = state.transition
            lines.append(f"transition: {tr.phase} {tr.elapsed_s:.1f}/{tr.duration_s:.1f} s")
        lines += [f"- ⛔ {_fmt_issue(f)}" for f in state.faults]
        lines += [f"- ⚠️ {_fmt_issue(w)}" for w in state.warnings]
        return "\n\n".join(lines[:3]) + ("\n\n" + "\n".join(lines[3:]) if len(lines) > 3 else "")

    def record(self, state: Any) -> None:
        """Append one snapshot to the plot history (called for every drawn frame)."""
        if state.tick == self._last_tick:
            return
        if self._history and state.t < self._history[-1][0]:
            self._history.clear()  # gait time restarted
        if self._history and state.t - self._history[-1][0] < self.plot_dt_s:
            return
        self._last_tick = state.tick
        j = state.joints
        nan = [math.nan] * self.n
        meas = list(j.alpha_meas_deg) if j.alpha_meas_deg is not None else nan
        ll = list(j.load_left) if j.load_left is not None else nan
        lr = list(j.load_right) if j.load_right is not None else nan
        row = (
            float(state.t),
            *(v for i in range(self.n) for v in (j.alpha_cmd_deg[i], meas[i])),
            *(v for i in range(self.n) for v in (ll[i], lr[i])),
            float(state.loop.lateness_p50_ms),
            float(state.loop.lateness_p99_ms),
        )
        self._history.append(row)
        while self._history and row[0] - self._history[0][0] > self.plot_window_s:
            self._history.popleft()

    def _push_plots(self) -> None:
        now = time.monotonic()
        if len(self._history) < 2 or now < self._next_plot:
            return
        self._next_plot = now + self.plot_period_s
        data = np.asarray(self._history, dtype=np.float64)
        t = data[:, 0]
        k = 1 + 2 * self.n
        self.plot_alpha.data = (t, *(data[:, c] for c in range(1, k)))
        self.plot_load.data = (t, *(data[:, c] for c in range(k, k + 2 * self.n)))
        self.plot_loop.data = (t, data[:, -2], data[:, -1])
