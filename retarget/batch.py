"""Retarget many clips: expand paths, run clips in parallel processes, write each output
atomically, keep going past bad clips, and summarize."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import glob
import json
import multiprocessing as mp
import os
import traceback
from pathlib import Path

from hoidata.atomic import atomic_open
from hoidata.errors import ConfigError, VaicError
from hoidata.motion import is_motion_file
from hoidata.readers import CLIP_SUFFIXES, ClipOptions, find_spec, load_clip
from hoidata.robot import RobotSource
from retarget.config import RetargetConfig

QUALITY_SUFFIX = ".quality.json"
MOTION_SUFFIX = ".npz"


@dataclasses.dataclass(frozen=True)
class ClipOutcome:
    """What happened to one input."""

    source: str
    name: str
    status: str
    """'ok', 'skipped' or 'failed'."""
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
    from retarget.quality import compute_quality, human_hand_object_distance

    src = str(job.clip_path)
    name = job.clip_path.stem + job.tag
    try:
        if job.clip_path.suffix.lower() not in CLIP_SUFFIXES:
            raise ConfigError(
                f"{src}: unsupported clip format '{job.clip_path.suffix}'; supported: {', '.join(CLIP_SUFFIXES)}"
            )
        clip = load_clip(job.clip_path, job.clip_options)
        result = retarget_clip(clip, job.retarget, robot=job.robot, progress=progress)
        # The human's contact is measured on the object as recorded, also when the
        # robot holds a scaled copy of it.
        hand_dist = (
            human_hand_object_distance(clip)
            if clip.object is not None and clip.object.has_mesh
            else None
        )
        report = compute_quality(
            result.scene,
            result.motion,
            human_hand_dist_m=hand_dist,
            keypoint_error_m=result.keypoint_error_m,
        )
        motion_path, quality_path = output_paths(job.out_dir, job.clip_path, job.tag)
        result.motion.save(motion_path)
        quality = report.to_dict()
        with atomic_open(quality_path) as fh:
            json.dump({"clip": name, "source": src, **quality}, fh, indent=2, sort_keys=True)
            fh.write("\n")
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
    """Run jobs (in `workers` processes when > 1), in input order in the result."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    outcomes: dict[int, ClipOutcome] = {}
    todo: list[tuple[int, BatchJob]] = []
    claimed: dict[Path, Path] = {}
    for k, job in enumerate(jobs):
        motion_path, quality_path = output_paths(job.out_dir, job.clip_path, job.tag)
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
        if skip_existing and motion_path.is_file() and quality_path.is_file():
            quality = read_existing_quality(quality_path)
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
    with _one_blas_thread(), Progress(*columns, disable=not show_progress, transient=False) as bar:
        clips_task = bar.add_task("clips", total=len(jobs), completed=len(outcomes))
        if workers <= 1:
            frame_task = bar.add_task("frames", total=1, visible=False)
            for k, job in todo:
                bar.update(frame_task, description=job.clip_path.stem, completed=0, visible=True)

                def on_frame(done: int, total: int) -> None:
                    bar.update(frame_task, completed=done, total=total)

                outcomes[k] = run_one(job, progress=on_frame)
                bar.advance(clips_task)
            bar.update(frame_task, visible=False)
        else:
            ctx = mp.get_context("spawn")
            with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {pool.submit(run_one, job): k for k, job in todo}
                for fut in cf.as_completed(futures):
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
                    bar.advance(clips_task)
    return [outcomes[k] for k in range(len(jobs))]
