"""The viewer's evaluation layer without a browser: s_obj_hat decoding against the task's own
encoding, the episode browser's grouping, the tables' formatting (eval's functions), and the
results database opened read-only."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hoidata.errors import VaicError


def test_decode_object_state_inverts_the_tasks_encoding():
    """object_state_b (sim.observations, torch) then decode_object_state gives the world
    pose back, for random root and object poses."""
    import torch

    from sim.observations import object_state_b
    from web.episode import decode_object_state

    rng = np.random.default_rng(0)
    n = 64

    def quats():
        q = rng.normal(size=(n, 4))
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    root_p, obj_p = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    root_q, obj_q = quats(), quats()
    vel = rng.normal(size=(n, 3))
    t = {k: torch.from_numpy(v) for k, v in dict(rp=root_p, rq=root_q, op=obj_p, oq=obj_q).items()}
    v = torch.from_numpy(vel)
    enc = object_state_b(t["rp"], t["rq"], t["op"], t["oq"], v, v).numpy()
    assert enc.shape == (n, 15)
    pos, quat = decode_object_state(enc, root_p, root_q)
    np.testing.assert_allclose(pos, obj_p, atol=1e-9)
    dots = np.abs((quat * obj_q).sum(-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    # a position-only state; too short a state
    pos3, q3 = decode_object_state(enc[:, :3], root_p, root_q)
    np.testing.assert_allclose(pos3, obj_p, atol=1e-9) and None
    assert q3 is None and decode_object_state(enc[:, :2], root_p, root_q) == (None, None)


def _doc(method: str, clips=("a", "b"), suite=None) -> dict:
    from eval.aggregate import aggregate_by_category
    from eval.metrics import METRIC_KEYS

    rows = []
    for i, clip in enumerate(clips):
        r = {"category": "largebox", "method": method, "clip": clip, "episode": 0,
             "success": i == 0, "ended_by": "clip end" if i == 0 else "fell", "steps": 10 + i,
             "duration_s": (10 + i) / 50, "failures": [] if i == 0 else ["fell"],
             "rollout": f"episodes/largebox/{clip}__e000.rollout.npz",
             "reference": f"episodes/largebox/{clip}__e000.npz"}  # fmt: skip
        r.update(
            {
                k: 0.1 * (j + 1) + 0.01 * i + (0.5 if method == "b" else 0)
                for j, k in enumerate(METRIC_KEYS)
            }
        )
        rows.append(r)
    return {"format": "vaic.eval_results", "method": method, "suite": suite, "episodes": rows,
            "aggregates": aggregate_by_category(rows)}  # fmt: skip


def _write(folder, doc):
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


def test_episode_index_groups_by_job_policy_suite_motion(tmp_path):
    from web.evaldata import load_runs

    a = _write(tmp_path / "run_a", _doc("a"))
    b = _write(tmp_path / "run_b", _doc("b", clips=("a",)))
    idx = load_runs([a, b])
    assert len(idx.episodes) == 3
    c = idx.choices()
    assert c["job"] == ["run_a", "run_b"] and c["policy"] == ["a"]
    assert c["suite"] == ["largebox"] and c["motion"] == ["a", "b"] and c["episode"] == ["0"]
    c = idx.choices(job="run_b")
    assert c["policy"] == ["b"] and c["motion"] == ["a"]
    ep = idx.find("run_a", "a", "largebox", "b", "0")
    assert ep.rollout == a.resolve() / "episodes/largebox/b__e000.rollout.npz"
    assert not ep.success and ep.ended_by == "fell"
    same = idx.same_motion(idx.find("run_a", "a", "largebox", "a", "0"))
    assert [e.policy for e in same] == ["b"]
    assert idx.same_motion(ep) == []
    with pytest.raises(VaicError):
        idx.find("run_a", "a", "largebox", "zzz", "0")
    with pytest.raises(VaicError, match="results"):
        load_runs([tmp_path])  # not an eval folder


def test_tables_are_eval_tables_text_with_names_and_units(tmp_path):
    from eval.table import metrics_table
    from web.tables import aggregate_markdown, episode_markdown

    da, db = _doc("a"), _doc("b")
    md = aggregate_markdown(da, [da, db])
    assert metrics_table([da, db], "md", "all", title="all") in md
    assert "E_rae m/s²" in md
    row = da["episodes"][1]
    ep = episode_markdown(row, [("b (run_b)", db["episodes"][1])])
    lines = ep.splitlines()
    assert lines[0] == "| | this | b (run_b) |"
    assert "| success | **yes** | **yes** |" not in lines and "| success | no | no |" in lines
    assert "| ended by | fell | fell |" in lines
    assert "| root position error E_rpe (m) | 0.11 | 0.61 |" in lines
    assert "| object linear acceleration error E_oae (m/s²) | 1.01 | 1.51 |" in lines
    assert "e-" not in ep


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    """A fresh results database: a SQLite file, or a database on the PostgreSQL server of
    the service's tests (VAIC_TEST_POSTGRES_URL; skipped where none is reachable)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'results.db'}"
        return
    from tests.test_service import _postgres_database

    url, drop = _postgres_database()
    yield url
    drop()


