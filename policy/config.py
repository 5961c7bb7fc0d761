"""Typed training configurations: every hyperparameter explicit (rsl_rl's defaults differ
from the paper's `tab:ppo_params`), one preset per stage at the paper's scale and a
`smoke` preset for a CPU laptop."""

from __future__ import annotations

import dataclasses
from typing import Literal

from hoidata.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO and distillation hyperparameters (`tab:ppo_params` where it gives them)."""

    num_steps_per_env: int = 32
    """Rollout steps per env per iteration (the horizon)."""
    num_learning_epochs: int = 3
    """Passes over each rollout."""
    num_mini_batches: int = 8
    """Mini-batches per epoch (the student's: env mini-batches, none dropped)."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    clip_param: float = 0.2
    """PPO ratio clip (and value clip)."""
    entropy_coef: float = 0.001
    """Entropy bonus coefficient."""
    value_loss_coef: float = 1.0
    """Value loss coefficient."""
    max_grad_norm: float = 1.0
    """Gradient norm clip, per network."""
    desired_kl: float = 0.01
    """Target KL of the adaptive learning-rate schedule."""
    learning_rate: float = 3e-4
    """Initial learning rate (Adam), adapted by the KL schedule."""
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    """Learning-rate schedule."""
    use_clipped_value_loss: bool = True
    """Clip the value update like the policy ratio (rsl_rl's default; the paper is silent)."""
    normalize_advantage_per_mini_batch: bool = False
    """Normalize advantages per mini-batch instead of over the whole rollout."""
    init_std: float = 1.0
    """Initial action standard deviation (Gaussian, state independent)."""
    obj_loss_coef: float = 1.0
    """lambda_obj: the Object Adapter's loss."""
    priv_loss_coef: float = 1.0
    """lambda_priv: the Privilege Adapter's loss."""
    distill_loss_coef: float = 1.0
    """lambda_distill: the student actor's behaviour cloning loss (stage 1; 0 in stage 2,
    where the student learns by PPO)."""
    student_learning_rate: float = 3e-4
    """Stage 1: the student's learning rate (its own Adam, not KL-adapted)."""
    depth_storage_dtype: Literal["float16", "float32"] = "float16"
    """dtype of the depth images in the rollout storage."""
    obs_normalization: bool = True
    """Empirical normalization of the networks' flat inputs (the paper is silent)."""


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Network sizes: `tab:ppo_params` and the appendix "Network Architecture"; the
    choices where they are silent are marked (docs/training.md)."""

    latent_dim: int = 256
    """z_priv and z_priv_hat width."""
    encoder_hidden_dims: tuple[int, ...] = (512, 256)
    """The teacher's privileged encoder (the paper is silent)."""
    actor_hidden_dims: tuple[int, ...] = (512, 256, 256)
    """Teacher and student actor MLP."""
    critic_hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Critic MLP."""
    activation: str = "elu"
    """Actor and critic activation (adapters and CNN: Mish)."""
    actor_output_init_scale: float = 0.01
    """The actors' last Linear layer starts with its default weights times this and a zero
    bias, so that the initial action means are near zero (the paper is silent; Andrychowicz
    et al. 2021, "What matters in on-policy RL": a 100x smaller policy output layer). With
    PyTorch's default init the 1806 normalized inputs made one Adam step at 3e-4 move the
    action means by ~0.05 std and the KL-adaptive rate fell to its 1e-5 floor within the
    first update (docs/training.md). 1.0: the default init."""
    depth_channels: tuple[int, ...] = (16, 32, 32)
    """The 3 Conv2d layers' channels (the paper is silent)."""
    depth_embed_dim: int = 64
    """The CNN's Linear embedding."""
    depth_hidden_dim: int = 64
    """Depth GRU hidden size."""
    object_embed_dim: int = 256
    """The Object Adapter's proprioception and command embedding."""
    object_hidden_dims: tuple[int, ...] = (256, 256)
    """The Object Adapter's MLP."""
    priv_hidden_dim: int = 256
    """The Privilege Adapter's pre-processing MLP and GRU width."""
    burn_in_fraction: float = 0.25
    """Detached leading fraction of each training sequence in the Privilege Adapter (T/4)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training stage."""

    stage: Literal[1, 2] = 1
    """1: teacher PPO with concurrent distillation; 2: student PPO."""
    num_envs: int = 4096
    """Parallel envs."""
    iterations: int = 3000
    """Learning iterations of this run (a resumed run adds them to the count)."""
    save_interval: int = 100
    """Checkpoint every this many iterations (and at the end)."""
    seed: int = 0
    """Seed of the env and of torch."""
    backend: Literal["cpu", "warp"] = "warp"
    """Simulation backend."""
    device: str = "cuda"
    """torch device of the networks and the env's tensors."""
    num_threads: int = 1
    """CPU backend: simulation threads."""
    torch_threads: int = 1
    """torch intra-op threads on a CPU device (0: torch's default). One is fastest for the
    small per-step batches here and leaves the cores to the simulation."""
    randomize: bool = True
    """Domain randomization (`tab:domain_rand`) as `sim.task.training_config` sets it."""
    compile: bool = False
    """Compile the task's per-step tensor work ahead of time (`sim.task.TaskConfig.compile`):
    a one-time compile of about a minute and a half (cached per task and machine), then the
    task's torch overhead is a fraction of the eager one (docs/sim.md); worth it on the CPU
    backend for any run longer than a few minutes (`bench/train.py` turns it on)."""
    object_kind: str = "box"
    """The object's kind for the randomization ranges: box, cart, skateboard, mesh."""
    ppo: PPOConfig = PPOConfig()
    """Algorithm hyperparameters."""
    networks: NetworkConfig = NetworkConfig()
    """Network sizes."""

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.iterations < 0 or self.save_interval < 1:
            raise ConfigError(
                f"num_envs and save_interval must be >= 1 and iterations >= 0, got "
                f"{self.num_envs}, {self.save_interval}, {self.iterations}"
            )
        if self.ppo.num_mini_batches > self.num_envs:
            raise ConfigError(
                f"num_mini_batches ({self.ppo.num_mini_batches}) exceeds num_envs ({self.num_envs}): "
                "every env mini-batch needs at least one env"
            )


PRESETS: dict[str, TrainConfig] = {
    "paper-stage1": TrainConfig(
        stage=1, num_envs=4096, iterations=3000, backend="warp", device="cuda"
    ),
    "paper-stage2": TrainConfig(
        stage=2,
        num_envs=512,
        iterations=3000,
        backend="warp",
        device="cuda",
        ppo=PPOConfig(distill_loss_coef=0.0),
    ),
    "smoke-stage1": TrainConfig(
        stage=1,
        num_envs=8,
        iterations=2,
        save_interval=1,
        backend="cpu",
        device="cpu",
        ppo=PPOConfig(num_steps_per_env=8, num_mini_batches=2),
    ),
    "smoke-stage2": TrainConfig(
        stage=2,
        num_envs=4,
        iterations=2,
        save_interval=1,
        backend="cpu",
        device="cpu",
        ppo=PPOConfig(num_steps_per_env=8, num_mini_batches=2, distill_loss_coef=0.0),
    ),
}
"""`vaic train stage1|stage2 --preset paper|smoke`: the paper's scale (4096 envs in stage 1,
512 in stage 2, GPU) and a CPU smoke run (a few envs, short horizon) with the paper's
hyperparameters otherwise."""


def preset(stage: int, name: str) -> TrainConfig:
    key = f"{name}-stage{stage}"
    if key not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; valid: paper, smoke")
    return PRESETS[key]
