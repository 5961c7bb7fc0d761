"""The GMR-style baseline of bench/retarget.py on the first 30 frames of the shared clip."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow

FRAMES = 30


@pytest.fixture(scope="module")
def bench():
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import bench.retarget as module

    return module


@pytest.fixture(scope="module")
def short_clip(omomo_clip):
    objects = tuple(
        dataclasses.replace(o, pos_w=o.pos_w[:FRAMES], quat_wxyz=o.quat_wxyz[:FRAMES])
        for o in omomo_clip.objects
    )
    return omomo_clip.replace(joint_pos_w=omomo_clip.joint_pos_w[:FRAMES], objects=objects)


def test_baseline_on_30_frames(bench, short_clip):
    from retarget.quality import compute_quality, human_wrist_object_distance

    result = bench.retarget_baseline(short_clip)
    motion, scene = result.motion, result.scene
    assert motion.num_frames == FRAMES
    assert motion.qpos.shape == (FRAMES, scene.model.nq)
    assert np.all(np.isfinite(motion.qpos))
    lo, hi = scene.robot.joint_range[:, 0], scene.robot.joint_range[:, 1]
    assert np.all(motion.joint_pos >= lo - 1e-6) and np.all(motion.joint_pos <= hi + 1e-6)
    assert motion.object_pos_w is not None
    np.testing.assert_array_equal(motion.object_pos_w, result.targets.object_pos_w)
    assert result.iterations.shape == (FRAMES,)
    assert np.all((result.iterations >= 1) & (result.iterations <= 8 * bench.BASELINE_ITERATIONS))
    assert set(result.timings) == {"scene_s", "targets_s", "solve_s", "post_s"}
    # The keypoints are tracked: a few centimetres at most on average.
    assert np.nanmean(result.keypoint_error_m) < 0.1

    report = compute_quality(
        scene,
        motion,
        human_wrist_dist_m=human_wrist_object_distance(short_clip),
        keypoint_error_m=result.keypoint_error_m,
    )
    assert report.num_frames == FRAMES
    assert report.joint_limit_violation_frames == 0
    for field in dataclasses.fields(report):
        value = getattr(report, field.name)
        if field.name == "contact_kept" and value is not None and math.isnan(value):
            continue  # no contact frames in the window
        if field.name in (
            "terrain_penetration_max_m",
            "foot_edge_share",
            "terrain_contact_kept",
            "terrain_contact_frames",
        ):
            assert value is None, field.name  # no terrain given
            continue
        assert value is not None, field.name
        if isinstance(value, dict):  # per joint (torques)
            assert all(math.isfinite(v) for v in value.values()), field.name
            continue
        assert math.isfinite(value), field.name


def test_verdicts_and_json(bench, short_clip):
    """The target table's verdicts and the JSON dump, on fabricated timings."""
    from retarget.quality import compute_quality

    result = bench.retarget_baseline(short_clip, iterations=5)
    report = compute_quality(result.scene, result.motion)
    fast = bench.MethodBench(
        bench.BATCH, FRAMES, [{"core_s": 0.05, "wall_s": 1.0, "solve_s": 0.04}], report
    )
    slow = bench.MethodBench(
        bench.BASELINE, FRAMES, [{"core_s": 1.0, "wall_s": 2.0, "solve_s": 1.0}], report
    )
    benches = [fast, slow]
    assert bench.speedup(benches, fast) == pytest.approx(20.0)
    verdicts = bench.target_verdicts(benches, fast)
    assert verdicts["fps"] is True  # 600 frames/s
    assert verdicts["speedup"] is True
    assert verdicts["contact_kept"] is None  # no human wrist distances given
    dumped = bench.to_json([("clip", benches)], 1, "cpu 0")
    assert dumped["clips"][0]["methods"][bench.BATCH]["frames_per_s"] == pytest.approx(600.0)


# -- bench/sim.py ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_bench():
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import bench.sim as module

    return module


