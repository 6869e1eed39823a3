"""The panel's status block and labels: mode, gait, loop health, transitions, the twin's world, faults
and warnings, every dynamic string escaped (viser's markdown would render raw HTML in a message)."""

from __future__ import annotations

import html
import math
from typing import Any

from server.core.bounds import PARAM_BOUNDS
from server.core.state import Issue, State

PHASE_TEXT = {
    "straighten": "straightening the joints",
    "confirm": "confirm: waiting for the measurement to show the joints straight",
    "home": "homing",
    "comply": "raising G",
    "roll": "rolling the bases",
}
"""How the status names each transition phase."""

MEASURED_LABEL = "measured body"
MEASURED_SIM_LABEL = "measured body (encoders: wireframe)"
"""With the physics twin the true body is the solid and the encoders' estimate a wireframe over it."""


def sim_legend_html(window_s: float) -> str:
    """What each layer of the physics twin's view is (the Display tab)."""
    items = (
        "<b>solid</b>: the true body (the twin's ground truth, at its world pose)",
        "<b>wireframe</b>: the encoders' estimate on the same head (fuchsia sweep: a joint the cables "
        "cannot tell)",
        "<b>translucent blue</b>: the commanded body",
        f"<b>green line</b>: the head's track on the ground, the last {window_s:g} s or more",
        "<b>grey posts</b>: the lattice; <b>sand</b>: the open ground of the transition course",
    )
    return ('<div style="font-size: 0.8rem; line-height: 1.4;">Physics twin:<br>· '
            + "<br>· ".join(items) + "</div>")


def gait_label(name: str) -> str:
    return name.replace("_", " ")


def slider_label(key: str) -> str:
    """The label of a gait parameter's slider: the table's label and unit."""
    bound = PARAM_BOUNDS[key]
    return f"{bound.label} ({bound.unit})" if bound.unit else bound.label


def _issue_html(issue: Issue, mark: str) -> str:
    who = f" (motor {issue.motor_id})" if issue.motor_id is not None else ""
    return f"{mark} <code>{html.escape(issue.code)}</code>{who}: {html.escape(issue.message)}"


def unobservable_joints(state: State) -> list[int]:
    """The joints whose bend the cable readings cannot tell (none before the first read)."""
    obs = state.joints.observable
    return [] if obs is None else [i for i, o in enumerate(obs) if not o]


def g_values(gait: Any, n: int) -> list[float]:
    """G per joint, whether the gait holds one number or one per joint."""
    g = gait.G
    return [float(v) for v in g] if isinstance(g, tuple | list) else [float(g)] * n


def status_html(state: State) -> str:
    """The status block: mode, gait, loop health, why motion is blocked, faults and warnings.

    HTML with every dynamic string escaped (viser's markdown would render raw HTML in a message).
    """
    loop = state.loop
    lines = [
        f"<b>mode: {html.escape(state.mode.upper())}</b> · "
        f"gait <b>{html.escape(gait_label(state.gait.name))}</b> · "
        f"morphology <b>{html.escape(state.morphology.name)}</b>",
        f"loop {loop.rate_hz:.0f} Hz · lateness p99 {1000.0 * loop.lateness_p99:.1f} ms · "
        f"overruns {loop.overruns}",
    ]
    if state.mode == "estop":
        lines.append("<b>E-STOP latched</b>: cable torque off; motion controls disabled until <i>Reset</i>.")
    elif state.mode == "fault":
        lines.append("<b>FAULT</b>: motion controls disabled until the fault is cleared and <i>Reset</i>.")
    if state.transition is not None:
        tr = state.transition
        phase = html.escape(PHASE_TEXT.get(tr.phase, tr.phase))
        lines.append(f"transition <b>{html.escape(tr.mode)}</b>: {phase} · "
                     f"{tr.elapsed_s:.1f}/{tr.duration_s:.1f} s")
    if state.world is not None:
        w = state.world
        arena = "" if state.arena is None else f" · arena <b>{html.escape(state.arena.kind)}</b>"
        x, y = (w.com_m[0], w.com_m[1]) if len(w.com_m) >= 2 else (math.nan, math.nan)
        lines.append(f"physics twin: t {w.sim_time_s:.1f} s · centre of mass ({x:.2f}, {y:.2f}) m · "
                     f"heading {math.degrees(w.heading):.0f}° · motor power {w.motor_power_w:.1f} W{arena}")
    hidden = unobservable_joints(state)
    if hidden:
        lines.append(f"not observable: joint {', '.join(str(i) for i in hidden)} (both cables slack: "
                     "only the interval is known, drawn as a fuchsia sweep)")
    lines += [_issue_html(f, "⛔") for f in state.faults]
    lines += [_issue_html(w, "⚠️") for w in state.warnings]
    return '<div style="font-size: 0.875rem; line-height: 1.5;">' + "<br>".join(lines) + "</div>"
