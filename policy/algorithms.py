"""The two PPO subclasses of the VAIC training, for rsl_rl 5.5.1's stock OnPolicyRunner.

rsl_rl's PPO has no hook for extra losses, so each subclass carries its own update loop
(and calls the observation normalizers' update itself, as the stock loop does):

- `TeacherPPO` (stage 1): PPO on the privileged teacher, and, on the same rollout, the
  student trained concurrently: L_obj (s_obj_hat vs the clean object state), L_priv
  (z_priv_hat vs the teacher's z_priv), L_distill (student vs teacher action means), each
  weighted 1.0 (`tab:ppo_params`); depth is zero-injected by the env.
- `StudentPPO` (stage 2): the student acts and learns with PPO, the critic on privileged
  observations, the adapters still supervised online (L_obj, L_priv against the frozen
  stage-1 teacher's z_priv).

Both avoid the library's recurrent mini-batch generator (it drops num_envs % mini-batches
envs and pads trajectories): the student is trained on whole rollout chunks (T steps) of
env mini-batches that together hold every env (`torch.randperm(N).chunk(M)`), its state
restarting at dones. Depth is stored in the rollout as float16 (4096 envs x 32 steps of
float32 1x36x64 depth would be 1.2 GB).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_class, resolve_obs_groups
from tensordict import TensorDict
from torch import Tensor, nn

from policy.models import StudentPolicy, TeacherActor

_DTYPES = {"float16": torch.float16, "float32": torch.float32}


def _storage_obs(obs: TensorDict, depth_group: str, depth_dtype: str) -> TensorDict:
    """The observation template of the rollout storage: depth in `depth_dtype`."""
    if depth_dtype not in _DTYPES:
        raise ValueError(
            f"depth_storage_dtype must be one of {', '.join(_DTYPES)}, got {depth_dtype!r}"
        )
    out = obs.clone()
    out[depth_group] = obs[depth_group].to(_DTYPES[depth_dtype])
    return out


def _refuse_extensions(alg_cfg: dict, multi_gpu) -> None:
    for key in ("rnd_cfg", "symmetry_cfg"):
        if alg_cfg.get(key):
            raise ValueError(f"{key} is not supported by the VAIC algorithms")
    if multi_gpu is not None:
        raise ValueError("multi-GPU training is not supported by the VAIC algorithms")


class _VaicPPO(PPO):
    """Shared parts: the PPO loss with the adaptive learning rate, optimizer steps."""

    def _adapt_learning_rate(self, kl_mean: Tensor) -> None:
        if self.desired_kl is None or self.schedule != "adaptive":
            return
        if kl_mean > self.desired_kl * 2.0:
            self.learning_rate = max(1e-5, self.learning_rate / 1.5)
        elif self.desired_kl / 2.0 > kl_mean > 0.0:
            self.learning_rate = min(1e-2, self.learning_rate * 1.5)
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate

    def _ppo_loss(self, log_prob, entropy, values, params, kl_fn, old: dict) -> tuple[Tensor, dict]:
        """Surrogate + value_coef * value - entropy_coef * entropy on flat samples; `old` holds
        the rollout's actions_log_prob, advantages, returns, values, params (flat)."""
        with torch.no_grad():
            self._adapt_learning_rate(kl_fn(old["params"], params).mean())
        ratio = torch.exp(log_prob - old["actions_log_prob"].squeeze(-1))
        adv = old["advantages"].squeeze(-1)
        surrogate = torch.max(
            -adv * ratio, -adv * torch.clamp(ratio, 1.0 - self.clip_param, 1.0 + self.clip_param)
        ).mean()
        if self.use_clipped_value_loss:
            clipped = old["values"] + (values - old["values"]).clamp(
                -self.clip_param, self.clip_param
            )
            value_loss = torch.max(
                (values - old["returns"]).pow(2), (clipped - old["returns"]).pow(2)
            ).mean()
        else:
            value_loss = (old["returns"] - values).pow(2).mean()
        ent = entropy.mean()
        loss = surrogate + self.value_loss_coef * value_loss - self.entropy_coef * ent
        return loss, {"surrogate": surrogate, "value": value_loss, "entropy": ent}

    def _step(self, optimizer, loss: Tensor, modules: list[nn.Module], max_norm: float) -> None:
        optimizer.zero_grad()
        loss.backward()
        for m in modules:
            nn.utils.clip_grad_norm_(m.parameters(), max_norm)
        optimizer.step()

    def _old(self, idx: Tensor | slice, flat_envs: bool) -> dict:
        """Rollout quantities of env mini-batch idx (flat_envs: (T, N) indexed by env and
        flattened) or of flat sample indices idx."""
        st = self.storage

        def take(x):
            return x[:, idx].flatten(0, 1) if flat_envs else x.flatten(0, 1)[idx]

        return {
            "actions": take(st.actions),
            "actions_log_prob": take(st.actions_log_prob),
            "advantages": take(st.advantages),
            "returns": take(st.returns),
            "values": take(st.values),
            "params": tuple(take(p) for p in st.distribution_params),
        }

    def _mean(self, sums: dict, count: int) -> dict[str, float]:
        return {k: float(v) / max(count, 1) for k, v in sums.items()}