def test_sim_bench_rows(sim_bench, monkeypatch):
    """Every row of bench/sim.py on 2 envs and a few steps; the bare loops replay the same
    trajectories (same final state) and the percentages are of the matching bare loop."""
    monkeypatch.setattr(sim_bench, "MIN_ENV_STEPS", 0)
    rows = sim_bench.bench(
        (2,), steps=4, repeat=1, threads=2, task_steps=3, compile=False, log=lambda _: None
    )
    whats = [r["what"] for r in rows]
    assert whats == [
        sim_bench.BARE,
        sim_bench.OURS,
        f"{sim_bench.OURS}, 2 threads",
        sim_bench.DEPTH,
        sim_bench.TASK_BARE,
        sim_bench.TASK,
        sim_bench.TASK_DEPTH,
    ]
    by = {r["what"]: r for r in rows}
    assert by[sim_bench.OURS]["same_final_state"] is True
    assert by[sim_bench.TASK_BARE]["same_final_state"] is True
    for r in rows:
        assert r["envs"] == 2 and r["steps_per_s"] > 0
    assert by[sim_bench.BARE]["pct_of_bare"] == pytest.approx(100.0)
    assert by[sim_bench.TASK_BARE]["pct_of_bare"] == pytest.approx(100.0)
    task = by[sim_bench.TASK]
    assert task["pct_of_bare"] == pytest.approx(
        100.0 * task["steps_per_s"] / by[sim_bench.TASK_BARE]["steps_per_s"]
    )
    sim_bench.print_table(rows)


def test_sim_bench_main_json(sim_bench, tmp_path):
    out = tmp_path / "sim.json"
    args = ["--envs", "1", "--steps", "3", "--repeat", "1", "--no-task", "--no-depth"]
    code = sim_bench.main(args + ["--json", str(out)])
    data = json.loads(out.read_text())
    assert [r["what"] for r in data["rows"]] == [sim_bench.BARE, sim_bench.OURS]
    assert code == (0 if data["target_met"] else 1)
    assert data["target_met"] == sim_bench.verdict(data["rows"])
    fake = [{"what": sim_bench.OURS, "pct_of_bare": 69.0}]
    assert sim_bench.verdict(fake) is False
    assert sim_bench.verdict([{"what": sim_bench.OURS, "pct_of_bare": 70.0}]) is True


def test_same_targets_baseline_on_30_frames(bench, short_clip):
    """The per-frame mink IK on our own tasks: joint limits kept, converged within its
    cap in most frames, and its position targets reached about as closely as the GMR-style
    baseline reaches its keypoints."""
    result = bench.retarget_same_targets_baseline(short_clip)
    motion, scene = result.motion, result.scene
    assert motion.qpos.shape == (FRAMES, scene.model.nq)
    lo, hi = scene.robot.joint_range[:, 0], scene.robot.joint_range[:, 1]
    assert np.all(motion.joint_pos >= lo - 1e-6) and np.all(motion.joint_pos <= hi + 1e-6)
    np.testing.assert_array_equal(motion.object_pos_w, result.targets.object_pos_w)
    assert {"left_hand_b", "right_hand_a", "left_foot"} <= set(result.keypoint_names)
    assert result.keypoint_error_m.shape == (FRAMES, len(result.keypoint_names))
    assert np.mean(result.iterations[1:] < bench.FULL_ITERATIONS) >= 0.8
    assert np.nanmean(result.keypoint_error_m) < 0.1
    keypoints = bench.retarget_baseline(
        short_clip, iterations=bench.FULL_ITERATIONS, tolerance=bench.FULL_TOLERANCE
    )
    shared = [n for n in keypoints.keypoint_names if n in result.keypoint_names]
    ours = [result.keypoint_names.index(n) for n in shared]
    theirs = [keypoints.keypoint_names.index(n) for n in shared]
    assert (
        np.nanmean(result.keypoint_error_m[:, ours])
        < 2.0 * np.nanmean(keypoints.keypoint_error_m[:, theirs]) + 0.01
    )


def test_the_whole_process_batch_gives_each_clip_its_own_mesh(bench, omomo_clip, tmp_path):
    """write_batch names mesh files by content: clip 6 is the mirror image of the mirror
    image, whose box is the original one again (it once got the mirrored box)."""
    from hoidata.readers import load_clip

    variants = bench.batch_variants(omomo_clip, 8)
    paths = bench.write_batch(omomo_clip, tmp_path, 8)
    assert "largebox_006" in paths[6].name and "largeboxmirror_001" in paths[1].name
    assert sorted(p.name for p in tmp_path.glob("*.obj")) == ["largebox.obj", "largeboxmirror.obj"]
    for variant, path in zip(variants, paths, strict=True):
        written = load_clip(path).object
        np.testing.assert_allclose(written.mesh_vertices, variant.object.mesh_vertices, atol=1e-6)
        np.testing.assert_array_equal(written.mesh_faces, variant.object.mesh_faces)
