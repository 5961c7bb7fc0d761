"""Batch retargeting under kills and signals: a clip's outputs are one unit, --skip-existing
checks the unit, workers die with their parent, signals stop the batch cleanly."""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from test_web import make_motion

from hoidata.motion import RobotMotion
from hoidata.readers import ClipOptions
from hoidata.robot import RobotSource
from retarget.batch import (
    BatchJob,
    commit_unit,
    leftover_temp_files,
    manifest_path,
    run_batch,
    verify_unit,
)
from retarget.config import RetargetConfig
from retarget.quality import QualityReport
from tests.conftest import OMOMO_CLIP, OMOMO_DIR, REPO


def _quality(frames: int) -> dict:
    q = {f.name: 0.0 for f in dataclasses.fields(QualityReport) if "per_joint" not in f.name}
    return {**q, "num_frames": frames, "contact_frames": 0, "joint_limit_violation_frames": 0}


def _job(tmp_path: Path, **options) -> BatchJob:
    clip = tmp_path / "clips" / "take_001.pt"
    if not clip.exists():
        clip.parent.mkdir(parents=True)
        clip.write_bytes(b"not a clip: loading it fails fast")
    return BatchJob(clip, tmp_path / "out", ClipOptions(**options), RetargetConfig(), RobotSource())


_KILL_BETWEEN_RENAMES = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from test_web import make_motion
import retarget.batch as batch
from hoidata.readers import ClipOptions
from hoidata.robot import RobotSource
from retarget.config import RetargetConfig
from pathlib import Path
job = batch.BatchJob(Path({clip!r}), Path({out!r}), ClipOptions(), RetargetConfig(), RobotSource())
real = os.replace
def replace(src, dst):
    if str(dst).endswith(".quality.json"):
        os.kill(os.getpid(), signal.SIGKILL)  # killed between the motion's and report's renames
    real(src, dst)
