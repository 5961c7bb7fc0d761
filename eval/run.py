"""`run_eval(spec, out)`: roll a policy out on motions and write OUT/results.json with the
per-episode motion files (docs/eval.md has the layout and the schema).

Work is split by motion: each motion file is one task (`TrackingEnv`, one env per episode)
with a seed derived from the spec's seed and the clip's name, so the results are the same
for any number of workers.
"""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from eval.aggregate import aggregate_by_category
from eval.metrics import METRIC_KEYS, METRIC_UNITS, POLICY_RATE_HZ, episode_metrics
from eval.spec import BUILTIN_POLICIES, EvalSpec
from eval.success import judge
from hoidata.atomic import atomic_path, ensure_writable_dir
from hoidata.errors import ConfigError, InputError

RESULTS_FORMAT = "vaic.eval_results"
RESULTS_FORMAT_VERSION = 1
RESULTS_FILE = "results.json"


def expand_motions(paths) -> list[Path]:
    """Motion files of `paths` (files, or folders searched recursively for motion files;
    rollouts and other .npz kinds are skipped), sorted within each folder."""
    from hoidata.motion import is_motion_file

    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = [
                f for f in sorted(p.rglob("*.npz")) if f.name.count(".") == 1 and is_motion_file(f)
            ]
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise InputError("no such motion file or folder", path=p, field="motions")
    if not out:
        raise InputError(
            f"no motion files found in {', '.join(map(str, paths)) or '(nothing given)'}",
            field="motions",
        )
    return out


