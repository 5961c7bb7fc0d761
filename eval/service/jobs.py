"""Job specs (pydantic models whose fields mirror the CLI's options) and their execution.

Kinds: `eval` (`vaic eval run`), `retarget` (`vaic retarget`) and `noop` (does nothing but
optionally sleep or fail: the queue's own benchmark and reliability tests). Every path in a
spec must resolve (symlinks and `..` followed) under one of the configured data roots.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from hoidata.errors import ConfigError


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EvalJobSpec(_Spec):
    """`vaic eval run` as a job."""

    kind: Literal["eval"]
    policy: str = Field("track", min_length=1, max_length=4096)
    motions: list[str] = Field(min_length=1, max_length=10000)
    episodes: int = Field(1, ge=1, le=100000)
    seed: int = 0
    backend: Literal["cpu", "warp"] = "cpu"
    randomize: bool = False
    random_start: bool = False
    max_steps: int | None = Field(None, ge=1)
    suite: Literal["box", "cart", "skateboard", "box-carry", "ablation"] | None = None
    category: str | None = Field(None, max_length=128, pattern=r"^[A-Za-z0-9_.-]+$")
    method: str | None = Field(None, max_length=256)
    terrain: Literal["flat", "slope", "stairs"] = "flat"
    object_folder: str | None = None
    object_mass_kg: float = Field(2.0, gt=0, le=1000)
    workers: int = Field(1, ge=1, le=256)
    out: str | None = None
    """Output folder (under a data root); default: <first data root>/jobs/<id>."""

    def paths(self) -> dict[str, list[str]]:
        p = {"motions": self.motions}
        if self.policy not in ("zero", "random", "track", "stand"):
            p["policy"] = [self.policy]
        if self.object_folder:
            p["object_folder"] = [self.object_folder]
        if self.out:
            p["out"] = [self.out]
        return p


class RetargetJobSpec(_Spec):
    """`vaic retarget` as a job."""

    kind: Literal["retarget"]
    inputs: list[str] = Field(min_length=1, max_length=10000)
    out: str | None = None
    object_mesh: str | None = None
    objects: str | None = None
    workers: int = Field(1, ge=1, le=256)
    skip_existing: bool = False
    fps: float | None = Field(None, gt=0)
    human_height: float | None = Field(None, gt=0)

    def paths(self) -> dict[str, list[str]]:
        p = {"inputs": self.inputs}
        for k in ("out", "object_mesh", "objects"):
            if getattr(self, k):
                p[k] = [getattr(self, k)]
        return p


class NoopJobSpec(_Spec):
    """A job that sleeps `sleep_s` and then succeeds, or fails with `fail` as its error."""

    kind: Literal["noop"]
    sleep_s: float = Field(0.0, ge=0, le=3600)
    fail: str | None = None

    def paths(self) -> dict[str, list[str]]:
        return {}


JobSpec = Annotated[EvalJobSpec | RetargetJobSpec | NoopJobSpec, Field(discriminator="kind")]
JOB_SPEC = TypeAdapter(JobSpec)
KINDS = ("eval", "retarget", "noop")


class OutsideDataRoots(ConfigError):
    """A spec's path resolves outside every data root."""

    def __init__(self, field: str, path: str, roots):
        self.field = field
        super().__init__(
            f"{field}: {path} resolves outside the data roots ({', '.join(map(str, roots))})"
        )


def resolve_under(path: str, roots, field: str) -> Path:
    """`path` resolved (relative paths against the first root); OutsideDataRoots otherwise."""
    roots = [Path(r).resolve() for r in roots]
    p = Path(path)
    full = (p if p.is_absolute() else roots[0] / p).resolve()
    if not any(full == r or full.is_relative_to(r) for r in roots):
        raise OutsideDataRoots(field, path, roots)
    return full


def check_paths(spec, roots) -> None:
    for field, paths in spec.paths().items():
        for p in paths:
            resolve_under(p, roots, field)


def _default_out(roots, job_id: int) -> Path:
    return Path(roots[0]).resolve() / "jobs" / str(job_id)


