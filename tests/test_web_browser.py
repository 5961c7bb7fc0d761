"""The web viewer in a real browser: Debian's chromium driven by playwright.

The shared OMOMO clip is retargeted (motion + quality report), given commands and contact
labels, a ghost (a shifted copy in a second root), a second clip (its first 90 frames)
and a garbage file. The test opens the viewer's URL in headless chromium (software
WebGL), waits for the client to connect and for viser's status label "Connected" (shown
in the control panel's title bar while the websocket is up, when the server sets no
label), checks the clip list, its error line, the quality table and the plots, switches
the clip and steps the timeline through the GUI, saves a screenshot, and proves that the
3D view draws the robot: a render with the robot differs from one without it.
"""

from __future__ import annotations

import dataclasses
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import OMOMO_CLIP

CHROMIUM = Path("/usr/bin/chromium")
CLIP = OMOMO_CLIP.stem
HEAD = f"{CLIP}_head"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not CHROMIUM.is_file(),
        reason=f"{CHROMIUM} is missing (Debian's chromium package drives the browser test)",
    ),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.time() + timeout_s
    while not predicate():
        if time.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)


def _write_commands(motion_path: Path, out: Path) -> None:
    """`<clip>.commands.npz` and `<clip>.contacts.npz` as `vaic commands` writes them."""
    try:
        from commands.stream import extract_commands, write_outputs
    except ImportError:  # the commands stage is not there: the documented keys by hand
        from hoidata.motion import RobotMotion

        m = RobotMotion.load(motion_path)
        t = m.num_frames
        vel = np.gradient(m.root_pos_w, 1.0 / m.fps, axis=0)
        np.savez(
            out / f"{CLIP}.commands.npz",
            fps=np.array(m.fps),
            v=np.stack([vel[:, 0], vel[:, 1], np.zeros(t)], axis=1),
            c=m.extras["object_handled"].astype(np.uint8),
            t_s=np.arange(t) / m.fps,
        )
        return
    write_outputs(extract_commands(motion_path), out, mcap=False, png=False)


@pytest.fixture(scope="module")
def roots(tmp_path_factory) -> tuple[Path, Path]:
    from hoidata.motion import RobotMotion
    from hoidata.readers import ClipOptions
    from hoidata.robot import RobotSource
    from retarget.batch import BatchJob, run_one
    from retarget.config import RetargetConfig

    base = tmp_path_factory.mktemp("viewer")
    gt, pred = base / "gt", base / "pred"
    outcome = run_one(BatchJob(OMOMO_CLIP, gt, ClipOptions(), RetargetConfig(), RobotSource()))
    assert outcome.status == "ok", outcome.error
    motion_path = gt / f"{CLIP}.npz"
    _write_commands(motion_path, gt)
    m = RobotMotion.load(motion_path)
    shift = np.array([0.0, 0.5, 0.0])
    qpos = m.qpos.copy()
    qpos[:, :3] += shift
    dataclasses.replace(
        m,
        qpos=qpos,
        body_pos_w=m.body_pos_w + shift,
        object_pos_w=m.object_pos_w + shift,
    ).save(pred / f"{CLIP}.npz")
    n = 90
    dataclasses.replace(
        m,
        qpos=m.qpos[:n],
        body_pos_w=m.body_pos_w[:n],
        body_quat_w=m.body_quat_w[:n],
        object_pos_w=m.object_pos_w[:n],
        object_quat_w=m.object_quat_w[:n],
        human_joint_pos_w=m.human_joint_pos_w[:n],
        extras={k: v[:n] for k, v in m.extras.items()},
    ).save(gt / f"{HEAD}.npz")
    shutil.copy(gt / f"{CLIP}.quality.json", gt / f"{HEAD}.quality.json")
    (gt / "broken_clip.npz").write_bytes(b"PK\x03\x04 half-written, not a zip")
    return gt, pred


