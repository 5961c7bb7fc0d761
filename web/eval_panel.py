"""The episode browser of `vaic view EVAL_DIR` / `vaic view --db URL`: dropdowns grouped by
job, policy, suite (a plain run: its category) and motion, the episode's result and
metrics, the run's aggregate table (`vaic eval table`'s text), a second policy to compare
with on the same motion, and the episode's plots with the timeline's cursor:

- object position, predicted (s_obj_hat, dashed) against simulated, x / y / z, with the
  interaction phase c_t shaded behind;
- orientation error of the prediction against the simulated object (and the object's
  against the reference), c_t shaded;
- v_t commanded against achieved (v_x, v_y, v_yaw);
- per-step root and object position errors against the reference.

What the run did not record is said in place of its plot or panel (s_obj_hat for a policy
without an `object_state` output; the depth images for a policy that reads no depth: its
run renders none).
"""

from __future__ import annotations

import numpy as np

from web.episode import EpisodeSeries, fill_for_plot
from web.evaldata import EpisodeIndex, EpisodeRow, level_value
from web.plots import CursorPlot, NoPlot
from web.tables import aggregate_markdown, episode_list_markdown, episode_markdown, md_escape

LEVELS = ("job", "policy", "suite", "motion", "episode")
NO_COMPARE = "none"
PHASE_FILL = "rgba(255,127,14,0.16)"
DEPTH_NOTE = "_Depth images: not recorded in this run (its rollout has no extra `depth_image`)._"


def _phase_series() -> dict:
    return {
        "label": "c_t",
        "stroke": "rgba(255,127,14,0.0)",
        "fill": PHASE_FILL,
        "width": 0,
        "scale": "phase",
        "points": {"show": False},
    }


def _on(t: np.ndarray, other: EpisodeSeries, y: np.ndarray) -> np.ndarray:
    """A compared episode's series at the times `t` (held at its ends)."""
    return np.interp(t, other.t_s, y)


