"""Benchmark the web viewer on a long clip: load time and per-frame update time.

    python bench/viewer.py [MOTION] [--frames 30000] [--fps 50] [--updates 2000] [--json PATH]

A synthetic long motion is made from a real one (MOTION, a `vaic retarget` output; by
default the shared OMOMO clip, retargeted first): resampled to `--fps` and tiled
forwards-backwards (ping-pong, so the root never jumps) to `--frames` frames (default:
a 10-minute clip at 50 fps). It is saved, then, in the same run and process:

- **load** (file -> first frame drawable): `RobotMotion.load` plus
  - vaic: `web.scene.build_track`, every visual geom's world pose in every frame by
    numpy (body poses from the file composed with the geom's local pose);
  - baseline: a naive per-frame loop, `mj_kinematics` on each frame's qpos, then every
    visual geom's `geom_xpos` / `geom_xmat` (-> quaternion) copied out;
- **per-frame update** (one frame change pushed into a running viser server, no browser),
  over `--updates` random frames:
  - vaic: `SceneView.show_frame` (precomputed poses, only moved geoms, the direct
    message path) with the ghost, object and skeleton drawn;
  - baseline: `mj_kinematics` for the frame plus viser's public setters
    (`handle.position = ...; handle.wxyz = ...`) on every geom, robot only;
  - vaic app: `ViewerApp.set_frame` (the scene plus the GUI: slider, time, plot cursors);
- **playback**: `ViewerApp.play()` for `--play-s` seconds at speed 1: frames shown per
  second against the clip's rate.

With `--first-paint BASE` (a checkout of the code to compare with, e.g. `git worktree add
--detach /tmp/viewer-base main`), the page instead: `vaic view` is started from BASE and
from this checkout on the same folder (the real clip, its commands and contact labels),
each in its own process, and headless Debian chromium (software WebGL, as in CI) opens it
`--pages` times; per page the time from navigation to the first vaic control (the
"Next frame" button) and to the first plot (a uPlot canvas) is taken; the median is
reported. `--eval-dir DIR` adds this checkout on a `vaic eval run` folder (the episode
browser; BASE cannot open one).

The table goes to stdout. `MENAGERIE_ROOT` defaults to `../shared/menagerie`.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
REPO = _HERE.parent
DEFAULT_CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"

if __name__ == "__main__":
    sys.path.insert(0, str(_HERE))
    import _env  # noqa: E402

    _env.setup(one_core=False)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from hoidata.motion import RobotMotion  # noqa: E402
from hoidata.robot import RobotSource, load_robot  # noqa: E402


def real_motion(path: Path | None, work: Path) -> RobotMotion:
    """The given motion file, or the shared OMOMO clip retargeted into `work`."""
    if path is not None:
        return RobotMotion.load(path)
    from hoidata.readers import ClipOptions
    from retarget.batch import BatchJob, run_one
    from retarget.config import RetargetConfig

    outcome = run_one(BatchJob(DEFAULT_CLIP, work, ClipOptions(), RetargetConfig(), RobotSource()))
    if outcome.status != "ok":
        raise SystemExit(f"retargeting {DEFAULT_CLIP} failed: {outcome.error}")
    return RobotMotion.load(outcome.motion_path)


def long_motion(motion: RobotMotion, frames: int, fps: float) -> RobotMotion:
    """Resample to `fps` and tile ping-pong to `frames` frames."""
    from hoidata.resample import resample_motion

    m = resample_motion(motion, fps) if abs(motion.fps - fps) > 1e-9 else motion
    n = m.num_frames
    period = max(1, 2 * n - 2)
    k = np.arange(frames) % period
    idx = np.where(k < n, k, period - k)

    def take(a):
        return None if a is None else a[idx]

    return dataclasses.replace(
        m,
        qpos=m.qpos[idx],
        body_pos_w=m.body_pos_w[idx],
        body_quat_w=m.body_quat_w[idx],
        object_pos_w=take(m.object_pos_w),
        object_quat_w=take(m.object_quat_w),
        human_joint_pos_w=take(m.human_joint_pos_w),
        extras={key: v[idx] for key, v in m.extras.items() if v.ndim >= 1 and len(v) == n},
    )


def baseline_poses(motion: RobotMotion) -> tuple[np.ndarray, np.ndarray]:
    """Naive: mj_kinematics per frame, then copy every visual geom's pose."""
    model, _ = load_robot(RobotSource())
    data = mujoco.MjData(model)
    vis = [
        g
        for g in range(model.ngeom)
        if not model.geom_contype[g] and not model.geom_conaffinity[g] and model.geom_bodyid[g]
    ]
    t = motion.num_frames
    pos = np.empty((t, len(vis), 3))
    quat = np.empty((t, len(vis), 4))
    q = np.empty(4)
    for k in range(t):
        data.qpos[:] = motion.qpos[k]
        mujoco.mj_kinematics(model, data)
        for j, g in enumerate(vis):
            pos[k, j] = data.geom_xpos[g]
            mujoco.mju_mat2Quat(q, data.geom_xmat[g])
            quat[k, j] = q
    return pos, quat


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