def _count_jobs(url: str) -> int:
    from sqlalchemy import text

    from eval.service.db import make_engine

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return int(conn.execute(text("SELECT COUNT(*) FROM jobs")).scalar_one())
    finally:
        engine.dispose()


def test_db_is_read_only_and_jobs_without_folders_show_aggregates(db_url):
    from sqlalchemy.orm import Session

    from eval.service.db import Job, Result, make_engine, migrate
    from web.evaldata import _readonly_engine, load_db_runs

    url = db_url
    engine = make_engine(url)
    migrate(engine)
    doc = _doc("track")
    with Session(engine) as s, s.begin():
        job = Job(kind="eval", spec={}, status="done", created_s=0.0, result={"out": None})
        s.add(job)
        s.flush()
        for cat, agg in doc["aggregates"].items():
            s.add(Result(job_id=job.id, policy="track", method="track", suite=None,
                         category=cat, episodes=agg["episodes"], success_rate=agg["SR"],
                         metrics=agg["metrics"], out=None, created_s=0.0))  # fmt: skip
        s.add(Job(kind="eval", spec={}, status="queued", created_s=0.0))
    engine.dispose()
    runs = load_db_runs(url)
    assert [r.job for r in runs] == ["job 1"] and runs[0].folder is None
    assert runs[0].doc["aggregates"]["all"]["SR"] == pytest.approx(0.5)
    from web.tables import aggregate_markdown

    assert "| track | **50.0%** |" in aggregate_markdown(runs[0].doc)
    ro = _readonly_engine(url)
    with pytest.raises(Exception, match="(?i)read.?only"), ro.connect() as conn:
        conn.exec_driver_sql("DELETE FROM jobs")
        conn.commit()
    ro.dispose()
    assert _count_jobs(url) == 2
    with pytest.raises(VaicError, match="no such database"):
        load_db_runs("sqlite:////nonexistent/missing.db")
    # the CLI: a clear error, no traceback, when nothing of the database can be shown
    from vaic.cli import main

    assert main(["view", "--db", url]) == 2
    assert main(["view", "--db", "not a url"]) == 2


