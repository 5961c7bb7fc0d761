"""Run a training stage: the task env, rsl_rl's OnPolicyRunner with our PPO subclasses and
models (named by `class_name`), checkpoints, resume, the stage-1 -> stage-2 transfer, the
learning-curve PNG. `vaic train stage1|stage2` (vaic/train_cli.py) calls `train`.

Run folder: RUN/stage<k>/ holds model_<K>.pt (every `save_interval` iterations, at the
end and on Ctrl-C / SIGTERM), metrics.jsonl (one JSON object per iteration), the
TensorBoard event files, curves.png and config.json.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from hoidata.atomic import atomic_path, ensure_writable_dir
from hoidata.errors import ConfigError
from policy.config import TrainConfig
from policy.layout import PolicyLayout, layout_from_env
from policy.runner import VaicLogger, VaicRunner, checkpoints, load_checkpoint


class StepTimer:
    """The env, with the seconds spent in `step` counted (the simulator's share of an
    iteration); everything else is the env's own."""

    def __init__(self, env) -> None:
        self.__dict__["env"] = env
        self.__dict__["seconds"] = 0.0

    def step(self, actions):
        t0 = time.perf_counter()
        out = self.env.step(actions)
        self.__dict__["seconds"] += time.perf_counter() - t0
        return out

    def pop(self) -> float:
        s = self.seconds
        self.__dict__["seconds"] = 0.0
        return s

    def __getattr__(self, name):
        return getattr(self.env, name)

    def __setattr__(self, name, value):
        setattr(self.env, name, value)


def build_env(
    cfg: TrainConfig,
    motions: Sequence[Path],
    *,
    cache_dir: Path | None = None,
    object_folder: Path | None = None,
):
    """The task env of the stage (`sim.task.training_config`), on cfg's backend and device."""
    from sim.task import TrackingEnv, training_config

    if not motions:
        raise ConfigError("no motion files: give --motions with retargeted motions (vaic retarget)")
    task = training_config(cfg.stage, list(motions), object_kind=cfg.object_kind)
    task = dataclasses.replace(
        task,
        device=cfg.device,
        cache_dir=cache_dir,
        object_folder=object_folder,
        randomization=task.randomization if cfg.randomize else None,
        compile=cfg.compile,
    )
    return TrackingEnv(
        task, cfg.num_envs, seed=cfg.seed, backend=cfg.backend, num_threads=cfg.num_threads
    )


def motion_files(folder_or_files: Sequence[Path]) -> list[Path]:
    """Motion files (`vaic retarget` outputs) in the given files and folders."""
    from hoidata.motion import is_motion_file

    out: list[Path] = []
    for p in map(Path, folder_or_files):
        if p.is_dir():
            out += sorted(q for q in p.glob("*.npz") if is_motion_file(q))
        elif p.is_file():
            out.append(p)
        else:
            raise ConfigError(f"{p}: --motions: no such file or folder")
    if not out:
        raise ConfigError(f"no motion files in {', '.join(map(str, folder_or_files))}")
    return out


