"""Benchmark the retargeter against a GMR-style per-frame mink IK, on one CPU core.

    python bench/retarget.py [CLIP ...] [--objects DIR] [--repeat N] [--json PATH]

Three methods run on each clip in the same process, from the same scaled targets
(`retarget.targets.build_targets`) and the same object trajectory, and are measured with
the same quality report (`retarget.quality.compute_quality`) on the same scene:

1. `vaic batch`: `retarget_clip(clip, RetargetConfig(method='batch'))`, the default;
2. `vaic mink`: `retarget_clip(clip, RetargetConfig(method='mink'))`, our per-frame mink
   solver with collision limits;
3. `mink baseline (GMR-style)`: `retarget_baseline` below, a per-frame mink IK as GMR
   does it: position-only FrameTasks on the mapped keypoints (hips, knees, feet,
   shoulders, elbows, wrists; the wrists track the scaled human wrists, the object is
   ignored), a small PostureTask, ConfigurationLimit only, iterated to convergence each
   frame and warm-started from the previous frame.

One warm-up round, then `--repeat` rounds, each running every method once (so that the
shared machine's load changes hit all methods alike); the best run of each is reported.
The warm-up's wall time is printed too: for `vaic batch` it is the first call in the
process, which loads its kernels (compiled ahead of time, `hoidata.aot`; or, with no
build yet, builds them). See bench/README.md.

Then the whole process, as a user times it (`--batch N`, default 20; `--workers 1 2`):
N variants of the first clip are written as OMOMO `.pt` files with their meshes and a
height_dict.pkl, and each of these runs from process start to exit, wall and CPU
seconds: `vaic retarget DIR --workers 1` (before and after the others, the best kept),
the same on every frame from the start (`--config.batch.coarse-stride 1`, without the
default coarse-to-fine pass), with the kernels under numba's JIT (`VAIC_KERNELS=jit`) and
with LAPACK's banded solve (`VAIC_BANDED=lapack`, `hoidata.cband`),
`vaic retarget DIR --workers K` for each further K (on K cores where the machine has
them), and two converged per-frame mink scripts over the same files, on one core: the
GMR-style keypoint baseline (`retarget_baseline`, 50 iterations, 1e-6; the speed-up's
reference) and the same IK on our own tasks (`retarget_same_targets_baseline`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
REPO = _HERE.parent
DEFAULT_CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"

if __name__ == "__main__":
    sys.path.insert(0, str(_HERE))
    import _env  # noqa: E402

    _env.setup(one_core=True)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import mink  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import (  # noqa: E402
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table  # noqa: E402
from rich.text import Text  # noqa: E402

from hoidata.clip import HOIClip  # noqa: E402
from hoidata.readers import ClipOptions, load_clip  # noqa: E402
from hoidata.robot import RobotSource  # noqa: E402
from hoidata.rotations import quat_from_yaw, yaw_of_quat  # noqa: E402
from retarget.config import RetargetConfig  # noqa: E402
from retarget.pipeline import (  # noqa: E402
    RetargetResult,
    build_motion,
    frame_points,
    prepare,
    retarget_clip,
)
from retarget.quality import (  # noqa: E402
    QualityReport,
    check_targets,
    compute_quality,
    human_hand_object_distance,
)
from retarget.robot_map import SIDES, RobotFrameMap  # noqa: E402
from retarget.targets import Targets  # noqa: E402

BATCH = "vaic batch"
MINK = "vaic mink"
BASELINE = "mink baseline (GMR-style)"
BASELINE_FULL = "mink baseline, converged"
PLACO = "vaic placo"
#: placo runs in an interpreter of its own (retarget.placo_solver); its rows are measured
#: where VAIC_PLACO_PYTHON names one.
PLACO_AVAILABLE = bool(os.environ.get("VAIC_PLACO_PYTHON"))
#: Not in the solver table: timed in the whole-process benchmark only.
BASELINE_SAME = "mink baseline, our targets, converged"
METHODS: tuple[str, ...] = (BATCH, MINK, BASELINE, BASELINE_FULL) + (
    (PLACO,) if PLACO_AVAILABLE else ()
)
#: The converged variant: GMR's rule with a 1e-6 improvement threshold and 50 iterations.
FULL_TOLERANCE = 1e-6
FULL_ITERATIONS = 50

#: GMR's stopping rule: a frame stops iterating when the summed task error improves by
#: less than this in one iteration (GMR: 0.001) ...
BASELINE_TOLERANCE = 1e-3
#: ... or after this many iterations (GMR: 10; the first frame, from the neutral pose,
#: gets 8x).
BASELINE_ITERATIONS = 10

#: Reference jerk: holosoma's retargeting of sub3_largebox_003 (rad/s^3).
HOLOSOMA_JERK_RADPS3 = 202.0
#: Throughput target of 'vaic batch' on one core (frames/s).
TARGET_FPS = 300.0
#: Speed-up target of 'vaic batch' over the converged per-frame baseline (BASELINE_FULL).
TARGET_SPEEDUP = 5.0

Progressor = Callable[[int, int], None]


# -- the baseline -------------------------------------------------------------------------
@dataclasses.dataclass
class BaselineResult(RetargetResult):
    iterations: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=int))
    """(T,) IK iterations spent on each frame."""


def baseline_keypoints(
    frame_map: RobotFrameMap, cfg: RetargetConfig
) -> list[tuple[str, str, str, float]]:
    """(target name, robot frame, frame type, position cost) of each keypoint task: the
    costs are ours (`cfg.weights`), the wrists track the scaled human wrists."""
    w = cfg.weights
    out = []
    for side in SIDES:
        out += [
            (f"{side}_hip", frame_map.name("hip_body", side), "body", w.hips),
            (f"{side}_knee", frame_map.name("knee_body", side), "body", w.knees),
            (f"{side}_foot", frame_map.name("foot_site", side), "site", w.feet_position),
            (f"{side}_shoulder", frame_map.name("shoulder_body", side), "body", w.shoulders),
            (f"{side}_elbow", frame_map.name("elbow_body", side), "body", w.elbows),
            (f"{side}_wrist", frame_map.name("wrist_body", side), "body", w.hands_free),
        ]
    return out


def _initial_qpos(model: mujoco.MjModel, targets: Targets) -> np.ndarray:
    """qpos0 at the first frame's hip midpoint and pelvis heading."""
    q = model.qpos0.copy()
    hips = 0.5 * (targets.positions["left_hip"][0] + targets.positions["right_hip"][0])
    q[0:2] = hips[:2]
    q[3:7] = quat_from_yaw(np.array(yaw_of_quat(targets.orientations["pelvis"][0])))
    return q


