"""Stage-1 learning proof on the CPU: teacher PPO with concurrent distillation on the shared
OMOMO clip for a fixed wall-clock budget, against the zero-action policy, in the same run.

    python bench/train.py [--envs 32] [--budget-min 20] [--out DIR] [--clip PT]
                          [--motion NPZ] [--threads 1] [--baseline-steps 400] [--json PATH]
                          [--backend cpu|warp] [--device cpu|cuda]

On a GPU machine (the Warp backend at the paper's 4096 envs, about 8 minutes):

    python bench/train.py --backend warp --device cuda --envs 4096 --budget-min 8 \
        --baseline-steps 0 --motion MOTION.npz --out $OUT/bench --json $OUT/bench.json

- The clip is retargeted once (the default pipeline) into DIR/motions unless --motion
  names a motion file.
- Zero-action baseline: the same stage-1 task (same seed, randomization, random starts)
  stepped with zero actions for --baseline-steps steps; its mean episode return and length
  over the episodes that ended (the same 100-episode window rsl_rl's logger uses).
- Training: `policy.train.train` with the smoke preset's scale raised to --envs envs and
  the paper's hyperparameters (horizon 32, 8 mini-batches, 3 epochs, ...), stopped after
  --budget-min minutes by a SIGTERM to itself (the training's interrupt path: it writes a
  last checkpoint). The simulator's share is the time spent in `env.step`.
- Prints a table: env-steps/s, the simulator's share, mean episode return and length of
  the first 5 iterations, of the last 5 and of the zero-action policy, and the losses;
  writes DIR/run/stage1/curves.png with the baseline drawn in.

Numbers depend on the load of the machine; say so when reporting them.
"""

from __future__ import annotations

import _env  # noqa: F401  (sys.path and MENAGERIE_ROOT, before the repo's packages)

_env.setup(one_core=False, one_blas_thread=True)

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

DEFAULT_CLIP = _env.DEFAULT_CLIP


