"""Benchmark the CPU backend, its depth camera and the tracking task against a bare
`mj_step` loop of the same scene, in the same run.

    python bench/sim.py [--envs 1 16 64] [--steps 100] [--repeat 3] [--threads T]
                        [--task-steps 20] [--no-depth] [--no-task] [--no-compile]
                        [--json PATH]

Rows, for each number of envs N (docs/sim.md, "Benchmark"):

- `bare mj_step loop (G1 scene)`: the limit. A loop over N MjData calling
  `mujoco.mj_step(model, data)` once per physics substep (4 per policy step) with the ctrl
  `CpuBackend` used (recorded in a warm-up run; MuJoCo is deterministic, so both simulate
  the same states and contacts; the final qpos is compared).
- `CpuBackend.step`: fixed pseudo-random residual actions (episodes of 25 policy steps,
  reset to qpos0 between them, resets not timed); `--threads` T > 1 adds a row with a
  T-thread pool (the bare loop has no threaded counterpart, its % is of one thread).
- `CpuBackend.step + depth`: the same, and after each step every env's
  `sim.depth.DepthSensor(DepthCameraConfig())` (the noisy 64x36 camera) is updated and
  read, as `sim.task.TrackingEnv._depth_images` does.
- `bare mj_step loop (task scene)`: the task's scene (the G1 and the object), replaying the
  ctrl of the timed `TrackingEnv.step, no depth` runs from the same states, chunk by chunk:
  every 25 task steps are followed by their bare replay (the task's resets restored
  untimed), so the task rows compare like with like under the same load
  (`run_task_paired`).
- `TrackingEnv.step, no depth` / `TrackingEnv.step + depth`: the full task (every
  observation term of tab:obs_space, the 21 reward terms of tab:rewards, terminations and
  resets in torch) on the sub3_largebox_003 motion, retargeted once into a temporary folder,
  with `DepthCameraConfig(zero_fill=True)` / the real camera, random actions N(0, 0.05),
  with `TaskConfig(compile=True)` as training runs it (the compile, about a minute, is
  not timed). `TrackingEnv.step, no depth, eager`: the same task uncompiled, the baseline
  (`--no-compile`: the eager task only, in the first two rows).
  Their "task overhead ms/step" column is (task seconds - task-scene bare seconds) / steps:
  the fixed per-step cost of the task around the physics (all envs together).

The backend rows run `--steps` policy steps, best of `--repeat` (ours and the bare loop
interleaved); the depth and task rows (slow) run max(`--task-steps`, ceil(1600 / N)) steps
after a 3-step warm-up, `--task-repeat` runs (default 1). The paired rows (`TrackingEnv.step,
no depth` and its eager row) report the mean of their runs against the mean of the runs'
bare replays; the depth row the mean of its runs against the no-depth row's replays. Everything runs on one thread (BLAS and torch included) unless
stated. Steps/s are environment (policy) steps per second, N x steps / stepping seconds.
The exit status is 0 when `CpuBackend.step` reaches >= 70% of the bare loop for every N
(the issue's target); the line below the table also says whether `TrackingEnv.step, no
depth` reaches >= 80% of its bare replay for every N >= 16 (issue 10 names 16 and 64
envs). `--json` also records every task/bare pair's % (`pair_pct_of_bare`): the spread
the machine's load gave.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if __name__ == "__main__":
    # run as a script, sys.path[0] is bench/ (where this file would shadow `sim`): _env fixes it
    import _env  # noqa: E402

    _env.setup(one_core=False, one_blas_thread=True)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.cpu_backend import CpuBackend  # noqa: E402
from sim.depth import DepthCameraConfig, DepthSensor  # noqa: E402
from sim.scene import SimScene, build_scene  # noqa: E402

EPISODE = 25
#: The depth and task rows run at least this many env steps (N x steps).
MIN_ENV_STEPS = 1600
WARMUP_STEPS = 3
DEFAULT_CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"
TARGET = 0.7
STATE = mujoco.mjtState.mjSTATE_INTEGRATION

BARE = "bare mj_step loop (G1 scene)"
OURS = "CpuBackend.step"
DEPTH = "CpuBackend.step + depth"
TASK_BARE = "bare mj_step loop (task scene)"
TASK = "TrackingEnv.step, no depth"
TASK_EAGER = "TrackingEnv.step, no depth, eager"
TASK_DEPTH = "TrackingEnv.step + depth"


def make_actions(num_envs: int, steps: int, num_actions: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 0.05, (steps, num_envs, num_actions))


def run_ours(backend: CpuBackend, actions: np.ndarray, record: bool = False, sensors=None):
    """(seconds stepping, recorded targets (steps, N, J) or None). With `sensors` (one
    DepthSensor per env) each step also updates and reads every env's camera (timed)."""
    total = 0.0
    targets = np.empty((len(actions),) + backend.joint_targets.shape) if record else None
    models = getattr(backend, "models", None) or [backend.model] * backend.num_envs
    datas = backend.datas
    for t, a in enumerate(actions):
        if t % EPISODE == 0:
            backend.reset()
            for s in sensors or ():
                s.reset()
        start = time.perf_counter()
        backend.step(a)
        if sensors is not None:
            for i, s in enumerate(sensors):
                d = datas[i]
                s.update(models[i], d, float(d.time))
                s.observe(float(d.time))
        total += time.perf_counter() - start
        if record:
            targets[t] = backend.joint_targets
    return total, targets


