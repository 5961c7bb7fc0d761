"""Retarget many clips: expand paths, run clips in parallel processes, commit each clip's
outputs as one unit, keep going past bad clips, stop cleanly on a signal, and summarize.

A clip's unit is OUT/<clip>.npz (the motion), OUT/<clip>.quality.json (its report) and
OUT/<clip>.manifest.json, written last: the sha256 of the source clip, of the settings and of
the two outputs. Both outputs are written to temporary files first; the old manifest is
removed before they are renamed into place and the new one written after, so a kill at any
point leaves no manifest that vouches for a mismatched pair. `--skip-existing` skips a clip
only where its manifest matches the source, the settings and both files.

Worker processes die with the batch (a parent-death signal and a watchdog); SIGINT and
SIGTERM stop the batch: no new clip starts, running ones are stopped (their temporary files
removed) and the outcome says which clips finished. Temporary files that a killed write left
(`.<output name>.*.tmp*`) are removed when the next batch starts on the same outputs.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import glob
import hashlib
import json
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from pathlib import Path

from hoidata.atomic import atomic_open, ensure_writable_dir
from hoidata.errors import ConfigError, OutputError, VaicError
from hoidata.motion import is_motion_file
from hoidata.readers import CLIP_SUFFIXES, ClipOptions, find_spec, load_clip
from hoidata.robot import RobotSource
from retarget.config import RetargetConfig

QUALITY_SUFFIX = ".quality.json"
MOTION_SUFFIX = ".npz"
MANIFEST_SUFFIX = ".manifest.json"
TERRAIN_SUFFIX = ".terrain.xml"
"""The terrain of a clip retargeted with --terrain or --onto, beside its motion (MJCF)."""
MANIFEST_FORMAT = "vaic-retarget-unit/1"


@dataclasses.dataclass(frozen=True)
class ClipOutcome:
    """What happened to one input."""

    source: str
    name: str
    status: str
    """'ok', 'skipped', 'failed' or 'interrupted' (stopped by a signal, nothing written)."""
    quality: dict | None = None
    error: str | None = None
    motion_path: str | None = None


def expand_inputs(paths: list[str | Path]) -> list[Path]:
    """Files, folders (searched recursively) and glob patterns -> clip files, sorted and
    de-duplicated. Folder searches take .pt and .bvh files, and .npz/.npy files that
    have a skeleton spec and are not vaic motion files."""
    found: list[Path] = []
    for raw in paths:
        text = str(raw)
        if any(ch in text for ch in "*?["):
            matches = sorted(Path(p) for p in glob.glob(text, recursive=True))
            if not matches:
                raise ConfigError(f"the pattern '{text}' matches no file")
            for m in matches:
                found += _from_folder(m) if m.is_dir() else [m]
            continue
        p = Path(text)
        if p.is_dir():
            found += _from_folder(p)
        else:
            found.append(p)  # missing files fail as clips, named in the summary
    unique: dict[Path, None] = {}
    for p in found:
        unique.setdefault(p, None)
    return list(unique)


def _from_folder(folder: Path) -> list[Path]:
    out = []
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or p.name.startswith("."):
            continue
        suffix = p.suffix.lower()
        if suffix in (".pt", ".bvh"):
            out.append(p)
        elif suffix in (".npz", ".npy") and not is_motion_file(p) and find_spec(p) is not None:
            out.append(p)
    return out


def output_paths(out_dir: Path, clip_path: Path, tag: str = "") -> tuple[Path, Path]:
    """(motion, quality report) of a clip; `tag` is appended to the clip's name (e.g.
    '_scale0.5' for one object scale of several)."""
    return (
        out_dir / f"{clip_path.stem}{tag}{MOTION_SUFFIX}",
        out_dir / f"{clip_path.stem}{tag}{QUALITY_SUFFIX}",
    )


def manifest_path(out_dir: Path, clip_path: Path, tag: str = "") -> Path:
    return out_dir / f"{clip_path.stem}{tag}{MANIFEST_SUFFIX}"


@dataclasses.dataclass(frozen=True)
class BatchJob:
    """Everything a worker process needs for one clip (picklable)."""

    clip_path: Path
    out_dir: Path
    clip_options: ClipOptions
    retarget: RetargetConfig
    robot: RobotSource
    tag: str = ""
    """Appended to the clip's name in the output file names (`--object-scale`)."""


