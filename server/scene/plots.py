"""The panel's live plots: commanded vs measured bends, cable loads and loop lateness over a time window.

The α plot shows per joint the command (dashed), the measured bend only where it is observable (NaN
gaps elsewhere), and the interval the cable readings allow as a band, which closes to the line where the
bend is known.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
import viser
from viser import uplot

from server.core.state import State

JOINT_COLORS = ("#1d4ed8", "#c2410c", "#15803d", "#7e22ce", "#be123c", "#0e7490", "#a16207")


BAND_ALPHA = "33"
"""Hex opacity appended to a joint's colour for its interval band."""
ALPHA_SERIES = ("cmd", "meas", "hi", "lo")
"""The α plot's series per joint, in order (the band fills between hi and lo)."""


def joint_color(i: int) -> str:
    return JOINT_COLORS[i % len(JOINT_COLORS)]


def alpha_series_index(joint: int, which: str) -> int:
    """Index of joint ``joint``'s ``which`` series (``ALPHA_SERIES``) in the α plot (0 is time)."""
    return 1 + len(ALPHA_SERIES) * joint + ALPHA_SERIES.index(which)


def _deg(values: tuple[float | None, ...] | None, n: int) -> list[float]:
    """Degrees of an SI tuple; None (the whole tuple or an entry: not known) -> NaN."""
    if values is None:
        return [math.nan] * n
    return [math.nan if v is None else math.degrees(v) for v in values]


class Plots:
    """Three uPlot charts fed from the drawn snapshots, re-sent to the clients at ``period_s``."""

    def __init__(
        self, gui: viser.GuiApi, *, n_joints: int, window_s: float = 10.0, dt_s: float = 0.04,
        period_s: float = 0.2, bend_limit_deg: float = 70.0,
    ) -> None:
        self.n = n_joints
        self.window_s = window_s
        self.dt_s = dt_s
        """Sample spacing in gait time, s (25 Hz keeps the plot messages small)."""
        self.period_s = period_s
        """How often the plots are re-sent to the clients, s."""
        # Guards the history: the updater thread appends and pushes; tests may read it.
        self._history_lock = threading.Lock()
        self._history: deque[tuple[float, ...]] = deque()
        self._next_push = 0.0
        self._last_tick = -1
        n = n_joints
        self._alpha_cols = len(ALPHA_SERIES) * n
        edge: uplot.Series = {"stroke": "rgba(0,0,0,0)", "width": 0, "points": {"show": False}}

        # Typed functions, so the dicts are checked as viser's uplot.Series (a generator gives them no type);
        # dash is a tuple as Series has it, the same msgpack array on the wire as a list.
        def alpha_series(i: int) -> tuple[uplot.Series, ...]:
            return (
                {"label": f"α{i} cmd", "stroke": joint_color(i), "width": 1, "dash": (4, 3)},
                {"label": f"α{i} meas", "stroke": joint_color(i), "width": 2},
                {"label": f"α{i} max", **edge},
                {"label": f"α{i} min", **edge},
            )

        def load_series(i: int) -> tuple[uplot.Series, ...]:
            return (
                {"label": f"L{i}", "stroke": joint_color(i), "width": 2},
                {"label": f"R{i}", "stroke": joint_color(i), "width": 1, "dash": (4, 3)},
            )

        self.alpha = gui.add_uplot(
            data=tuple(np.zeros(1) for _ in range(1 + self._alpha_cols)),
            series=({"label": "t (s)"}, *(s for i in range(n) for s in alpha_series(i))),
            bands=tuple(
                {"series": (alpha_series_index(i, "hi"), alpha_series_index(i, "lo")),
                 "fill": joint_color(i) + BAND_ALPHA}
                for i in range(n)
            ),
            title="α, deg: commanded (dashed), measured (solid; a gap: not observable), "
            "band: what the cables allow",
            # A fixed range: uPlot's auto-range cannot skip the NaN of a gap, and every bend lies in it.
            scales={"x": {"time": False}, "y": {"auto": False, "range": (-bend_limit_deg, bend_limit_deg)}},
            aspect=1.6,
        )
        self.load = gui.add_uplot(
            data=tuple(np.zeros(1) for _ in range(1 + 2 * n)),
            series=({"label": "t (s)"}, *(s for i in range(n) for s in load_series(i))),
            title="cable load, % (left solid, right dashed)",
            scales={"x": {"time": False}},
            aspect=1.6,
        )
        self.loop = gui.add_uplot(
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

    def record(self, state: State) -> None:
        """Append one snapshot to the history (called for every drawn frame), in display units."""
        with self._history_lock:
            if state.tick == self._last_tick:
                return
            if self._history and state.t < self._history[-1][0]:
                self._history.clear()  # gait time restarted
            if self._history and state.t - self._history[-1][0] < self.dt_s:
                return
            self._last_tick = state.tick
            j = state.joints
            n = self.n
            nan = [math.nan] * n
            cmd = _deg(j.alpha_cmd, n)
            meas = _deg(j.alpha_meas, n)
            if j.observable is not None:
                meas = [m if o else math.nan for m, o in zip(meas, j.observable, strict=True)]
            lo, hi = _deg(j.alpha_meas_lo, n), _deg(j.alpha_meas_hi, n)
            ll = list(j.load_left) if j.load_left is not None else nan
            lr = list(j.load_right) if j.load_right is not None else nan
            row = (
                float(state.t),
                *(v for i in range(n) for v in (cmd[i], meas[i], hi[i], lo[i])),
                *(v for i in range(self.n) for v in (ll[i], lr[i])),
                1000.0 * float(state.loop.lateness_p50),
                1000.0 * float(state.loop.lateness_p99),
            )
            self._history.append(row)
            while self._history and row[0] - self._history[0][0] > self.window_s:
                self._history.popleft()

    def push(self) -> None:
        """Re-send the plots, at most every ``period_s``."""
        now = time.monotonic()
        with self._history_lock:
            if len(self._history) < 2 or now < self._next_push:
                return
            self._next_push = now + self.period_s
            data = np.asarray(self._history, dtype=np.float64)
        t = data[:, 0]
        k = 1 + self._alpha_cols
        self.alpha.data = (t, *(data[:, c] for c in range(1, k)))
        self.load.data = (t, *(data[:, c] for c in range(k, k + 2 * self.n)))
        self.loop.data = (t, data[:, -2], data[:, -1])