def runner_config(cfg: TrainConfig, layout: PolicyLayout) -> dict:
    """The rsl_rl runner configuration of a stage: every hyperparameter explicit."""
    p, n = cfg.ppo, cfg.networks
    names = layout.names
    gauss = {
        "class_name": "GaussianDistribution",
        "init_std": p.init_std,
        "std_type": "scalar",
        "learn_std": True,
    }
    teacher = {
        "class_name": "policy.models:TeacherActor",
        "layout": layout.to_dict(),
        "latent_dim": n.latent_dim,
        "encoder_hidden_dims": list(n.encoder_hidden_dims),
        "hidden_dims": list(n.actor_hidden_dims),
        "activation": n.activation,
        "obs_normalization": p.obs_normalization,
        "distribution_cfg": gauss,
        "output_init_scale": n.actor_output_init_scale,
    }
    critic = {
        "class_name": "rsl_rl.models:MLPModel",
        "hidden_dims": list(n.critic_hidden_dims),
        "activation": n.activation,
        "obs_normalization": p.obs_normalization,
        "distribution_cfg": None,
    }
    student = {
        "class_name": "policy.models:StudentPolicy",
        "layout": layout.to_dict(),
        "latent_dim": n.latent_dim,
        "actor_hidden_dims": list(n.actor_hidden_dims),
        "activation": n.activation,
        "depth_channels": list(n.depth_channels),
        "depth_embed_dim": n.depth_embed_dim,
        "depth_hidden_dim": n.depth_hidden_dim,
        "object_embed_dim": n.object_embed_dim,
        "object_hidden_dims": list(n.object_hidden_dims),
        "priv_hidden_dim": n.priv_hidden_dim,
        "burn_in_fraction": n.burn_in_fraction,
        "init_std": p.init_std,
        "obs_normalization": p.obs_normalization,
        "output_init_scale": n.actor_output_init_scale,
    }
    algorithm = {
        "num_learning_epochs": p.num_learning_epochs,
        "num_mini_batches": p.num_mini_batches,
        "clip_param": p.clip_param,
        "gamma": p.gamma,
        "lam": p.lam,
        "value_loss_coef": p.value_loss_coef,
        "entropy_coef": p.entropy_coef,
        "learning_rate": p.learning_rate,
        "max_grad_norm": p.max_grad_norm,
        "optimizer": "adam",
        "use_clipped_value_loss": p.use_clipped_value_loss,
        "schedule": p.schedule,
        "desired_kl": p.desired_kl,
        "normalize_advantage_per_mini_batch": p.normalize_advantage_per_mini_batch,
        "use_mixed_precision": False,
        "rnd_cfg": None,
        "symmetry_cfg": None,
        "obj_loss_coef": p.obj_loss_coef,
        "priv_loss_coef": p.priv_loss_coef,
        "distill_loss_coef": p.distill_loss_coef,
        "depth_storage_dtype": p.depth_storage_dtype,
    }
    common = {
        "num_steps_per_env": p.num_steps_per_env,
        "save_interval": cfg.save_interval,
        "logger": "tensorboard",
        "check_for_nan": True,
        "torch_compile_mode": None,
    }
    if cfg.stage == 1:
        algorithm = {
            "class_name": "policy.algorithms:TeacherPPO",
            **algorithm,
            "student_learning_rate": p.student_learning_rate,
        }
        return {
            "algorithm": algorithm,
            "actor": teacher,
            "critic": critic,
            "student": student,
            "obs_groups": {
                "actor": [names.teacher_group, names.student_group],
                "critic": [layout.critic_group],
            },
            **common,
        }
    algorithm = {"class_name": "policy.algorithms:StudentPPO", **algorithm}
    return {
        "algorithm": algorithm,
        "actor": student,
        "critic": critic,
        "teacher": teacher,
        "obs_groups": {
            "actor": [names.student_group, names.depth_group],
            "critic": [layout.critic_group],
            "teacher": [names.teacher_group, names.student_group],
        },
        **common,
    }


def _plain(x):
    return json.loads(json.dumps(x, default=str))


@dataclasses.dataclass
class TrainResult:
    """What a training run left behind."""

    stage_dir: Path
    checkpoint: Path
    last_iteration: int
    """The last iteration completed (or cut short, when interrupted)."""
    interrupted: bool
    metrics: list[dict]
    curves_png: Path | None


def _check_layout(saved: dict, layout: PolicyLayout, path: Path) -> None:
    got = (saved.get("infos") or {}).get("layout")
    if got is not None and PolicyLayout.from_dict(got) != layout:
        raise ConfigError(
            f"{path}: the checkpoint's observation layout differs from this env's "
            "(other task settings or another env version)"
        )


class _Interrupted(Exception):
    pass