def _task_error(tasks, configuration) -> float:
    """Summed norm of the position tasks' errors (GMR's convergence measure)."""
    return float(sum(np.linalg.norm(task.compute_error(configuration)) for task in tasks))


def retarget_baseline(
    clip: HOIClip,
    cfg: RetargetConfig = RetargetConfig(),
    *,
    robot: RobotSource = RobotSource(),
    frame_map: RobotFrameMap = RobotFrameMap(),
    iterations: int = BASELINE_ITERATIONS,
    tolerance: float = BASELINE_TOLERANCE,
    progress: Progressor | None = None,
) -> BaselineResult:
    """GMR-style retargeting: per frame, position-only mink FrameTasks on the keypoints, a
    small PostureTask towards the previous frame, joint limits only, iterated as GMR does
    (until the summed task error improves by less than `tolerance`, at most `iterations`
    steps), warm-started from the previous frame.
    No collision handling and no floor pass; the object follows our object trajectory.

    timings: scene_s (model compile), targets_s, solve_s (the IK loop), post_s (body
    poses, keypoint errors)."""
    scene, targets, timings = prepare(clip, cfg, robot=robot, frame_map=frame_map)

    model = scene.model
    keypoints = baseline_keypoints(frame_map, cfg)
    configuration = mink.Configuration(model)
    tasks = [
        mink.FrameTask(frame, kind, position_cost=cost, orientation_cost=0.0, lm_damping=1.0)
        for _, frame, kind, cost in keypoints
    ]
    posture = mink.PostureTask(model, cost=cfg.weights.posture)
    limits = [mink.ConfigurationLimit(model)]
    all_tasks = [*tasks, posture]
    t_count = clip.num_frames
    qpos = np.empty((t_count, model.nq))
    used = np.zeros(t_count, dtype=int)
    q = _initial_qpos(model, targets)
    configuration.update(q)

    tick = time.perf_counter()
    for t in range(t_count):
        posture.set_target(q)
        for (name, *_), task in zip(keypoints, tasks, strict=True):
            task.set_target(mink.SE3.from_translation(targets.positions[name][t]))
        cap = iterations * 8 if t == 0 else iterations
        error = _task_error(tasks, configuration)
        for k in range(cap):
            vel = mink.solve_ik(
                configuration, all_tasks, 1.0, cfg.ik_solver, damping=cfg.ik_damping, limits=limits
            )
            configuration.integrate_inplace(vel, 1.0)
            used[t] = k + 1
            new_error = _task_error(tasks, configuration)
            if error - new_error < tolerance:  # GMR's rule: stop once it stops improving
                break
            error = new_error
        q = configuration.q.copy()
        qpos[t] = q
        if progress is not None:
            progress(t + 1, t_count)
    timings["solve_s"] = time.perf_counter() - tick

    tick = time.perf_counter()
    data = mujoco.MjData(model)
    body_ids = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in scene.robot.body_names]
    )
    site_or_body = [
        (
            kind,
            mujoco.mj_name2id(
                model,
                mujoco.mjtObj.mjOBJ_SITE if kind == "site" else mujoco.mjtObj.mjOBJ_BODY,
                frame,
            ),
        )
        for _, frame, kind, _ in keypoints
    ]
    body_pos = np.empty((t_count, len(body_ids), 3))
    body_quat = np.empty((t_count, len(body_ids), 4))
    errors = np.zeros((t_count, len(keypoints)))
    for t in range(t_count):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        body_pos[t] = data.xpos[body_ids]
        body_quat[t] = data.xquat[body_ids]
        for k, ((name, *_), (kind, idx)) in enumerate(zip(keypoints, site_or_body, strict=True)):
            p = data.site_xpos[idx] if kind == "site" else data.xpos[idx]
            errors[t, k] = np.linalg.norm(p - targets.positions[name][t])
    motion = build_motion(
        clip,
        scene,
        targets,
        qpos,
        body_pos,
        body_quat,
        settings={
            "method": "mink baseline (GMR-style)",
            "retarget": dataclasses.asdict(cfg),
            "iterations": iterations,
            "tolerance": tolerance,
            "scale": targets.scale,
            "fps": clip.fps,
        },
    )
    timings["post_s"] = time.perf_counter() - tick
    names = tuple(name for name, *_ in keypoints)
    return BaselineResult(motion, scene, targets, errors, names, timings, iterations=used)