def derived_seed(seed: int, *parts: str) -> int:
    """A seed in [0, 2^31) from the spec's seed and names (stable across processes)."""
    h = hashlib.sha256(":".join([str(seed), *parts]).encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def versions() -> dict[str, str | None]:
    """Versions of the toolkit and the libraries the numbers depend on."""
    import mujoco
    import torch

    import vaic

    commit = None
    try:
        commit = (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                cwd=Path(__file__).resolve().parents[1],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "vaic": vaic.__version__,
        "git_commit": commit,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__.split("+")[0],
        "mujoco": mujoco.__version__,
    }


def make_eval_policy(name: str, env, seed: int):
    """A builtin policy (sim.rollout.make_policy) or an ONNX policy file (contract C2)."""
    if name in BUILTIN_POLICIES:
        from sim.rollout import make_policy

        return make_policy(name, env, seed=seed)
    path = Path(name)
    if not path.is_file():
        raise ConfigError(
            f"unknown policy '{name}': expected one of {', '.join(BUILTIN_POLICIES)} or an "
            "ONNX policy file (contract C2)"
        )
    try:
        from policy.files import load_policy_file
    except ImportError:
        raise ConfigError(
            f"{path}: policy files need policy/files.py (the ONNX loader of contract C2), "
            "which this checkout does not have"
        ) from None
    obs = env.get_observations()
    shapes = {k: tuple(obs[k].shape[1:]) for k in obs.keys()}
    return load_policy_file(path, shapes, env.num_actions, env.device)


def _task_config(spec: EvalSpec, motion: Path):
    from sim.depth import DepthCameraConfig
    from sim.randomization import RandomizationConfig
    from sim.task import TaskConfig, terrain_beside_motions
    from sim.terrain import TerrainConfig

    # a motion retargeted onto the suite's terrain kind (`vaic retarget --onto`) is tracked
    # on its own terrain; a flat-ground motion on the suite's default one; flat: None, which
    # the task resolves to the motion's own terrain where it has one (a climb stays a climb)
    terrain = None
    if spec.terrain != "flat":
        own = terrain_beside_motions([motion])
        terrain = (
            own
            if own is not None and own.kind == spec.terrain
            else TerrainConfig(kind=spec.terrain)
        )
    return TaskConfig(
        motions=(motion,),
        object_folder=None if spec.object_folder is None else Path(spec.object_folder),
        object_mass_kg=spec.object_mass_kg,
        terrain=terrain,
        random_start=spec.random_start,
        # a policy file that reads depth gets the rendered camera; builtins never look
        depth=DepthCameraConfig(zero_fill=spec.policy in BUILTIN_POLICIES),
        randomization=RandomizationConfig() if spec.randomize else None,
    )


def _episode_files(ep, spec: EvalSpec, category: str, k: int, out: Path, ref_motion):
    """Write the rollout and its reference (motion format, 50 fps) of episode `ep`; returns
    their paths relative to `out`."""
    from hoidata.motion import RobotMotion

    m = ref_motion
    stem = f"{ep.clip}__e{k:03d}"
    folder = out / "episodes" / category
    folder.mkdir(parents=True, exist_ok=True)
    settings = {"policy": spec.policy, "seed": spec.seed, "episode": k, "category": category}

    def motion(d: dict, extras: dict, kind: str) -> RobotMotion:
        obj = {}
        if d.get("object_pos_w") is not None and m.has_object:
            obj = {
                "object_name": m.object_name,
                "object_pos_w": d["object_pos_w"],
                "object_quat_w": d["object_quat_w"],
                "object_mesh_vertices": m.object_mesh_vertices,
                "object_mesh_faces": m.object_mesh_faces,
            }
        return RobotMotion(
            fps=POLICY_RATE_HZ,
            qpos=d["qpos"],
            joint_names=m.joint_names,
            body_names=m.body_names,
            body_pos_w=d["body_pos_w"],
            body_quat_w=d["body_quat_w"],
            robot=m.robot,
            source=m.source,
            settings={**settings, "kind": kind},
            extras={k: v for k, v in extras.items() if v is not None},
            **obj,
        )

    vel = ("root_lin_vel_w", "root_ang_vel_w", "object_lin_vel_w", "object_ang_vel_w")
    common = {
        "command_v": ep.ref["command_v"],
        "contact_phase": ep.ref["contact_phase"],
        "ref_frame": ep.ref["frames"],
    }
    rollout = motion(
        ep.sim,
        {
            **{k: ep.sim[k] for k in vel},
            **common,
            **{k: ep.sim.get(k) for k in ("object_state_hat", "object_state", "depth_image")},
        },
        "eval rollout",
    )
    reference = motion(ep.ref, {**{k: ep.ref[k] for k in vel}, **common}, "eval reference")
    paths = (folder / f"{stem}.rollout.npz", folder / f"{stem}.npz")
    rollout.save(paths[0])
    reference.save(paths[1])
    return [str(p.relative_to(out)) for p in paths]


def _steps(d: dict) -> dict:
    """The samples after each policy step (the reset state dropped)."""
    return {k: None if v is None else v[1:] for k, v in d.items()}


def evaluate_motion(spec_dict: dict, motion: str, out: str) -> list[dict]:
    """Evaluate `spec` on one motion file; writes its episode files; returns its rows.
    (Top-level, picklable arguments: runs in worker processes.)"""
    import torch

    from eval.rollout import run_episodes
    from sim.task import TrackingEnv

    torch.set_num_threads(1)
    spec = EvalSpec.from_dict(spec_dict)
    path, out_dir = Path(motion), Path(out)
    clip = path.name.split(".")[0]
    seed = derived_seed(spec.seed, clip, spec.terrain)
    env = TrackingEnv(_task_config(spec, path), spec.episodes, seed=seed, backend=spec.backend)
    try:
        torch.manual_seed(seed)
        policy = make_eval_policy(spec.policy, env, seed)
        episodes = run_episodes(env, policy, spec.max_steps)
        ref_motion = env.references[0].motion
        category = spec.category or (env.references[0].object_name or "no-object")
    finally:
        env.close()
    rows = []
    for k, ep in enumerate(episodes):
        sim, ref = _steps(ep.sim), _steps(ep.ref)
        if ep.steps < 1:
            raise ConfigError(f"{path}: the episode ended before its first step")
        metrics = episode_metrics(sim, ref, 1.0 / POLICY_RATE_HZ)
        success, failures, measured = judge(ep.ended_by, sim, ref, spec.success)
        files = _episode_files(ep, spec, category, k, out_dir, ref_motion)
        rows.append(
            {
                "category": category,
                "method": spec.method_name,
                "clip": clip,
                "motion": str(path),
                "episode": k,
                "seed": seed,
                "start_frame": ep.start_frame,
                "steps": ep.steps,
                "duration_s": ep.steps / POLICY_RATE_HZ,
                "ended_by": ep.ended_by,
                "success": bool(success),
                "failures": failures,
                **measured,
                **{key: metrics[key] for key in METRIC_KEYS},
                "rollout": files[0],
                "reference": files[1],
            }
        )
    return rows


def write_results(out: Path, doc: dict) -> Path:
    path = out / RESULTS_FILE
    with atomic_path(path, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def results_doc(spec: EvalSpec, rows: list[dict], missing: list[dict] | None = None) -> dict:
    return {
        "format": RESULTS_FORMAT,
        "format_version": RESULTS_FORMAT_VERSION,
        "method": spec.method_name,
        "spec": spec.to_dict(),
        "versions": versions(),
        "metric_units": dict(METRIC_UNITS),
        "suite": None,
        "missing": missing or [],
        "episodes": rows,
        "aggregates": aggregate_by_category(rows) if rows else {},
    }


def run_units(
    spec: EvalSpec, units: list[tuple[dict, str]], out: Path, progress=None, mapper=None
) -> list[dict]:
    """Evaluate (spec dict, motion) units, in `spec.workers` processes, or through `mapper`
    (`mapper(fn, [args, ...]) -> [fn(*args), ...]`, e.g. tasks on a Ray cluster: the
    service's `--executor ray`); rows in unit order."""
    results: list[list[dict] | None] = [None] * len(units)
    if mapper is not None:
        results = mapper(evaluate_motion, [(sd, m, str(out)) for sd, m in units])
    elif spec.workers == 1 or len(units) == 1:
        for i, (sd, m) in enumerate(units):
            results[i] = evaluate_motion(sd, m, str(out))
            if progress:
                progress(i)
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(
            max_workers=min(spec.workers, len(units)), mp_context=mp.get_context("spawn")
        ) as pool:
            futures = {
                pool.submit(evaluate_motion, sd, m, str(out)): i for i, (sd, m) in enumerate(units)
            }
            for fut, i in futures.items():
                results[i] = fut.result()
                if progress:
                    progress(i)
    return [r for rows in results for r in (rows or [])]


def run_eval(spec: EvalSpec, out: str | Path, progress=None, mapper=None) -> dict:
    """Evaluate `spec` and write OUT/results.json and OUT/episodes/...; returns the document."""
    out = ensure_writable_dir(out)
    motions = expand_motions(spec.motions)
    units = [(spec.to_dict(), str(m)) for m in motions]
    rows = run_units(spec, units, out, progress, mapper)
    doc = results_doc(spec, rows)
    write_results(out, doc)
    return doc


def load_results(path: str | Path) -> dict:
    """Read a results.json (or the folder holding one); InputError naming the file otherwise."""
    p = Path(path)
    if p.is_dir():
        p = p / RESULTS_FILE
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError("no such results file", path=p) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"not a JSON results file: {exc}", path=p) from None
    if not isinstance(doc, dict) or doc.get("format") != RESULTS_FORMAT:
        raise InputError(
            f"not a vaic results file (expected format '{RESULTS_FORMAT}')", path=p, field="format"
        )
    for key in ("method", "aggregates"):
        if key not in doc:
            raise InputError("missing", path=p, field=key)
    return doc


def run_suite(
    spec: EvalSpec, suite_name: str, out: str | Path, progress=None, say=print, mapper=None
) -> dict:
    """Run the named suite (eval.suites) with `spec`'s policy and settings on its motions:
    one category per case; cases without fitting motions go to `missing` (and are said)."""
    import dataclasses

    from eval.suites import get_suite, matching, near_start_motion

    suite = get_suite(suite_name)
    out = ensure_writable_dir(out)
    motions = expand_motions(spec.motions)
    units, missing = [], []
    for case in suite.cases:
        found = matching(case, motions)
        if not found:
            reason = (
                f"no motion with a {' or '.join(case.objects)} object among the "
                f"{len(motions)} given: the data for this case is not here"
            )
            missing.append({"category": case.category, "reason": reason})
            say(f"{suite.name}/{case.category}: missing data: {reason}")
            continue
        cs = dataclasses.replace(spec, category=case.category, terrain=case.terrain)
        for m in found:
            if case.start == "near":
                m, f0 = near_start_motion(m, out / "inputs" / case.category)
                say(f"{suite.name}/{case.category}: {m.name} starts at frame {f0} (near start)")
            units.append((cs.to_dict(), str(m)))
    rows = run_units(spec, units, out, progress, mapper) if units else []
    doc = results_doc(spec, rows, missing)
    doc["suite"] = {
        "name": suite.name,
        "table": suite.table,
        "layout": suite.layout,
        "categories": [c.category for c in suite.cases],
    }
    write_results(out, doc)
    return doc