def train(
    cfg: TrainConfig,
    motions: Sequence[Path],
    run_dir: Path,
    *,
    resume: bool = False,
    init: Path | None = None,
    console=None,
    cache_dir: Path | None = None,
    object_folder: Path | None = None,
    env=None,
) -> TrainResult:
    """Train stage cfg.stage into run_dir/stage<k> (see the module doc); returns where the
    last checkpoint is. `env`: an already built env (tests, benchmarks)."""
    stage_dir = ensure_writable_dir(Path(run_dir) / f"stage{cfg.stage}")
    existing = checkpoints(stage_dir)
    if existing and not resume:
        raise ConfigError(
            f"{stage_dir} already holds checkpoints ({existing[-1].name}); pass --resume to "
            "continue it, or another --out"
        )
    if resume and not existing:
        raise ConfigError(f"{stage_dir}: --resume, but there is no checkpoint to resume from")
    torch.manual_seed(cfg.seed)
    threads_before = torch.get_num_threads()
    if cfg.torch_threads > 0 and torch.device(cfg.device).type == "cpu":
        torch.set_num_threads(cfg.torch_threads)
    if env is None:
        env = build_env(cfg, motions, cache_dir=cache_dir, object_folder=object_folder)
    timer = StepTimer(env)
    obs = env.get_observations()
    frame = getattr(env, "object_state_frame", "root (pelvis) frame")
    layout = layout_from_env(obs, env.observation_layout, object_state_frame=str(frame))
    rcfg = runner_config(cfg, layout)
    runner = VaicRunner(timer, rcfg, log_dir=str(stage_dir), device=cfg.device)
    runner.logger = VaicLogger(runner.logger, stage_dir / "metrics.jsonl", console, timer)
    # the code state stored beside the run (RUN/stage<k>/git/): this repository's
    runner.logger.git_status_repos = [str(Path(__file__).resolve())]
    runner.infos = _plain(
        {
            "stage": cfg.stage,
            "layout": layout.to_dict(),
            "runner_cfg": rcfg,
            "train_config": dataclasses.asdict(cfg),
            "motions": [str(m) for m in motions],
            "num_actions": int(env.num_actions),
        }
    )
    with atomic_path(stage_dir / "config.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(runner.infos, indent=2))
    if resume:
        _check_layout(load_checkpoint(existing[-1]), layout, existing[-1])
        runner.load(str(existing[-1]))
    elif cfg.stage == 2:
        src = init
        if src is None:
            found = checkpoints(Path(run_dir) / "stage1")
            if not found:
                raise ConfigError(
                    f"stage 2 starts from a stage-1 checkpoint: none in {Path(run_dir) / 'stage1'}; "
                    "pass --init RUN/stage1/model_K.pt"
                )
            src = found[-1]
        stage1 = load_checkpoint(src, map_location=cfg.device)
        if "student_state_dict" not in stage1:
            raise ConfigError(f"{src}: not a stage-1 checkpoint (no student_state_dict)")
        _check_layout(stage1, layout, Path(src))
        runner.alg.init_from_stage1(stage1)
        runner.infos["init"] = str(src)

    def _stop(signum, frame):
        raise _Interrupted(signum)

    old = signal.signal(signal.SIGTERM, _stop)
    interrupted = False
    try:
        runner.learn(cfg.iterations)
    except (KeyboardInterrupt, _Interrupted):
        interrupted = True
        runner.save(
            str(stage_dir / f"model_{runner.current_learning_iteration}.pt"), {"interrupted": True}
        )
    finally:
        signal.signal(signal.SIGTERM, old)
        torch.set_num_threads(threads_before)
        w = runner.logger.writer
        if w is not None and hasattr(w, "close"):
            w.close()
    metrics = read_metrics(stage_dir / "metrics.jsonl")
    png = (
        plot_curves(metrics, stage_dir / "curves.png", title=f"stage {cfg.stage}")
        if metrics
        else None
    )
    return TrainResult(
        stage_dir,
        checkpoints(stage_dir)[-1],
        runner.current_learning_iteration,
        interrupted,
        metrics,
        png,
    )


def read_metrics(path: Path) -> list[dict]:
    if not Path(path).is_file():
        return []
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def plot_curves(
    metrics: list[dict], png: Path, title: str = "", baseline: dict | None = None
) -> Path:
    """The learning curves (mean reward, mean episode length, losses) as a PNG, atomically.
    `baseline`: {"mean_reward": r, "mean_episode_length": l} drawn as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [m["env_steps"] for m in metrics]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, key, label in (
        (axes[0], "mean_reward", "mean episode return"),
        (axes[1], "mean_episode_length", "mean episode length (steps)"),
    ):
        xs = [s for s, m in zip(steps, metrics, strict=True) if m.get(key) is not None]
        ys = [m[key] for m in metrics if m.get(key) is not None]
        ax.plot(xs, ys, label="policy")
        if baseline and baseline.get(key) is not None:
            ax.axhline(baseline[key], ls="--", color="gray", label="zero action")
        ax.set_xlabel("env steps")
        ax.set_title(label)
        ax.legend()
    for key in sorted({k for m in metrics for k in m if k.startswith("loss_")}):
        vals = [(s, m[key]) for s, m in zip(steps, metrics, strict=True) if m.get(key) is not None]
        if vals:
            axes[2].plot(*zip(*vals, strict=True), label=key[5:])
    axes[2].set_yscale("symlog", linthresh=1e-3)
    axes[2].set_xlabel("env steps")
    axes[2].set_title("losses")
    axes[2].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(png, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return Path(png)