def episode_plots(
    gui,
    s: EpisodeSeries,
    order0: float = 10.0,
    compare: EpisodeSeries | None = None,
    compare_label: str = "",
) -> list:
    """The plots of an episode (CursorPlot / NoPlot), in the current GUI container; with
    `compare`, the compared episode's errors dashed in the error plot."""
    plots: list = []
    t = s.t_s
    phase = s.contact_phase if s.contact_phase is not None else np.zeros_like(t)
    phase_scale = {"phase": {"range": (0.0, 1.0)}}
    colours = ("#d62728", "#2ca02c", "#1f77b4")
    if s.object_pos_w is not None:
        ys = [phase]
        series = [_phase_series()]
        for i, axis in enumerate("xyz"):
            ys.append(s.object_pos_w[:, i])
            series.append({"label": f"{axis} true m", "stroke": colours[i], "width": 1.5})
            if s.hat_pos_w is not None:
                ys.append(fill_for_plot(s.hat_pos_w[:, i]))
                series.append(
                    {
                        "label": f"{axis} predicted m",
                        "stroke": colours[i],
                        "width": 1.5,
                        "dash": [5, 4],
                    }
                )
        plots.append(
            CursorPlot(
                gui,
                "object position: predicted vs true",
                t,
                ys,
                series,
                scales=phase_scale,
                height=170,
                order=order0,
            )
        )
        ys = [phase, s.object_ori_err_rad]
        series = [
            _phase_series(),
            {"label": "object vs reference rad", "stroke": "#8c564b", "width": 1.5},
        ]
        if s.hat_ori_err_rad is not None:
            ys.append(s.hat_ori_err_rad)
            series.append({"label": "predicted vs true rad", "stroke": "#e377c2", "width": 1.5})
        plots.append(
            CursorPlot(
                gui,
                "object orientation error",
                t,
                ys,
                series,
                scales=phase_scale,
                order=order0 + 1,
            )
        )
    else:
        plots.append(NoPlot(gui, "_No object in this episode: no object plots._"))
    if s.hat_note:
        plots.append(NoPlot(gui, f"_{md_escape(s.hat_note)}._"))
    if s.command_v is not None:
        ys, series = [], []
        names = ("v_x m/s", "v_y m/s", "v_yaw rad/s")
        for i, name in enumerate(names):
            ys += [s.command_v[:, i], s.achieved_v[:, i]]
            series += [
                {"label": f"{name} commanded", "stroke": colours[i], "width": 1.5},
                {"label": f"{name} achieved", "stroke": colours[i], "width": 1, "dash": [5, 4]},
            ]
        plots.append(CursorPlot(gui, "v_t commanded vs achieved", t, ys, series, order=order0 + 2))
    else:
        plots.append(NoPlot(gui, "_v_t: `command_v` not recorded in this run._"))
    ys = [s.root_pos_err_m]
    series = [{"label": "root position error m", "stroke": "#1f77b4", "width": 1.5}]
    if s.object_pos_err_m is not None:
        ys.append(s.object_pos_err_m)
        series.append({"label": "object position error m", "stroke": "#8c564b", "width": 1.5})
    if compare is not None:
        ys.append(_on(t, compare, compare.root_pos_err_m))
        series.append(
            {
                "label": f"root position error m ({compare_label})",
                "stroke": "#1f77b4",
                "width": 1.5,
                "dash": [5, 4],
            }  # fmt: skip
        )
        if compare.object_pos_err_m is not None:
            ys.append(_on(t, compare, compare.object_pos_err_m))
            series.append(
                {
                    "label": f"object position error m ({compare_label})",
                    "stroke": "#8c564b",
                    "width": 1.5,
                    "dash": [5, 4],
                }  # fmt: skip
            )
    ys.append(s.root_ori_err_rad)
    series.append(
        {"label": "root orientation error rad", "stroke": "#9467bd", "width": 1, "scale": "rad"}
    )
    plots.append(
        CursorPlot(
            gui,
            "per-step errors vs reference",
            t,
            ys,
            series,
            axes=(
                {},
                {"label": "m"},
                {"scale": "rad", "side": 1, "label": "rad", "grid": {"show": False}},
            ),
            order=order0 + 3,
        )
    )
    return plots