def _bare_step(m, datas: list, ctrl_t: np.ndarray, n: int) -> float:
    """Seconds of one bare policy step: per env, write ctrl and `n` single mj_step calls."""
    start = time.perf_counter()
    for i, d in enumerate(datas):
        d.ctrl[:] = ctrl_t[i]
        for _ in range(n):
            mujoco.mj_step(m, d)
    return time.perf_counter() - start


def run_bare(scene: SimScene, datas: list, ctrl: np.ndarray) -> float:
    """A bare loop: per policy step, per env, set ctrl and mj_step `decimation` times."""
    m = scene.model
    n = scene.decimation
    total = 0.0
    for t in range(len(ctrl)):
        if t % EPISODE == 0:
            for d in datas:
                mujoco.mj_resetData(m, d)
                d.qpos[:] = m.qpos0
                mujoco.mj_forward(m, d)
        total += _bare_step(m, datas, ctrl[t], n)
    return total


def _get_state(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    out = np.empty(mujoco.mj_stateSize(m, STATE))
    mujoco.mj_getState(m, d, out, STATE)
    return out


def run_task(env, steps: int, seed: int = 0) -> float:
    """Step `env` (a TrackingEnv) `steps` times with random actions: seconds stepping."""
    import torch

    actions = torch.as_tensor(
        make_actions(env.num_envs, steps, env.num_actions, seed), dtype=torch.float32
    )
    total = 0.0
    for t in range(steps):
        start = time.perf_counter()
        env.step(actions[t])
        total += time.perf_counter() - start
    return total


#: Task steps per paired chunk (`run_task_paired`).
PAIR_CHUNK = 25


def run_task_paired(
    env, datas: list, steps: int, seed: int = 0, chunk: int = PAIR_CHUNK
) -> tuple[float, float, bool]:
    """Step `env` (a TrackingEnv) `steps` times with random actions, every `chunk` steps
    followed by the bare replay of those steps on `datas` (one MjData per env of the task's
    scene, set to the envs' states first): per step and env, the ctrl the task's step used
    and `decimation` bare `mj_step` calls, then the states the task reset envs to restored
    (untimed). Returns (seconds of the task's steps, seconds of their bare replays, whether
    the final states are the same).

    Pairing chunk by chunk puts the two measurements a fraction of a second apart, so the
    machine's drift (this shared host's speed moves by 20-50% within seconds) slows both
    alike, while each replay runs as a bare loop does, warm after its first step (replayed
    step by step, every bare step would follow the task's torch work and run 1-15% slower
    than a bare loop: that flatters the task). Reading the ctrl for the replay is not
    counted in the task's time."""
    import torch

    b = env.backend
    m, n = b.scene.model, b.scene.decimation
    for d, src in zip(datas, b.datas, strict=True):
        mujoco.mj_setState(m, d, _get_state(m, src), STATE)
        mujoco.mj_forward(m, d)
    actions = torch.as_tensor(
        make_actions(env.num_envs, steps, env.num_actions, seed), dtype=torch.float32
    )
    inner = b.step
    ctrl: list[np.ndarray] = []
    reading = [0.0]

    def step(a):  # the ctrl before the task's resets overwrite it (an (N, nu) copy)
        inner(a)
        start = time.perf_counter()
        ctrl.append(np.stack([d.ctrl for d in b.datas]))
        reading[0] += time.perf_counter() - start

    def replay() -> float:
        seconds = 0.0
        for c, reset in zip(ctrl, resets, strict=True):
            seconds += _bare_step(m, datas, c, n)
            for i, state in reset.items():
                mujoco.mj_setState(m, datas[i], state, STATE)
        ctrl.clear()
        resets.clear()
        return seconds

    b.step = step
    task = bare = 0.0
    resets: list[dict[int, np.ndarray]] = []
    try:
        for t in range(steps):
            reading[0] = 0.0
            start = time.perf_counter()
            _, _, done, _ = env.step(actions[t])
            task += time.perf_counter() - start - reading[0]
            ids = torch.nonzero(done).reshape(-1).tolist()
            resets.append({i: _get_state(m, b.datas[i]) for i in ids})
            if len(ctrl) == chunk:
                bare += replay()
        bare += replay()
    finally:
        del b.step
    same = np.array_equal(b.qpos, np.stack([d.qpos for d in datas]))
    return task, bare, same


def task_motion(folder: Path, clip: Path = DEFAULT_CLIP) -> Path:
    """Retarget `clip` once (the default pipeline) into `folder`; the motion file."""
    from hoidata.readers import load_clip
    from retarget.pipeline import retarget_clip

    path = Path(folder) / f"{Path(clip).stem}.npz"
    retarget_clip(load_clip(clip)).motion.save(path)
    return path


def _row(num_envs, what, env_steps, seconds, limit=None, **extra) -> dict:
    sps = env_steps / seconds
    return {
        "envs": num_envs,
        "what": what,
        "steps_per_s": sps,
        "pct_of_bare": None if limit is None else 100.0 * sps / limit,
        "env_steps": env_steps,
        **extra,
    }


def _task_steps(task_steps: int, num_envs: int) -> int:
    return max(task_steps, math.ceil(MIN_ENV_STEPS / num_envs))


def bench(
    envs=(1, 16, 64),
    steps: int = 100,
    repeat: int = 3,
    threads: int = 1,
    *,
    depth: bool = True,
    task: bool = True,
    task_steps: int = 20,
    task_repeat: int = 1,
    compile: bool = True,
    clip: Path = DEFAULT_CLIP,
    log=print,
) -> list[dict]:
    """The rows of the table (dicts: envs, what, steps_per_s, pct_of_bare, env_steps, ...)."""
    scene = build_scene()
    rows = []
    for num_envs in envs:
        log(f"  G1 scene, {num_envs} envs")
        backend = CpuBackend(num_envs, scene=scene)
        actions = make_actions(num_envs, steps, backend.num_actions)
        _, ctrl = run_ours(backend, actions, record=True)  # warm-up and the ctrl to replay
        datas = [mujoco.MjData(scene.model) for _ in range(num_envs)]
        run_bare(scene, datas, ctrl[: min(steps, 10)])  # warm-up
        ours = bare = math.inf
        for _ in range(repeat):  # interleaved, so a busy machine slows both alike
            ours = min(ours, run_ours(backend, actions)[0])
            bare = min(bare, run_bare(scene, datas, ctrl))
        same = np.array_equal(backend.qpos[:, : scene.model.nq], np.stack([d.qpos for d in datas]))
        n_steps = num_envs * steps
        limit = n_steps / bare
        common = {"timestep_s": float(scene.model.opt.timestep), "threads": 1}
        rows.append(_row(num_envs, BARE, n_steps, bare, limit, **common))
        rows.append(
            _row(num_envs, OURS, n_steps, ours, limit, same_final_state=bool(same), **common)
        )
        if threads > 1 and num_envs > 1:
            pooled = CpuBackend(num_envs, scene=scene, num_threads=threads)
            run_ours(pooled, actions[:10])  # warm-up
            pooled_s = min(run_ours(pooled, actions)[0] for _ in range(repeat))
            pooled.close()
            rows.append(
                _row(
                    num_envs,
                    f"{OURS}, {threads} threads",
                    n_steps,
                    pooled_s,
                    limit,
                    threads=threads,
                )
            )
        if depth:
            k = _task_steps(task_steps, num_envs)
            sensors = [DepthSensor(DepthCameraConfig(), seed=i) for i in range(num_envs)]
            cam_actions = make_actions(num_envs, k, backend.num_actions)
            run_ours(backend, cam_actions[:WARMUP_STEPS], sensors=sensors)  # warm-up
            cam = min(
                run_ours(backend, cam_actions, sensors=sensors)[0] for _ in range(task_repeat)
            )
            rows.append(_row(num_envs, DEPTH, num_envs * k, cam, limit, **common))
    if task:
        rows += bench_task(
            envs,
            depth=depth,
            task_steps=task_steps,
            task_repeat=task_repeat,
            compile=compile,
            clip=clip,
            log=log,
        )
    return rows


def bench_task(
    envs=(1, 16, 64),
    *,
    depth: bool = True,
    task_steps: int = 20,
    task_repeat: int = 1,
    compile: bool = True,
    clip: Path = DEFAULT_CLIP,
    log=print,
) -> list[dict]:
    """The task rows: the task scene's bare loop and TrackingEnv without and with depth
    (`compile`: the task as training runs it, `TaskConfig.compile`, and an eager row
    beside it; otherwise the eager task only)."""
    from sim.task import TaskConfig, TrackingEnv

    rows = []
    with tempfile.TemporaryDirectory(prefix="vaic-bench-sim-") as tmp:
        log(f"  retargeting {Path(clip).name}")
        motion = task_motion(Path(tmp), clip)
        zero = DepthCameraConfig(zero_fill=True)
        variants = [(TASK, zero, compile)]
        if compile:
            variants.append((TASK_EAGER, zero, False))
        if depth:
            variants.append((TASK_DEPTH, DepthCameraConfig(), compile))
        paired = (TASK, TASK_EAGER)  # the rows with a bare replay of their own runs
        for num_envs in envs:
            k = _task_steps(task_steps, num_envs)
            measured, bare_of, pair_pct = {}, {}, {}
            for what, cam, compiled in variants:
                log(f"  task, {num_envs} envs, {what}" + (" (compiling)" if compiled else ""))
                cfg = TaskConfig(
                    motions=(motion,), cache_dir=Path(tmp), depth=cam, compile=compiled
                )
                env = TrackingEnv(cfg, num_envs, seed=0)
                scene = env.backend.scene
                datas = [mujoco.MjData(scene.model) for _ in range(num_envs)]
                if what in paired:
                    run_task_paired(env, datas, WARMUP_STEPS, seed=1)  # warm-up
                    # each run's steps paired with their bare replays; the row is the mean
                    # run (the sums over the runs: their ratio is the row's %; every run's %
                    # goes to the JSON, the spread of the load)
                    pairs = [run_task_paired(env, datas, k, seed=2 + r) for r in range(task_repeat)]
                    measured[what] = sum(t for t, _, _ in pairs) / len(pairs)
                    bare_of[what] = sum(b for _, b, _ in pairs) / len(pairs)
                    pair_pct[what] = [round(100.0 * b / t, 1) for t, b, _ in pairs]
                    if what == TASK:
                        measured[TASK_BARE] = bare_of[what]
                        same = all(ok for _, _, ok in pairs)
                else:
                    run_task(env, WARMUP_STEPS, seed=1)
                    # (no replay of its own: its mean run against the no-depth row's)
                    runs = [run_task(env, k, seed=2 + r) for r in range(task_repeat)]
                    measured[what] = sum(runs) / len(runs)
                env.close()
            n_steps = num_envs * k
            limit = n_steps / measured[TASK_BARE]
            rows.append(
                _row(
                    num_envs,
                    TASK_BARE,
                    n_steps,
                    measured[TASK_BARE],
                    limit,
                    same_final_state=bool(same),
                )
            )
            for what, _, _ in variants:
                # the fixed cost of the task around the physics: torch observations, rewards,
                # terminations, resets, per policy step (all envs together), against the
                # bare replay of the row's own run where it has one
                bare = bare_of.get(what, measured[TASK_BARE])
                over = 1000.0 * (measured[what] - bare) / k
                rows.append(
                    _row(
                        num_envs,
                        what,
                        n_steps,
                        measured[what],
                        n_steps / bare,
                        overhead_ms_per_step=over,
                        **({"pair_pct_of_bare": pair_pct[what]} if what in pair_pct else {}),
                    )
                )
    return rows


TASK_TARGET = 0.8


#: The env counts the task's target names (issue 10: "at 16 and 64 envs"); at fewer envs
#: the task's fixed per-step cost is shared by too few to reach it.
TASK_TARGET_MIN_ENVS = 16


def task_verdict(rows: list[dict]) -> bool | None:
    """The task's target: `TrackingEnv.step, no depth` >= 80% of the task scene's bare loop
    for every N >= 16 (None without such task rows)."""
    task = [r for r in rows if r["what"] == TASK and r["envs"] >= TASK_TARGET_MIN_ENVS]
    return None if not task else all(r["pct_of_bare"] >= 100 * TASK_TARGET for r in task)


def verdict(rows: list[dict]) -> bool:
    """The issue's target: CpuBackend.step (one thread, no depth) >= 70% of the bare loop."""
    ours = [r for r in rows if r["what"] == OURS]
    return bool(ours) and all(r["pct_of_bare"] >= 100 * TARGET for r in ours)


def print_table(rows: list[dict]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title="env steps/s (policy steps, 4 physics substeps each), one thread unless stated"
    )
    table.add_column("envs", justify="right")
    table.add_column("what")
    table.add_column("steps/s", justify="right")
    table.add_column("% of bare", justify="right")
    table.add_column("task overhead ms/step", justify="right")
    last = None
    for r in sorted(rows, key=lambda r: r["envs"]):  # stable: keeps each env count's order
        if last is not None and r["envs"] != last:
            table.add_section()
        last = r["envs"]
        pct = r["pct_of_bare"]
        note = "" if r.get("same_final_state", True) else " (final state differs)"
        table.add_row(
            str(r["envs"]),
            r["what"] + note,
            f"{r['steps_per_s']:.0f}",
            "-" if pct is None else f"{pct:.0f}%",
            f"{r['overhead_ms_per_step']:.1f}" if "overhead_ms_per_step" in r else "",
        )
    Console().print(table)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--steps", type=int, default=100, help="policy steps per backend run")
    parser.add_argument(
        "--repeat", type=int, default=3, help="runs of the backend rows and their bare loop (best)"
    )
    parser.add_argument("--threads", type=int, default=min(8, len(os.sched_getaffinity(0))))
    parser.add_argument(
        "--task-steps",
        type=int,
        default=20,
        help=f"policy steps of the depth and task rows (at least {MIN_ENV_STEPS} / N)",
    )
    parser.add_argument(
        "--task-repeat", type=int, default=1, help="depth and task runs (their mean)"
    )
    parser.add_argument("--no-depth", action="store_true", help="skip the depth rows")
    parser.add_argument("--no-task", action="store_true", help="skip the TrackingEnv rows")
    parser.add_argument(
        "--no-compile",
        action="store_true",
        help="the task eagerly only (default: compiled, as training runs it, and an eager row)",
    )
    parser.add_argument("--clip", type=Path, default=DEFAULT_CLIP, help="the task's clip")
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args(argv)
    start = time.perf_counter()

    def log(msg: str) -> None:
        print(f"[{time.perf_counter() - start:5.0f} s]{msg}", file=sys.stderr, flush=True)

    rows = bench(
        args.envs,
        args.steps,
        args.repeat,
        args.threads,
        depth=not args.no_depth,
        task=not args.no_task,
        task_steps=args.task_steps,
        task_repeat=args.task_repeat,
        compile=not args.no_compile,
        clip=args.clip,
        log=log,
    )
    print(f"G1 scene, physics dt {rows[0]['timestep_s']} s, decimation 4")
    print_table(rows)
    ok = verdict(rows)
    elapsed = time.perf_counter() - start
    print(
        f"target CpuBackend.step >= {100 * TARGET:.0f}% of the bare loop (no depth): "
        f"{'PASS' if ok else 'FAIL'} ({elapsed:.0f} s)"
    )
    task_ok = task_verdict(rows)
    if task_ok is not None:
        print(
            f"target {TASK} >= {100 * TASK_TARGET:.0f}% of its bare replay: "
            f"{'PASS' if task_ok else 'FAIL'}"
        )
    if args.json is not None:
        payload = {
            "args": {k: str(v) for k, v in vars(args).items()},
            "rows": rows,
            "target_met": ok,
            "task_target_met": task_ok,
            "elapsed_s": elapsed,
        }
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