def retarget_same_targets_baseline(
    clip: HOIClip,
    cfg: RetargetConfig = RetargetConfig(),
    *,
    robot: RobotSource = RobotSource(),
    frame_map: RobotFrameMap = RobotFrameMap(),
    iterations: int = FULL_ITERATIONS,
    tolerance: float = FULL_TOLERANCE,
) -> BaselineResult:
    """Per-frame mink IK on exactly our tasks (`retarget.ik.task_specs`: the same position
    and orientation targets, the hands on the object's surface, the same per-frame
    weights), joint limits only (no collision limits, no smoothing), each frame iterated to
    convergence (GMR's rule at `tolerance` on the summed task error, at most `iterations`
    steps) and warm-started from the previous one: the problem ours solves, frame by
    frame, without the parts a per-frame IK cannot do (time smoothing) or does slowly
    (collision limits, which `vaic mink` has)."""
    from hoidata.kinematics import KinematicTree
    from hoidata.rotations import mat_to_quat
    from retarget.ik import FrameIK

    scene, targets, timings = prepare(clip, cfg, robot=robot, frame_map=frame_map)
    ik = FrameIK(scene, targets, frame_map, cfg)
    ik.limits = ik._joint_limit_only
    t_count = clip.num_frames
    qpos = np.empty((t_count, scene.model.nq))
    used = np.zeros(t_count, dtype=int)
    q = ik.initial_qpos()
    tick = time.perf_counter()
    tasks = [*ik.tasks, ik.posture]
    for t in range(t_count):
        if targets.object_pos_w is not None:
            scene.set_object_pose(
                ik.configuration.data, targets.object_pos_w[t], targets.object_quat_w[t]
            )
        ik.configuration.update(q)
        ik.posture.set_target(q)
        ik._set_targets(t)
        error = _task_error(ik.tasks, ik.configuration)
        for k in range(iterations * 8 if t == 0 else iterations):
            ik.configuration.integrate_inplace(ik._step(tasks, ik.limits), 1.0)
            used[t] = k + 1
            new_error = _task_error(ik.tasks, ik.configuration)
            if error - new_error < tolerance:
                break
            error = new_error
        q = ik.configuration.q.copy()
        qpos[t] = q
    timings["solve_s"] = time.perf_counter() - tick
    tick = time.perf_counter()
    tree = KinematicTree.from_model(scene.model, scene.robot.body_names)
    kin = tree.forward(qpos)
    points = frame_points(scene.model, tree, ik.specs)
    names = tuple(sp.target for sp in ik.specs if sp.target in targets.positions)
    errors = np.empty((t_count, len(names)))
    for k, name in enumerate(names):  # as `retarget_clip` measures ours
        body, local = points[name]
        dist = np.linalg.norm(
            kin.points_w(np.array([body]), local[None])[:, 0] - targets.positions[name], axis=-1
        )
        errors[:, k] = np.where(targets.position_weights[name] >= 0.5, dist, np.nan)
    motion = build_motion(
        clip,
        scene,
        targets,
        qpos,
        kin.xpos,
        mat_to_quat(kin.xmat),
        settings={
            "method": BASELINE_SAME,
            "retarget": dataclasses.asdict(cfg),
            "iterations": iterations,
            "tolerance": tolerance,
            "scale": targets.scale,
            "fps": clip.fps,
        },
    )
    timings["post_s"] = time.perf_counter() - tick
    return BaselineResult(motion, scene, targets, errors, names, timings, iterations=used)


# -- the benchmark ------------------------------------------------------------------------
@dataclasses.dataclass
class MethodBench:
    """One method on one clip: its timed runs, the best one, and its quality report."""

    method: str
    frames: int
    runs: list[dict[str, float]]
    """Timings of each timed run (the warm-up excluded), with 'wall_s' and 'core_s'."""
    report: QualityReport
    extra: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def best(self) -> dict[str, float]:
        return min(self.runs, key=lambda r: r["core_s"])

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.best["core_s"]

    @property
    def end_to_end_s(self) -> float:
        return min(r["wall_s"] for r in self.runs)


def core_seconds(method: str, timings: dict[str, float]) -> float:
    """The time the frames/s is taken over: everything but the model compile for ours,
    the IK loop alone for the baseline."""
    if method in (BASELINE, BASELINE_FULL):
        return timings["solve_s"]
    if method == PLACO:  # the worker's solve, without its process start and model load
        return timings["targets_s"] + timings["placo_solve_s"] + timings["post_s"]
    return timings["targets_s"] + timings["solve_s"] + timings["post_s"]


def run_method(
    method: str,
    clip: HOIClip,
    progress: Progressor | None = None,
    baseline_iterations: int = BASELINE_ITERATIONS,
) -> RetargetResult:
    if method == BATCH:
        return retarget_clip(clip, RetargetConfig(method="batch"), progress=progress)
    if method == MINK:
        return retarget_clip(clip, RetargetConfig(method="mink"), progress=progress)
    if method == PLACO:
        return retarget_clip(clip, RetargetConfig(method="placo"), progress=progress)
    if method == BASELINE:
        return retarget_baseline(
            clip, RetargetConfig(), iterations=baseline_iterations, progress=progress
        )
    if method == BASELINE_FULL:
        return retarget_baseline(
            clip,
            RetargetConfig(),
            iterations=FULL_ITERATIONS,
            tolerance=FULL_TOLERANCE,
            progress=progress,
        )
    raise ValueError(f"unknown method '{method}'")


