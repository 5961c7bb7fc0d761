"""`ViewerApp`: the viser server of `vaic view`, its page layout and what is selected.

The page: the episode browser when evaluation runs are given (web.eval_panel), the clip
list (every motion file under the roots, grouped by clip, with error lines and a rescan
button), the timeline (web.playback), the view toggles, the quality table (web.tables),
the plots (web.clip_plots for clips, web.eval_panel for episodes) and the files
(web.downloads). Tracks are loaded and cached by web.track_cache and drawn by
web.scene; episodes add web.overlay (web.episodes).

`start()` puts the controls in the page first and loads the first clip in a thread: the
plots, then the 3D scene (the heavy meshes), with a loading line in between. GUI state is
shared by every connected browser; all state changes go through one lock.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hoidata.errors import VaicError
from web.catalog import Catalog, CatalogScan, ClipEntry, MotionFile
from web.clip_plots import clip_plots
from web.downloads import FilesMixin
from web.episode import EpisodeSeries, episode_series
from web.episodes import EpisodesMixin
from web.eval_panel import EvalPanel, episode_plots
from web.evaldata import EpisodeIndex, EpisodeRow
from web.export import DEFAULT_FPS_CAP, DEFAULT_MAX_FRAMES, camera_pose, quiet_server, setup_scene
from web.playback import PlaybackMixin
from web.plots import CursorPlot
from web.scene import SceneView
from web.tables import catalog_markdown, md_escape, quality_markdown
from web.track import TrackData
from web.track_cache import TrackLoaderMixin

NO_CLIPS = "(no motion files)"
NO_GHOST = "none"


@dataclasses.dataclass(frozen=True)
class ViewerOptions:
    """Options of the viewer besides the roots, host and port."""

    test_mode: bool = False
    """Software WebGL / CI: no shadows, fewer plot updates while playing."""
    shadows: bool | None = None
    """Cast shadows; default: on, except in test mode."""
    export_dir: Path = Path("out/viewer")
    """Where HTML replays are written."""
    export_fps: float = DEFAULT_FPS_CAP
    """Frame rate cap of HTML replays."""
    export_max_frames: int = DEFAULT_MAX_FRAMES
    """Frame count cap of HTML replays (longer clips are subsampled)."""
    skeleton_offset_m: float = 1.0
    """Sideways (+y) shift of the human skeleton drawn beside the robot."""
    robot_xml: Path | None = None
    """An MJCF robot for every motion (default: the robot each motion names)."""
    verbose: bool = True
    """Print viser's banner and connection messages."""
    initial_clip: str | None = None
    """Clip shown first (default: the first by name)."""
    load_in_background: bool = True
    """start() returns with the controls in the page and loads the first clip or episode
    in a thread (`wait_loaded()`); False: start() loads it before returning."""
    compare_offset_m: float = 1.5
    """Sideways (+y) shift of the compared policy's robot."""
    simplify_mesh_m: float | None = None
    """Draw the robot's meshes simplified on a grid of this cell size (metres); default:
    full meshes, 0.01 in test mode (software WebGL takes ~1 s a frame for the full G1)."""


