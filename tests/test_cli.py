"""The `vaic` command line: help, info, and batch retargeting with a bad clip."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from hoidata.motion import RobotMotion
from tests.conftest import OMOMO_CLIP, OMOMO_DIR, REPO
from vaic.cli import main


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vaic", *args], capture_output=True, text=True, cwd=REPO, timeout=300
    )


def test_help_explains_every_option():
    top = _run("--help")
    assert top.returncode == 0 and "retarget" in top.stdout and "info" in top.stdout
    sub = _run("retarget", "--help")
    assert sub.returncode == 0
    for option in (
        "--out",
        "--object-mesh",
        "--objects",
        "--workers",
        "--skip-existing",
        "--robot-xml",
        "--human-height",
    ):
        assert option in sub.stdout
    assert "Clips retargeted in parallel processes" in sub.stdout


def test_info_on_a_clip_as_json():
    proc = _run("info", str(OMOMO_CLIP), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert (
        info["frames"] == 196 and info["fps"] == 30.0 and info["objects"][0]["name"] == "largebox"
    )


def test_info_on_a_bad_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "sub1_box_001.pt"
    bad.write_bytes(b"not a tensor")
    proc = _run("info", str(bad))
    assert proc.returncode == 2
    assert "sub1_box_001.pt" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_batch_with_a_bad_clip(tmp_path, capsys):
    clips = tmp_path / "clips"
    clips.mkdir()
    shutil.copy(OMOMO_CLIP, clips / OMOMO_CLIP.name)
    shutil.copy(OMOMO_DIR / "height_dict.pkl", clips / "height_dict.pkl")
    data = OMOMO_CLIP.read_bytes()
    (clips / "sub3_largebox_004.pt").write_bytes(data[: len(data) // 3])
    out = tmp_path / "out"
    code = main(
        ["retarget", str(clips), "--out", str(out), "--objects", str(OMOMO_DIR), "--no-progress"]
    )
    printed = capsys.readouterr().out
    assert code == 1
    assert sorted(p.name for p in out.iterdir()) == [
        "sub3_largebox_003.manifest.json",
        "sub3_largebox_003.npz",
        "sub3_largebox_003.quality.json",
    ]
    assert "sub3_largebox_004" in printed and "truncated" in printed
    assert "1 retargeted, 0 skipped, 1 failed" in printed
    motion = RobotMotion.load(out / "sub3_largebox_003.npz")
    assert motion.num_frames == 196 and motion.settings["human_height_m"] == pytest.approx(
        1.9411, abs=1e-4
    )
    quality = json.loads((out / "sub3_largebox_003.quality.json").read_text())
    assert quality["contact_kept"] >= 0.9 and quality["ground_penetration_max_m"] <= 0.02
    # what the solver did, in the manifest: coarse to fine, settled
    manifest = json.loads((out / "sub3_largebox_003.manifest.json").read_text())
    assert manifest["solver"] == {
        "coarse_iterations": 11,
        "iterations": 4,
        "fell_back": False,
        "unsettled": {},
    }

    # Resume: the good clip is skipped, the bad one fails again.
    code = main(
        [
            "retarget",
            str(clips),
            "--out",
            str(out),
            "--objects",
            str(OMOMO_DIR),
            "--no-progress",
            "--skip-existing",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 1 and "0 retargeted, 1 skipped, 1 failed" in printed


@pytest.mark.slow
def test_parallel_workers_and_globs(tmp_path, capsys):
    clips = tmp_path / "clips"
    clips.mkdir()
    for name in ("sub3_largebox_003.pt", "sub3_largebox_005.pt"):
        shutil.copy(OMOMO_CLIP, clips / name)
    out = tmp_path / "out"
    code = main(
        [
            "retarget",
            str(clips / "*.pt"),
            "--out",
            str(out),
            "--object-mesh",
            str(OMOMO_DIR / "largebox.obj"),
            "--human-height",
            "1.94",
            "--workers",
            "2",
            "--no-progress",
        ]
    )
    assert code == 0, capsys.readouterr().out
    assert len(list(out.glob("*.npz"))) == 2 and len(list(out.glob("*.quality.json"))) == 2
    assert not list(out.glob(".*"))  # no temporary files left


@pytest.mark.slow
def test_export_every_format(tmp_path, omomo_retarget):
    motion_path = omomo_retarget.motion.save(tmp_path / "sub3_largebox_003.npz")
    (tmp_path / "broken.npz").write_bytes(b"PK\x03\x04 truncated")
    out = tmp_path / "exp"
    for fmt in ("mjlab", "gmr", "usd"):
        assert main(["export", str(motion_path), "--format", fmt, "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "sub3_largebox_003.gmr.pkl",
        "sub3_largebox_003.mjlab.npz",
        "sub3_largebox_003.usd",
    ]
    with np.load(out / "sub3_largebox_003.mjlab.npz", allow_pickle=False) as z:
        assert z["joint_pos"].shape == (326, 29) and int(z["fps"][0]) == 50
    # A broken file among good ones: the good one is written, the exit code is 1.
    assert (
        main(
            [
                "export",
                str(motion_path),
                str(tmp_path / "broken.npz"),
                "--out",
                str(tmp_path / "e2"),
            ]
        )
        == 1
    )
    assert (tmp_path / "e2" / "sub3_largebox_003.mjlab.npz").is_file()
    assert main(["export", str(motion_path), "--format", "fbx", "--out", str(out)]) == 2


@pytest.mark.slow
def test_commands_subcommand(tmp_path, omomo_retarget, capsys):
    motion_path = omomo_retarget.motion.save(tmp_path / "sub3_largebox_003.npz")
    out = tmp_path / "cmd"
    assert (
        main(["commands", str(motion_path), "--out", str(out), "--summary", "--no-progress"]) == 0
    )
    printed = capsys.readouterr().out
    assert "sub3_largebox_003" in printed
    with np.load(out / "sub3_largebox_003.commands.npz", allow_pickle=False) as z:
        assert float(z["fps"]) == 50.0 and z["v"].shape[1] == 3
        assert set(np.unique(z["c"])) == {0, 1}


@pytest.mark.parametrize("text", ["[1, 2]", '{"clip": "take"}', '{"num_frames": "x"}', "{bad"])
def test_skip_existing_redoes_a_clip_whose_report_is_not_whole(tmp_path, capsys, text):
    """A quality.json that is not a whole report (cut short, edited, older) is no reason to
    skip the clip, nor to crash the summary: the clip is retargeted again (here it fails,
    its file being gone)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "take.npz").write_bytes(b"x")
    (out / "take.quality.json").write_text(text)
    code = main(["retarget", str(tmp_path / "take.bvh"), "--out", str(out), "--skip-existing", "--no-progress"])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 1 and "0 retargeted, 0 skipped, 1 failed" in printed and "not found" in printed