def bench_clip(
    clip: HOIClip,
    repeat: int,
    bar: Progress,
    runs_task,
    methods: tuple[str, ...] = METHODS,
    baseline_iterations: int = BASELINE_ITERATIONS,
) -> list[MethodBench]:
    """One warm-up round, then `repeat` rounds; each round runs every method once, so that
    a change in the machine's load during the benchmark hits all methods alike."""
    hand_dist = None
    if clip.object is not None and clip.object.has_mesh:
        hand_dist = human_hand_object_distance(clip)
    step_task = bar.add_task("", total=1)
    runs: dict[str, list[dict[str, float]]] = {m: [] for m in methods}
    first_call: dict[str, float] = {}
    results: dict[str, RetargetResult] = {}
    for k in range(repeat + 1):
        label = "warm-up" if k == 0 else f"run {k}/{repeat}"
        for method in methods:
            unit = "iterations" if method == BATCH else "frames"
            bar.update(step_task, description=f"  {method}: {label} ({unit})", completed=0, total=1)

            def on_step(done: int, total: int) -> None:
                bar.update(step_task, completed=done, total=total)  # noqa: B023

            tick = time.perf_counter()
            result = run_method(method, clip, on_step, baseline_iterations)
            wall = time.perf_counter() - tick
            if k == 0:
                # The first call in this process: for vaic batch it includes loading (or,
                # without a build, compiling) its kernels.
                first_call[method] = wall
            else:
                timings = dict(result.timings)
                timings["wall_s"] = wall
                timings["core_s"] = core_seconds(method, result.timings)
                runs[method].append(timings)
            results[method] = result
            bar.advance(runs_task)
    out = []
    for method in methods:
        result = results[method]
        report = compute_quality(
            result.scene,
            result.motion,
            human_hand_dist_m=hand_dist,
            keypoint_error_m=result.keypoint_error_m,
        )
        extra: dict[str, float] = {"first_call_s": first_call[method]}
        if isinstance(result, BaselineResult):
            extra["iterations_mean"] = float(result.iterations.mean())
            cap = FULL_ITERATIONS if method == BASELINE_FULL else baseline_iterations
            extra["iterations_capped_share"] = float(np.mean(result.iterations[1:] >= cap))
            extra["iterations_cap"] = float(cap)
        out.append(MethodBench(method, clip.num_frames, runs[method], report, extra))
    bar.remove_task(step_task)
    return out


# -- tables -------------------------------------------------------------------------------
def _fmt(value: float | None, scale: float = 1.0, fmt: str = "{:.2f}") -> Text:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return Text("-", style="dim")
    return Text(fmt.format(value * scale))


#: (heading, QualityReport field, scale, format) of the quality columns.
QUALITY_COLUMNS: tuple[tuple[str, str, float, str], ...] = (
    ("ground\npen cm", "ground_penetration_max_m", 100.0, "{:.2f}"),
    ("ground\n>1cm %", "ground_penetration_frames_over_1cm", 100.0, "{:.1f}"),
    ("foot\ndrag %", "foot_drag_share", 100.0, "{:.1f}"),
    ("slip\ncm/s", "stance_slip_mps", 100.0, "{:.2f}"),
    ("obj\npen cm", "hand_object_penetration_max_m", 100.0, "{:.2f}"),
    ("obj\n>1cm %", "hand_object_penetration_frames_over_1cm", 100.0, "{:.1f}"),
    ("self\npen cm", "self_penetration_max_m", 100.0, "{:.2f}"),
    ("contact\nkept %", "contact_kept", 100.0, "{:.1f}"),
    ("jerk\nrad/s³", "joint_jerk_mean_radps3", 1.0, "{:.0f}"),
    ("keypt\nerr cm", "keypoint_error_mean_m", 100.0, "{:.1f}"),
)


def speedup(benches: list[MethodBench], bench: MethodBench) -> float:
    """frames/s over the converged per-frame baseline's (the issue's reference: the
    per-frame IK solved to convergence), or the GMR-style one's where that did not run."""
    by_name = {b.method: b for b in benches}
    base = by_name.get(BASELINE_FULL, by_name.get(BASELINE))
    return math.nan if base is None else bench.frames_per_s / base.frames_per_s


def results_table(rows: list[tuple[str, list[MethodBench]]], repeat: int, cpu: str) -> Table:
    table = Table(
        title="Retargeting benchmark",
        caption=(
            f"frames/s: frames / (targets + solve + post) for vaic, frames / IK loop for the "
            f"baseline; model compilation excluded for all. e2e s: wall time of the whole "
            f"method, compilation included, quality report excluded. Best of {repeat} runs "
            f"after a warm-up, {cpu}. Speed-up: frames/s over the converged baseline's "
            f"('{BASELINE_FULL}'; the GMR-style one's is below the tables)."
        ),
    )
    table.add_column("clip", no_wrap=True)
    table.add_column("method", no_wrap=True)
    table.add_column("frames", justify="right")
    table.add_column("frames/s", justify="right")
    table.add_column("e2e s", justify="right")
    table.add_column("speed-up", justify="right")
    for heading, *_ in QUALITY_COLUMNS:
        table.add_column(heading, justify="right")
    for k, (clip_name, benches) in enumerate(rows):
        for j, b in enumerate(benches):
            cells = [
                Text(str(b.frames)),
                _fmt(b.frames_per_s, fmt="{:.0f}"),
                _fmt(b.end_to_end_s),
                _fmt(speedup(benches, b), fmt="{:.1f}x"),
            ]
            cells += [
                _fmt(getattr(b.report, field), scale, fmt)
                for _, field, scale, fmt in QUALITY_COLUMNS
            ]
            style = "bold" if b.method == BATCH else ""
            table.add_row(
                clip_name if j == 0 else "",
                Text(b.method, style=style),
                *cells,
                end_section=j == len(benches) - 1 and k < len(rows) - 1,
            )
    return table


