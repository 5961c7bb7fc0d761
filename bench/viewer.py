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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("motion", nargs="?", type=Path, help="a vaic motion file (.npz)")
    parser.add_argument("--frames", type=int, default=30000)
    parser.add_argument("--fps", type=float, default=50.0)
    parser.add_argument("--updates", type=int, default=2000, help="timed frame updates")
    parser.add_argument("--play-s", type=float, default=3.0, help="seconds of playback")
    parser.add_argument("--repeat", type=int, default=2, help="load runs; the best is kept")
    parser.add_argument("--json", type=Path, help="write the numbers as JSON")
    args = parser.parse_args(argv)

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
    table.add_row("app: start (scan + load + first frame)", f"{app_start_s:.2f} s", "-", "-")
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
                    "play_frames_per_s": play_fps,
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