CHROMIUM = Path("/usr/bin/chromium")


def _serve(checkout: Path, paths: list[str], port: int, test_mode: bool = True):
    """`vaic view PATHS [--test-mode]` of `checkout` in its own process; returns it once
    the port answers."""
    import os
    import socket
    import subprocess

    env = dict(os.environ, PYTHONPATH=str(checkout))
    proc = subprocess.Popen(
        [sys.executable, "-m", "vaic", "view", *paths, "--port", str(port)]
        + (["--test-mode"] if test_mode else []),
        cwd=checkout,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 300
    while time.time() < deadline:
        if proc.poll() is not None:
            raise SystemExit(
                f"vaic view of {checkout} exited: {proc.stderr.read().decode()[-2000:]}"
            )
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return proc
        time.sleep(0.2)
    proc.kill()
    raise SystemExit(f"vaic view of {checkout} did not listen within 300 s")


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def page_times(browser, url: str, pages: int) -> tuple[float, float]:
    """Median seconds from navigation to the first vaic control and to the first plot."""
    controls, plots = [], []
    for _ in range(pages):
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(300_000)
        t0 = time.perf_counter()
        page.goto(url)
        page.get_by_role("button", name="Next frame").first.wait_for(state="visible")
        controls.append(time.perf_counter() - t0)
        page.locator(".uplot canvas").first.wait_for(state="attached")
        plots.append(time.perf_counter() - t0)
        page.close()
    return float(np.median(controls)), float(np.median(plots))


def first_paint(
    base: Path, motion: Path | None, pages: int, eval_dir: Path | None, test_mode: bool = True
) -> dict:
    from playwright.sync_api import sync_playwright
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 120))
    with tempfile.TemporaryDirectory(prefix="vaic-bench-paint-") as tmp:
        work = Path(tmp)
        src = real_motion(motion, work / "src")
        folder = work / "clip"
        path = src.save(folder / "sub3_largebox_003.npz")
        from commands.stream import extract_commands, write_outputs

        write_outputs(extract_commands(path), folder, mcap=False, png=False)
        cases = [("baseline", base.resolve(), [str(folder)]), ("vaic", REPO, [str(folder)])]
        if eval_dir is not None:
            cases.append(("vaic, eval folder", REPO, [str(eval_dir.resolve())]))
        out = {}
        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), args=["--headless=new", "--no-sandbox", "--disable-gpu"]
        )
        try:
            for name, checkout, paths in cases:
                port = _free_port()
                proc = _serve(checkout, paths, port, test_mode)
                try:
                    out[name] = page_times(browser, f"http://127.0.0.1:{port}", pages)
                finally:
                    proc.terminate()
                    proc.wait(timeout=30)
        finally:
            browser.close()
            pw.stop()
    mode = "--test-mode" if test_mode else "full meshes, no --test-mode"
    table = Table(
        title=f"first paint in headless chromium (software WebGL, {mode}), median of {pages}"
    )
    table.add_column("code")
    table.add_column("first control", justify="right")
    table.add_column("first plot", justify="right")
    for name, (c, p) in out.items():
        table.add_row(name, f"{c:.1f} s", f"{p:.1f} s")
    b, v = out["baseline"], out["vaic"]
    table.add_row("speed-up", f"{b[0] / v[0]:.1f}x", f"{b[1] / v[1]:.1f}x")
    console.print(table)
    console.print(f"baseline: {base.resolve()}; vaic: {REPO}")
    return {k: {"first_control_s": c, "first_plot_s": p} for k, (c, p) in out.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--first-paint",
        type=Path,
        metavar="BASE",
        help="time the page's first control and first plot, BASE's code against this checkout's",
    )
    parser.add_argument("--pages", type=int, default=3, help="--first-paint: page loads each")
    parser.add_argument("--eval-dir", type=Path, help="--first-paint: also a vaic eval folder")
    parser.add_argument(
        "--full-meshes", action="store_true", help="--first-paint: serve without --test-mode"
    )
    parser.add_argument("motion", nargs="?", type=Path, help="a vaic motion file (.npz)")
    parser.add_argument("--frames", type=int, default=30000)
    parser.add_argument("--fps", type=float, default=50.0)
    parser.add_argument("--updates", type=int, default=2000, help="timed frame updates")
    parser.add_argument("--play-s", type=float, default=3.0, help="seconds of playback")
    parser.add_argument("--repeat", type=int, default=2, help="load runs; the best is kept")
    parser.add_argument("--json", type=Path, help="write the numbers as JSON")
    args = parser.parse_args(argv)
    if args.first_paint is not None:
        numbers = first_paint(
            args.first_paint, args.motion, args.pages, args.eval_dir, not args.full_meshes
        )
        if args.json is not None:
            args.json.write_text(json.dumps(numbers, indent=2))
        return 0

    from rich.console import Console
    from rich.table import Table

    from web.app import ViewerApp
    from web.export import quiet_server
    from web.geoms import robot_visual_geoms
    from web.scene import SceneView
    from web.track import build_track

    console = Console(width=max(Console().width, 120))
    with tempfile.TemporaryDirectory(prefix="vaic-bench-viewer-") as tmp:
        work = Path(tmp)
        src = real_motion(args.motion, work / "src")
        long = long_motion(src, args.frames, args.fps)
        path = work / "long" / "bench_long_clip.npz"
        t0 = time.perf_counter()
        long.save(path)
        save_s = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6
        console.print(
            f"synthetic clip: {long.num_frames} frames at {long.fps:g} fps "
            f"({long.num_frames / long.fps / 60:.1f} min), {size_mb:.1f} MB, saved in {save_s:.1f} s"
        )
        geoms = robot_visual_geoms()  # warm the model cache (both methods need the model)
        load_robot(RobotSource())

        file_s, motion = best_of(lambda: RobotMotion.load(path), args.repeat)
        ours_s, track = best_of(lambda: build_track(motion, geoms), args.repeat)
        base_s, (bpos, bquat) = best_of(lambda: baseline_poses(motion), 1)
        # The file's body poses and its qpos agree to the resampling's interpolation
        # (lerp of joints vs slerp of bodies): about a millimetre between source frames.
        max_dpos = float(np.abs(track.geom_pos - bpos).max())
        max_dang = float(
            2 * np.arccos(np.clip(np.abs(np.sum(track.geom_quat * bquat, axis=-1)), 0, 1)).max()
        )
        if max_dpos > 0.01 or max_dang > 0.05:
            raise SystemExit(f"the two methods disagree: {max_dpos} m, {max_dang} rad")

        rng = np.random.default_rng(0)
        frames = rng.integers(0, motion.num_frames, args.updates)
        server = quiet_server()
        try:
            view = SceneView(server.scene, geoms, shadows=False)
            ghost = build_track(
                dataclasses.replace(
                    motion,
                    qpos=motion.qpos + np.r_[0.0, 0.5, np.zeros(motion.qpos.shape[1] - 2)],
                    body_pos_w=motion.body_pos_w + np.array([0.0, 0.5, 0.0]),
                ),
                geoms,
            )
            view.set_tracks(track, ghost)
            t0 = time.perf_counter()
            for k in frames:
                with server.atomic():
                    view.robot.update(track.geom_pos[k], track.geom_quat[k], None)
            ours_robot = (time.perf_counter() - t0) / len(frames)
            t0 = time.perf_counter()
            for k in frames:
                with server.atomic():
                    view.show_frame(int(k))
            ours_upd = (time.perf_counter() - t0) / len(frames)

            model, _ = load_robot(RobotSource())
            data = mujoco.MjData(model)
            vis = [
                g
                for g in range(model.ngeom)
                if not model.geom_contype[g]
                and not model.geom_conaffinity[g]
                and model.geom_bodyid[g]
            ]
            handles = view.ghost_robot.handles
            q = np.empty(4)
            t0 = time.perf_counter()
            for k in frames:
                data.qpos[:] = motion.qpos[int(k)]
                mujoco.mj_kinematics(model, data)
                with server.atomic():
                    for h, g in zip(handles, vis, strict=True):
                        mujoco.mju_mat2Quat(q, data.geom_xmat[g])
                        h.position = data.geom_xpos[g]
                        h.wxyz = q
            base_upd = (time.perf_counter() - t0) / len(frames)
        finally:
            server.stop()

        app = ViewerApp([path.parent], port=0, test_mode=False, verbose=False)
        t0 = time.perf_counter()
        app.start()
        app_start_s = time.perf_counter() - t0
        app.wait_loaded(600)
        app_loaded_s = time.perf_counter() - t0
        try:
            t0 = time.perf_counter()
            for k in frames[: min(len(frames), 1000)]:
                app.set_frame(int(k))
            app_upd = (time.perf_counter() - t0) / min(len(frames), 1000)
            app.set_frame(0)
            app.play()
            t0 = time.perf_counter()
            time.sleep(args.play_s)
            shown = app.frame
            elapsed = time.perf_counter() - t0
            app.pause()
            play_fps = shown / elapsed
        finally:
            app.stop()

    table = Table(title=f"viewer, {motion.num_frames} frames, {len(geoms)} visual geoms")
    table.add_column("measure")
    table.add_column("vaic", justify="right")
    table.add_column("baseline", justify="right")
    table.add_column("speed-up", justify="right")
    table.add_row("file load (RobotMotion.load)", f"{file_s:.2f} s", f"{file_s:.2f} s", "1.0x")
    table.add_row(
        "geom world poses, all frames",
        f"{ours_s:.2f} s",
        f"{base_s:.2f} s",
        f"{base_s / ours_s:.1f}x",
    )
    table.add_row(
        "load: file -> drawable",
        f"{file_s + ours_s:.2f} s",
        f"{file_s + base_s:.2f} s",
        f"{(file_s + base_s) / (file_s + ours_s):.1f}x",
    )
    table.add_row(
        "per-frame update: robot meshes",
        f"{ours_robot * 1e3:.2f} ms",
        f"{base_upd * 1e3:.2f} ms",
        f"{base_upd / ours_robot:.1f}x",
    )
    table.add_row(
        "per-frame update: robot, ghost, object, skeleton",
        f"{ours_upd * 1e3:.2f} ms",
        "-",
        "-",
    )
    table.add_row("app: set_frame (scene + GUI)", f"{app_upd * 1e3:.2f} ms", "-", "-")
    table.add_row("app: start (server + controls)", f"{app_start_s:.2f} s", "-", "-")
    table.add_row(
        "app: first clip shown (scan + load + first frame)", f"{app_loaded_s:.2f} s", "-", "-"
    )
    table.add_row(
        f"app: playback at speed 1 ({motion.fps:g} fps clip)",
        f"{play_fps:.1f} frames/s",
        "-",
        "-",
    )
    console.print(table)
    console.print(
        f"vaic vs baseline geom poses: max {max_dpos * 1e3:.2f} mm, {np.degrees(max_dang):.2f} deg "
        "(the file's body poses vs FK of its qpos)"
    )
    console.print(
        f"budget at {motion.fps:g} fps: {1e3 / motion.fps:.1f} ms a frame; "
        f"max update rate {1.0 / app_upd:.0f} frames/s (app), "
        f"{1.0 / base_upd:.0f} frames/s (baseline robot update alone)"
    )
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "frames": motion.num_frames,
                    "fps": motion.fps,
                    "file_load_s": file_s,
                    "poses_vaic_s": ours_s,
                    "poses_baseline_s": base_s,
                    "update_robot_vaic_ms": ours_robot * 1e3,
                    "update_scene_vaic_ms": ours_upd * 1e3,
                    "update_baseline_ms": base_upd * 1e3,
                    "app_set_frame_ms": app_upd * 1e3,
                    "app_start_s": app_start_s,
                    "app_loaded_s": app_loaded_s,
                    "play_frames_per_s": play_fps,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