#: (label, QualityReport field or 'fps' / 'speedup', comparison, threshold, scale, unit).
TARGETS: tuple[tuple[str, str, str, float, float, str], ...] = (
    ("ground penetration max", "ground_penetration_max_m", "<=", 0.005, 100.0, "cm"),
    ("foot drag", "foot_drag_share", "<=", 0.02, 100.0, "%"),
    ("stance slip", "stance_slip_mps", "<=", 0.03, 100.0, "cm/s"),
    ("hand-object penetration max", "hand_object_penetration_max_m", "<=", 0.005, 100.0, "cm"),
    ("self-penetration max", "self_penetration_max_m", "<=", 0.005, 100.0, "cm"),
    ("contact kept", "contact_kept", ">=", 0.98, 1.0, ""),
    (
        "mean joint jerk (< holosoma on sub3)",
        "joint_jerk_mean_radps3",
        "<",
        HOLOSOMA_JERK_RADPS3,
        1.0,
        "rad/s³",
    ),
    ("frames/s on one core", "fps", ">=", TARGET_FPS, 1.0, ""),
    ("speed-up vs the converged baseline", "speedup", ">=", TARGET_SPEEDUP, 1.0, "x"),
)


def target_value(benches: list[MethodBench], b: MethodBench, field: str) -> float | None:
    if field == "fps":
        return b.frames_per_s
    if field == "speedup":
        return speedup(benches, b)
    return getattr(b.report, field)


def target_verdicts(benches: list[MethodBench], b: MethodBench) -> dict[str, bool | None]:
    """Target field -> met (True/False), None where it does not apply (no object, NaN).
    The quality targets come from `retarget.quality.check_targets`."""
    quality = check_targets(b.report)
    out: dict[str, bool | None] = {}
    for _, field, comparison, threshold, *_ in TARGETS:
        if field in quality:
            out[field] = quality[field]
            continue
        value = target_value(benches, b, field)
        if value is None or not math.isfinite(value):
            out[field] = None
        elif comparison == "<":
            out[field] = value < threshold
        elif comparison == "<=":
            out[field] = value <= threshold
        else:
            out[field] = value >= threshold
    return out


def targets_table(rows: list[tuple[str, list[MethodBench]]]) -> Table:
    table = Table(title="Targets (the issue's): does 'vaic batch' meet them?")
    table.add_column("clip", no_wrap=True)
    table.add_column("target")
    table.add_column("threshold", justify="right")
    table.add_column(BATCH, justify="right")
    table.add_column("verdict", justify="center")
    table.add_column(MINK, justify="right", style="dim")
    table.add_column(BASELINE, justify="right", style="dim")
    table.add_column(BASELINE_FULL, justify="right", style="dim")
    for k, (clip_name, benches) in enumerate(rows):
        by_name = {b.method: b for b in benches}
        batch = by_name[BATCH]
        verdicts = target_verdicts(benches, batch)
        for j, (label, field, comparison, threshold, scale, unit) in enumerate(TARGETS):
            fmt = "{:.0f}" if field in ("fps", "joint_jerk_mean_radps3") else "{:.2f}"
            if field == "speedup":
                fmt = "{:.1f}"
            if field == "contact_kept":
                fmt = "{:.3f}"
            verdict = verdicts[field]
            cells = []
            for name in (BATCH, MINK, BASELINE, BASELINE_FULL):
                b = by_name.get(name)
                value = None if b is None else target_value(benches, b, field)
                if name in (BASELINE, BASELINE_FULL) and field == "speedup":
                    value = None
                cells.append(_fmt(value, scale, fmt + (f" {unit}" if unit else "")))
            table.add_row(
                clip_name if j == 0 else "",
                label,
                f"{comparison} {threshold * scale:g}{f' {unit}' if unit else ''}",
                cells[0],
                Text("n/a", style="dim")
                if verdict is None
                else Text("PASS", style="green")
                if verdict
                else Text("FAIL", style="bold red"),
                cells[1],
                cells[2],
                cells[3],
                end_section=j == len(TARGETS) - 1 and k < len(rows) - 1,
            )
    return table


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    return value


def to_json(rows: list[tuple[str, list[MethodBench]]], repeat: int, cpu: str) -> dict:
    clips = []
    for clip_name, benches in rows:
        methods = {}
        for b in benches:
            methods[b.method] = {
                "frames": b.frames,
                "frames_per_s": b.frames_per_s,
                "end_to_end_s": b.end_to_end_s,
                "speedup_vs_baseline": speedup(benches, b),
                "best_run": b.best,
                "runs": b.runs,
                "quality": dataclasses.asdict(b.report),
                "targets": target_verdicts(benches, b),
                **b.extra,
            }
        clips.append({"clip": clip_name, "methods": methods})
    return _jsonable(
        {
            "cpu": cpu,
            "repeat": repeat,
            "frames_per_s_definition": {
                "vaic": "frames / (targets_s + solve_s + post_s)",
                "baseline": "frames / IK loop seconds",
            },
            "targets": {
                field: {"comparison": c, "threshold": th} for _, field, c, th, *_ in TARGETS
            },
            "clips": clips,
        }
    )


# -- the whole process ------------------------------------------------------------------
#: Clips in the whole-process batch (variants of the shared clip).
BATCH_CLIPS = 20