def test_viewer_in_chromium(roots, tmp_path):
    from playwright.sync_api import sync_playwright

    from web.app import ViewerApp

    gt, pred = roots
    app = ViewerApp([gt, pred], host="127.0.0.1", port=_free_port(), test_mode=True, verbose=False)
    connected = threading.Event()
    pw = browser = None
    try:
        app.start()
        assert app.wait_loaded(120)
        app.server.on_client_connect(lambda client: connected.set())
        assert app.clip_names == [CLIP, HEAD]
        assert app.main.label == f"gt/{CLIP}.npz" and app.ghost.label == f"pred/{CLIP}.npz"

        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            args=[
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
            ],
        )
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.set_default_timeout(60_000)
        page.goto(app.url)
        assert connected.wait(60), "the browser did not connect to the viser server"
        page.get_by_text("Connected", exact=True).wait_for(state="visible")

        # The clip list (with its error line), the quality table and the plots are there.
        values = page.locator("input").evaluate_all("els => els.map(e => e.value)")
        assert CLIP in values and f"gt/{CLIP}.npz" in values and f"pred/{CLIP}.npz" in values
        page.get_by_text("broken_clip.npz", exact=False).first.wait_for(state="attached")
        page.locator("table", has_text="mean keypoint error (cm)").first.wait_for(state="attached")
        page.get_by_text("commands v", exact=True).first.wait_for(state="attached")
        _wait(lambda: page.locator(".uplot canvas").count() >= 3, 30, "three uPlot charts")
        assert page.get_by_text("object", exact=True).count() >= 1

        # Switch the clip through the dropdown.
        page.locator("input").filter(
            has=page.locator(f'xpath=self::*[@value="{CLIP}"]')
        ).first.click()
        page.get_by_role("option", name=HEAD, exact=True).click()
        _wait(lambda: app.entry is not None and app.entry.name == HEAD, 30, "the clip switch")
        assert app.main.num_frames == 90 and app.ghost is None

        # Step the timeline with the buttons.
        next_button = page.get_by_role("button", name="Next frame")
        next_button.click()
        _wait(lambda: app.frame == 1, 30, "frame 1")
        next_button.click()
        _wait(lambda: app.frame == 2, 30, "frame 2")
        page.get_by_text("frame 2 / 89", exact=False).first.wait_for(state="attached")
        page.get_by_role("button", name="Previous frame").click()
        _wait(lambda: app.frame == 1, 30, "frame 1 again")
        # The follow camera moves the browser's camera with the pelvis.
        client = next(iter(app.server.get_clients().values()))
        app.set_view(follow=True)
        app.set_frame(10)
        before = client.camera.look_at.copy()
        app.set_frame(80)
        moved = client.camera.look_at - before
        np.testing.assert_allclose(
            moved, app.main.pelvis_pos[80] - app.main.pelvis_pos[10], atol=1e-6
        )
        app.set_view(follow=False)
        app.set_frame(60)  # the robot holds the box
        page.get_by_text("frame 60 / 89", exact=False).first.wait_for(state="attached")

        time.sleep(1.0)  # let software WebGL draw the last update
        shot = tmp_path / "viewer.png"
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000

        # The 3D view drew something, and the robot is part of it.
        with_robot = client.get_render(height=360, width=480, timeout=60)
        assert with_robot.shape[:2] == (360, 480)
        colours = np.unique(with_robot.reshape(-1, with_robot.shape[-1]), axis=0)
        assert len(colours) > 50, "the render is (nearly) one colour"
        app.view.robot.set_visible(False)
        app.server.flush()
        time.sleep(0.5)
        without_robot = client.get_render(height=360, width=480, timeout=60)
        app.view.robot.set_visible(True, app.main.geom_visible)
        changed = np.abs(with_robot.astype(int) - without_robot.astype(int)).max(axis=-1) > 40
        assert changed.mean() > 0.003, f"the robot covers only {changed.mean():.4%} of the render"
        import imageio.v3 as iio

        iio.imwrite(tmp_path / "render.png", with_robot)
    finally:
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
        app.stop()


def test_html_replay_opens_without_a_server(roots, tmp_path):
    """The exported replay plays from a file:// URL: no viser server is running."""
    import imageio.v3 as iio
    from playwright.sync_api import sync_playwright

    from web.app import ViewerApp

    gt, pred = roots
    app = ViewerApp([gt, pred], test_mode=True, verbose=False, export_fps=10.0)
    app.select_clip(CLIP)  # never started: no server
    out = app.export_html(tmp_path / "replay.html")
    assert out.stat().st_size > 100_000
    pw = sync_playwright().start()
    try:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            args=[
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
            ],
        )
        page = browser.new_page(viewport={"width": 900, "height": 600})
        page.set_default_timeout(60_000)
        logs: list[str] = []
        page.on("console", lambda m: logs.append(m.text))
        page.goto(out.as_uri())
        _wait(lambda: any("Embedded data loaded" in m for m in logs), 60, "the embedded recording")
        time.sleep(3.0)  # a few seconds of playback
        shot = tmp_path / "replay.png"
        page.screenshot(path=str(shot))
        img = iio.imread(shot)[:500, :, :3]  # the 3D view above the playback bar
        colours = np.unique(img.reshape(-1, 3), axis=0)
        assert len(colours) > 50, "the replay drew (nearly) nothing"
        browser.close()
    finally:
        pw.stop()
