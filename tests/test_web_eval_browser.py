"""`vaic view EVAL_DIR` in Debian's chromium (playwright): real `vaic eval run` folders on
the first second of the shared OMOMO clip, one of a tiny student-like ONNX policy (contract
C2: `actions` and an `object_state` output, so the rollout records s_obj_hat), one of the
builtin `track` policy.

The student's object_state is the (noisy) object state of the teacher observation plus a
fixed offset, in the task's `object_state_b` layout (root frame, 15 values): a prediction
close to, but visibly off, MuJoCo's truth. Its actions are zero.

The test opens the viewer, checks that vaic's controls arrive before the 3D scene and the
first plot within the budget `bench/viewer.py` measured (see docs/viewer.md), picks an
episode in the browser, sees both traces of the predicted-vs-true plot, moves the timeline
and sees the cursor and the 3D scene follow (a render changes; the predicted template points
are those of the frame), opens the comparison with the other policy, and checks the
tables: the aggregate is `vaic eval table`'s text, the episode's metrics have names, units
and two decimals.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_web_browser import CHROMIUM, _free_port, _wait

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"{CHROMIUM} is missing"),
]
STEPS = 50
"""Policy steps per episode (1 s at 50 Hz)."""
CONTROL_BUDGET_S = 40.0
PLOT_BUDGET_S = 90.0
"""First control / first plot within these many seconds of opening the page: the times the
issue measured before this work (software WebGL, a shared machine); bench/viewer.py
measures both precisely, before and after."""


def _teacher_object_slice(motion_path: Path) -> slice:
    """Where the task's teacher observation holds the object state (the env's layout)."""
    from sim.task import TaskConfig, TrackingEnv

    env = TrackingEnv(TaskConfig(motions=(motion_path,)), 1, seed=0)
    try:
        return env.observation_layout["teacher"]["object_state"]
    finally:
        env.close()


def _student_policy(path: Path, motion_path: Path) -> Path:
    import torch

    from policy.files import save_onnx_policy

    sl = _teacher_object_slice(motion_path)

    class Student(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.offset = torch.nn.Parameter(torch.tensor([0.05, -0.04, 0.03] + [0.0] * 12))

        def forward(self, teacher, h):
            return teacher[:, :23] * 0.0, h, teacher[:, sl.start : sl.stop] + self.offset

    from sim.task import TaskConfig, TrackingEnv

    env = TrackingEnv(TaskConfig(motions=(motion_path,)), 1, seed=0)
    teacher_dim = int(env.get_observations()["teacher"].shape[1])
    env.close()
    return save_onnx_policy(
        Student(),
        path,
        obs_shapes={"teacher": (teacher_dim,)},
        num_actions=23,
        # one recurrent state: policy.files' OnnxPolicy needs one (reported to the lead)
        state_shapes={"h": (1,)},
        object_state_dim=15,
        object_state_frame="pelvis",
        kind="student",
        dynamo=False,
    )


@pytest.fixture(scope="module")
def runs(omomo_retarget, tmp_path_factory) -> tuple[Path, Path]:
    from vaic.cli import main

    base = tmp_path_factory.mktemp("evalview")
    motions = base / "motions"
    omomo_retarget.motion.save(motions / "sub3_largebox_003.npz")
    policy = _student_policy(base / "student.onnx", motions / "sub3_largebox_003.npz")
    out = {}
    for name, pol in (("student", str(policy)), ("track", "track")):
        out[name] = base / name
        assert main(["eval", "run", "--no-progress", "--policy", pol, "--motions", str(motions),
                     "--max-steps", str(STEPS), "--out", str(out[name])]) == 0  # fmt: skip
    return out["student"], out["track"]


def test_episode_browser_in_chromium(runs, tmp_path, capsys):
    from playwright.sync_api import sync_playwright

    from vaic.cli import main
    from web.app import ViewerApp
    from web.evaldata import load_runs

    student, track = runs
    index = load_runs([student, track])
    assert [r.method for r in index.runs] == ["student", "track"]
    app = ViewerApp([student, track], port=_free_port(), test_mode=True, verbose=False, runs=index)
    connected = threading.Event()
    pw = browser = None
    try:
        app.start()
        app.server.on_client_connect(lambda client: connected.set())
        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM),
            args=["--headless=new", "--no-sandbox", "--disable-gpu"],
        )
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.set_default_timeout(90_000)
        t0 = time.perf_counter()
        page.goto(app.url)
        # vaic's controls first, within the budget; the first plot after them
        page.get_by_text("Compare with", exact=True).first.wait_for(state="visible")
        t_control = time.perf_counter() - t0
        page.locator(".uplot canvas").first.wait_for(state="attached")
        t_plot = time.perf_counter() - t0
        assert t_control < CONTROL_BUDGET_S and t_plot < PLOT_BUDGET_S, (t_control, t_plot)
        assert connected.wait(60)
        assert app.wait_loaded(120)
        assert app.episode is not None and app.episode.policy == "student"
        assert app.main.label.endswith("__e000.rollout.npz")
        assert app.ghost.label.endswith("__e000.npz")  # the reference as the ghost

        # pick the track policy's episode through the browser, then the student's again
        values = page.locator("input").evaluate_all("els => els.map(e => e.value)")
        assert "student" in values and "sub3_largebox_003" in values
        page.locator('input[value="student"]').first.click()
        page.get_by_role("option", name="track", exact=True).click()
        _wait(lambda: app.episode is not None and app.episode.policy == "track", 60, "track")
        page.get_by_text("s_obj_hat not recorded in this run", exact=False).first.wait_for(
            state="attached"
        )
        page.locator('input[value="track"]').first.click()
        page.get_by_role("option", name="student", exact=True).click()
        _wait(lambda: app.episode is not None and app.episode.policy == "student", 60, "student")

        # both traces of the predicted-vs-true plot, in the page and in its data
        for label in ("x true m", "x predicted m", "z true m", "z predicted m", "c_t"):
            page.get_by_text(label, exact=True).first.wait_for(state="attached")
        plot = app.plots[0]
        assert plot.title == "object position: predicted vs true"
        s = app.series
        true_x, pred_x = s.object_pos_w[:-1, 0], s.hat_pos_w[:-1, 0]
        assert np.isfinite(pred_x).all() and not np.allclose(true_x, pred_x, atol=1e-3)
        # the offset (0.05, -0.04, 0.03) in the root frame: close to the truth, not on it
        gap = np.linalg.norm(s.hat_pos_w[:-1] - s.object_pos_w[:-1], axis=-1)
        assert 0.03 < np.median(gap) < 0.12, np.median(gap)
        assert np.median(s.hat_ori_err_rad[:-1]) < 0.2

        # move the timeline: the cursor and the 3D scene follow
        client = next(iter(app.server.get_clients().values()))
        page.get_by_role("button", name="Next frame").click()
        # (the server's thread sets the frame, then poses the scene, then moves the cursors)
        _wait(lambda: app.frame == 1 and plot.cursor_s == pytest.approx(1 / 50), 30, "frame 1")
        app.set_frame(5)
        pred = next(o for o in app._overlays if type(o).__name__ == "PredictionOverlay")
        np.testing.assert_allclose(pred.handle.points, s.hat_points_w[5], atol=1e-6)
        page.get_by_text("frame 5 /", exact=False).first.wait_for(state="attached")
        time.sleep(1.0)
        before = client.get_render(height=240, width=320, timeout=90)
        last = app.main.num_frames - 2
        app.set_frame(last)
        assert plot.cursor_s == pytest.approx(last / 50)
        np.testing.assert_allclose(pred.handle.points, s.hat_points_w[last], atol=1e-6)
        page.get_by_text(f"frame {last} /", exact=False).first.wait_for(state="attached")
        time.sleep(1.0)
        after = client.get_render(height=240, width=320, timeout=90)
        changed = np.abs(before.astype(int) - after.astype(int)).max(axis=-1) > 40
        assert changed.mean() > 0.002, "the 3D view did not follow the timeline"

        # the comparison: the track policy's robot beside, one timeline, two columns
        page.locator('input[value="none"]').first.click()
        page.get_by_role("option", name=index.same_motion(app.episode)[0].key).click()

        def compared():
            with app._lock:  # the selection is complete
                return app.compare is not None and any(
                    type(o).__name__ == "CompareView" for o in app._overlays
                )

        _wait(compared, 60, "the comparison")
        assert app.compare.policy == "track"
        cv = next(o for o in app._overlays if type(o).__name__ == "CompareView")
        app.set_frame(10)
        k = cv.track.frame_at_time(10 / 50)
        np.testing.assert_allclose(cv.robot._last_pos, cv.track.geom_pos[k] + cv.offset, atol=1e-5)
        page.get_by_text("compared with", exact=False).first.wait_for(state="attached")
        page.locator("th", has_text="track (track)").first.wait_for(state="attached")

        # the tables: the aggregate is `vaic eval table`'s text; episode metrics readable
        capsys.readouterr()
        assert main(["eval", "table", str(student), str(track)]) == 0
        cli = capsys.readouterr().out
        rows = [
            ln for ln in cli.splitlines() if ln.startswith("| student") or ln.startswith("| track")
        ]
        assert len(rows) == 2
        for ln in rows:
            assert ln in app.eval_panel.aggregate.content
        page.locator("table", has_text="E_rpe").first.wait_for(state="attached")
        md = app.eval_panel.metrics.content
        assert "| root position error E_rpe (m) |" in md
        e_rpe = app.episode.row["E_rpe"]
        assert f"| root position error E_rpe (m) | {e_rpe:.2f} |" in md
        page.get_by_text("root position error E_rpe (m)", exact=True).first.wait_for(
            state="attached"
        )
        page.screenshot(path=str(tmp_path / "eval_view.png"))
    finally:
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
        app.stop()