batch.os.replace = replace
batch.commit_unit(job, make_motion(frames=40), {{"num_frames": 40}})
"""


def test_a_kill_between_the_writes_leaves_no_unit_that_is_skipped(tmp_path):
    job = _job(tmp_path)
    commit_unit(job, make_motion(frames=196), _quality(196))
    motion_path = job.out_dir / "take_001.npz"
    assert verify_unit(job)["num_frames"] == 196  # a whole unit: skipped
    (outcome,) = run_batch([job], skip_existing=True, show_progress=False)
    assert outcome.status == "skipped"

    script = _KILL_BETWEEN_RENAMES.format(
        tests=str(REPO / "tests"), clip=str(job.clip_path), out=str(job.out_dir)
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, timeout=300)
    assert proc.returncode == -signal.SIGKILL
    # what the issue saw: the new 40-frame motion beside the old 196-frame report ...
    assert RobotMotion.load(motion_path).num_frames == 40
    assert json.loads((job.out_dir / "take_001.quality.json").read_text())["num_frames"] == 196
    # ... but no manifest vouches for the pair, so it is not skipped
    assert not manifest_path(job.out_dir, job.clip_path).exists()
    assert verify_unit(job) is None
    leftovers = leftover_temp_files([job])
    assert [p.name.startswith(".take_001.quality.json.") for p in leftovers] == [True]
    (outcome,) = run_batch([job], skip_existing=True, show_progress=False)
    assert outcome.status == "failed"  # retargeted again (this source is not a clip)
    assert leftover_temp_files([job]) == [] and not list(job.out_dir.glob(".*"))


def test_skip_existing_checks_source_settings_and_files(tmp_path):
    job = _job(tmp_path)
    commit_unit(job, make_motion(frames=12), _quality(12))
    assert verify_unit(job) is not None
    # other settings: not the unit of this run
    assert (
        verify_unit(dataclasses.replace(job, clip_options=ClipOptions(human_height_m=1.5))) is None
    )
    cfg = dataclasses.replace(job.retarget, human_height_m=1.2)
    assert verify_unit(dataclasses.replace(job, retarget=cfg)) is None
    # an edited output
    quality = job.out_dir / "take_001.quality.json"
    text = quality.read_text()
    quality.write_text(text.replace('"num_frames": 12', '"num_frames": 13'))
    assert verify_unit(job) is None
    quality.write_text(text)
    assert verify_unit(job) is not None
    # a changed source clip
    job.clip_path.write_bytes(b"another take")
    assert verify_unit(job) is None


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                cmd = (d / "cmdline").read_bytes()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            # the batch's workers: forked (the batch's own command line) or spawned, not
            # multiprocessing's resource tracker
            if ppid == pid and b"resource_tracker" not in cmd:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_worker_batch(tmp_path: Path) -> tuple[subprocess.Popen, list[int], Path]:
    clips = tmp_path / "clips"
    clips.mkdir()
    for k in range(12):  # (enough that the batch is still running when signalled)
        shutil.copy(OMOMO_CLIP, clips / f"sub3_largebox_{k:03d}.pt")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vaic",
            "retarget",
            str(clips),
            "--out",
            str(out),
            "--objects",
            str(OMOMO_DIR),
            "--human-height",
            "1.9",
            "--workers",
            "2",
            "--no-progress",
        ],  # fmt: skip
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        workers = _children(proc.pid)
    assert len(workers) == 2, "the batch did not start its workers"
    # the workers are importing and retargeting: wait for the first finished clip (a
    # fixed sleep let a warm, quiet machine finish a small batch before the signal)
    while not list(out.glob("*.manifest.json")) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, "the batch ended before the test could signal it"
    return proc, workers, out


@pytest.mark.slow
def test_workers_die_with_their_killed_parent(tmp_path):
    proc, workers, out = _start_worker_batch(tmp_path)
    proc.kill()
    proc.wait(30)
    deadline = time.monotonic() + 20
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(w) for w in workers), "workers outlived the killed batch"
    listing = sorted(p.name for p in out.iterdir()) if out.exists() else []
    time.sleep(2.0)
    assert (sorted(p.name for p in out.iterdir()) if out.exists() else []) == listing


@pytest.mark.slow
def test_sigterm_stops_the_batch_cleanly_and_says_what_finished(tmp_path):
    proc, workers, out = _start_worker_batch(tmp_path)
    proc.send_signal(signal.SIGTERM)
    printed, _ = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, printed
    assert "interrupted" in printed and "SIGTERM" in printed and "not finished" in printed
    assert "Traceback" not in printed
    assert not any(_alive(w) for w in workers)
    assert not list(out.glob(".*"))  # no temporary files left
    # whatever finished is a whole unit
    for m in out.glob("*.manifest.json"):
        assert (out / m.name.replace(".manifest.json", ".npz")).is_file()


@pytest.mark.slow
def test_forked_workers_write_what_one_process_writes(tmp_path, monkeypatch):
    """Two workers (forked from the batch's process after its warm-up on the first clip,
    `retarget.batch.warm_up`: `retarget.batch._FORK` on Linux) write the same motions, bit for bit, as one
    process, and a clip that fails in a worker is reported, the others written."""
    import numpy as np

    import retarget.batch as batch

    assert batch._FORK == sys.platform.startswith("linux")
    clips = tmp_path / "clips"
    clips.mkdir()
    for k in range(3):
        shutil.copy(OMOMO_CLIP, clips / f"sub3_largebox_{k:03d}.pt")
    (clips / "sub3_largebox_009.pt").write_bytes(b"not a clip")
    paths = sorted(clips.iterdir())
    cfg = RetargetConfig()

    def jobs(out):
        opts = ClipOptions(objects_dir=OMOMO_DIR, human_height_m=1.9)
        return [BatchJob(p, tmp_path / out, opts, cfg, RobotSource()) for p in paths]

    used = []
    real_pool = batch._run_pool

    def pool(*args, fork, **kw):
        used.append(fork)
        return real_pool(*args, fork=fork, **kw)

    monkeypatch.setattr(batch, "_run_pool", pool)
    one = run_batch(jobs("one"), workers=1, show_progress=False)
    alone = threading.active_count() == 1  # (other tests' threads: spawned workers)
    forked = run_batch(jobs("two"), workers=2, show_progress=False)
    assert used == [batch._FORK and alone]
    assert [o.status for o in one] == [o.status for o in forked] == ["ok"] * 3 + ["failed"]
    assert "sub3_largebox_009" in forked[3].error
    for o in one[:3]:
        a = np.load(o.motion_path)
        b = np.load(o.motion_path.replace("/one/", "/two/"))
        assert a.files == b.files
        for key in a.files:
            if a[key].dtype.kind != "O":
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_warm_up_loads_what_workers_inherit_and_writes_nothing(tmp_path, monkeypatch):
    """`warm_up` (run before the workers fork) retargets a short window of the first clip:
    the clip's object's IK scene and hull are cached afterwards, nothing is written, and a
    clip that cannot be read is no error there (its worker reports it)."""
    import retarget.batch as batch
    from retarget import cache

    cache.clear()
    cfg = RetargetConfig()
    opts = ClipOptions(objects_dir=OMOMO_DIR, human_height_m=1.9)
    out = tmp_path / "out"
    seen = []
    real = batch._measure

    def measure(job, clip, result):
        seen.append(clip.num_frames)
        return real(job, clip, result)

    monkeypatch.setattr(batch, "_measure", measure)
    assert batch.warm_up(BatchJob(OMOMO_CLIP, out, opts, cfg, RobotSource()))
    assert seen == [batch.WARM_UP_FRAMES]
    assert set(cache._CACHES) >= {"ik_scene", "hull"}
    assert not out.exists()
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a clip")
    assert not batch.warm_up(BatchJob(bad, out, opts, cfg, RobotSource()))
    assert not out.exists()
