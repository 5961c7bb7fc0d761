"""Benchmark the CPU backend against a bare `mj_step` loop of the same scene.

    python bench/sim.py [--envs 1 16 64] [--steps 100] [--repeat 3]

For each number of envs N, both run the same trajectories: `CpuBackend.step` with fixed
pseudo-random residual actions (episodes of 25 policy steps, reset to qpos0 between
them), and a bare loop over N MjData calling `mujoco.mj_step(model, data)` once per
physics substep (4 per policy step) with the ctrl our backend used (recorded in a
warm-up run; MuJoCo is deterministic, so both simulate the same states and contacts).
Only stepping is timed (time.perf_counter), resets are not. The best of `--repeat` runs
is reported as environment (policy) steps per second, and ours / bare (both on one
thread). An extra column shows our backend with `--threads` threads (default: the CPU
cores, at most 8) for N > 1; the bare loop has no threaded counterpart.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if __name__ == "__main__":
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")
    _menagerie = REPO.parent / "shared" / "menagerie"
    if _menagerie.is_dir():
        os.environ.setdefault("MENAGERIE_ROOT", str(_menagerie))
    # This file is named sim.py: keep bench/ off the path so `sim` is the package.
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != REPO / "bench"]
    sys.path.insert(0, str(REPO))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.cpu_backend import CpuBackend  # noqa: E402
from sim.scene import SimScene, build_scene  # noqa: E402

EPISODE = 25


def make_actions(num_envs: int, steps: int, num_actions: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 0.05, (steps, num_envs, num_actions))


def run_ours(backend: CpuBackend, actions: np.ndarray, record: bool = False):
    """(seconds stepping, recorded targets (steps, N, J) or None)."""
    total = 0.0
    targets = np.empty((len(actions),) + backend.joint_targets.shape) if record else None
    for t, a in enumerate(actions):
        if t % EPISODE == 0:
            backend.reset()
        start = time.perf_counter()
        backend.step(a)
        total += time.perf_counter() - start
        if record:
            targets[t] = backend.joint_targets
    return total, targets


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
        start = time.perf_counter()
        for i, d in enumerate(datas):
            d.ctrl[:] = ctrl[t, i]
            for _ in range(n):
                mujoco.mj_step(m, d)
        total += time.perf_counter() - start
    return total


def bench(envs=(1, 16, 64), steps: int = 100, repeat: int = 3, threads: int = 1) -> list[dict]:
    scene = build_scene()
    rows = []
    for num_envs in envs:
        backend = CpuBackend(num_envs, scene=scene)
        actions = make_actions(num_envs, steps, backend.num_actions)
        _, ctrl = run_ours(backend, actions, record=True)  # warm-up and the ctrl to replay
        datas = [mujoco.MjData(scene.model) for _ in range(num_envs)]
        run_bare(scene, datas, ctrl[: min(steps, 10)])  # warm-up
        ours = min(run_ours(backend, actions)[0] for _ in range(repeat))
        bare = min(run_bare(scene, datas, ctrl) for _ in range(repeat))
        threaded = None
        if threads > 1 and num_envs > 1:
            pooled = CpuBackend(num_envs, scene=scene, num_threads=threads)
            run_ours(pooled, actions[:10])  # warm-up
            threaded = num_envs * steps / min(run_ours(pooled, actions)[0] for _ in range(repeat))
            pooled.close()
        same = np.array_equal(backend.qpos[:, : scene.model.nq], np.stack([d.qpos for d in datas]))
        rows.append(
            {
                "envs": num_envs,
                "ours_sps": num_envs * steps / ours,
                "bare_sps": num_envs * steps / bare,
                "ratio": bare / ours,
                "threaded_sps": threaded,
                "timestep_s": float(scene.model.opt.timestep),
                "same_final_state": bool(same),
            }
        )
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--steps", type=int, default=100, help="policy steps per run")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=min(8, len(os.sched_getaffinity(0))))
    args = parser.parse_args(argv)
    start = time.perf_counter()
    rows = bench(args.envs, args.steps, args.repeat, args.threads)
    print(
        f"G1 scene, physics dt {rows[0]['timestep_s']} s, decimation 4; "
        "env steps/s (policy steps, 4 physics substeps each), one thread unless stated"
    )
    threads_col = f"ours {args.threads} threads"
    print(
        f"{'envs':>5} {'ours steps/s':>13} {'bare mj_step steps/s':>21} {'ours/bare':>10} "
        f"{'same state':>11} {threads_col:>16}"
    )
    for r in rows:
        print(
            f"{r['envs']:>5} {r['ours_sps']:>13.0f} {r['bare_sps']:>21.0f} "
            f"{100 * r['ratio']:>9.0f}% {str(r['same_final_state']):>11} "
            + (f"{r['threaded_sps']:>16.0f}" if r["threaded_sps"] else f"{'-':>16}")
        )
    verdict = all(r["ratio"] >= 0.7 for r in rows)
    print(
        f"target ours/bare >= 70%: {'PASS' if verdict else 'FAIL'} ({time.perf_counter() - start:.0f} s)"
    )
    return 0 if verdict else 1


if __name__ == "__main__":
    raise SystemExit(main())