class EvalPanel:
    """The GUI of the episode browser; `app` is the ViewerApp that shows the episodes."""

    def __init__(self, app, index: EpisodeIndex):
        self.app = app
        self.index = index
        gui = app.server.gui
        self.folder = gui.add_folder("Episodes")
        with self.folder:
            self.summary = gui.add_markdown(self._summary_text())
            self.dropdowns = {
                level: gui.add_dropdown(level.capitalize(), ("-",)) for level in LEVELS
            }
            self.compare = gui.add_dropdown(
                "Compare with", (NO_COMPARE,), hint="Another policy's episode of this motion"
            )
            self.result = gui.add_markdown("")
            self.listing = gui.add_markdown("")
        with gui.add_folder("Episode metrics"):
            self.metrics = gui.add_markdown("")
        with gui.add_folder("Run aggregate", expand_by_default=False):
            self.aggregate = gui.add_markdown("")
        with gui.add_folder("Depth the policy saw", expand_by_default=False):
            self.depth = gui.add_markdown(DEPTH_NOTE)
            self.depth_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), visible=False)
        self._depth: np.ndarray | None = None
        self._depth_max = 1.0
        for level in LEVELS:
            self.dropdowns[level].on_update(app.guarded(lambda e, lv=level: self._on_level(lv)))
        self.compare.on_update(app.guarded(lambda e: self._on_compare(e.target.value)))
        self.sync_choices({})
        docs = [r.doc for r in index.runs]
        if docs:  # every run's aggregate until an episode is picked
            self.aggregate.content = aggregate_markdown(docs[0], docs)

    def _summary_text(self) -> str:
        n = len(self.index.episodes)
        runs = len(self.index.runs)
        no_files = sum(1 for r in self.index.runs if r.folder is None)
        text = f"{runs} run{'s' if runs != 1 else ''}, {n} episode{'s' if n != 1 else ''}"
        if no_files:
            text += f" ({no_files} without an output folder here: aggregates only)"
        return text

    def selection(self) -> dict[str, str]:
        return {lv: str(self.dropdowns[lv].value) for lv in LEVELS}

    def sync_choices(self, fixed: dict[str, str]) -> dict[str, str]:
        """Set the dropdowns' options for the fixed levels; returns the selection."""
        choices = self.index.choices(**fixed)
        out = {}
        for lv in LEVELS:
            opts = choices[lv] or ["-"]
            value = fixed.get(lv) if fixed.get(lv) in opts else opts[0]
            self.app.sync(self.dropdowns[lv], options=opts, value=value)
            out[lv] = value
        return out

    def _on_level(self, level: str) -> None:
        sel = self.selection()
        keep = LEVELS[: LEVELS.index(level) + 1]
        sel = self.sync_choices({lv: sel[lv] for lv in keep})
        self.app.select_episode(self.index.find(**sel))

    def _on_compare(self, value: str) -> None:
        ep = self.app.episode
        if ep is None:
            return
        other = None if value == NO_COMPARE else self.index.by_key(value)
        self.app.select_episode(ep, compare=other)

    def show_depth(self, k: int) -> None:
        """The depth image of sample k (when the run recorded depth)."""
        from web.episode import depth_rgb

        if self._depth is None:
            return
        k = int(np.clip(k, 0, len(self._depth) - 1))
        self.depth_image.image = depth_rgb(self._depth[k], self._depth_max)

    def show(self, ep: EpisodeRow, compare: EpisodeRow | None) -> None:
        """Fill the panel for the episode shown."""
        s = self.app.series
        self._depth = None if s is None else s.depth_m
        if self._depth is not None:
            self._depth_max = float(np.nanmax(self._depth)) or 1.0
            h, w = self._depth.shape[1:]
            self.depth.content = f"{h} x {w} depth image at the current frame (near: bright)"
            self.depth_image.visible = True
            self.show_depth(0)
        else:
            self.depth.content = DEPTH_NOTE
            self.depth_image.visible = False
        self.sync_choices({lv: level_value(ep, lv) for lv in LEVELS})
        others = self.index.same_motion(ep)
        opts = [NO_COMPARE] + [o.key for o in others]
        self.app.sync(
            self.compare, options=opts, value=compare.key if compare is not None else NO_COMPARE
        )
        verdict = "**success**" if ep.success else "**failure**"
        lines = [
            f"{verdict}: ended by _{md_escape(ep.ended_by)}_ after {ep.steps} steps "
            f"({ep.duration_s:.2f} s)"
        ]
        if compare is not None:
            lines.append(
                f"compared with **{md_escape(compare.policy)}** ({md_escape(compare.job)}), "
                f"green, +y beside: {'success' if compare.success else 'failure'}, ended by "
                f"_{md_escape(compare.ended_by)}_"
            )
        self.result.content = "\n\n".join(lines)
        group = [
            e
            for e in self.index.episodes
            if (e.job, e.policy, level_value(e, "suite"))
            == (ep.job, ep.policy, level_value(ep, "suite"))
        ]
        self.listing.content = (
            f"Episodes of {md_escape(ep.policy)} in {md_escape(level_value(ep, 'suite'))}:\n\n"
            + episode_list_markdown(group, ep)
        )
        cmp = [(f"{compare.policy} ({compare.job})", compare.row)] if compare else []
        self.metrics.content = episode_markdown(ep.row, cmp)
        run = next(r for r in self.index.runs if r.job == ep.job)
        docs = [run.doc]
        if compare is not None and compare.job != ep.job:
            docs.append(next(r for r in self.index.runs if r.job == compare.job).doc)
        self.aggregate.content = aggregate_markdown(run.doc, docs)
