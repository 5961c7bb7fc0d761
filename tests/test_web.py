"""The web viewer, server side: catalog, pairing, refusal, scene poses, app lifecycle."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hoidata.errors import MotionError, VaicError
from hoidata.motion import RobotMotion
from hoidata.robot import RobotSource, load_robot
from web.catalog import Catalog, OutsideRootsError, clip_stem

CLIP = "sub9_box_001"


def make_motion(frames: int = 12, fps: float = 30.0, shift_y: float = 0.0) -> RobotMotion:
    """A small G1 motion (real body names and poses from MuJoCo) with a box and a skeleton."""
    import trimesh

    model, info = load_robot(RobotSource())
    data = mujoco.MjData(model)
    qpos = np.tile(model.qpos0, (frames, 1))
    qpos[:, 0] = np.linspace(0.0, 0.3, frames)
    qpos[:, 1] = shift_y
    qpos[:, 2] = 0.79
    qpos[:, 7 + 3] = np.linspace(0.0, 0.6, frames)  # bend a knee
    body_pos = np.empty((frames, model.nbody - 1, 3))
    body_quat = np.empty((frames, model.nbody - 1, 4))
    for t in range(frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        body_pos[t] = data.xpos[1:]
        body_quat[t] = data.xquat[1:]
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.3))
    obj_pos = np.zeros((frames, 3))
    obj_pos[:, 0] = 0.5
    obj_pos[:, 1] = shift_y
    obj_pos[:, 2] = np.linspace(0.15, 0.9, frames)
    human = np.zeros((frames, 3, 3))
    human[:, 0] = [0.0, shift_y, 1.0]
    human[:, 1] = [0.0, shift_y + 0.1, 0.9]
    human[:, 2] = [0.0, shift_y - 0.1, 0.9]
    return RobotMotion(
        fps=fps,
        qpos=qpos,
        joint_names=info.joint_names,
        body_names=info.body_names,
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        object_name="box",
        object_pos_w=obj_pos,
        object_quat_w=np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1)),
        object_mesh_vertices=np.asarray(box.vertices),
        object_mesh_faces=np.asarray(box.faces),
        human_joint_names=("Pelvis", "L_Hip", "R_Hip"),
        human_joint_pos_w=human,
        robot=RobotSource().identifier,
        source=f"{CLIP}.pt",
        extras={"hand_contact_weight": np.zeros((frames, 2))},
    )


@pytest.fixture(scope="module")
def motion() -> RobotMotion:
    return make_motion()


def _save_contacts(path: Path, body_names, contact: np.ndarray) -> None:
    """Contact labels in the commands stage's format (commands.contacts.save_contacts)."""
    from commands.contacts import ContactLabels, save_contacts

    t, n = contact.shape
    quat = np.zeros((t, n + 1, 4))
    quat[..., 0] = 1.0
    save_contacts(
        ContactLabels(
            fps=50.0,
            body_names=(*body_names, "box"),
            body_object_contact=contact,
            foot_floor_contact=np.zeros((t, 2), bool),
            hand_object_contact=np.zeros((t, 2), bool),
            state_pos_w=np.zeros((t, n + 1, 3)),
            state_quat_w=quat,
            state_lin_vel_w=np.zeros((t, n + 1, 3)),
            state_ang_vel_w=np.zeros((t, n + 1, 3)),
            thresholds={"body_object_m": 0.02, "foot_floor_m": 0.02, "distmax_m": 0.5},
            body_object_distance_m=np.where(contact, 0.0, 0.5),
            foot_floor_distance_m=np.zeros((t, 2)),
        ),
        path,
    )