class TeacherPPO(_VaicPPO):
    """Stage 1: PPO on the teacher with concurrent distillation into the student."""

    def __init__(
        self,
        actor: TeacherActor,
        critic: nn.Module,
        storage: RolloutStorage,
        *,
        student: StudentPolicy,
        obj_loss_coef: float,
        priv_loss_coef: float,
        distill_loss_coef: float,
        student_learning_rate: float,
        **ppo_kwargs,
    ) -> None:
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.student = student.to(self.device)
        self.student_optimizer = torch.optim.Adam(
            self.student.parameters(), lr=student_learning_rate
        )
        self.obj_loss_coef = obj_loss_coef
        self.priv_loss_coef = priv_loss_coef
        self.distill_loss_coef = distill_loss_coef
        self._student_h0: tuple[Tensor, Tensor] | None = None

    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> TeacherPPO:
        alg_class, alg_cfg = resolve_class(cfg["algorithm"])
        _refuse_extensions(alg_cfg, cfg.get("multi_gpu"))
        actor_class, actor_cfg = resolve_class(cfg["actor"])
        critic_class, critic_cfg = resolve_class(cfg["critic"])
        student_class, student_cfg = resolve_class(cfg["student"])
        cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], ["actor", "critic"])
        actor = actor_class(obs, cfg["obs_groups"], "actor", env.num_actions, **actor_cfg).to(
            device
        )
        critic = critic_class(obs, cfg["obs_groups"], "critic", 1, **critic_cfg).to(device)
        student = student_class(num_actions=env.num_actions, **student_cfg).to(device)
        depth_dtype = alg_cfg.pop("depth_storage_dtype")
        storage = RolloutStorage(
            "rl",
            env.num_envs,
            cfg["num_steps_per_env"],
            _storage_obs(obs, student.layout.names.depth_group, depth_dtype),
            [env.num_actions],
            device,
        )
        return alg_class(actor, critic, storage, student=student, device=device, **alg_cfg)

    # -- rollout -----------------------------------------------------------------------

    def act(self, obs: TensorDict) -> Tensor:
        if self.storage.step == 0:  # the student's state at the start of this chunk
            self._student_h0 = self.student.state_or_zeros(obs.batch_size[0], self.device)
        actions = super().act(obs)
        self.student(obs)  # carry the student's recurrent state along the teacher's rollout
        return actions

    def process_env_step(self, obs, rewards, dones, extras) -> None:
        super().process_env_step(obs, rewards, dones, extras)
        self.student.reset(dones)

    # -- update ------------------------------------------------------------------------

    def update(self) -> dict[str, float]:
        losses = self._teacher_update()
        losses.update(self._student_update())
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)
        self.student.update_normalization(obs)
        self.storage.clear()
        return losses

    def _teacher_update(self) -> dict[str, float]:
        st = self.storage
        groups = list(dict.fromkeys([*self.actor.obs_groups, *self.critic.obs_groups]))
        total = st.num_transitions_per_env * st.num_envs
        flat = TensorDict({g: st.observations[g].flatten(0, 1) for g in groups}, batch_size=[total])
        sums = {"surrogate": 0.0, "value": 0.0, "entropy": 0.0}
        n = 0
        for _ in range(self.num_learning_epochs):
            for idx in torch.randperm(total, device=self.device).chunk(self.num_mini_batches):
                old = self._old(idx, flat_envs=False)
                batch = flat[idx]
                self.actor(batch, stochastic_output=True)
                log_prob = self.actor.get_output_log_prob(old["actions"])
                values = self.critic(batch)
                loss, terms = self._ppo_loss(
                    log_prob,
                    self.actor.output_entropy,
                    values,
                    self.actor.output_distribution_params,
                    self.actor.get_kl_divergence,
                    old,
                )
                self._step(self.optimizer, loss, [self.actor, self.critic], self.max_grad_norm)
                for k, v in terms.items():
                    sums[k] += v.item()
                n += 1
        return self._mean(sums, n)

    def distillation_targets(self) -> tuple[Tensor, Tensor]:
        """(z_priv (T, N, 256), teacher action means (T, N, A)) of the stored rollout."""
        st = self.storage
        t, n = st.num_transitions_per_env, st.num_envs
        flat = TensorDict(
            {g: st.observations[g].flatten(0, 1) for g in self.actor.obs_groups}, batch_size=[t * n]
        )
        with torch.no_grad():
            z = self.actor.encode(flat).reshape(t, n, -1)
            a = self.actor(flat).reshape(t, n, -1)
        return z, a

    def _student_update(self) -> dict[str, float]:
        st = self.storage
        names = self.student.layout.names
        z_priv, a_teacher = self.distillation_targets()
        h0 = self._student_h0 or self.student.zero_state(st.num_envs, self.device)
        h0 = (h0[0].clone(), h0[1].clone())  # normal tensors (made in inference mode)
        obs = st.observations
        dones = st.dones.squeeze(-1)
        sums = {"object": 0.0, "privileged": 0.0, "distill": 0.0}
        n = 0
        for _ in range(self.num_learning_epochs):
            for idx in torch.randperm(st.num_envs, device=self.device).chunk(self.num_mini_batches):
                mean, s_obj, z = self.student.sequence(
                    obs[names.student_group][:, idx],
                    obs[names.depth_group][:, idx],
                    dones[:, idx],
                    (h0[0][idx], h0[1][idx]),
                )
                l_obj = F.mse_loss(s_obj, obs[names.object_state_group][:, idx])
                l_priv = F.mse_loss(z, z_priv[:, idx])
                l_dist = F.mse_loss(mean, a_teacher[:, idx])
                loss = (
                    self.obj_loss_coef * l_obj
                    + self.priv_loss_coef * l_priv
                    + self.distill_loss_coef * l_dist
                )
                self._step(self.student_optimizer, loss, [self.student], self.max_grad_norm)
                sums["object"] += l_obj.item()
                sums["privileged"] += l_priv.item()
                sums["distill"] += l_dist.item()
                n += 1
        return self._mean(sums, n)

    # -- checkpoints -------------------------------------------------------------------

    def train_mode(self) -> None:
        super().train_mode()
        self.student.train()

    def eval_mode(self) -> None:
        super().eval_mode()
        self.student.eval()

    def save(self) -> dict:
        d = super().save()
        d["student_state_dict"] = self.student.state_dict()
        d["student_optimizer_state_dict"] = self.student_optimizer.state_dict()
        d["learning_rate"] = self.learning_rate
        return d

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        out = super().load(loaded_dict, load_cfg, strict)
        if load_cfg is None or load_cfg.get("student"):
            self.student.load_state_dict(loaded_dict["student_state_dict"], strict=strict)
        if load_cfg is None or load_cfg.get("optimizer"):
            self.student_optimizer.load_state_dict(loaded_dict["student_optimizer_state_dict"])
            self.learning_rate = float(loaded_dict.get("learning_rate", self.learning_rate))
        return out


