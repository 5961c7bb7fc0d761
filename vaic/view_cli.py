"""`vaic view PATH...`: the browser viewer of motion files (see docs/viewer.md)."""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Annotated

import tyro

from hoidata.errors import VaicError


@dataclasses.dataclass(frozen=True)
class ViewCommand:
    """Serve a browser viewer of the motion files under PATH (robot with its meshes,
    object, source skeleton, contacts, command and object plots, quality report, a ghost
    second track, downloads and HTML export). Serves on 127.0.0.1 by default; blocks
    until Ctrl-C. Only files under the given paths are ever read."""

    paths: Annotated[
        tuple[str, ...],
        tyro.conf.Positional,
        tyro.conf.arg(metavar="PATH...", help_behavior_hint="(optional with --db)"),
    ] = ()
    """Motion files written by `vaic retarget`, folders of them (searched recursively;
    `<clip>.quality.json`, `<clip>.commands.npz` and `<clip>.contacts.npz` are found by
    name), or globs; or `vaic eval run` output folders (results.json inside): their
    episodes in the episode browser."""
    db: str | None = None
    """The results service's database (sqlite:///FILE or postgresql+psycopg://...), opened
    read-only: the done evaluation jobs, each read from its output folder."""
    host: str = "127.0.0.1"
    """Address to serve on; 0.0.0.0 exposes the files under PATH to the network."""
    port: int = 8080
    """Port to serve on (the next free one if it is taken; 0: any free port)."""
    test_mode: bool = False
    """For software WebGL (CI, headless browsers): no shadows, fewer plot updates."""
    no_shadows: bool = False
    """Turn shadows off (they are on by default outside test mode)."""
    clip: str | None = None
    """Clip to show first (default: the first by name)."""
    export_dir: Path = Path("out/viewer")
    """Folder of the HTML replays written by the 'Export HTML replay' button."""
    export_fps: float = 30.0
    """Frame-rate cap of HTML replays."""
    export_max_frames: int = 3000
    """Frame-count cap of HTML replays (longer clips are subsampled)."""
    export_html: Path | None = None
    """Write a standalone HTML replay of --clip (default: the first clip) to this file and
    exit, without serving."""
    skeleton_offset: float = 1.0
    """Sideways (+y, metres) shift of the human skeleton drawn beside the robot."""
    robot_xml: Path | None = None
    """An MJCF robot to draw instead of the one each motion names."""
    simplify_mesh: float | None = None
    """Draw the robot's meshes simplified on a grid of this cell size in metres (0: full
    meshes); default: full, 0.01 with --test-mode."""


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run_view(cmd: ViewCommand) -> int:
    """Run `vaic view`: serve until Ctrl-C (or write --export-html and return)."""
    from web.app import ViewerApp, ViewerOptions
    from web.evaldata import eval_folders_of, load_runs

    if not cmd.paths and not cmd.db:
        raise VaicError(
            "give at least one motion file or folder, an eval folder or --db (see vaic view --help)"
        )
    runs = None
    roots = list(cmd.paths)
    folders = eval_folders_of(cmd.paths)
    if folders or cmd.db:
        runs = load_runs(folders, cmd.db)
        given = {Path(p).resolve() for p in cmd.paths}
        roots += [
            str(r.folder) for r in runs.runs if r.folder is not None and r.folder not in given
        ]
        if not roots:
            raise VaicError(
                f"--db {cmd.db}: no done evaluation job has its output folder on this machine "
                "(nothing to show)"
            )
    if not 0 <= cmd.port <= 65535:
        raise VaicError(f"--port must be in 0..65535, got {cmd.port}")
    if not (math.isfinite(cmd.export_fps) and cmd.export_fps > 0):
        raise VaicError(f"--export-fps must be > 0, got {cmd.export_fps}")
    if cmd.export_max_frames < 1:
        raise VaicError(f"--export-max-frames must be >= 1, got {cmd.export_max_frames}")
    options = ViewerOptions(
        test_mode=cmd.test_mode,
        shadows=False if cmd.no_shadows else None,
        export_dir=cmd.export_dir,
        export_fps=cmd.export_fps,
        export_max_frames=cmd.export_max_frames,
        skeleton_offset_m=cmd.skeleton_offset,
        robot_xml=cmd.robot_xml,
        initial_clip=cmd.clip,
        simplify_mesh_m=cmd.simplify_mesh,
    )
    app = ViewerApp(roots, host=cmd.host, port=cmd.port, options=options, runs=runs)
    if cmd.export_html is not None:
        scan = app.rescan()
        if not scan.clips:
            raise VaicError(f"no motion files found in {', '.join(cmd.paths)}")
        app.select_clip(cmd.clip or scan.clip_names[0])
        out = app.export_html(cmd.export_html)
        print(f"wrote {out}")
        return 0
    if not _is_loopback(cmd.host):
        print(
            f"vaic view: warning: serving on {cmd.host}: anyone who can reach this address "
            "can view and download the files under the given paths",
            file=sys.stderr,
        )

    def stop_on_term(signum, frame) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, stop_on_term)  # `kill PID` stops it like Ctrl-C
    app.start()
    scan = app.scan
    what = f"{len(scan.clips)} clips"
    if runs is not None:
        what = f"{len(runs.runs)} eval runs, {len(runs.episodes)} episodes"
    print(f"vaic view: {app.url}  ({what}, {len(scan.errors)} errors; Ctrl-C stops)")
    for line in app.catalog_errors:
        print(f"  error: {line}", file=sys.stderr)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("vaic view: stopping", file=sys.stderr)
    finally:
        app.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m vaic.view_cli PATH...` (the same as `vaic view`)."""
    cmd = tyro.cli(ViewCommand, args=argv)
    try:
        return run_view(cmd)
    except VaicError as exc:
        print(f"vaic: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