def run_one(job: BatchJob, progress=None) -> ClipOutcome:
    """Retarget one clip and write its motion and quality report; never raises."""
    from retarget.pipeline import retarget_clip

    src = str(job.clip_path)
    name = job.clip_path.stem + job.tag
    try:
        if job.clip_path.suffix.lower() not in CLIP_SUFFIXES:
            raise ConfigError(
                f"{src}: unsupported clip format '{job.clip_path.suffix}'; supported: {', '.join(CLIP_SUFFIXES)}"
            )
        clip = load_clip(job.clip_path, job.clip_options)
        result = retarget_clip(clip, job.retarget, robot=job.robot, progress=progress)
        report = _measure(job, clip, result)
        quality = report.to_dict()
        extra = None
        if result.targets.terrain is not None:  # the terrain beside the motion
            extra = {TERRAIN_SUFFIX: result.targets.terrain.to_mjcf()}
        motion_path = commit_unit(
            job, result.motion, {"clip": name, "source": src, **quality}, extra, result.solver
        )
        return ClipOutcome(src, name, "ok", quality=quality, motion_path=str(motion_path))
    except VaicError as exc:
        return ClipOutcome(src, name, "failed", error=str(exc))
    except Exception as exc:  # a bug or an unforeseen input: report it, keep the batch going
        last = traceback.extract_tb(exc.__traceback__)[-1]
        return ClipOutcome(
            src,
            name,
            "failed",
            error=f"{src}: unexpected {type(exc).__name__}: {exc} (at {Path(last.filename).name}:{last.lineno})",
        )


def _measure(job: BatchJob, clip, result):
    """The quality report of a retargeted clip (`run_one`)."""
    from retarget.quality import compute_quality, human_hand_object_distance

    # The human's contact is measured on the object as recorded, also when the robot holds
    # a scaled copy of it.
    hand_dist = None
    if clip.object is not None and clip.object.has_mesh:
        # The targets measured it already (on the recorded object): reuse it.
        hand_dist = result.targets.human_wrist_dist_m
        if hand_dist is None:
            hand_dist = human_hand_object_distance(clip)
    # the hands against the terrain the clip was recorded on, in its own world (the
    # targets measured it: `terrain_frame = "human"`)
    return compute_quality(
        result.scene,
        result.motion,
        human_hand_dist_m=hand_dist,
        human_hand_terrain_dist_m=result.targets.human_hand_terrain_dist_m,
        keypoint_error_m=result.keypoint_error_m,
        object_mass_kg=job.retarget.object_mass_kg,
        terrain=result.targets.terrain,
    )


#: Frames of the first clip the batch's process retargets before it forks its workers.
WARM_UP_FRAMES = 30