class StudentPPO(_VaicPPO):
    """Stage 2: PPO on the student (critic on privileged observations) with the adapters
    supervised online against the clean object state and the frozen teacher's z_priv."""

    def __init__(
        self,
        actor: StudentPolicy,
        critic: nn.Module,
        storage: RolloutStorage,
        *,
        teacher: TeacherActor,
        obj_loss_coef: float,
        priv_loss_coef: float,
        distill_loss_coef: float,
        **ppo_kwargs,
    ) -> None:
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.teacher = teacher.to(self.device).eval()
        for p in self.teacher.parameters():
            p.requires_grad_(False)
        self.obj_loss_coef = obj_loss_coef
        self.priv_loss_coef = priv_loss_coef
        self.distill_loss_coef = distill_loss_coef
        self._h0: tuple[Tensor, Tensor] | None = None

    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> StudentPPO:
        alg_class, alg_cfg = resolve_class(cfg["algorithm"])
        _refuse_extensions(alg_cfg, cfg.get("multi_gpu"))
        actor_class, actor_cfg = resolve_class(cfg["actor"])
        critic_class, critic_cfg = resolve_class(cfg["critic"])
        teacher_class, teacher_cfg = resolve_class(cfg["teacher"])
        cfg["obs_groups"] = resolve_obs_groups(
            obs, cfg["obs_groups"], ["actor", "critic", "teacher"]
        )
        actor = actor_class(num_actions=env.num_actions, **actor_cfg).to(device)
        critic = critic_class(obs, cfg["obs_groups"], "critic", 1, **critic_cfg).to(device)
        teacher = teacher_class(obs, cfg["obs_groups"], "teacher", env.num_actions, **teacher_cfg)
        depth_dtype = alg_cfg.pop("depth_storage_dtype")
        storage = RolloutStorage(
            "rl",
            env.num_envs,
            cfg["num_steps_per_env"],
            _storage_obs(obs, actor.layout.names.depth_group, depth_dtype),
            [env.num_actions],
            device,
        )
        return alg_class(actor, critic, storage, teacher=teacher, device=device, **alg_cfg)

    def act(self, obs: TensorDict) -> Tensor:
        if self.storage.step == 0:
            self._h0 = self.actor.state_or_zeros(obs.batch_size[0], self.device)
        tr = self.transition
        tr.hidden_states = (None, None)  # the chunk's first state is kept in self._h0
        tr.actions = self.actor(obs, stochastic_output=True).detach()
        tr.values = self.critic(obs).detach()
        tr.actions_log_prob = self.actor.get_output_log_prob(tr.actions).detach()
        tr.distribution_params = tuple(p.detach() for p in self.actor.output_distribution_params)
        tr.observations = obs
        return tr.actions

    def update(self) -> dict[str, float]:
        st = self.storage
        names = self.actor.layout.names
        t, n_env = st.num_transitions_per_env, st.num_envs
        teacher_obs = TensorDict(
            {g: st.observations[g].flatten(0, 1) for g in self.teacher.obs_groups},
            batch_size=[t * n_env],
        )
        with torch.no_grad():
            z_priv = self.teacher.encode(teacher_obs).reshape(t, n_env, -1)
            a_teacher = self.teacher(teacher_obs).reshape(t, n_env, -1)
        h0 = self._h0 or self.actor.zero_state(n_env, self.device)
        h0 = (h0[0].clone(), h0[1].clone())
        obs = st.observations
        dones = st.dones.squeeze(-1)
        sums = {
            k: 0.0 for k in ("surrogate", "value", "entropy", "object", "privileged", "distill")
        }
        n = 0
        for _ in range(self.num_learning_epochs):
            for idx in torch.randperm(n_env, device=self.device).chunk(self.num_mini_batches):
                old = self._old(idx, flat_envs=True)
                mean, s_obj, z = self.actor.sequence(
                    obs[names.student_group][:, idx],
                    obs[names.depth_group][:, idx],
                    dones[:, idx],
                    (h0[0][idx], h0[1][idx]),
                )
                dist = self.actor.distribution
                dist.update(mean.flatten(0, 1))
                critic_obs = TensorDict(
                    {g: obs[g][:, idx].flatten(0, 1) for g in self.critic.obs_groups},
                    batch_size=[old["actions"].shape[0]],
                )
                loss, terms = self._ppo_loss(
                    dist.log_prob(old["actions"]),
                    dist.entropy,
                    self.critic(critic_obs),
                    dist.params,
                    dist.kl_divergence,
                    old,
                )
                terms["object"] = F.mse_loss(s_obj, obs[names.object_state_group][:, idx])
                terms["privileged"] = F.mse_loss(z, z_priv[:, idx])
                terms["distill"] = F.mse_loss(mean, a_teacher[:, idx])
                loss = (
                    loss
                    + self.obj_loss_coef * terms["object"]
                    + self.priv_loss_coef * terms["privileged"]
                    + self.distill_loss_coef * terms["distill"]
                )
                self._step(self.optimizer, loss, [self.actor, self.critic], self.max_grad_norm)
                for k, v in terms.items():
                    sums[k] += v.item()
                n += 1
        flat = st.observations.flatten(0, 1)
        self.actor.update_normalization(flat)
        self.critic.update_normalization(flat)
        st.clear()
        return self._mean(sums, n)

    def save(self) -> dict:
        d = super().save()
        d["teacher_state_dict"] = self.teacher.state_dict()
        d["learning_rate"] = self.learning_rate
        return d

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        out = super().load(loaded_dict, load_cfg, strict)
        if "teacher_state_dict" in loaded_dict:
            self.teacher.load_state_dict(loaded_dict["teacher_state_dict"], strict=strict)
        if load_cfg is None or load_cfg.get("optimizer"):
            self.learning_rate = float(loaded_dict.get("learning_rate", self.learning_rate))
        return out

    def init_from_stage1(self, stage1: dict) -> None:
        """Start from a stage-1 checkpoint: the student (all its modules), the critic, the
        frozen teacher (z_priv targets) and the teacher's learned action std as the
        student's initial std (the student's own std was not trained by distillation)."""
        self.actor.load_state_dict(stage1["student_state_dict"])
        self.critic.load_state_dict(stage1["critic_state_dict"])
        self.teacher.load_state_dict(stage1["actor_state_dict"])
        with torch.no_grad():
            self.actor.distribution.std_param.copy_(self.teacher.distribution.std_param)