def _omomo_table(clip: HOIClip) -> np.ndarray:
    """The (T, 591) OMOMO table of a clip (pelvis, joints, object; the rest zero)."""
    from hoidata.omomo import COL_JOINTS, COL_OBJECT_POS, COL_OBJECT_QUAT_XYZW, OMOMO_NUM_COLUMNS
    from hoidata.rotations import wxyz_to_xyzw

    table = np.zeros((clip.num_frames, OMOMO_NUM_COLUMNS), dtype=np.float32)
    table[:, 0:3] = clip.role_pos_w("pelvis")
    table[:, COL_JOINTS] = clip.joint_pos_w.reshape(clip.num_frames, -1)
    table[:, COL_OBJECT_POS] = clip.object.pos_w
    table[:, COL_OBJECT_QUAT_XYZW] = wxyz_to_xyzw(clip.object.quat_wxyz)
    return table


def batch_variants(clip: HOIClip, count: int = BATCH_CLIPS) -> list[HOIClip]:
    """`count` variants of a clip: the robustness suite's, their mirror images, other
    offsets and speeds (cycled if more are asked for)."""
    from retarget.variants import mirrored, offset_object, robustness_variants, time_stretched

    base = robustness_variants(clip)
    extra = [
        offset_object(clip, (0.02, 0.02, 0.0)),
        offset_object(clip, (-0.02, 0.03, 0.0)),
        time_stretched(clip, 1.25),
        time_stretched(clip, 0.8),
    ]
    pool = base + [mirrored(c) for c in base[1:]] + extra
    pool += [mirrored(c) for c in extra]
    return [pool[k % len(pool)] for k in range(count)]


def write_batch(clip: HOIClip, folder: Path, count: int = BATCH_CLIPS) -> list[Path]:
    """Write `count` variants as OMOMO `.pt` files (`sub<k>_<object>_<k>.pt`) with their
    meshes and a height_dict.pkl, as a user's data folder would hold them."""
    import pickle

    import torch

    folder.mkdir(parents=True, exist_ok=True)
    heights: dict[str, float] = {}
    meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    paths = []
    for k, variant in enumerate(batch_variants(clip, count)):
        obj = variant.object
        # One mesh file per distinct mesh, named by content: a mirror image's mirror image
        # holds the original mesh again, so a name taken from the variant's would give it
        # the mirrored box.
        name = next(
            (n for n, (v, f) in meshes.items()
             if np.array_equal(v, obj.mesh_vertices) and np.array_equal(f, obj.mesh_faces)),
            None,
        )  # fmt: skip
        if name is None:
            names = ("largebox", "largeboxmirror")
            name = names[len(meshes)] if len(meshes) < len(names) else f"largebox{len(meshes)}"
            meshes[name] = (obj.mesh_vertices, obj.mesh_faces)
        subject = f"sub{100 + k}"
        heights[subject] = float(variant.subject_height_m)
        path = folder / f"{subject}_{name}_{k:03d}.pt"
        torch.save(torch.from_numpy(_omomo_table(variant)), path)
        paths.append(path)
    for name, (verts, faces) in meshes.items():
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
        (folder / f"{name}.obj").write_text("\n".join(lines) + "\n")
    with (folder / "height_dict.pkl").open("wb") as fh:
        pickle.dump(heights, fh)
    return paths


#: The per-frame baselines a whole-process run can time (--baseline-process KIND).
BASELINE_KINDS = {"keypoints": BASELINE_FULL, "targets": BASELINE_SAME}


def run_baseline_process(folder: Path, out: Path, kind: str = "keypoints") -> int:
    """What a user's per-frame mink script does for a folder of clips: read each clip,
    retarget it with a converged per-frame baseline ('keypoints': `retarget_baseline`,
    GMR's keypoints; 'targets': `retarget_same_targets_baseline`, our tasks), write its
    motion."""
    out.mkdir(parents=True, exist_ok=True)
    for path in sorted(folder.glob("*.pt")):
        clip = load_clip(path)
        if kind == "targets":
            result = retarget_same_targets_baseline(clip, RetargetConfig())
        else:
            result = retarget_baseline(
                clip, RetargetConfig(), iterations=FULL_ITERATIONS, tolerance=FULL_TOLERANCE
            )
        result.motion.save(out / f"{path.stem}.npz")
    return 0


