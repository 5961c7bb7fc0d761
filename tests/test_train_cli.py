"""`vaic train`: clear errors on bad use, and a smoke stage 1 + export from the command line."""

from __future__ import annotations

import json

import pytest

from vaic.cli import main


def test_train_errors_are_clear(tmp_path, capsys):
    assert (
        main(
            [
                "train",
                "stage1",
                "--preset",
                "smoke",
                "--motions",
                str(tmp_path / "nope"),
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["train", "export"]) == 2
    assert "vaic train export RUN --out policy.onnx" in capsys.readouterr().err
    assert main(["train", "stage1", "--preset", "smoke", "--motions", str(tmp_path)]) == 2
    assert "--out RUN" in capsys.readouterr().err
    assert main(["train", "export", str(tmp_path), "--out", str(tmp_path / "p.onnx")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(
        [
            "train",
            "stage1",
            "--preset",
            "paper",
            "--motions",
            str(tmp_path),
            "--out",
            str(tmp_path / "r"),
            "--device",
            "cuda",
        ]
    ) in (2, 0)


@pytest.mark.slow
def test_smoke_stage1_and_export_from_the_cli(omomo_retarget, tmp_path, capsys):
    motions = tmp_path / "motions"
    motions.mkdir()
    omomo_retarget.motion.save(motions / "sub3_largebox_003.npz")
    run = tmp_path / "run"
    args = [
        "train",
        "stage1",
        "--preset",
        "smoke",
        "--motions",
        str(motions),
        "--out",
        str(run),
        "--envs",
        "3",
        "--iterations",
        "1",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "it 1/1" in out and "steps/s" in out
    rows = [json.loads(x) for x in (run / "stage1" / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["env_steps"] == 3 * 8
    assert main(args) == 2  # the run exists: resume or another --out
    assert "--resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    assert (run / "stage1" / "model_1.pt").is_file()
    policy = tmp_path / "student.onnx"
    assert main(["train", "export", str(run), "--out", str(policy), "--check-steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "max abs difference" in out and policy.is_file()
    assert main(["train", "export", str(run), "--out", str(tmp_path / "s.pt2")]) == 2
    assert "ONNX" in capsys.readouterr().err
