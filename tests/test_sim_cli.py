"""`vaic sim play|rollout` on the real retargeted clip: the files the viewer compares."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from hoidata.motion import RobotMotion
from vaic.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def motion_path(omomo_retarget, tmp_path_factory):
    path = tmp_path_factory.mktemp("simcli") / "sub3_largebox_003.npz"
    omomo_retarget.motion.save(path)
    return path


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("VAIC_CACHE", str(tmp_path_factory.getbasetemp() / "vaic-cache"))


def test_rollout_writes_reference_and_ghost_tracks_for_the_viewer(motion_path, tmp_path, capsys):
    out = tmp_path / "sim"
    code = main(["sim", "rollout", str(motion_path), "--out", str(out), "--policy", "track", "--num-envs", "2", "--max-steps", "40", "--randomize", "--seed", "3"])  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert "vaic sim rollout --policy track" in printed and f"vaic view {out}" in printed
    clip = "sub3_largebox_003"
    ref = RobotMotion.load(out / f"{clip}.npz")
    assert ref.fps == 50.0 and ref.has_object
    summary = json.loads((out / f"{clip}.rollout.json").read_text())
    assert [e["file"] for e in summary["envs"]] == [f"{clip}.rollout.npz", f"{clip}.rollout_1.npz"]
    for e in summary["envs"]:
        ghost = RobotMotion.load(out / e["file"])
        assert ghost.num_frames == e["steps"] + 1 <= 41
        assert ghost.body_names == ref.body_names and ghost.has_object
        # the rollout starts in the reference's first frame (robot and object)
        np.testing.assert_allclose(ghost.body_pos_w[0], ref.body_pos_w[0], atol=2e-3)
        np.testing.assert_allclose(ghost.object_pos_w[0], ref.object_pos_w[0], atol=1e-4)
        assert e["ended_by"] in ("fell", "object lost", "clip end", "step limit")
        assert "alive" in e["reward_sums"] and e["root_pos_error_m"] >= 0
    # the viewer groups them: the reference is the main track, the rollouts its ghosts
    from web.catalog import Catalog

    scan = Catalog([str(out)]).scan()
    (group,) = scan.clips.values()
    assert group.primary.path.name == f"{clip}.npz"
    assert sorted(g.path.name for g in group.ghosts) == [
        f"{clip}.rollout.npz",
        f"{clip}.rollout_1.npz",
    ]


class _Recurrent(torch.nn.Module):
    """A tiny C2 policy: one observation group, one recurrent state, near-zero actions."""

    def __init__(self, width: int):
        super().__init__()
        self.inp = torch.nn.Linear(width, 8)
        self.act = torch.nn.Linear(8, 23)

    def forward(self, obs: torch.Tensor, h: torch.Tensor):
        h2 = torch.tanh(self.inp(obs) + h)
        return 1e-3 * self.act(h2), h2


def test_an_onnx_policy_file_and_bad_policies(motion_path, tmp_path, capsys):
    from policy.files import save_onnx_policy

    n_student = 573  # the student group's width with the default TaskConfig (docs/task.md)
    policy = save_onnx_policy(
        _Recurrent(n_student),
        tmp_path / "student.onnx",
        obs_shapes={"student": (n_student,)},
        num_actions=23,
        state_shapes={"h": (8,)},
    )  # the default exporter (torch.export-based), as training uses it
    out = tmp_path / "sim"
    code = main(["sim", "rollout", str(motion_path), "--out", str(out), "--policy", str(policy), "--max-steps", "5", "--num-envs", "2"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "sub3_largebox_003.rollout.json").read_text())
    assert [e["steps"] for e in summary["envs"]] == [5, 5]
    assert summary["settings"]["policy"] == str(policy)
    code = main(["sim", "rollout", str(motion_path), "--out", str(out), "--policy", "dance"])
    assert code == 2 and "unknown policy 'dance'" in capsys.readouterr().err
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    code = main(["sim", "rollout", str(motion_path), "--out", str(out), "--policy", str(junk)])
    err = capsys.readouterr().err
    assert code == 2 and str(junk) in err and "not an ONNX model" in err
    code = main(["sim", "rollout", str(tmp_path / "missing.npz"), "--out", str(out)])
    assert code == 2 and "no such motion file" in capsys.readouterr().err


def test_a_torch_export_policy_is_refused_without_running_its_payload(
    motion_path, tmp_path, capsys
):
    import pickle
    import zipfile

    marker = tmp_path / "PWNED"

    class Payload:
        def __reduce__(self):
            return (os.makedirs, (str(marker),))

    class Zero(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.zeros(obs.shape[0], 23)

    real = tmp_path / "real.pt2"
    torch.export.save(torch.export.export(Zero(), (torch.zeros(1, 573),)), str(real))
    evil = tmp_path / "evil.pt2"
    with zipfile.ZipFile(real) as src, zipfile.ZipFile(evil, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr("real/data/weights/model_weights_config.pkl", pickle.dumps(Payload()))
    code = main(["sim", "rollout", str(motion_path), "--out", str(tmp_path / "sim"), "--policy", str(evil), "--max-steps", "2"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and str(evil) in err and "ONNX" in err and "Traceback" not in err
    assert not marker.exists()


def test_play_replays_the_reference_in_the_task_scene(motion_path, tmp_path):
    out = tmp_path / "play"
    assert main(["sim", "play", str(motion_path), "--out", str(out), "--no-serve"]) == 0
    summary = json.loads((out / "sub3_largebox_003.play.json").read_text())
    # the retargeted clip starts cleanly in simulation: nothing deep in the floor or the box
    assert summary["max_floor_penetration_m"] < 0.005
    assert summary["max_object_penetration_m"] < 0.005
    assert summary["contact_phase_s"] > 4.0
    replay = RobotMotion.load(out / "sub3_largebox_003.npz")
    assert replay.fps == 50.0 and replay.num_frames == summary["frames"]
    assert (out / "sub3_largebox_003.commands.npz").is_file()


def test_a_policy_for_another_width_and_an_out_folder_over_the_input(motion_path, tmp_path, capsys):
    from policy.files import save_onnx_policy

    # exported for the student's width as the teacher group: a clear error naming the file
    policy = save_onnx_policy(
        _Recurrent(573),
        tmp_path / "teacher.onnx",
        obs_shapes={"teacher": (573,)},
        num_actions=23,
        state_shapes={"h": (8,)},
        dynamo=False,
    )
    out = tmp_path / "sim"
    code = main(["sim", "rollout", str(motion_path), "--out", str(out), "--policy", str(policy), "--max-steps", "2"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and str(policy) in err
    assert "input 'teacher' takes [N, 573], the env's 'teacher' observations are [N, 1008]" in err
    # writing OUT/<clip>.npz over the input motion itself is refused, before anything is written
    before = motion_path.read_bytes()
    for action in ("rollout", "play"):
        code = main(["sim", action, str(motion_path), "--out", str(motion_path.parent), "--no-serve"])  # fmt: skip
        assert code == 2 and "would overwrite this motion" in capsys.readouterr().err
    assert motion_path.read_bytes() == before
    code = main(["sim", "rollout", str(motion_path), "--out", str(policy), "--max-steps", "2"])
    err = capsys.readouterr().err
    assert code == 2 and str(policy) in err and "must be a folder" in err


def test_a_second_rollout_replaces_the_first_ones_files(motion_path, tmp_path):
    out = tmp_path / "sim"
    base = ["sim", "rollout", str(motion_path), "--out", str(out), "--max-steps", "3"]
    assert main([*base, "--num-envs", "3"]) == 0
    clip = "sub3_largebox_003"
    assert (out / f"{clip}.rollout_2.npz").is_file()
    (out / "notes.rollout_7.npz").write_bytes(b"someone else's file")
    assert main([*base, "--num-envs", "1", "--policy", "zero"]) == 0
    assert sorted(p.name for p in out.glob(f"{clip}.rollout*")) == [
        f"{clip}.rollout.json",
        f"{clip}.rollout.npz",
    ]
    assert (out / "notes.rollout_7.npz").is_file()  # not ours: left alone
    summary = json.loads((out / f"{clip}.rollout.json").read_text())
    assert summary["settings"]["policy"] == "zero" and len(summary["envs"]) == 1