def zero_action_baseline(env, steps: int) -> dict:
    """Mean return and length of the episodes that end while stepping zero actions."""
    n = env.num_envs
    ret = torch.zeros(n)
    length = torch.zeros(n)
    returns, lengths = [], []
    zeros = torch.zeros(n, env.num_actions, device=env.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, r, d, _ = env.step(zeros)
        ret += r.cpu()
        length += 1
        done = d.cpu().bool()
        returns += ret[done].tolist()
        lengths += length[done].tolist()
        ret[done] = 0
        length[done] = 0
    wall = time.perf_counter() - t0
    returns, lengths = returns[-100:], lengths[-100:]
    return {
        "mean_reward": statistics.mean(returns) if returns else None,
        "mean_episode_length": statistics.mean(lengths) if lengths else None,
        "episodes": len(returns),
        "env_steps_per_s": n * steps / wall,
    }


def _mean(rows: list[dict], key: str) -> float | None:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return sum(vals) / len(vals) if vals else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--budget-min", type=float, default=20.0)
    parser.add_argument("--out", type=Path, default=Path("out/bench_train"))
    parser.add_argument("--clip", type=Path, default=DEFAULT_CLIP)
    parser.add_argument("--motion", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=1, help="simulation threads")
    parser.add_argument("--baseline-steps", type=int, default=400)
    parser.add_argument("--no-randomize", action="store_true")
    parser.add_argument(
        "--no-compile", action="store_true", help="the task uncompiled (TaskConfig.compile)"
    )
    parser.add_argument("--backend", choices=["cpu", "warp"], default="cpu")
    parser.add_argument("--device", default="cpu", help="torch device (cuda with --backend warp)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    from rich.console import Console
    from rich.table import Table

    from policy.config import PPOConfig, TrainConfig
    from policy.train import build_env, plot_curves, train

    console = Console(stderr=True)
    out = args.out
    motion = args.motion
    if motion is None:
        (out / "motions").mkdir(parents=True, exist_ok=True)
        motion = out / "motions" / f"{args.clip.stem}.npz"
        if not motion.is_file():
            console.print(f"retargeting {args.clip.name}")
            from hoidata.readers import load_clip
            from retarget.pipeline import retarget_clip

            retarget_clip(load_clip(args.clip)).motion.save(motion)
    cfg = TrainConfig(
        stage=1,
        num_envs=args.envs,
        iterations=100000,
        save_interval=25,
        backend="cpu",
        device="cpu",
        num_threads=args.threads,
        randomize=not args.no_randomize,
        compile=not args.no_compile,
        ppo=PPOConfig(),
    )
    torch.set_num_threads(cfg.torch_threads)
    cache = out / "cache"
    baseline = {
        "mean_reward": None,
        "mean_episode_length": None,
        "episodes": 0,
        "env_steps_per_s": float("nan"),
    }
    if args.baseline_steps > 0:
        console.print(f"zero-action baseline: {args.baseline_steps} steps x {args.envs} envs")
        env0 = build_env(cfg, [motion], cache_dir=cache)
        baseline = zero_action_baseline(env0, args.baseline_steps)
        env0.close()
    run = out / "run"
    if (run / "stage1").exists():
        import shutil

        shutil.rmtree(run / "stage1")
    budget_s = args.budget_min * 60.0
    timer = threading.Timer(budget_s, lambda: os.kill(os.getpid(), signal.SIGTERM))
    timer.daemon = True
    console.print(f"stage 1: {args.envs} envs, budget {args.budget_min:.1f} min")
    t0 = time.perf_counter()
    timer.start()
    result = train(cfg, [motion], run, console=console, cache_dir=cache)
    timer.cancel()
    wall = time.perf_counter() - t0
    m = result.metrics
    first, last = m[:5], m[-5:]
    png = plot_curves(
        m,
        result.stage_dir / "curves.png",
        title=f"stage 1, {args.envs} envs, {wall / 60:.1f} min on this CPU",
        baseline=baseline,
    )
    sim_s = sum(r["sim_s"] or 0.0 for r in m)
    it_s = sum(r["collect_s"] + r["learn_s"] for r in m)
    summary = {
        "envs": args.envs,
        "iterations": len(m),
        "env_steps": m[-1]["env_steps"] if m else 0,
        "wall_s": wall,
        "env_steps_per_s": (m[-1]["env_steps"] / it_s) if m else None,
        "sim_share": sim_s / it_s if it_s else None,
        "first5": {k: _mean(first, k) for k in ("mean_reward", "mean_episode_length")},
        "last5": {k: _mean(last, k) for k in ("mean_reward", "mean_episode_length")},
        "zero_action": baseline,
        "last_losses": {k: v for k, v in (m[-1] if m else {}).items() if k.startswith("loss_")},
        "checkpoint": str(result.checkpoint),
        "curves_png": str(png),
        "cpu_count": os.cpu_count(),
        "load_avg": os.getloadavg(),
    }
    table = Table(
        title=f"stage 1 on the CPU: {summary['iterations']} iterations, "
        f"{summary['env_steps']} env steps in {wall / 60:.1f} min"
    )
    for col in ("", "mean episode return", "mean episode length (steps)"):
        table.add_column(col)

    def fmt(x):
        return "-" if x is None else f"{x:.2f}"

    table.add_row("zero action", fmt(baseline["mean_reward"]), fmt(baseline["mean_episode_length"]))
    table.add_row(
        "first 5 iterations",
        fmt(summary["first5"]["mean_reward"]),
        fmt(summary["first5"]["mean_episode_length"]),
    )
    table.add_row(
        "last 5 iterations",
        fmt(summary["last5"]["mean_reward"]),
        fmt(summary["last5"]["mean_episode_length"]),
    )
    Console().print(table)
    print(
        f"env-steps/s {fmt(summary['env_steps_per_s'])} (zero-action stepping alone: "
        f"{baseline['env_steps_per_s']:.0f}), simulator share {100 * (summary['sim_share'] or 0):.0f}%, "
        f"load average {summary['load_avg'][0]:.1f} on {summary['cpu_count']} cores"
    )
    print(
        "last losses: " + ", ".join(f"{k[5:]} {v:.4g}" for k, v in summary["last_losses"].items())
    )
    print(f"curves: {png}\ncheckpoint: {result.checkpoint}")
    if args.json is not None:
        args.json.write_text(json.dumps({"summary": summary, "metrics": m}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
