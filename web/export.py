"""A self-contained HTML replay of a clip, with viser's scene serializer.

A private viser server (127.0.0.1, an OS-chosen port, no client ever connects) draws the
clip with the same `SceneView` as the live viewer; a scene serializer records the scene
and one pose update per exported frame separated by `insert_sleep(1 / fps)`, and
`StateSerializer.as_html()` embeds the recording (zstd-compressed, base64) into viser's
single-file client build (`viser/client/build/index.html`). The result opens from disk in
a browser, without a server, with viser's playback bar (play, pause, scrub). It is
written atomically (`hoidata.atomic.atomic_open`).

Frames are subsampled to at most `fps_cap` frames per second and `max_frames` frames, so
a long clip still makes a file of reasonable size.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
from pathlib import Path

import numpy as np

from hoidata.atomic import atomic_open
from hoidata.errors import VaicError
from web.geoms import VisualGeom
from web.scene import SceneView, ViewOptions
from web.track import TrackData

DEFAULT_FPS_CAP = 30.0
DEFAULT_MAX_FRAMES = 3000


def quiet_server(host: str = "127.0.0.1", port: int = 0, *, verbose: bool = False):
    """A ViserServer that refuses foreign origins and hosts (web.origin); without `verbose`,
    its start banner is not printed."""
    import viser

    from web.origin import guard_viser_server

    with guard_viser_server(host):
        if verbose:
            return viser.ViserServer(host=host, port=port, verbose=True)
        with contextlib.redirect_stdout(io.StringIO()):
            return viser.ViserServer(host=host, port=port, verbose=False)


def export_frames(track: TrackData, fps_cap: float, max_frames: int) -> tuple[np.ndarray, float]:
    """The frame indices to export and the time between them, seconds."""
    if fps_cap <= 0 or max_frames < 1:
        raise VaicError(
            f"export needs fps_cap > 0 and max_frames >= 1, got {fps_cap}, {max_frames}"
        )
    stride = max(1, math.ceil(track.fps / fps_cap), math.ceil(track.num_frames / max_frames))
    frames = np.arange(0, track.num_frames, stride, dtype=np.int64)
    return frames, stride / track.fps


def setup_scene(server, *, shadows: bool, center_xy: np.ndarray, size_m: float = 12.0):
    """Up axis, lights and the floor grid (shared by the live viewer and the export);
    returns the grid's handle (move it with `.position`)."""
    server.scene.set_up_direction("+z")
    server.scene.configure_default_lights(enabled=True, cast_shadow=shadows)
    return server.scene.add_grid(
        "/floor",
        width=size_m,
        height=size_m,
        plane="xy",
        cell_size=0.5,
        section_size=1.0,
        position=(float(center_xy[0]), float(center_xy[1]), 0.0),
        shadow_opacity=0.2 if shadows else 0.0,
    )


def camera_pose(track: TrackData, k: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A camera position and look-at point that frame the robot at frame k."""
    target = track.pelvis_pos[k].copy()
    target[2] = max(0.6, float(target[2]))
    return target + np.array([2.0, -2.0, 0.9]), target


def export_html(
    main: TrackData,
    geoms: tuple[VisualGeom, ...],
    path: str | Path,
    *,
    ghost: TrackData | None = None,
    options: ViewOptions | None = None,
    shadows: bool = False,
    fps_cap: float = DEFAULT_FPS_CAP,
    max_frames: int = DEFAULT_MAX_FRAMES,
    dark_mode: bool = False,
) -> Path:
    """Write a standalone HTML replay of `main` (and the translucent `ghost`) to `path`."""
    path = Path(path)
    if path.is_dir():
        raise VaicError(f"{path}: is a folder; give the HTML replay's file name")
    frames, dt = export_frames(main, fps_cap, max_frames)
    server = quiet_server()
    try:
        setup_scene(server, shadows=shadows, center_xy=main.pelvis_pos[:, :2].mean(axis=0))
        position, look_at = camera_pose(main, int(frames[0]))
        server.initial_camera.position = position
        server.initial_camera.look_at = look_at
        view = SceneView(server.scene, geoms, shadows=shadows, contact_mode="swap")
        view.options = copy.copy(options) if options is not None else ViewOptions()
        view.frame = int(frames[0])
        view.set_tracks(main, ghost)
        serializer = server.get_scene_serializer()
        for k in frames[1:]:
            serializer.insert_sleep(dt)
            view.show_frame(int(k))
        serializer.insert_sleep(dt)
        html = serializer.as_html(dark_mode=dark_mode)
    finally:
        server.stop()
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(html)
    return path