def warm_up(job: BatchJob, frames: int = WARM_UP_FRAMES) -> bool:
    """Retarget and measure `frames` frames of a job's clip (those around the frame where
    a human hand comes nearest the object), writing nothing: the numba kernels, the robot
    and the IK scene of the clip's object are then loaded in this process, and workers
    forked from it inherit them instead of each loading them. Returns whether it ran
    through; a clip that fails here fails again in its worker, which reports it."""
    from retarget.hands import human_hand_object_distance
    from retarget.pipeline import retarget_clip

    try:
        clip = load_clip(job.clip_path, job.clip_options)
        t = clip.num_frames
        if t > frames:
            centre = t // 2
            if clip.object is not None and clip.object.has_mesh:
                centre = int(human_hand_object_distance(clip).min(axis=1).argmin())
            start = min(max(centre - frames // 2, 0), t - frames)
            window = slice(start, start + frames)
            clip = clip.replace(
                joint_pos_w=clip.joint_pos_w[window],
                objects=tuple(
                    dataclasses.replace(o, pos_w=o.pos_w[window], quat_wxyz=o.quat_wxyz[window])
                    for o in clip.objects
                ),
            )
        _measure(job, clip, retarget_clip(clip, job.retarget, robot=job.robot))
    except Exception:
        return False
    return True


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def job_settings(job: BatchJob) -> dict:
    """What besides the source decides a clip's outputs: the options, the retargeting
    config, the robot, and the sha256 of the files they name (spec, mesh, robot MJCF,
    height_dict.pkl found beside or above the clip)."""
    from hoidata.clip import find_upward
    from hoidata.heights import HEIGHT_FILE_NAME

    files = {
        "spec": job.clip_options.spec or find_spec(job.clip_path),
        "object_mesh": job.clip_options.object_mesh,
        "robot_xml": job.robot.xml,
        "height_dict": find_upward(job.clip_path, HEIGHT_FILE_NAME),
        "terrain": job.retarget.terrain,
    }
    return json.loads(
        json.dumps(
            {
                "clip_options": dataclasses.asdict(job.clip_options),
                "retarget": dataclasses.asdict(job.retarget),
                "robot": dataclasses.asdict(job.robot),
                "files": {k: _sha256(Path(p)) for k, p in files.items() if p and Path(p).is_file()},
            },
            sort_keys=True,
            default=str,
        )
    )


def _digest(value) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


def _temp_beside(target: Path, suffix: str = "") -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".tmp{suffix}", dir=target.parent)
    os.close(fd)
    return Path(tmp)


def commit_unit(
    job: BatchJob, motion, quality: dict, extra: dict | None = None, solver: dict | None = None
) -> Path:
    """Write the clip's motion and quality report as one unit (module doc); returns the
    motion's path. `extra` maps a suffix to the text of a further file of the unit,
    OUT/<clip><suffix> (the terrain, `TERRAIN_SUFFIX`). `solver`: what the batched solver
    did (`RetargetResult.solver`), recorded in the manifest."""
    motion_path, quality_path = output_paths(job.out_dir, job.clip_path, job.tag)
    extra_paths = [
        (job.out_dir / f"{job.clip_path.stem}{job.tag}{suffix}", text)
        for suffix, text in (extra or {}).items()
    ]
    manifest = manifest_path(job.out_dir, job.clip_path, job.tag)
    ensure_writable_dir(job.out_dir)
    temps: list[Path] = []
    try:
        temps.append(_temp_beside(motion_path, MOTION_SUFFIX))
        motion.save(temps[0])
        temps.append(_temp_beside(quality_path))
        with open(temps[1], "w") as fh:
            json.dump(quality, fh, indent=2, sort_keys=True)
            fh.write("\n")
        mode = 0o666 & ~_umask()
        for path, text in extra_paths:
            temps.append(_temp_beside(path))
            temps[-1].write_text(text)
        for t in temps:
            os.chmod(t, mode)
        record = {
            "format": MANIFEST_FORMAT,
            "clip": job.clip_path.stem,
            "source": str(job.clip_path),
            "source_sha256": _sha256(job.clip_path),
            "settings_sha256": _digest(job_settings(job)),
            "files": {
                motion_path.name: _sha256(temps[0]),
                quality_path.name: _sha256(temps[1]),
                **{p.name: _sha256(t) for (p, _), t in zip(extra_paths, temps[2:], strict=True)},
            },
        }
        if solver:
            record["solver"] = solver
        manifest.unlink(missing_ok=True)  # from here until the end, no manifest vouches
        try:
            os.replace(temps[0], motion_path)
            os.replace(temps[1], quality_path)
            for (path, _), t in zip(extra_paths, temps[2:], strict=True):
                os.replace(t, path)
        except OSError as exc:
            raise OutputError(
                f"cannot write here: {exc.strerror or exc}", path=motion_path
            ) from None
        with atomic_open(manifest) as fh:
            json.dump(record, fh, indent=2, sort_keys=True)
            fh.write("\n")
    finally:
        for t in temps:
            with contextlib.suppress(FileNotFoundError):
                t.unlink()
    return motion_path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def verify_unit(job: BatchJob) -> dict | None:
    """The quality report of a clip whose committed unit matches its source, its settings
    and its files (then `--skip-existing` skips it), else None."""
    motion_path, quality_path = output_paths(job.out_dir, job.clip_path, job.tag)
    try:
        record = json.loads(manifest_path(job.out_dir, job.clip_path, job.tag).read_text())
        if record.get("format") != MANIFEST_FORMAT or not job.clip_path.is_file():
            return None
        if record.get("source_sha256") != _sha256(job.clip_path):
            return None
        if record.get("settings_sha256") != _digest(job_settings(job)):
            return None
        files = record.get("files", {})
        for p in (motion_path, quality_path):
            if files.get(p.name) != _sha256(p):
                return None
        for extra_name, digest in files.items():  # the terrain beside the motion, if any
            if digest != _sha256(job.out_dir / extra_name):
                return None
    except (OSError, ValueError, TypeError, AttributeError):
        return None
    return read_existing_quality(quality_path)


def leftover_temp_files(jobs: list[BatchJob]) -> list[Path]:
    """Temporary files of these jobs' outputs that killed writes left behind."""
    found = []
    by_dir: dict[Path, set[str]] = {}
    for job in jobs:
        names = by_dir.setdefault(job.out_dir, set())
        names.update(p.name for p in output_paths(job.out_dir, job.clip_path, job.tag))
        names.add(manifest_path(job.out_dir, job.clip_path, job.tag).name)
        names.add(f"{job.clip_path.stem}{job.tag}{TERRAIN_SUFFIX}")
    for folder, names in by_dir.items():
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            n = p.name
            if n.startswith(".") and ".tmp" in n and any(f"{name}." in n for name in names):
                found.append(p)
    return sorted(found)


def read_existing_quality(path: Path) -> dict | None:
    """A quality report written by an earlier run, or None where it is unreadable or not a
    whole report (then the clip is retargeted again)."""
    from retarget.quality import QualityReport

    try:
        quality = json.loads(path.read_text())
        fields = {f.name for f in dataclasses.fields(QualityReport)}
        QualityReport.from_dict({k: v for k, v in quality.items() if k in fields})
    except (OSError, ValueError, TypeError, AttributeError):  # JSONDecodeError is a ValueError
        return None
    return quality


class BatchStopped(BaseException):
    """SIGINT or SIGTERM arrived during a batch (raised in the main thread)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise `BatchStopped` in the main thread while the block runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise BatchStopped(signum)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


# -- worker processes: die with the parent, stop cleanly when terminated -------------------
_IN_JOB = False


class _WorkerStop(BaseException):
    pass


def _worker_on_term(signum, frame):
    if _IN_JOB:
        raise _WorkerStop()  # unwinds the job: its temporary files are removed
    os._exit(128 + signum)


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGTERM)  # the parent died: stop (cleanly if possible)
    time.sleep(5.0)
    os._exit(1)


def _worker_init(parent_pid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the parent decides
    signal.signal(signal.SIGTERM, _worker_on_term)
    with contextlib.suppress(Exception):  # Linux: SIGTERM when the parent dies
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()


def _worker_run(job: BatchJob) -> ClipOutcome:
    global _IN_JOB
    _IN_JOB = True
    try:
        return run_one(job)
    except _WorkerStop:
        os._exit(128 + signal.SIGTERM)
    finally:
        _IN_JOB = False


def _stop_workers(pool: cf.ProcessPoolExecutor) -> None:
    procs = list(getattr(pool, "_processes", {}).values())  # no public API for this
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    deadline = time.monotonic() + 10.0
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.kill()
            p.join(2.0)
    pool.shutdown(wait=False, cancel_futures=True)


#: Environment variables that size the BLAS/OpenMP thread pools (read at numpy import).
_BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_blas_thread():
    """One BLAS thread per worker for the batch: this process's pools are limited now
    (threadpoolctl), and worker processes inherit the variables that size theirs before
    they import numpy. A clip's small banded solves gain nothing from more threads, and
    OpenBLAS threads spinning on a busy machine made a batch 1.7x slower. A variable the
    user set is kept. Per-object work (meshes, hulls, compiled scenes) is cached per
    process (`retarget.cache`, `hoidata.mesh`), so each worker does it once per batch."""
    from threadpoolctl import threadpool_limits

    saved = {k: os.environ.get(k) for k in _BLAS_THREAD_VARS}
    for k in _BLAS_THREAD_VARS:
        os.environ.setdefault(k, "1")
    try:
        with threadpool_limits(limits=int(os.environ["OPENBLAS_NUM_THREADS"])):
            yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_batch(
    jobs: list[BatchJob],
    *,
    workers: int = 1,
    skip_existing: bool = False,
    show_progress: bool = True,
) -> list[ClipOutcome]:
    """Run jobs (in `workers` processes when > 1), in input order in the result. On SIGINT
    or SIGTERM the batch stops: clips not finished are 'interrupted' in the result."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    for leftover in leftover_temp_files(jobs):
        with contextlib.suppress(OSError):
            leftover.unlink()
    outcomes: dict[int, ClipOutcome] = {}
    todo: list[tuple[int, BatchJob]] = []
    claimed: dict[Path, Path] = {}
    for k, job in enumerate(jobs):
        motion_path, _ = output_paths(job.out_dir, job.clip_path, job.tag)
        first = claimed.setdefault(motion_path, job.clip_path)
        if first != job.clip_path:
            outcomes[k] = ClipOutcome(
                str(job.clip_path),
                job.clip_path.stem,
                "failed",
                error=f"{job.clip_path}: has the same clip name as {first}, whose outputs "
                f"{motion_path} it would overwrite; retarget it into another --out",
            )
            continue
        if skip_existing:
            quality = verify_unit(job)
            if quality is not None:
                outcomes[k] = ClipOutcome(
                    str(job.clip_path),
                    job.clip_path.stem + job.tag,
                    "skipped",
                    quality=quality,
                    motion_path=str(motion_path),
                )
                continue
        todo.append((k, job))

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    stopped: BatchStopped | None = None
    pooled = workers > 1 and len(todo) > 1
    # (a caller with threads of its own, a service's job runner say, gets spawned workers)
    fork = pooled and _FORK and threading.active_count() == 1
    # Forked workers: no thread may be running in this process when they are forked (a
    # lock held by another thread stays held in the child), so the bar is redrawn here,
    # on each update, instead of by rich's refresh thread.
    with (
        _one_blas_thread(),
        Progress(
            *columns, disable=not show_progress, transient=False, auto_refresh=not fork
        ) as bar,
        _stop_on_signals(),
    ):
        clips_task = bar.add_task("clips", total=len(jobs), completed=len(outcomes))

        def advance() -> None:
            bar.advance(clips_task)
            if fork:
                bar.refresh()

        try:
            # With forked workers this process first retargets a few frames of the first
            # clip (`warm_up`), then forks them: they inherit its imports, loaded kernels,
            # robot model and IK scene instead of each paying the start-up, and every clip
            # runs in a worker (docs/retargeting.md, "Whole process").
            serial = [] if pooled else todo
            if pooled and fork:
                warm_up(todo[0][1])
            if serial:
                frame_task = bar.add_task("frames", total=1, visible=False)
                for k, job in serial:
                    bar.update(
                        frame_task, description=job.clip_path.stem, completed=0, visible=True
                    )

                    def on_frame(done: int, total: int) -> None:
                        bar.update(frame_task, completed=done, total=total, refresh=fork)

                    outcomes[k] = run_one(job, progress=on_frame)
                    advance()
                bar.update(frame_task, visible=False, refresh=fork)
            if pooled:
                rest = todo[len(serial) :]
                tick = bar.refresh if fork else None
                _run_pool(rest, jobs, workers, outcomes, advance, fork=fork, tick=tick)
        except BatchStopped as exc:
            stopped = exc
    if stopped is not None:
        for k, job in todo:
            if k not in outcomes:
                outcomes[k] = ClipOutcome(
                    str(job.clip_path),
                    job.clip_path.stem,
                    "interrupted",
                    error=f"not finished: the batch was stopped by {stopped}",
                )
    return [outcomes[k] for k in range(len(jobs))]


#: Workers are forked where the OS can (Linux, macOS has `fork` but its system libraries
#: are not fork-safe: spawned there, and on Windows).
_FORK = sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()


def _run_pool(todo, jobs, workers: int, outcomes: dict, advance, *, fork: bool, tick=None) -> None:
    """`todo` on `workers` processes: forked from this process (`fork`; before any thread of
    the pool starts: `ProcessPoolExecutor` forks all its workers at the first submit) or
    spawned, each then importing everything anew."""
    ctx = mp.get_context("fork" if fork else "spawn")
    pool = cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
    )
    try:
        futures = {pool.submit(_worker_run, job): k for k, job in todo}
        pending = set(futures)
        while pending:
            # (every half second at least: `tick` redraws the bar's clock while clips run)
            done, pending = cf.wait(pending, timeout=0.5, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                k = futures[fut]
                try:
                    outcomes[k] = fut.result()
                except Exception as exc:  # the worker process died
                    job = jobs[k]
                    outcomes[k] = ClipOutcome(
                        str(job.clip_path),
                        job.clip_path.stem,
                        "failed",
                        error=f"worker died: {exc}",
                    )
                advance()
            if tick is not None:
                tick()
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)