@pytest.mark.parametrize("command", ["retarget", "export"])
def test_an_output_folder_that_cannot_be_made_is_a_clear_error(tmp_path, capsys, command):
    """--out naming a file: a clear error before any work (once, for retarget, each clip was
    retargeted and then failed with 'unexpected FileExistsError'; export: a traceback)."""
    taken = tmp_path / "taken"
    taken.write_text("a file")
    clip = tmp_path / "take.npz"
    clip.write_bytes(b"x")
    code = main([command, str(clip), "--out", str(taken)])
    err = capsys.readouterr().err
    assert code == 2 and f"{taken}: the output folder is a file" in err


@pytest.mark.slow
def test_two_clips_of_one_name_do_not_overwrite_each_other(tmp_path, capsys):
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(OMOMO_CLIP, tmp_path / sub / OMOMO_CLIP.name)
    out = tmp_path / "out"
    code = main(
        [
            "retarget",
            str(tmp_path / "a"),
            str(tmp_path / "b"),
            "--out",
            str(out),
            "--objects",
            str(OMOMO_DIR),
            "--human-height",
            "1.94",
            "--no-progress",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 1
    assert "same clip name" in printed and "1 retargeted, 0 skipped, 1 failed" in printed
    motion = RobotMotion.load(out / "sub3_largebox_003.npz")
    assert motion.source == str(tmp_path / "a" / OMOMO_CLIP.name)


def test_export_errors_name_the_file(tmp_path, omomo_retarget, capsys):
    import dataclasses

    m = omomo_retarget.motion
    one = dataclasses.replace(
        m,
        qpos=m.qpos[:1],
        body_pos_w=m.body_pos_w[:1],
        body_quat_w=m.body_quat_w[:1],
        object_pos_w=m.object_pos_w[:1],
        object_quat_w=m.object_quat_w[:1],
        human_joint_pos_w=None,
        human_joint_names=(),
        extras={},
    )
    short = one.save(tmp_path / "one_frame.npz")
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, qpos=np.array([{"x": 1}], dtype=object))
    assert main(["export", str(short), str(pickled), "--out", str(tmp_path / "exp")]) == 1
    out = " ".join(capsys.readouterr().out.split())
    assert f"{short}" in out and "at least two frames" in out
    assert "pickled Python objects, which vaic never loads" in out
    assert "allow_pickle" not in out


def _entry(script: str) -> subprocess.CompletedProcess:
    """A Python process that runs `script` and then `vaic.cli.entry()` with sys.argv."""
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=300
    )


