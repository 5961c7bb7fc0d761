"""Evaluation episodes in the viewer (a mixin of `ViewerApp`): an episode is shown as its
clip (rollout as the main track, reference as the ghost) plus its series (web.episode),
the predicted object overlay and a compared policy's rollout (web.overlay)."""

from __future__ import annotations

import numpy as np

from hoidata.errors import VaicError
from web.episode import episode_series
from web.evaldata import EpisodeRow
from web.overlay import CompareView, PredictionOverlay
from web.track import TrackData


class EpisodesMixin:
    # -- evaluation episodes -------------------------------------------------------------
    def select_episode(self, ep: EpisodeRow, compare: EpisodeRow | None = None) -> TrackData:
        """Show an evaluation episode: its rollout (the robot and object as simulated), its
        reference as the ghost, s_obj_hat where recorded; with `compare`, another policy's
        episode of the same motion beside it on the same timeline."""
        import os

        from web.catalog import clip_stem

        if ep.rollout is None or ep.reference is None:
            raise VaicError(f"{ep.key}: the run's episode files are not here (aggregates only)")
        with self._lock:
            self._episode_pending = (ep, compare)
            try:
                return self.select_clip(
                    clip_stem(ep.rollout.name),
                    track=os.path.realpath(ep.rollout),
                    ghost=os.path.realpath(ep.reference),
                )
            finally:
                self._episode_pending = None

    def _prepare_episode(self, scan, main: TrackData, ghost: TrackData | None, notes) -> None:
        """Before a clip is shown: the episode's series and the compared rollout, or none
        (a plain clip)."""
        import os

        from web.catalog import clip_stem

        pending, self._episode_pending = self._episode_pending, None
        self.episode = self.compare = self.series = None
        self._compare_track = None
        if pending is None:
            return
        ep, cmp = pending
        self.episode = ep
        self.series = episode_series(main.motion, ghost.motion if ghost else main.motion)
        if cmp is not None and cmp.rollout is not None:
            try:
                entry = scan.clips[clip_stem(cmp.rollout.name)]
                mf = entry.track(os.path.realpath(cmp.rollout))
                self._compare_track = self._load_track(mf, scan, own_sidecars=True)
                self.compare = cmp
            except (VaicError, KeyError) as exc:
                notes.append(f"compared episode not loaded: {exc}")

    def _show_overlays(self) -> None:
        for o in self._overlays:
            o.remove()
        self._overlays = []
        scene = self._server.scene
        s = self.series
        if s is not None and (s.hat_points_w is not None or s.hat_pos_w is not None):
            self._overlays.append(
                PredictionOverlay(scene, "/prediction", self.main.fps, s.hat_points_w, s.hat_pos_w)
            )
        if self._compare_track is not None:
            cv = CompareView(
                scene, self.main.geoms, self._compare_track, self.options.compare_offset_m
            )
            tr = self._compare_track
            cs = episode_series(tr.motion, tr.motion)
            if cs.hat_points_w is not None or cs.hat_pos_w is not None:
                off = cv.offset.astype(np.float32)
                cv.prediction = PredictionOverlay(
                    scene,
                    "/compare/prediction",
                    tr.fps,
                    None if cs.hat_points_w is None else cs.hat_points_w + off,
                    None if cs.hat_pos_w is None else cs.hat_pos_w + off,
                )
            self._overlays.append(cv)
        if self.eval_panel is not None and self.episode is not None:
            self.eval_panel.show(self.episode, self.compare)

    def _compare_reference(self):
        """The compared episode's reference motion (for its errors), or None."""
        if self.compare is None or self.compare.reference is None:
            return None
        try:
            return self.catalog.load_motion(self.compare.reference)
        except VaicError:
            return None