@pytest.fixture
def tree(tmp_path: Path, motion: RobotMotion) -> dict[str, Path]:
    """roots: a/ (motion + sidecars + a garbage and a truncated npz), b/ (a ghost)."""
    a, b = tmp_path / "a", tmp_path / "b"
    motion.save(a / f"{CLIP}.npz")
    shifted = make_motion(shift_y=0.5)
    shifted.save(b / f"{CLIP}.npz")
    make_motion(frames=6).save(a / "other_clip_002.npz")
    (a / f"{CLIP}.quality.json").write_text(
        json.dumps({"clip": CLIP, "keypoint_error_mean_m": 0.0123, "num_frames": 12})
    )
    t = motion.num_frames
    np.savez(
        a / f"{CLIP}.commands.npz",
        fps=np.array(50.0),
        v=np.stack([np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)], axis=1),
        c=(np.arange(20) > 10).astype(np.uint8),
        t_s=np.arange(20) / 50.0,
    )
    contact = np.zeros((20, len(motion.body_names)), dtype=bool)
    contact[10:, motion.body_names.index("left_wrist_yaw_link")] = True
    _save_contacts(a / f"{CLIP}.contacts.npz", motion.body_names, contact)
    (a / "garbage.npz").write_bytes(b"this is not a zip file at all")
    full = (a / f"{CLIP}.npz").read_bytes()
    (a / "truncated_003.npz").write_bytes(full[: len(full) // 2])
    (a / ".sub9_box_001.npz.abc.tmp.npz").write_bytes(full[:100])  # an atomic write in flight
    np.savez(a / "notes.npz", x=np.arange(3))  # another kind of npz: skipped
    assert t == 12
    return {"a": a, "b": b, "root": tmp_path}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- catalog -----------------------------------------------------------------------------
def test_clip_stem():
    assert clip_stem("sub3_largebox_003.npz") == "sub3_largebox_003"
    assert clip_stem("sub3_largebox_003.pred.npz") == "sub3_largebox_003"
    assert clip_stem("x.quality.json") == "x"


def test_catalog_lists_clips_pairs_ghosts_and_reports_errors(tree):
    cat = Catalog([tree["a"], tree["b"]])
    scan = cat.scan()
    assert scan.clip_names == ["other_clip_002", CLIP]
    entry = scan.clips[CLIP]
    assert [t.label for t in entry.tracks] == [f"a/{CLIP}.npz", f"b/{CLIP}.npz"]
    assert entry.primary.num_frames == 12 and entry.primary.fps == 30.0
    assert len(entry.ghosts) == 1 and scan.clips["other_clip_002"].ghosts == ()
    lines = [e.line() for e in scan.errors]
    assert len(lines) == 2, lines
    assert any(line.startswith("a/garbage.npz: not a readable .npz") for line in lines)
    assert any(line.startswith("a/truncated_003.npz: not a readable .npz") for line in lines)
    assert [p.name for p in scan.skipped] == ["notes.npz"]
    # Sidecars: found beside the main track; the ghost has none of its own.
    assert scan.sidecar(entry.primary, "quality").name == f"{CLIP}.quality.json"
    assert scan.sidecar(entry.primary, "commands").name == f"{CLIP}.commands.npz"
    assert scan.own_sidecar(entry.ghosts[0], "contacts") is None
    assert scan.sidecar(entry.ghosts[0], "contacts").parent == tree["a"].resolve()


def test_ghost_by_name_in_the_same_folder(tree, motion):
    motion.save(tree["a"] / f"{CLIP}.pred.npz")
    scan = Catalog([tree["a"]]).scan()
    labels = [t.label for t in scan.clips[CLIP].tracks]
    assert labels == [f"a/{CLIP}.npz", f"a/{CLIP}.pred.npz"]


def test_rescan_sees_new_files_and_load_errors(tree, motion):
    cat = Catalog([tree["a"]])
    assert "new_clip_004" not in cat.scan().clips
    motion.save(tree["a"] / "new_clip_004.npz")
    assert "new_clip_004" in cat.scan().clips
    # A file whose header is fine but whose arrays are bad: an error line once loaded.
    bad = tree["a"] / "badshape_005.npz"
    arrays = dict(np.load(tree["a"] / f"{CLIP}.npz"))
    arrays["body_pos_w"] = arrays["body_pos_w"][:, :3]
    np.savez(bad, **arrays)
    assert "badshape_005" in cat.scan().clips
    with pytest.raises(MotionError):
        cat.load_motion(bad)
    scan = cat.scan()
    assert "badshape_005" not in scan.clips
    assert any(e.label == "a/badshape_005.npz" and "body_pos_w" in e.message for e in scan.errors)


def test_catalog_refuses_paths_outside_the_roots(tree, tmp_path):
    cat = Catalog([tree["a"]])
    secret = tmp_path / "secret.txt"
    secret.write_text("do not serve")
    assert cat.check_path(tree["a"] / f"{CLIP}.npz") == (tree["a"] / f"{CLIP}.npz").resolve()
    for bad in (
        secret,
        tree["a"] / ".." / "secret.txt",
        tree["b"] / f"{CLIP}.npz",
        Path("/etc/passwd"),
        tree["a"] / ".." / ".." / "etc" / "passwd",
    ):
        with pytest.raises(OutsideRootsError):
            cat.check_path(bad)
        with pytest.raises(ValueError):
            cat.read_bytes(bad)
        with pytest.raises(VaicError):
            cat.load_motion(bad)
    # A symlink inside the root that points outside is refused, and listed as an error.
    link = tree["a"] / "link_006.npz"
    os.symlink(tree["b"] / f"{CLIP}.npz", link)
    os.symlink(secret, tree["a"] / "secret_link.quality.json")
    with pytest.raises(OutsideRootsError):
        cat.check_path(link)
    with pytest.raises(OutsideRootsError):
        cat.read_bytes(tree["a"] / "secret_link.quality.json")
    scan = cat.scan()
    assert "link_006" not in scan.clips
    refused = {e.label for e in scan.errors if "outside the roots" in e.message}
    assert refused == {"a/link_006.npz", "a/secret_link.quality.json"}
    # A symlink to a folder outside is not followed.
    os.symlink(tree["b"], tree["a"] / "linked_dir")
    assert f"{CLIP}" in cat.scan().clips
    assert all("linked_dir" not in str(t.path) for t in cat.scan().clips[CLIP].tracks)
    # A symlink that stays inside the roots is fine.
    os.symlink(tree["a"] / f"{CLIP}.npz", tree["a"] / "alias_007.npz")
    assert "alias_007" in cat.scan().clips


def test_file_root_admits_its_sidecars_only(tree):
    cat = Catalog([tree["a"] / f"{CLIP}.npz"])
    scan = cat.scan()
    assert scan.clip_names == [CLIP]
    assert cat.check_path(tree["a"] / f"{CLIP}.quality.json")
    with pytest.raises(OutsideRootsError):
        cat.check_path(tree["a"] / "other_clip_002.npz")


def test_catalog_needs_existing_roots(tmp_path):
    with pytest.raises(VaicError, match="not found"):
        Catalog([tmp_path / "missing"])
    with pytest.raises(VaicError):
        Catalog([])


# -- scene -------------------------------------------------------------------------------
def test_geom_world_poses_match_mujoco(motion):
    from web.geoms import robot_visual_geoms
    from web.track import build_track

    geoms = robot_visual_geoms()
    assert len(geoms) > 20 and all(len(g.faces) for g in geoms)
    track = build_track(motion, geoms)
    model, _ = load_robot(RobotSource())
    data = mujoco.MjData(model)
    vis = [
        g
        for g in range(model.ngeom)
        if not model.geom_contype[g] and not model.geom_conaffinity[g] and model.geom_bodyid[g]
    ]
    assert len(vis) == len(geoms)
    for t in (0, 7):
        data.qpos[:] = motion.qpos[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(track.geom_pos[t], data.geom_xpos[vis], atol=1e-5)
        for k, g in enumerate(vis):
            q = np.empty(4)
            mujoco.mju_mat2Quat(q, data.geom_xmat[g])
            assert abs(abs(np.dot(q, track.geom_quat[t, k])) - 1.0) < 1e-5
    assert track.geom_visible.all()


def test_track_contacts_from_labels_at_their_rate(tree):
    from web.geoms import robot_visual_geoms
    from web.sidecars import read_contacts
    from web.track import build_track

    geoms = robot_visual_geoms()
    motion = RobotMotion.load(tree["a"] / f"{CLIP}.npz")
    contacts = read_contacts(tree["a"] / f"{CLIP}.contacts.npz")
    track = build_track(motion, geoms, contacts=contacts, contacts_name="x")
    wrist = [i for i, g in enumerate(geoms) if g.body == "left_wrist_yaw_link"]
    assert wrist
    # Labels at 50 fps switch on at label frame 10 = 0.2 s = motion frame 6 at 30 fps.
    assert not track.geom_contact[5, wrist].any() and track.geom_contact[6:, wrist].all()
    assert track.geom_contact.sum(axis=1)[:6].sum() == 0
    # Without labels: the motion's hand_contact_weight (all zero here).
    plain = build_track(motion, geoms)
    assert plain.geom_contact is not None and not plain.geom_contact.any()
    assert "hand_contact_weight" in plain.contact_source


def test_skeleton_bones():
    from web.skeleton import skeleton_bones

    names = ("Pelvis", "L_Hip", "L_Knee", "R_Hip", "L_Wrist", "L_Index1", "L_Index2", "Extra")
    pos = np.arange(len(names) * 3, dtype=float).reshape(-1, 3)
    bones = {tuple(b) for b in skeleton_bones(names, pos).tolist()}
    assert {(1, 0), (2, 1), (3, 0), (5, 4), (6, 5)} <= bones
    assert len(bones) == len(names) - 1  # a tree: every joint connected


def test_cursor_plot_data_has_a_vertical_cursor():
    from web.plots import CursorPlot

    class Gui:
        def add_uplot(self, data, **kwargs):
            self.data, self.kwargs = data, kwargs
            return self

    gui = Gui()
    t = np.linspace(0.0, 10.0, 5000)
    plot = CursorPlot(gui, "p", t, [np.sin(t)], [{"label": "sin"}])
    x, y, cursor = gui.data
    assert len(x) <= 803 and np.all(np.diff(x) >= 0)
    plot.set_cursor(4.2)
    x, y, cursor = plot.handle.data
    i = np.flatnonzero(cursor > 0)
    assert len(i) == 1 and x[i[0]] == 4.2 and x[i[0] - 1] == 4.2 and x[i[0] + 1] == 4.2
    assert abs(y[i[0]] - np.sin(4.2)) < 1e-3


def test_quality_markdown():
    """Human-readable names with units, values rounded as `vaic retarget`'s table prints
    them (cm, %), never raw keys or numbers like 3.33e-16."""
    from web.tables import quality_markdown

    main = {
        "clip": "c",
        "ground_penetration_max_m": 3.33e-16,
        "foot_drag_share": 0.123456,
        "keypoint_error_mean_m": 0.0412,
        "joint_limit_violation_frames": 3,
        "contact_kept": None,
        "some_new_length_m": 0.5,
    }
    md = quality_markdown(main, {"ground_penetration_max_m": 0.0123})
    lines = md.splitlines()
    assert lines[0] == "| quality | main | ghost |"
    assert "| deepest floor penetration (cm) | 0.00 | 1.23 |" in lines
    assert "| foot drag (near-floor frames) (%) | 12.3 | - |" in lines
    assert "| mean keypoint error (cm) | 4.1 | - |" in lines
    assert "| frames past a joint limit | 3 | - |" in lines
    assert "| contact kept (contact frames) (%) | - | - |" in lines
    assert "| some new length (cm) | 50.00 | - |" in lines
    assert "e-" not in md and "_m " not in md and "clip" not in md
    assert "No quality report" in quality_markdown(None)


# -- the app -----------------------------------------------------------------------------
def test_viewer_app_starts_selects_and_stops(tree, tmp_path):
    from web.app import ViewerApp

    port = free_port()
    app = ViewerApp(
        [tree["a"], tree["b"]],
        host="127.0.0.1",
        port=port,
        test_mode=True,
        verbose=False,
        export_dir=tmp_path / "exports",
    )
    try:
        app.start()
        assert app.wait_loaded(120)
        assert app.server.get_port() == port and app.url == f"http://127.0.0.1:{port}"
        assert app.clip_names == ["other_clip_002", CLIP]
        assert len(app.catalog_errors) == 2
        assert "garbage.npz" in app.gui_catalog.content
        app.select_clip(CLIP)
        assert app.main.label == f"a/{CLIP}.npz" and app.ghost.label == f"b/{CLIP}.npz"
        assert app.gui_clip.value == CLIP and app.gui_ghost.value == f"b/{CLIP}.npz"
        assert "mean keypoint error (cm) | 1.2 |" in app.gui_quality.content
        assert [p.title for p in app.plots] == ["commands v", "contact phase c", "object"]
        assert app.set_frame(9) == 9 and app.gui_frame.value == 9
        assert app.step(-2) == 7 and app.step(100) == 11
        assert "left_wrist_yaw_link" in app.view.touching_bodies()
        assert abs(app.plots[0].cursor_s - 11 / 30) < 1e-9
        # Ghost off, then back; no ghost for a clip without one.
        app.select_clip(CLIP, ghost=None)
        assert app.ghost is None and not app.view.ghost_robot.handles[0].visible
        app.select_clip("other_clip_002")
        assert app.ghost is None and app.num_frames == 6
        assert "No commands file" in app.plots[0].title
        with pytest.raises(VaicError):
            app.select_clip("no_such_clip")
        # The garbage file is listed, never selectable; a load error does not crash.
        app.set_view(overlay=True, skeleton=False)
        assert app.view.options.overlay_skeleton and not app.view.options.show_skeleton
        # Download: a zip of the motion and its sidecars.
        app.select_clip(CLIP)
        name, content = app.clip_archive()
        import io
        import zipfile

        assert name == f"{CLIP}.zip"
        assert sorted(zipfile.ZipFile(io.BytesIO(content)).namelist()) == sorted(
            [f"{CLIP}.npz", f"{CLIP}.quality.json", f"{CLIP}.commands.npz", f"{CLIP}.contacts.npz"]
        )
        # Playback advances on the wall clock.
        app.set_speed(4.0)
        app.play()
        import time

        deadline = time.time() + 5.0
        while app.frame == 0 and time.time() < deadline:
            time.sleep(0.02)
        assert app.frame > 0
        app.pause()
        assert not app.playing
        # Rescan reloads the shown clip when one of its files changed; the frame stays.
        app.set_frame(5)
        (tree["a"] / f"{CLIP}.quality.json").write_text(json.dumps({"new_metric_m": 0.5}))
        app.refresh()
        assert "new metric (cm) | 50.00" in app.gui_quality.content and app.frame == 5
        # A new file shows after a rescan.
        make_motion(frames=4).save(tree["a"] / "late_clip_008.npz")
        assert "late_clip_008" not in app.clip_names
        app.rescan()
        assert "late_clip_008" in app.clip_names and "late_clip_008" in app.gui_clip.options
    finally:
        app.stop()
    assert app._server is None
    with socket.socket() as s:  # the port is free again
        s.bind(("127.0.0.1", port))


def test_export_html_is_standalone(tree, tmp_path):
    from web.app import ViewerApp

    app = ViewerApp([tree["a"], tree["b"]], test_mode=True, verbose=False)
    app.select_clip(CLIP)  # no server needed
    out = app.export_html(tmp_path / "replay.html")
    html = out.read_text()
    assert html.startswith("<!") and "window.__VISER_EMBED_DATA__=" in html
    assert "<script" in html and len(html) > 1_000_000
    assert not list(tmp_path.glob(".replay.html.*"))  # written atomically


def test_view_cli_dataclass_and_export(tree, tmp_path, capsys):
    import tyro

    from vaic.view_cli import ViewCommand, run_view

    cmd = tyro.cli(ViewCommand, args=[str(tree["a"]), "--port", "0", "--test-mode"])
    assert cmd.host == "127.0.0.1" and cmd.port == 0 and cmd.test_mode
    assert cmd.paths == (str(tree["a"]),)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.port = 1  # type: ignore[misc]
    out = tmp_path / "cli.html"
    code = run_view(dataclasses.replace(cmd, export_html=out, clip="other_clip_002"))
    assert code == 0 and out.is_file()
    with pytest.raises(VaicError):
        run_view(ViewCommand(paths=(str(tmp_path / "nothing_here"),)))
    # A folder as --export-html: a one-line error naming it, not an IsADirectoryError.
    with pytest.raises(VaicError, match="is a folder") as info:
        run_view(dataclasses.replace(cmd, export_html=tmp_path))
    assert str(tmp_path) in str(info.value)
    assert not list(tmp_path.parent.glob(f".{tmp_path.name}.*"))
    # Export settings are checked before serving, by their option names.
    with pytest.raises(VaicError, match="--export-fps"):
        run_view(dataclasses.replace(cmd, export_fps=0.0))
    with pytest.raises(VaicError, match="--export-max-frames"):
        run_view(dataclasses.replace(cmd, export_max_frames=0))


def test_reads_the_files_of_vaic_commands(tmp_path, motion):
    """The viewer reads `<clip>.commands.npz` / `<clip>.contacts.npz` as `vaic commands`
    writes them (in a separate output folder given as a second root)."""
    stream = pytest.importorskip("commands.stream", reason="the commands stage is not there")
    from web.app import ViewerApp

    motion.save(tmp_path / "motions" / f"{CLIP}.npz")
    cmds = stream.extract_commands(tmp_path / "motions" / f"{CLIP}.npz")
    stream.write_outputs(cmds, tmp_path / "commands", mcap=False, png=False)
    app = ViewerApp([tmp_path / "motions", tmp_path / "commands"], verbose=False)
    track = app.select_clip(CLIP)
    assert track.commands is not None and track.commands["v"].shape[1] == 3
    assert float(track.commands["fps"]) == 50.0
    assert track.geom_contact is not None and track.contact_source.endswith(".contacts.npz")


def test_bench_viewer_runs_small(tmp_path, motion):
    import sys

    from tests.conftest import REPO

    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import bench.viewer as bench_viewer

    motion.save(tmp_path / "m.npz")
    out = tmp_path / "bench.json"
    args = [str(tmp_path / "m.npz"), "--frames", "400", "--updates", "30", "--play-s", "0.3"]
    assert bench_viewer.main([*args, "--repeat", "1", "--json", str(out)]) == 0
    numbers = json.loads(out.read_text())
    assert numbers["frames"] == 400 and numbers["update_robot_vaic_ms"] > 0


class _FakeHandle:
    def __init__(self, name, color, visible):
        self.name, self.color, self.visible = name, color, visible
        self.position = self.wxyz = None
        self.poses = 0

    def __setattr__(self, key, value):
        if key == "position" and value is not None:
            object.__setattr__(self, "poses", self.poses + 1)
        object.__setattr__(self, key, value)

    def remove(self):
        pass


class _FakeScene:
    def __init__(self):
        self.nodes = {}

    def add_mesh_simple(self, name, vertices, faces, *, color, visible=True, **kwargs):
        self.nodes[name] = _FakeHandle(name, color, visible)
        return self.nodes[name]


@pytest.mark.parametrize("mode", ["color", "swap"])
def test_robot_drawing_contacts_and_skipped_poses(mode):
    from web.drawing import CONTACT_RGB, RobotDrawing
    from web.geoms import robot_visual_geoms

    geoms = robot_visual_geoms()[:3]
    scene = _FakeScene()
    robot = RobotDrawing(scene, "/robot", geoms, contact_mode=mode)
    pos = np.zeros((3, 3))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    robot.update(pos, quat, None)
    assert [h.poses for h in robot.handles] == [1, 1, 1]
    robot.update(pos, quat, None)  # unchanged: nothing sent
    assert [h.poses for h in robot.handles] == [1, 1, 1]
    pos2 = pos.copy()
    pos2[1] = [0.1, 0.0, 0.0]
    touch = np.array([False, False, True])
    robot.update(pos2, quat, touch)
    if mode == "color":
        assert robot.handles[2].color == CONTACT_RGB and robot.handles[0].color != CONTACT_RGB
        assert [h.poses for h in robot.handles] == [1, 2, 1]
    else:  # the contact copy is shown instead, posed first; colours never change
        assert robot.handles[2].color != CONTACT_RGB
        assert not robot.handles[2].visible and robot.contact_handles[2].visible
        assert robot.contact_handles[2].position == pos2[2].tolist()
        assert not robot.contact_handles[0].visible and robot.handles[0].visible
    robot.update(pos2, quat, None)
    assert all(h.color != CONTACT_RGB for h in robot.handles)
    if mode == "swap":
        assert robot.handles[2].visible and not robot.contact_handles[2].visible