class ViewerApp(TrackLoaderMixin, EpisodesMixin, PlaybackMixin, FilesMixin):
    """The `vaic view` server: a viser app over the motion files under `roots`."""

    def __init__(
        self,
        roots: Sequence[str | Path],
        host: str = "127.0.0.1",
        port: int = 8080,
        options: ViewerOptions | None = None,
        runs: EpisodeIndex | None = None,
        **kwargs: Any,
    ):
        self.options = dataclasses.replace(options or ViewerOptions(), **kwargs)
        self.runs = runs
        """The evaluation runs shown by the episode browser (None: motion files only)."""
        self.catalog = Catalog(roots)
        self.host = host
        self.port = port
        self.shadows = (
            self.options.shadows if self.options.shadows is not None else not self.options.test_mode
        )
        self._server = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._local = threading.local()
        """`.syncing`: this thread is setting GUI values (their callbacks must not act)."""
        self._track_cache: OrderedDict[tuple[Path, int, bool], TrackData] = OrderedDict()
        self.scan: CatalogScan | None = None
        self.entry: ClipEntry | None = None
        self.main: TrackData | None = None
        self.ghost: TrackData | None = None
        self.view: SceneView | None = None
        self.plots: list[CursorPlot] = []
        self.frame = 0
        self.playing = False
        self.speed = 1.0
        self.loop = True
        self.follow = False
        self._follow_ref: np.ndarray | None = None
        self._play_k0 = 0
        self._play_t0 = 0.0
        self._last_plot_update = 0.0
        self.update_times_s: list[float] = []
        """Durations of the last frame updates (scene + GUI), for diagnostics."""
        self._loaded_key: tuple | None = None
        self._floor = None
        self.last_error: str | None = None
        self.last_export: Path | None = None
        self.episode: EpisodeRow | None = None
        """The evaluation episode shown (None: a clip of motion files)."""
        self.compare: EpisodeRow | None = None
        self.series: EpisodeSeries | None = None
        self.eval_panel: EvalPanel | None = None
        self._compare_track: TrackData | None = None
        self._overlays: list = []
        self._episode_pending: tuple | None = None
        self._loaded = threading.Event()
        self._shown_since_start = False
        self._loader: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------
    @property
    def server(self):
        if self._server is None:
            raise VaicError("the viewer is not started (call start())")
        return self._server

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.server.get_port()}"

    def start(self) -> ViewerApp:
        """Start serving (returns at once; the server runs in background threads)."""
        if self._server is not None:
            return self
        self._server = quiet_server(self.host, self.port, verbose=self.options.verbose)
        self.port = self._server.get_port()
        self._server.gui.configure_theme(
            control_width="large", show_share_button=False, dark_mode=False
        )
        self._build_gui()
        self.rescan()
        self._loaded.clear()
        self._shown_since_start = False
        if self.options.load_in_background:
            # the controls are in the page now; the clip (plots, then meshes) follows
            self.gui_status.content = "_Loading the first clip..._"
            self._loader = threading.Thread(
                target=self._load_first, name="vaic-view-load", daemon=True
            )
            self._loader.start()
        else:
            self._load_first()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="vaic-view-playback", daemon=True)
        self._thread.start()
        return self

    def _preview_plots(self) -> None:
        """The first clip's (or episode's) plots from its motion files alone, before the
        robot's meshes are compiled and sent (replaced when the clip is shown)."""
        from commands.stream import read_commands
        from web.episode import episode_series
        from web.track import build_track

        if self.runs is not None and self.runs.episodes:
            ep = self.runs.episodes[0]
            if ep.rollout is None or ep.reference is None:
                return
            series = episode_series(
                self.catalog.load_motion(ep.rollout), self.catalog.load_motion(ep.reference)
            )

            def make(gui):
                return episode_plots(gui, series)
        elif self.scan.clips:
            entry = self.scan.clips.get(self.options.initial_clip or "") or next(
                iter(self.scan.clips.values())
            )
            mf = entry.primary
            side = self.scan.sidecar(mf, "commands")
            commands = read_commands(self.catalog.check_path(side)) if side else None
            track = build_track(self.catalog.load_motion(mf.path), (), commands=commands)

            def make(gui):
                return clip_plots(gui, track, None)
        else:
            return
        with self._lock:
            if self._shown_since_start or self.plots:
                return
            with self.gui_plots:
                self.plots = make(self._server.gui)

    def _load_first(self) -> None:
        try:
            with self._lock:
                if self._shown_since_start:  # something was selected meanwhile
                    return
            if self.options.load_in_background:
                try:
                    self._preview_plots()
                except Exception:  # the full load below reports what is wrong
                    pass
            if self.runs is not None and self.runs.episodes:
                self.select_episode(self.runs.episodes[0])
            elif self.scan.clips:
                first = self.options.initial_clip or next(iter(self.scan.clips))
                self.select_clip(first)
        except VaicError as exc:
            self._report_error(str(exc))
        except Exception as exc:  # the loader thread must say why it stopped
            self._report_error(f"loading failed: {type(exc).__name__}: {exc}")
        finally:
            self._loaded.set()

    def wait_loaded(self, timeout_s: float = 120.0) -> bool:
        """Wait until the first clip or episode is shown (start() loads it in the
        background); True when it is."""
        return self._loaded.wait(timeout_s)

    def stop(self) -> None:
        self._stop.set()
        if self._loader is not None:
            self._loader.join(timeout=60.0)
            self._loader = None
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def __enter__(self) -> ViewerApp:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- GUI ---------------------------------------------------------------------------
    def _build_gui(self) -> None:
        import viser

        gui = self._server.gui
        gui.add_markdown("**vaic viewer**: HOI motions on the Unitree G1")
        if self.runs is not None:
            self.eval_panel = EvalPanel(self, self.runs)
        with gui.add_folder("Clip", expand_by_default=self.runs is None):
            self.gui_clip = gui.add_dropdown("Clip", (NO_CLIPS,), hint="Clip (by file stem)")
            self.gui_track = gui.add_dropdown("Track", ("-",), hint="The main motion file")
            self.gui_ghost = gui.add_dropdown(
                "Ghost", (NO_GHOST,), hint="A second motion file of the clip, drawn translucent"
            )
            self.gui_rescan = gui.add_button("Rescan", icon=viser.Icon.REFRESH)
            self.gui_catalog = gui.add_markdown("")
            self.gui_status = gui.add_markdown("")
        with gui.add_folder("Playback"):
            self.gui_time = gui.add_markdown("")
            self.gui_frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
            self.gui_prev = gui.add_button("Previous frame", icon=viser.Icon.PLAYER_TRACK_PREV)
            self.gui_play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.gui_next = gui.add_button("Next frame", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.gui_speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.05, initial_value=1.0)
            self.gui_loop = gui.add_checkbox("Loop", initial_value=True)
        with gui.add_folder("View"):
            self.gui_follow = gui.add_checkbox("Follow robot", initial_value=False)
            self.gui_skeleton = gui.add_checkbox("Show skeleton", initial_value=True)
            self.gui_overlay = gui.add_checkbox("Overlay skeleton", initial_value=False)
            self.gui_show_ghost = gui.add_checkbox("Show ghost", initial_value=True)
            self.gui_contacts = gui.add_checkbox("Show contacts", initial_value=True)
            self.gui_object = gui.add_checkbox("Show object", initial_value=True)
            self.gui_contact_info = gui.add_markdown("")
        with gui.add_folder("Quality"):
            self.gui_quality = gui.add_markdown("")
        self.gui_plots = gui.add_folder("Plots")
        with gui.add_folder("Files"):
            self.gui_download = gui.add_button("Download clip files", icon=viser.Icon.DOWNLOAD)
            self.gui_export = gui.add_button("Export HTML replay", icon=viser.Icon.FILE_EXPORT)
            self.gui_files = gui.add_markdown("")

        guarded = self.guarded
        self.gui_clip.on_update(guarded(lambda e: self._on_clip(e.target.value)))
        self.gui_track.on_update(guarded(lambda e: self._on_track(e.target.value)))
        self.gui_ghost.on_update(guarded(lambda e: self._on_ghost(e.target.value)))
        self.gui_rescan.on_click(guarded(lambda e: self.refresh()))
        self.gui_frame.on_update(guarded(lambda e: self.set_frame(int(e.target.value))))
        self.gui_prev.on_click(guarded(lambda e: self.step(-1)))
        self.gui_next.on_click(guarded(lambda e: self.step(1)))
        self.gui_play.on_click(guarded(lambda e: self.toggle_play()))
        self.gui_speed.on_update(guarded(lambda e: self.set_speed(float(e.target.value))))
        self.gui_loop.on_update(guarded(lambda e: setattr(self, "loop", bool(e.target.value))))
        self.gui_follow.on_update(guarded(lambda e: self.set_follow(bool(e.target.value))))
        for box in (
            self.gui_skeleton,
            self.gui_overlay,
            self.gui_show_ghost,
            self.gui_contacts,
            self.gui_object,
        ):
            box.on_update(guarded(lambda e: self._on_view_options()))
        self.gui_download.on_click(guarded(lambda e: self.download(e.client)))
        self.gui_export.on_click(guarded(lambda e: self._export_in_background(e.client)))

        @self._server.on_client_connect
        def _(client) -> None:
            if self.main is not None:
                position, look_at = camera_pose(self.main, self.frame)
                try:
                    client.camera.position = position
                    client.camera.look_at = look_at
                except Exception:
                    pass

    def guarded(self, fn):
        """A GUI callback that runs `fn(event)` unless the value was set from Python
        (`sync`), and shows a VaicError in the status line instead of raising it."""

        def cb(event) -> None:
            if getattr(self._local, "syncing", False):
                return
            try:
                fn(event)
            except VaicError as exc:
                self._report_error(str(exc))

        return cb

    def sync(self, handle, **values) -> None:
        """Set GUI values without running their callbacks' actions."""
        self._sync(handle, **values)

    def _sync(self, handle, **values) -> None:
        """Set GUI values without running their callbacks' actions (viser runs the
        callbacks of a value set from Python synchronously, in the same thread)."""
        prev = getattr(self._local, "syncing", False)
        self._local.syncing = True
        try:
            for key, value in values.items():
                setattr(handle, key, value)
        finally:
            self._local.syncing = prev

    def _report_error(self, message: str) -> None:
        self.last_error = message
        if self._server is not None:
            self.gui_status.content = f"⚠ {md_escape(message)}"

    # -- catalog -----------------------------------------------------------------------
    def rescan(self) -> CatalogScan:
        """Scan the roots again and refresh the clip list (keeps the current clip)."""
        with self._lock:
            self.scan = self.catalog.scan()
            if self._server is not None:
                names = self.scan.clip_names or [NO_CLIPS]
                current = self.entry.name if self.entry is not None else names[0]
                self._sync(
                    self.gui_clip, options=names, value=current if current in names else names[0]
                )
                self.gui_catalog.content = catalog_markdown(self.scan)
                if self.entry is not None and self.entry.name in self.scan.clips:
                    self.entry = self.scan.clips[self.entry.name]
                    self._sync_track_options()
            return self.scan

    def refresh(self) -> CatalogScan:
        """Rescan (the Rescan button), and reload the shown clip if its files changed
        (a rewritten motion, a new or updated quality, commands or contacts file)."""
        with self._lock:
            scan = self.rescan()
            if self.entry is None or self.main is None or self.entry.name not in scan.clips:
                return scan
            if self._shown_key() != self._loaded_key:
                entry = scan.clips[self.entry.name]
                labels = [t.label for t in entry.tracks]
                track = self.main.label if self.main.label in labels else None
                ghost = self.ghost.label if self.ghost is not None else None
                frame = self.frame
                self.select_clip(entry.name, track=track, ghost=ghost if ghost in labels else None)
                self.set_frame(frame)
            return scan

    def _shown_key(self) -> tuple | None:
        if self.entry is None or self.main is None or self.scan is None:
            return None
        entry = self.scan.clips.get(self.entry.name)
        if entry is None:
            return None
        keys = []
        for track, own in ((self.main, False), (self.ghost, True)):
            if track is None:
                keys.append(None)
                continue
            try:
                keys.append(self._track_key(entry.track(track.path), self.scan, own))
            except VaicError:
                keys.append(("gone", track.path))
        return tuple(keys)

    @property
    def clip_names(self) -> list[str]:
        return (self.scan or self.catalog.last_scan).clip_names

    @property
    def catalog_errors(self) -> list[str]:
        return [e.line() for e in (self.scan or self.catalog.last_scan).errors]

    def _sync_track_options(self) -> None:
        entry = self.entry
        if entry is None or self._server is None:
            return
        labels = [t.label for t in entry.tracks]
        main = self.main.label if self.main is not None else labels[0]
        self._sync(self.gui_track, options=labels, value=main if main in labels else labels[0])
        ghosts = [NO_GHOST] + [lab for lab in labels if lab != self.gui_track.value]
        g = self.ghost.label if self.ghost is not None else NO_GHOST
        self._sync(self.gui_ghost, options=ghosts, value=g if g in ghosts else NO_GHOST)

    # -- selection ---------------------------------------------------------------------
    def _on_clip(self, name: str) -> None:
        if name != NO_CLIPS:
            self.select_clip(name)

    def _on_track(self, label: str) -> None:
        if self.entry is not None and label in [t.label for t in self.entry.tracks]:
            ghost = (
                self.ghost.label if self.ghost is not None and self.ghost.label != label else None
            )
            self.select_clip(self.entry.name, track=label, ghost=ghost)

    def _on_ghost(self, label: str) -> None:
        if self.entry is not None:
            main = self.main.label if self.main is not None else None
            self.select_clip(
                self.entry.name, track=main, ghost=None if label == NO_GHOST else label
            )

    def select_clip(
        self, name: str, track: str | None = None, ghost: str | None | bool = True
    ) -> TrackData:
        """Show clip `name`: its main track (`track`: a label or path; default the first)
        and a ghost (a label or path; True: the clip's next file if any; None: no ghost)."""
        with self._lock:
            scan = self.scan or self.rescan()
            if name not in scan.clips:
                scan = self.rescan()
            if name not in scan.clips:
                raise VaicError(
                    f"no clip '{name}' under the roots (clips: {', '.join(scan.clip_names) or 'none'})"
                )
            entry = scan.clips[name]
            main_file = entry.track(track) if track is not None else entry.primary
            ghost_file = None
            if ghost is True:
                ghost_file = next((t for t in entry.tracks if t != main_file), None)
            elif ghost not in (None, False):
                ghost_file = entry.track(ghost)
                if ghost_file == main_file:
                    ghost_file = None
            try:
                main = self._load_track(main_file, scan, own_sidecars=False)
            except VaicError as exc:
                self.rescan()  # the file now shows as an error line
                raise VaicError(f"could not load {main_file.label}: {exc}") from None
            ghost_track = None
            notes = list(main.notes)
            if ghost_file is not None:
                try:
                    ghost_track = self._load_track(ghost_file, scan, own_sidecars=True)
                except VaicError as exc:
                    notes.append(f"ghost not loaded: {exc}")
                    self.rescan()
            if ghost_track is not None and ghost_track.geoms is not main.geoms:
                notes.append(f"ghost {ghost_track.label} is of another robot model: not drawn")
                ghost_track = None
            self._prepare_episode(scan, main, ghost_track, notes)
            was_playing = self.playing
            self.playing = False
            self.entry, self.main, self.ghost = entry, main, ghost_track
            self._loaded_key = self._shown_key()
            if self._server is not None:
                self._shown_since_start = True
                self._show_tracks(notes)
            self.frame = min(self.frame, main.num_frames - 1) if was_playing else 0
            self._follow_ref = None
            if self._server is not None:
                self._apply_frame(self.frame, force_plots=True)
                if was_playing:
                    self.play()
            return main

    def _show_tracks(self, notes: list[str]) -> None:
        main, ghost = self.main, self.ghost
        # the light parts first (controls, tables, plots), then the meshes
        self._sync(self.gui_clip, value=self.entry.name)
        self._sync_track_options()
        self._sync(self.gui_frame, max=max(1, main.num_frames - 1), value=0)
        self.gui_status.content = f"_Loading the 3D scene of **{md_escape(self.entry.name)}**..._"
        self._build_plots()
        if self.view is None and self._server.get_clients():
            # the first scene: let the browsers draw the panel before the meshes arrive
            self._server.flush()
            time.sleep(0.3)
        if self.view is None or self.view.geoms is not main.geoms:
            if self.view is not None:
                self.view.remove()
            else:
                self._floor = setup_scene(
                    self._server,
                    shadows=self.shadows,
                    center_xy=main.pelvis_pos[:, :2].mean(axis=0),
                )
            self.view = SceneView(self._server.scene, main.geoms, shadows=self.shadows)
            self._read_view_options()
        center = main.pelvis_pos[:, :2].mean(axis=0)
        self._floor.position = (float(center[0]), float(center[1]), 0.0)
        self.view.frame = 0
        self.view.set_tracks(main, ghost)
        position, look_at = camera_pose(main, 0)
        self._server.initial_camera.position = position
        self._server.initial_camera.look_at = look_at
        for client in self._server.get_clients().values():
            try:
                client.camera.position = position
                client.camera.look_at = look_at
            except Exception:
                pass
        self._show_overlays()
        self.gui_quality.content = quality_markdown(
            main.quality,
            ghost.quality if ghost is not None else None,
            main_label="main",
            ghost_label="ghost",
        )
        sources = [f"main: {main.contact_source}"]
        if ghost is not None:
            sources.append(f"ghost: {ghost.contact_source}")
        self._contact_sources = "; ".join(sources)
        status = [f"**{self.entry.name}**: {main.num_frames} frames at {main.fps:g} fps"]
        if ghost is not None:
            status.append(f"ghost `{ghost.label}` ({ghost.num_frames} frames)")
        status += [f"⚠ {md_escape(n)}" for n in notes]
        self.gui_status.content = "\n\n".join(status)
        self.last_error = None
        files = self.catalog.clip_files(self._main_file(), self.scan)
        self.gui_files.content = "Files: " + ", ".join(f"`{self.catalog.label(p)}`" for p in files)

    def _main_file(self) -> MotionFile:
        return self.entry.track(self.main.path)

    def _build_plots(self) -> None:
        for p in self.plots:
            p.remove()
        self.plots = []
        gui = self._server.gui
        with self.gui_plots:
            if self.series is not None:
                cmp, label = None, ""
                if self._compare_track is not None and self.compare is not None:
                    tr = self._compare_track
                    cmp, label = episode_series(tr.motion, tr.motion), self.compare.policy
                    ref = self._compare_reference()
                    if ref is not None:
                        cmp = episode_series(tr.motion, ref)
                self.plots = episode_plots(gui, self.series, compare=cmp, compare_label=label)
            else:
                self.plots = clip_plots(gui, self.main, self.ghost)

    def _read_view_options(self) -> None:
        o = self.view.options
        o.show_skeleton = bool(self.gui_skeleton.value)
        o.overlay_skeleton = bool(self.gui_overlay.value)
        o.show_ghost = bool(self.gui_show_ghost.value)
        o.show_contacts = bool(self.gui_contacts.value)
        o.show_object = bool(self.gui_object.value)
        o.skeleton_offset_m = float(self.options.skeleton_offset_m)

    def _on_view_options(self) -> None:
        with self._lock:
            if self.view is None:
                return
            self._read_view_options()
            with self._server.atomic():
                self.view.apply_options()
            self._update_contact_info()

    def set_view(self, **flags: bool) -> None:
        """Set view toggles by name: follow, skeleton, overlay, ghost, contacts, object."""
        boxes = {
            "follow": self.gui_follow,
            "skeleton": self.gui_skeleton,
            "overlay": self.gui_overlay,
            "ghost": self.gui_show_ghost,
            "contacts": self.gui_contacts,
            "object": self.gui_object,
        }
        for key, value in flags.items():
            if key not in boxes:
                raise VaicError(f"unknown view option '{key}' (one of {', '.join(boxes)})")
            boxes[key].value = bool(value)  # runs the checkbox's callback
