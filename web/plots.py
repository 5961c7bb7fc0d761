"""Plots over time with a cursor at the current time (uPlot charts in viser's panel)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

PLOT_POINTS = 800
"""Samples per plotted curve (long clips are subsampled)."""


class CursorPlot:
    """A uPlot chart of curves over time with a vertical cursor at the current time.

    The cursor is one more series on its own fixed scale [0, 1]: three samples at the
    cursor time going -1 -> 2 -> -1 (a vertical line; the rest, at -1, is clipped away).
    Curves are subsampled to at most `PLOT_POINTS` samples.
    """

    def __init__(
        self,
        gui,
        title: str,
        t: np.ndarray,
        ys: Sequence[np.ndarray],
        series: Sequence[dict[str, Any]],
        *,
        scales: dict[str, Any] | None = None,
        axes: Sequence[dict[str, Any]] | None = None,
        height: int = 150,
        order: float | None = None,
    ):
        n = len(t)
        idx = np.unique(np.rint(np.linspace(0, n - 1, min(n, PLOT_POINTS))).astype(np.int64))
        self.t = np.asarray(t, dtype=np.float64)[idx]
        self.ys = [np.asarray(y, dtype=np.float64)[idx] for y in ys]
        self.title = title
        self._tc = float(self.t[0])
        all_scales = {"x": {"time": False}, "cursor": {"range": (0.0, 1.0)}}
        all_scales.update(scales or {})
        self.handle = gui.add_uplot(
            self._data(self._tc),
            series=(
                {"label": "t (s)"},
                *series,
                {
                    "label": "now",
                    "stroke": "rgba(0,0,0,0.55)",
                    "width": 1.5,
                    "scale": "cursor",
                    "points": {"show": False},
                },
            ),
            title=title,
            scales=all_scales,
            axes=tuple(axes) if axes is not None else None,
            legend={"show": True, "live": False},
            height=height,
            order=order,
        )

    def _data(self, tc: float) -> tuple[np.ndarray, ...]:
        i = int(np.searchsorted(self.t, tc))
        x = np.concatenate([self.t[:i], [tc, tc, tc], self.t[i:]])
        out = [x]
        for y in self.ys:
            yc = float(np.interp(tc, self.t, y))
            out.append(np.concatenate([y[:i], [yc, yc, yc], y[i:]]))
        cursor = np.full(len(x), -1.0)
        cursor[i + 1] = 2.0
        out.append(cursor)
        return tuple(out)

    def set_cursor(self, tc: float) -> None:
        if tc == self._tc:
            return
        self._tc = float(tc)
        self.handle.data = self._data(self._tc)

    @property
    def cursor_s(self) -> float:
        return self._tc

    def remove(self) -> None:
        self.handle.remove()


class NoPlot:
    """A note in place of a plot (no data for it)."""

    def __init__(self, gui, text: str):
        self.handle = gui.add_markdown(text)
        self.title = text

    def set_cursor(self, tc: float) -> None:
        pass

    def remove(self) -> None:
        self.handle.remove()