def test_the_executable_runs_the_exit_handlers_flushes_and_keeps_the_exit_code():
    """`entry` (the `vaic` executable, `python -m vaic`) skips the interpreter's teardown,
    but the atexit handlers still run, the output is whole and the exit code is main's."""
    script = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('exit handler ran', file=sys.stderr))\n"
        "from vaic.cli import entry\n"
        "sys.argv = ['vaic', *sys.argv[1:]]\n"
        "entry()\n"
    )
    ok = subprocess.run(
        [sys.executable, "-c", script, "info", str(OMOMO_CLIP), "--json"],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["frames"] == 196  # all of it, flushed
    assert "exit handler ran" in ok.stderr
    bad = subprocess.run(
        [sys.executable, "-c", script, "no-such-command"], capture_output=True, text=True, cwd=REPO
    )
    assert bad.returncode == 2 and "unknown command" in bad.stderr
    assert "exit handler ran" in bad.stderr
    usage = subprocess.run(
        [sys.executable, "-c", script, "retarget", "--no-such-option"],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert usage.returncode == 2 and "exit handler ran" in usage.stderr


def test_the_executable_waits_for_a_running_thread():
    """With another thread still running when main returns, the exit is the ordinary
    one: the thread finishes its work."""
    script = (
        "import sys, threading, time\n"
        "def late():\n"
        "    time.sleep(0.5)\n"
        "    print('thread finished', flush=True)\n"
        "threading.Thread(target=late).start()\n"
        "from vaic.cli import entry\n"
        "sys.argv = ['vaic', '--help']\n"
        "entry()\n"
    )
    out = _entry(script)
    assert out.returncode == 0, out.stderr
    assert "retarget" in out.stdout and "thread finished" in out.stdout


@pytest.mark.parametrize("unbuffered", ["1", None])
def test_a_closed_output_pipe_is_no_traceback(unbuffered):
    """`vaic retarget --help | head -1`: the reader leaves early; no BrokenPipeError
    traceback, exit code 1, with stdout buffered or not."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    if unbuffered:
        env["PYTHONUNBUFFERED"] = unbuffered
    proc = subprocess.Popen(
        [sys.executable, "-m", "vaic", "retarget", "--help"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO, env=env,
    )  # fmt: skip
    proc.stdout.close()  # nobody reads
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 1
    assert "Traceback" not in err, err


def test_output_that_cannot_be_written_fails_the_exit_code():
    """A full disk at the end (stdout on /dev/full, buffered) is an error naming it, exit
    code 120 as Python's own exit gives, not a silent 0."""
    import os

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "vaic", "--help"],
            stdout=full, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env, timeout=300,
        )  # fmt: skip
    assert proc.returncode == 120
    assert "could not write the output" in proc.stderr


def test_a_broken_pipe_elsewhere_is_not_hidden():
    """A BrokenPipeError from another pipe than stdout (a dead worker's, say) is a real
    error: its traceback shows, and what was printed before stays."""
    script = (
        "import os, sys\n"
        "import vaic.cli as cli\n"
        "def main(argv=None):\n"
        "    print('result line', flush=True)\n"
        "    r, w = os.pipe()\n"
        "    os.close(r)\n"
        "    os.write(w, b'x')\n"
        "cli.main = main\n"
        "cli.entry()\n"
    )
    out = _entry(script)
    assert out.returncode != 0
    assert "result line" in out.stdout
    assert "BrokenPipeError" in out.stderr
