"""The plots of a clip of motion files: the command stream (v_x, v_y, v_yaw; the contact
phase c) and the object's height and speed (the ghost's height dashed)."""

from __future__ import annotations

import numpy as np

from web.plots import CursorPlot, NoPlot
from web.track import TrackData


def clip_plots(gui, main: TrackData, ghost: TrackData | None) -> list:
    """CursorPlot / NoPlot handles, added in the current GUI container."""
    plots: list = []
    cmd = main.commands
    if cmd is not None:
        plots.append(
            CursorPlot(
                gui,
                "commands v",
                cmd["t_s"],
                [cmd["v"][:, 0], cmd["v"][:, 1], cmd["v"][:, 2]],
                [
                    {"label": "v_x m/s", "stroke": "#d62728", "width": 1.5},
                    {"label": "v_y m/s", "stroke": "#2ca02c", "width": 1.5},
                    {"label": "v_yaw rad/s", "stroke": "#1f77b4", "width": 1.5},
                ],
                order=1,
            )
        )
        plots.append(
            CursorPlot(
                gui,
                "contact phase c",
                cmd["t_s"],
                [cmd["c"]],
                [
                    {
                        "label": "c",
                        "stroke": "#ff7f0e",
                        "width": 2,
                        "fill": "rgba(255,127,14,0.15)",
                    }
                ],
                scales={"y": {"range": (-0.1, 1.1)}},
                height=110,
                order=2,
            )
        )
    else:
        plots.append(
            NoPlot(gui, "_No commands file (`<clip>.commands.npz`): run `vaic commands`._")
        )
    if main.object_pos is not None:
        t = np.arange(main.num_frames) / main.fps
        ys = [main.object_pos[:, 2], main.object_speed]
        series = [
            {"label": "height m", "stroke": "#8c564b", "width": 1.5, "scale": "m"},
            {"label": "speed m/s", "stroke": "#9467bd", "width": 1.5, "scale": "mps"},
        ]
        if ghost is not None and ghost.object_pos is not None:
            tg = np.clip(np.rint(t * ghost.fps).astype(np.int64), 0, ghost.num_frames - 1)
            ys.append(ghost.object_pos[tg, 2])
            series.append(
                {
                    "label": "ghost height m",
                    "stroke": "#8c564b",
                    "width": 1,
                    "dash": [4, 4],
                    "scale": "m",
                }
            )
        plots.append(
            CursorPlot(
                gui,
                "object",
                t,
                ys,
                series,
                axes=(
                    {},
                    {"scale": "m", "label": "m"},
                    {"scale": "mps", "side": 1, "label": "m/s", "grid": {"show": False}},
                ),
                order=3,
            )
        )
    return plots
