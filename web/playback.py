"""The timeline of the viewer (a mixin of `ViewerApp`): the current frame, play / pause on
the wall clock (a background thread; frames are dropped, never queued, when the browser or
the server falls behind), speed, the follow camera, and the per-frame update of the scene,
its overlays, the GUI and the plots' cursors. All state changes hold the app's lock."""

from __future__ import annotations

import time

import numpy as np

from hoidata.errors import VaicError

PLOT_CURSOR_PERIOD_S = 0.1
"""While playing, the plots' time cursor moves at most this often."""


class PlaybackMixin:
    # -- timeline ----------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return self.main.num_frames if self.main is not None else 0

    def set_frame(self, k: int) -> int:
        """Show frame k (clamped); pauses playback. Returns the frame shown."""
        with self._lock:
            if self.main is None:
                return 0
            self.playing = False
            self._sync_play_button()
            return self._apply_frame(int(k), force_plots=True)

    def step(self, n: int = 1) -> int:
        """Step n frames (negative: back); pauses playback."""
        with self._lock:
            return self.set_frame(self.frame + int(n))

    def play(self) -> None:
        with self._lock:
            if self.main is None:
                return
            if self.frame >= self.main.num_frames - 1:
                self._apply_frame(0, force_plots=True)
            self.playing = True
            self._play_k0, self._play_t0 = self.frame, time.perf_counter()
            self._sync_play_button()

    def pause(self) -> None:
        with self._lock:
            self.playing = False
            self._sync_play_button()
            if self.main is not None:
                self._apply_frame(self.frame, force_plots=True)

    def toggle_play(self) -> None:
        if self.playing:
            self.pause()
        else:
            self.play()

    def set_speed(self, speed: float) -> None:
        with self._lock:
            if not speed > 0:
                raise VaicError(f"speed must be > 0, got {speed}")
            self.speed = float(speed)
            self._play_k0, self._play_t0 = self.frame, time.perf_counter()
            if self._server is not None:
                self._sync(self.gui_speed, value=self.speed)

    def set_follow(self, follow: bool) -> None:
        with self._lock:
            self.follow = bool(follow)
            self._follow_ref = None

    def _sync_play_button(self) -> None:
        if self._server is None:
            return
        import viser

        want = "Pause" if self.playing else "Play"
        if self.gui_play.label != want:
            self.gui_play.label = want
            self.gui_play.icon = viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY

    def _apply_frame(self, k: int, *, force_plots: bool = False) -> int:
        """Pose the scene at frame k and update the GUI (lock held)."""
        main = self.main
        k = int(np.clip(k, 0, main.num_frames - 1))
        t0 = time.perf_counter()
        self.frame = k
        server = self._server
        with server.atomic():
            self.view.show_frame(k)
            for o in self._overlays:
                o.show_time(k / main.fps)
            if self.follow:
                self._move_cameras(main.pelvis_pos[k])
        t_s = k / main.fps
        self._sync(self.gui_frame, value=k)
        self.gui_time.content = (
            f"**t** {t_s:6.2f} / {main.duration_s:.2f} s · **frame** {k} / {main.num_frames - 1}"
            f" · {main.fps:g} fps"
        )
        now = time.perf_counter()
        if force_plots or not self.playing or now - self._last_plot_update >= self._plot_period():
            for p in self.plots:
                p.set_cursor(t_s)
            if self.eval_panel is not None and self.episode is not None:
                self.eval_panel.show_depth(k)
            self._last_plot_update = now
            self._update_contact_info()
        self.update_times_s.append(time.perf_counter() - t0)
        del self.update_times_s[:-500]
        return k

    def _plot_period(self) -> float:
        return PLOT_CURSOR_PERIOD_S * (3.0 if self.options.test_mode else 1.0)

    def _update_contact_info(self) -> None:
        if self.view is None:
            return
        touching = self.view.touching_bodies() if self.view.options.show_contacts else []
        self.gui_contact_info.content = f"Contacts ({getattr(self, '_contact_sources', '')}): " + (
            ", ".join(f"`{b}`" for b in touching) if touching else "none at this frame"
        )

    def _move_cameras(self, pelvis: np.ndarray) -> None:
        ref = self._follow_ref
        self._follow_ref = pelvis.copy()
        if ref is None:
            return
        delta = pelvis - ref
        if not np.any(delta):
            return
        for client in self._server.get_clients().values():
            try:
                client.camera.position = client.camera.position + delta
            except Exception:  # no camera state from that client yet
                pass

    def _run(self) -> None:
        while not self._stop.is_set():
            wait = 0.05
            with self._lock:
                main = self.main
                if self.playing and main is not None and self._server is not None:
                    rate = main.fps * self.speed
                    now = time.perf_counter()
                    k = self._play_k0 + int((now - self._play_t0) * rate)
                    if k >= main.num_frames:
                        if self.loop:
                            self._play_k0, self._play_t0 = 0, now
                            k = 0
                        else:
                            k = main.num_frames - 1
                            self.playing = False
                            self._sync_play_button()
                    if k != self.frame or not self.playing:
                        try:
                            self._apply_frame(k, force_plots=not self.playing)
                        except Exception as exc:  # never let the playback thread die
                            self.playing = False
                            self._report_error(f"playback stopped: {type(exc).__name__}: {exc}")
                    if self.playing:
                        next_t = self._play_t0 + (k - self._play_k0 + 1) / rate
                        wait = min(0.05, max(0.0, next_t - time.perf_counter()))
            self._stop.wait(wait)
