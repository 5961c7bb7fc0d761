"""`vaic eval run|table` end to end on the real retargeted OMOMO clip: results.json, the
per-episode motion files, determinism, suites that say what data is missing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from eval.metrics import METRIC_KEYS, episode_metrics
from hoidata.motion import RobotMotion
from vaic.cli import main

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def motions_dir(omomo_retarget, tmp_path_factory):
    """Two motions: the clip and a copy under another name (another seed, another unit)."""
    d = tmp_path_factory.mktemp("evalmotions")
    omomo_retarget.motion.save(d / "sub3_largebox_003.npz")
    shutil.copy(d / "sub3_largebox_003.npz", d / "sub3_largebox_003b.npz")
    return d


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("VAIC_CACHE", str(tmp_path_factory.getbasetemp() / "vaic-cache"))


def _run(args):
    return main(["eval", "run", "--no-progress", *args])


@pytest.fixture(scope="module")
def track_run(motions_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("evalrun") / "track"
    code = _run(["--policy", "track", "--motions", str(motions_dir), "--episodes", "2",
                 "--max-steps", "40", "--seed", "7", "--randomize", "--out", str(out)])  # fmt: skip
    assert code == 0
    return out


def test_results_json_rows_name_their_files_and_hold_every_metric(track_run, capsys):
    doc = json.loads((track_run / "results.json").read_text())
    assert doc["format"] == "vaic.eval_results" and doc["method"] == "track"
    assert doc["spec"]["episodes"] == 2 and doc["spec"]["seed"] == 7
    assert {"vaic", "torch", "mujoco", "numpy"} <= set(doc["versions"])
    rows = doc["episodes"]
    assert len(rows) == 4  # 2 motions x 2 episodes
    for r in rows:
        assert set(METRIC_KEYS) <= set(r) and isinstance(r["success"], bool)
        assert r["ended_by"] in ("fell", "object lost", "clip end", "step limit")
        assert 1 <= r["steps"] <= 40 and r["category"] == "largebox"
        assert all(r[k] is not None and r[k] >= 0 for k in METRIC_KEYS)
        roll = RobotMotion.load(track_run / r["rollout"])
        ref = RobotMotion.load(track_run / r["reference"])
        assert roll.fps == ref.fps == 50.0 and roll.num_frames == ref.num_frames == r["steps"] + 1
        assert roll.has_object and ref.has_object
        # both start in the same (reset) state: the reference's frame
        np.testing.assert_allclose(roll.qpos[0, :3], ref.qpos[0, :3], atol=2e-3)
        np.testing.assert_allclose(roll.object_pos_w[0], ref.object_pos_w[0], atol=1e-4)
        for k in ("root_lin_vel_w", "object_ang_vel_w", "command_v", "contact_phase"):
            assert k in roll.extras and len(roll.extras[k]) == roll.num_frames

        # the metrics recomputed from the two files (frames after the reset) are the row's
        def arrays(m):
            return {
                "root_pos_w": m.qpos[1:, :3],
                "root_quat_w": m.qpos[1:, 3:7],
                "root_lin_vel_w": m.extras["root_lin_vel_w"][1:],
                "root_ang_vel_w": m.extras["root_ang_vel_w"][1:],
                "object_pos_w": m.object_pos_w[1:],
                "object_quat_w": m.object_quat_w[1:],
                "object_lin_vel_w": m.extras["object_lin_vel_w"][1:],
                "object_ang_vel_w": m.extras["object_ang_vel_w"][1:],
            }

        again = episode_metrics(arrays(roll), arrays(ref))
        for k in METRIC_KEYS:
            assert again[k] == pytest.approx(r[k], rel=1e-4, abs=1e-5), k
    agg = doc["aggregates"]["all"]
    assert agg["episodes"] == 4 and agg["successes"] == sum(r["success"] for r in rows)
    e = [r["E_rpe"] for r in rows]
    assert agg["metrics"]["E_rpe"]["mean"] == pytest.approx(np.mean(e))
    assert agg["metrics"]["E_rpe"]["std"] == pytest.approx(np.std(e))
    # vaic info reads the episode files
    assert main(["info", str(track_run / rows[0]["rollout"]), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == rows[0]["steps"] + 1


def test_deterministic_for_a_seed_whatever_the_workers(track_run, motions_dir, tmp_path):
    out = tmp_path / "again"
    code = _run(["--policy", "track", "--motions", str(motions_dir), "--episodes", "2",
                 "--max-steps", "40", "--seed", "7", "--randomize", "--workers", "2", "--out", str(out)])  # fmt: skip
    assert code == 0
    a = json.loads((track_run / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert a["episodes"] == [dict(r) for r in b["episodes"]]
    assert a["aggregates"] == b["aggregates"]
    # another seed: other episodes (randomized dynamics)
    other = tmp_path / "seed8"
    assert _run(["--policy", "track", "--motions", str(motions_dir / "sub3_largebox_003.npz"),
                 "--episodes", "1", "--max-steps", "40", "--seed", "8", "--randomize",
                 "--out", str(other)]) == 0  # fmt: skip
    c = json.loads((other / "results.json").read_text())
    assert c["episodes"][0]["E_rpe"] != a["episodes"][0]["E_rpe"]


def test_table_marks_the_best_per_column(track_run, motions_dir, tmp_path, capsys):
    zero = tmp_path / "zero"
    assert _run(["--policy", "zero", "--motions", str(motions_dir / "sub3_largebox_003.npz"),
                 "--episodes", "1", "--max-steps", "40", "--out", str(zero)]) == 0  # fmt: skip
    capsys.readouterr()
    docs = [json.loads((p / "results.json").read_text()) for p in (track_run, zero)]
    for fmt in ("md", "latex", "html"):
        assert main(["eval", "table", str(track_run), str(zero), "--format", fmt]) == 0
        text = capsys.readouterr().out
        assert "track" in text and "zero" in text
    # md: the lower E_rpe mean is bold, the other not
    assert main(["eval", "table", str(track_run), str(zero / "results.json")]) == 0
    md = capsys.readouterr().out
    lines = {
        ln.split("|")[1].strip(): ln.split("|")[2:-1]
        for ln in md.splitlines()
        if ln.startswith("| ") and "Method" not in ln
    }
    rpe = {d["method"]: d["aggregates"]["all"]["metrics"]["E_rpe"] for d in docs}
    best = min(rpe, key=lambda k: round(rpe[k]["mean"], 2))
    worst = max(rpe, key=lambda k: round(rpe[k]["mean"], 2))
    assert lines[best][1].strip().startswith("**") and "^{±" in lines[best][1]
    if round(rpe[best]["mean"], 2) != round(rpe[worst]["mean"], 2):
        assert not lines[worst][1].strip().startswith("**")
    assert f"{rpe[best]['mean']:.2f}^{{±{rpe[best]['std']:.2f}}}" in lines[best][1]
    # bad input: a clear error, exit 2
    assert main(["eval", "table", str(tmp_path / "nope.json")]) == 2
    assert "nope.json" in capsys.readouterr().err


def test_suites_run_what_is_here_and_say_what_is_missing(motions_dir, tmp_path, capsys):
    out = tmp_path / "cart"
    assert _run(["--suite", "cart", "--policy", "track", "--motions", str(motions_dir), "--out", str(out)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "cart: missing data" in printed
    doc = json.loads((out / "results.json").read_text())
    assert doc["episodes"] == [] and doc["missing"][0]["category"] == "cart"
    grid = tmp_path / "grid"
    one = motions_dir / "sub3_largebox_003.npz"
    assert _run(["--suite", "box-carry", "--policy", "track", "--motions", str(one),
                 "--max-steps", "15", "--out", str(grid)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "small-near: missing data" in printed and "small-far: missing data" in printed
    doc = json.loads((grid / "results.json").read_text())
    assert {r["category"] for r in doc["episodes"]} == {"large-near", "large-far"}
    near = next(r for r in doc["episodes"] if r["category"] == "large-near")
    assert Path(near["motion"]).is_relative_to(grid / "inputs")
    assert main(["eval", "table", str(grid)]) == 0
    table = capsys.readouterr().out
    assert "| Method | small-near | small-far | large-near | large-far |" in table
    assert "| track | - | - | **" in table and "/1** |" in table
    assert "missing: small-near" in table


def test_bad_inputs_are_clear_errors(tmp_path, capsys):
    assert _run(["--motions", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "none" in capsys.readouterr().err
    assert (
        _run(["--motions", str(tmp_path), "--policy", "nonsense", "--out", str(tmp_path / "o")])
        == 2
    )
    assert _run(["--suite", "nope", "--motions", str(tmp_path), "--out", str(tmp_path / "o")]) == 2


@pytest.mark.skipif(
    not (REPO / "policy" / "files.py").is_file(),
    reason="policy/files.py (the ONNX policy loader of contract C2, issue 15) is not in this checkout",
)
def test_an_onnx_policy_file_is_evaluated(motions_dir, tmp_path):
    """A student-like ONNX policy (reads student + depth, outputs object_state): its
    prediction, the true object state and the depth it saw are recorded per sample."""
    import torch

    from policy.files import save_onnx_policy
    from sim.task import TaskConfig, TrackingEnv

    env = TrackingEnv(TaskConfig(motions=(motions_dir / "sub3_largebox_003.npz",)), 1)
    obs = env.get_observations()
    d, k = obs["student"].shape[1], obs["object_state"].shape[1]
    env.close()

    class Still(torch.nn.Module):
        def forward(self, student, depth):
            return student[:, :23] * 0.0, depth.flatten(1)[:, :k] * 0.0 + 0.5

    path = save_onnx_policy(
        Still(),
        tmp_path / "zero.onnx",
        obs_shapes={"student": (d,), "depth": (1, 36, 64)},
        num_actions=23,
        object_state_dim=k,
        kind="student",
        dynamo=False,
    )
    out = tmp_path / "onnx"
    assert _run(["--policy", str(path), "--motions", str(motions_dir / "sub3_largebox_003.npz"),
                 "--max-steps", "10", "--out", str(out)]) == 0  # fmt: skip
    doc = json.loads((out / "results.json").read_text())
    assert doc["method"] == "zero" and len(doc["episodes"]) == 1
    row = doc["episodes"][0]
    extras = RobotMotion.load(out / row["rollout"]).extras
    t = row["steps"] + 1
    hat, true, depth = extras["object_state_hat"], extras["object_state"], extras["depth_image"]
    assert hat.shape == (t, k) and np.isnan(hat[0]).all() and np.allclose(hat[1:], 0.5)
    assert true.shape == (t, k) and np.isfinite(true[: t - 1]).all()
    assert depth.shape == (t, 36, 64) and np.isfinite(depth[: t - 1]).all()
    valid = depth[: t - 1][depth[: t - 1] > 0]
    assert valid.size and valid.min() >= 0.1 - 1e-6 and valid.max() <= 3.0 + 1e-6