def _timed(command: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """(wall, CPU) seconds of a command from process start to exit (`time`'s real and
    user + sys, children included). On a shared machine the CPU seconds are the steadier
    measure: they do not count the time other jobs held the core."""
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    tick = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    wall = time.perf_counter() - tick
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def _unpinned_env() -> dict[str, str]:
    """The environment of a user's shell for `--workers N`: no BLAS thread variables set
    by this benchmark (`vaic retarget` pins one BLAS thread per worker itself)."""
    env = dict(os.environ)
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.pop(k, None)
    return env


#: The solve on every frame from the start, without the default coarse-to-fine pass
#: (docs/retargeting.md, "Coarse to fine"): a row of its own.
EVERY_FRAME_ARGS = ("--config.batch.coarse-stride", "1")


#: The kernels under numba's JIT instead of compiled ahead of time (`hoidata.aot`), as
#: before session 10: a row of its own.
JIT_ENV = ("VAIC_KERNELS", "jit")
#: LAPACK's banded solve instead of the compiled one (`hoidata.cband`), as before session
#: 13: a row of its own.
LAPACK_ENV = ("VAIC_BANDED", "lapack")


def bench_whole_process(
    clip: HOIClip,
    count: int,
    workdir: Path,
    workers: tuple[int, ...] = (1, 2),
    baselines: tuple[str, ...] = ("keypoints", "targets"),
) -> dict:
    """Time `vaic retarget DIR --workers N` for each N and the per-frame baselines'
    processes on the same `count` clips, each from start to exit, in the order
    ours (1 worker), baseline, ours (N workers), baseline, ..., ours (1 worker) again,
    ours (N workers) again: the best of each of our two runs is kept. `--workers N > 1`
    runs on N cores (this process's affinity widened to them where the machine has them);
    the others on one."""
    folder = workdir / "clips"
    paths = write_batch(clip, folder, count)
    frames = sum(load_clip(p).num_frames for p in paths)

    def ours_cmd(n: int, every_frame: bool = False) -> list[str]:
        out = workdir / (f"ours{n}" + ("-every-frame" if every_frame else ""))
        extra = EVERY_FRAME_ARGS if every_frame else ()
        return [sys.executable, "-m", "vaic", "retarget", str(folder), "--out", str(out),
                "--workers", str(n), "--no-progress", *extra]  # fmt: skip

    def base_cmd(kind: str) -> list[str]:
        return [sys.executable, str(Path(__file__).resolve()), "--baseline-process",
                str(folder), "--baseline-kind", kind, "--out-dir",
                str(workdir / f"baseline-{kind}")]  # fmt: skip

    one_core = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    env_module = sys.modules.get("_env")
    all_cores = getattr(env_module, "CPUS_AT_START", None) or one_core or {0}
    runs: dict[str, list[tuple[float, float]]] = {}
    every = ("every1", ours_cmd(1, every_frame=True), 1)  # every frame from the start
    jit = ("jit1", ours_cmd(1), 1)  # the kernels under numba's JIT, not compiled ahead
    lapack = ("lapack1", ours_cmd(1), 1)  # LAPACK's banded solve, not the compiled one
    order: list[tuple[str, list[str], int]] = [("ours1", ours_cmd(1), 1), every, jit, lapack]
    rest = [(f"ours{n}", ours_cmd(n), n) for n in workers if n > 1]
    for k, kind in enumerate(baselines):
        order.append((kind, base_cmd(kind), 1))
        if k < len(rest):
            order.append(rest[k])
    order += rest[len(baselines) :]
    order += [("ours1", ours_cmd(1), 1), every, jit, lapack]
    order += rest  # a second run of each --workers N too: one run can hit a busy moment
    for label, command, cores in order:
        if one_core is not None and cores > 1:
            os.sched_setaffinity(0, all_cores)  # the child inherits it
        try:
            env = _unpinned_env() if cores > 1 else None
            if label in ("jit1", "lapack1"):
                name, value = JIT_ENV if label == "jit1" else LAPACK_ENV
                env = {**os.environ, name: value}
            runs.setdefault(label, []).append(_timed(command, env))
        finally:
            if one_core is not None:
                os.sched_setaffinity(0, one_core)
    rows = []
    for n in workers:
        wall, cpu = min(runs[f"ours{n}"])
        rows.append({"process": f"vaic retarget --workers {n}", "workers": n,
                     "cores": min(n, len(all_cores)), "wall_s": wall, "cpu_s": cpu,
                     "runs": runs[f"ours{n}"]})  # fmt: skip
    wall, cpu = min(runs["jit1"])
    rows.append({"process": f"{JIT_ENV[0]}={JIT_ENV[1]} vaic retarget --workers 1", "workers": 1,
                 "cores": 1, "wall_s": wall, "cpu_s": cpu, "runs": runs["jit1"]})  # fmt: skip
    wall, cpu = min(runs["lapack1"])
    rows.append({"process": f"{LAPACK_ENV[0]}={LAPACK_ENV[1]} vaic retarget --workers 1",
                 "workers": 1, "cores": 1, "wall_s": wall, "cpu_s": cpu,
                 "runs": runs["lapack1"]})  # fmt: skip
    wall, cpu = min(runs["every1"])
    rows.append({"process": f"vaic retarget --workers 1 {' '.join(EVERY_FRAME_ARGS)}", "workers": 1,
                 "cores": 1, "wall_s": wall, "cpu_s": cpu, "runs": runs["every1"]})  # fmt: skip
    for kind in baselines:
        wall, cpu = runs[kind][0]
        rows.append({"process": f"{BASELINE_KINDS[kind]} (script)", "workers": 1, "cores": 1,
                     "wall_s": wall, "cpu_s": cpu, "runs": runs[kind]})  # fmt: skip
    if PLACO_AVAILABLE:  # its CPU seconds include placo's own process (a child)
        placo_cmd = ours_cmd(1)[:-1] + ["--no-progress", "--solver", "placo"]
        placo_cmd[placo_cmd.index("--out") + 1] = str(workdir / "placo")
        wall, cpu = _timed(placo_cmd)
        rows.append({"process": "vaic retarget --solver placo", "workers": 1, "cores": 1,
                     "wall_s": wall, "cpu_s": cpu, "runs": [(wall, cpu)]})  # fmt: skip
    return {"clips": count, "frames": frames, "rows": rows}


def whole_process_table(result: dict, load: str) -> Table:
    base = next(r for r in result["rows"] if r["process"].startswith(BASELINE_FULL))
    table = Table(
        title=f"Whole process: {result['clips']} clips, {result['frames']} frames",
        caption=(
            "wall time from process start to exit, as `time` reports it: Python start, "
            "imports, reading the clips and meshes, retargeting, quality reports (ours) and "
            "writing the motions. vaic: best of two runs of each, before and after the "
            f"baselines. Speed-up: against '{BASELINE_FULL}'. {load}"
        ),
    )
    table.add_column("process")
    table.add_column("cores", justify="right")
    table.add_column("wall s", justify="right")
    table.add_column("frames/s (wall)", justify="right")
    table.add_column("speed-up (wall)", justify="right")
    table.add_column("CPU s", justify="right")
    table.add_column("frames/s (CPU)", justify="right")
    table.add_column("speed-up (CPU)", justify="right")
    frames = result["frames"]
    for row in result["rows"]:
        wall, cpu = row["wall_s"], row["cpu_s"]
        table.add_row(row["process"], str(row["cores"]), f"{wall:.1f}", f"{frames / wall:.0f}",
                      f"{base['wall_s'] / wall:.1f}x", f"{cpu:.1f}", f"{frames / cpu:.0f}",
                      f"{base['cpu_s'] / cpu:.1f}x")  # fmt: skip
    return table


# -- command line -------------------------------------------------------------------------
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Compare vaic's retargeting (batch, mink) with a GMR-style mink IK "
        "baseline: speed on one core and the quality report."
    )
    parser.add_argument(
        "clips",
        nargs="*",
        type=Path,
        default=[DEFAULT_CLIP],
        metavar="CLIP",
        help=f"clip files (default: {DEFAULT_CLIP.relative_to(REPO.parent)} beside the repo)",
    )
    parser.add_argument(
        "--objects", type=Path, default=None, help="folder of object meshes (<name>.obj)"
    )
    parser.add_argument(
        "--repeat", type=int, default=3, help="timed runs per method after one warm-up (best)"
    )
    parser.add_argument(
        "--baseline-iterations",
        type=int,
        default=BASELINE_ITERATIONS,
        help="most IK iterations per frame of the baseline (the first frame gets 8x)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write all numbers here")
    parser.add_argument(
        "--batch",
        type=int,
        default=BATCH_CLIPS,
        help="clips in the whole-process batch (variants of the first clip); 0: skip it",
    )
    parser.add_argument(
        "--no-solver-table", action="store_true", help="only the whole-process timing"
    )
    parser.add_argument("--baseline-process", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out-dir", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument(
        "--baseline-kind", choices=sorted(BASELINE_KINDS), default="keypoints",
        help=argparse.SUPPRESS,
    )  # fmt: skip
    parser.add_argument(
        "--workers",
        type=int,
        nargs="+",
        default=[1, 2],
        help="worker counts of the whole-process runs of vaic retarget (1 always runs)",
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    if args.baseline_iterations < 1:
        parser.error("--baseline-iterations must be >= 1")
    return args


def _cpu_label() -> str:
    if hasattr(os, "sched_getaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        label = f"cpu {cpus[0]}" if len(cpus) == 1 else f"cpus {cpus}"
    else:
        label = "cpu affinity not set"
    return f"pinned to {label}, OMP/OPENBLAS/MKL threads = {os.environ.get('OMP_NUM_THREADS')}"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.baseline_process is not None:  # the baseline's own process (see bench_whole_process)
        return run_baseline_process(args.baseline_process, args.out_dir, args.baseline_kind)
    out = Console(width=None if sys.stdout.isatty() else 200)
    err = Console(stderr=True)
    cpu = _cpu_label()
    options = ClipOptions(objects_dir=args.objects)
    rows: list[tuple[str, list[MethodBench]]] = []
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    clips = [] if args.no_solver_table else args.clips
    with Progress(*columns, console=err, refresh_per_second=4) as bar:
        runs_task = bar.add_task("runs", total=len(clips) * len(METHODS) * (args.repeat + 1))
        for path in clips:
            clip = load_clip(path, options)
            bar.update(runs_task, description=f"runs: {clip.name}")
            benches = bench_clip(
                clip, args.repeat, bar, runs_task, baseline_iterations=args.baseline_iterations
            )
            rows.append((clip.name, benches))
    if rows:
        out.print(results_table(rows, args.repeat, cpu))
        out.print(targets_table(rows))
    whole = None
    if args.batch > 0:
        import tempfile

        err.print(f"whole process: {args.batch} clips, vaic retarget and the baseline script ...")
        with tempfile.TemporaryDirectory(prefix="vaic-bench-") as tmp:
            workers = tuple(sorted({1, *args.workers}))
            whole = bench_whole_process(
                load_clip(args.clips[0], options), args.batch, Path(tmp), workers
            )
        load = f"Load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {cpu}."
        whole["load"] = load
        out.print(whole_process_table(whole, load))
    for clip_name, benches in rows:
        batch = next(b for b in benches if b.method == BATCH)
        for base in (b for b in benches if b.method in (BASELINE, BASELINE_FULL)):
            out.print(
                f"[dim]{clip_name}: {base.method}: {base.extra['iterations_mean']:.1f} IK iterations "
                f"per frame on average, {100 * base.extra['iterations_capped_share']:.0f}% of frames "
                f"at the {base.extra['iterations_cap']:.0f}-iteration cap; vaic batch is "
                f"{batch.frames_per_s / base.frames_per_s:.1f}x its frames/s.[/dim]"
            )
        out.print(
            f"[dim]{clip_name}: vaic batch's first call in this process (the warm-up, "
            f"not timed above) took {batch.extra['first_call_s']:.2f} s against "
            f"{batch.end_to_end_s:.2f} s later: it loads its kernels, compiled ahead of "
            f"time in the user's cache (hoidata.aot), or builds them (once per environment, "
            f"about 20 s on this machine) where there is no build yet.[/dim]"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        data = to_json(rows, args.repeat, cpu)
        data["whole_process"] = whole
        args.json.write_text(json.dumps(data, indent=2) + "\n")
        out.print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