def execute(kind: str, spec_dict: dict, roots, job_id: int, mapper=None) -> tuple[dict, list[dict]]:
    """Run a job; returns (its result, the aggregate rows to store). Raises on failure.
    `mapper(fn, [args, ...])`: runs the job's batch (eval motions, retarget clips) elsewhere,
    e.g. as Ray tasks (eval.service.ray_executor); None: local processes."""
    spec = JOB_SPEC.validate_python(spec_dict)
    check_paths(spec, roots)
    if spec.kind == "noop":
        if spec.sleep_s:
            time.sleep(spec.sleep_s)
        if spec.fail:
            raise RuntimeError(spec.fail)
        return {"job": job_id, "pid": os.getpid()}, []
    if spec.kind == "eval":
        return _run_eval_job(spec, roots, job_id, mapper)
    return _run_retarget_job(spec, roots, job_id, mapper)


def _run_eval_job(spec: EvalJobSpec, roots, job_id: int, mapper=None) -> tuple[dict, list[dict]]:
    from eval.run import run_eval, run_suite
    from eval.spec import EvalSpec

    out = resolve_under(spec.out, roots, "out") if spec.out else _default_out(roots, job_id)
    motions = tuple(str(resolve_under(m, roots, "motions")) for m in spec.motions)
    es = EvalSpec(
        policy=spec.policy
        if spec.policy in ("zero", "random", "track", "stand")
        else str(resolve_under(spec.policy, roots, "policy")),
        motions=motions,
        episodes=spec.episodes,
        seed=spec.seed,
        backend=spec.backend,
        randomize=spec.randomize,
        random_start=spec.random_start,
        max_steps=spec.max_steps,
        category=spec.category,
        method=spec.method,
        terrain=spec.terrain,
        object_folder=spec.object_folder,
        object_mass_kg=spec.object_mass_kg,
        workers=spec.workers,
    )
    doc = run_suite(es, spec.suite, out, say=lambda *_: None) if spec.suite else run_eval(es, out)
    rows = [
        {
            "policy": spec.policy,
            "method": doc["method"],
            "suite": spec.suite,
            "category": cat,
            "episodes": agg["episodes"],
            "success_rate": agg["SR"],
            "metrics": agg["metrics"],
            "out": str(out),
        }
        for cat, agg in doc["aggregates"].items()
    ]
    result = {
        "out": str(out),
        "results": str(out / "results.json"),
        "method": doc["method"],
        "episodes": len(doc["episodes"]),
        "missing": doc["missing"],
        "aggregates": doc["aggregates"],
    }
    return result, rows


def _retarget_one(job):
    from retarget.batch import run_batch

    return run_batch([job], workers=1, skip_existing=False, show_progress=False)


def _run_retarget_job(
    spec: RetargetJobSpec, roots, job_id: int, mapper=None
) -> tuple[dict, list[dict]]:
    from hoidata.readers import ClipOptions
    from hoidata.robot import RobotSource
    from retarget.batch import BatchJob, expand_inputs, run_batch
    from retarget.config import RetargetConfig

    out = resolve_under(spec.out, roots, "out") if spec.out else _default_out(roots, job_id)
    clips = expand_inputs([str(resolve_under(p, roots, "inputs")) for p in spec.inputs])
    if not clips:
        raise ConfigError(f"no clip files found in {', '.join(spec.inputs)}")
    options = ClipOptions(
        fps=spec.fps,
        human_height_m=spec.human_height,
        object_mesh=None
        if not spec.object_mesh
        else resolve_under(spec.object_mesh, roots, "object_mesh"),
        objects_dir=None if not spec.objects else resolve_under(spec.objects, roots, "objects"),
    )
    config = RetargetConfig()
    jobs = [BatchJob(p, out, options, config, RobotSource()) for p in clips]
    outcomes = run_batch(
        jobs, workers=spec.workers, skip_existing=spec.skip_existing, show_progress=False
    )
    failed = [o for o in outcomes if o.status == "failed"]
    result = {
        "out": str(out),
        "clips": [{"name": o.name, "status": o.status, "error": o.error} for o in outcomes],
    }
    if failed:
        raise RuntimeError(
            "; ".join(f"{o.name}: {o.error}" for o in failed)
            + f" ({len(failed)} of {len(outcomes)} clips failed)"
        )
    return result, []