def _episode_folder(tmp_path, depth: bool):
    """An eval folder whose one episode is the synthetic motion of test_web (a G1 and a box
    moving up), its rollout recording s_obj_hat (the box 5 cm off along x, in the
    `object_state_b` layout), v_t, c_t and, with `depth`, depth images."""
    import dataclasses

    import torch

    from eval.aggregate import aggregate_by_category
    from eval.metrics import METRIC_KEYS
    from sim.observations import object_state_b
    from tests.test_web import make_motion

    ref = dataclasses.replace(make_motion(frames=20, fps=50.0), extras={})
    n = ref.num_frames
    t = {k: torch.from_numpy(np.asarray(v, np.float64)) for k, v in dict(
        rp=ref.qpos[:, :3], rq=ref.qpos[:, 3:7], op=ref.object_pos_w + [0.05, 0, 0],
        oq=ref.object_quat_w).items()}  # fmt: skip
    zero = torch.zeros(n, 3, dtype=torch.float64)
    hat = object_state_b(t["rp"], t["rq"], t["op"], t["oq"], zero, zero).numpy()
    hat = np.concatenate([np.full((1, 15), np.nan), hat[:-1]])  # as eval records it
    extras = {
        "object_state_hat": hat,
        "command_v": np.tile([0.3, 0.0, 0.1], (n, 1)),
        "contact_phase": (np.arange(n) >= 8).astype(np.float64),
    }
    if depth:
        extras["depth_image"] = np.linspace(0.5, 3.0, n)[:, None, None, None] * np.ones(
            (n, 1, 36, 64)
        )
    folder = tmp_path / "run"
    ep = folder / "episodes" / "box"
    dataclasses.replace(ref, extras=extras).save(ep / "c__e000.rollout.npz")
    ref.save(ep / "c__e000.npz")
    row = {"category": "box", "method": "student", "clip": "c", "episode": 0, "success": True,
           "ended_by": "clip end", "steps": n - 1, "duration_s": (n - 1) / 50, "failures": [],
           "rollout": "episodes/box/c__e000.rollout.npz", "reference": "episodes/box/c__e000.npz",
           **{k: 0.0 for k in METRIC_KEYS}}  # fmt: skip
    doc = {"format": "vaic.eval_results", "method": "student", "episodes": [row],
           "aggregates": aggregate_by_category([row])}  # fmt: skip
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize("depth", [True, False])
def test_app_shows_an_episode_prediction_and_depth(tmp_path, depth):
    from web.app import ViewerApp
    from web.evaldata import load_runs

    folder = _episode_folder(tmp_path, depth)
    app = ViewerApp([folder], port=0, test_mode=True, verbose=False,
                    runs=load_runs([folder]), load_in_background=False)  # fmt: skip
    try:
        app.start()
        assert app.episode is not None and app.episode.clip == "c"
        s = app.series
        # the prediction is the box 5 cm off along x, one sample earlier (as recorded)
        np.testing.assert_allclose(
            s.hat_pos_w[:-1], app.ghost.motion.object_pos_w[:-1] + [0.05, 0, 0], atol=1e-9
        )
        assert np.isnan(s.hat_pos_w[-1]).all()
        titles = [p.title for p in app.plots]
        assert titles[0] == "object position: predicted vs true"
        assert "v_t commanded vs achieved" in titles
        pred = app._overlays[0]
        app.set_frame(7)
        np.testing.assert_allclose(pred.handle.points, s.hat_points_w[7])
        assert pred.handle.visible
        app.set_frame(app.num_frames - 1)  # no prediction for the last sample: hidden
        assert not pred.handle.visible
        panel = app.eval_panel
        if depth:
            assert panel.depth_image.visible
            app.set_frame(0)
            near = panel.depth_image.image.copy()
            app.set_frame(15)
            far = panel.depth_image.image
            assert near.shape == far.shape == (144, 256, 3) and near.mean() > far.mean()
        else:
            assert not panel.depth_image.visible
            assert "not recorded in this run" in panel.depth.content
        assert "| success | **yes** |" in panel.metrics.content
        assert "| **c** | 0 | yes | clip end | 19 | 0.00 | 0.00 |" in panel.listing.content
    finally:
        app.stop()


def test_view_cli_reads_an_eval_folder(tmp_path, capsys):
    """`vaic view EVAL_DIR` builds the episode browser's index from the folder (here with
    --export-html, which writes a replay of the first episode's clip and exits)."""
    from vaic.cli import main

    folder = _episode_folder(tmp_path, depth=False)
    out = tmp_path / "replay.html"
    assert main(["view", str(folder), "--export-html", str(out)]) == 0
    assert out.stat().st_size > 100_000
    (folder / "results.json").write_text("{not json")
    assert main(["view", str(folder)]) == 2
    assert "results.json" in capsys.readouterr().err
