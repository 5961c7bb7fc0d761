"""The teacher actor and the student policy, as rsl_rl 5.5.1 models.

`TeacherActor` is an rsl_rl `MLPModel` whose latent is [z_priv, s_prop]: a privileged
encoder maps the (normalized) teacher group to z_priv (256), the actor MLP [512, 256, 256]
ELU maps z_priv and the student group's proprioception, previous actions and commands to
the 23 action means; Gaussian, state-independent std, initial std 1.0. The critic is
rsl_rl's stock `MLPModel` ([512, 256, 128] ELU) on the privileged group.

`StudentPolicy` is the deployable student: depth encoder -> Object Adapter -> T(s_obj_hat, P)
-> Privilege Adapter -> student actor, the actor with the teacher actor's exact shape (its
input is [z_priv_hat, s_prop], the same widths), so weights move between them.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP, EmpiricalNormalization
from rsl_rl.modules.distribution import GaussianDistribution
from tensordict import TensorDict
from torch import Tensor, nn

from policy.layout import PolicyLayout
from policy.networks import DepthEncoder, ObjectAdapter, PrivilegeAdapter, transformed_template


def scale_output_layer(mlp: nn.Module, scale: float) -> None:
    """Multiply the weights of `mlp`'s last Linear layer by `scale` and zero its bias (at
    initialization: `NetworkConfig.actor_output_init_scale`)."""
    if scale == 1.0:
        return
    last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(scale)
        last.bias.zero_()


def _cols(x: Tensor, ranges) -> Tensor:
    return torch.cat([x[..., a:b] for a, b in ranges], -1)


class TeacherActor(MLPModel):
    """The privileged teacher (see the module doc). Its obs set must be [teacher, student]."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        layout: Mapping,
        latent_dim: int = 256,
        encoder_hidden_dims: tuple[int, ...] | list[int] = (512, 256),
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 256),
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
        output_init_scale: float = 1.0,
    ) -> None:
        lay = PolicyLayout.from_dict(layout)
        groups = list(obs_groups[obs_set])
        if groups != [lay.names.teacher_group, lay.names.student_group]:
            raise ValueError(f"the teacher actor reads [teacher, student], got {groups}")
        self.priv_latent_dim = latent_dim
        self.teacher_dim = lay.teacher_dim
        self.prop_ranges = [(a + lay.teacher_dim, b + lay.teacher_dim) for a, b in lay.prop_ranges]
        self.prop_dim = lay.prop_dim
        super().__init__(
            obs,
            obs_groups,
            obs_set,
            output_dim,
            hidden_dims,
            activation,
            obs_normalization,
            distribution_cfg,
        )
        self.encoder = MLP(lay.teacher_dim, latent_dim, encoder_hidden_dims, activation)
        scale_output_layer(self.mlp, output_init_scale)

    def _get_latent_dim(self) -> int:
        return self.priv_latent_dim + self.prop_dim

    def _normalized(self, obs: TensorDict) -> Tensor:
        x = torch.cat([obs[g] for g in self.obs_groups], dim=-1)
        return self.obs_normalizer(x)

    def encode(self, obs: TensorDict) -> Tensor:
        """z_priv (..., 256) of the privileged observations."""
        return self.encoder(self._normalized(obs)[..., : self.teacher_dim])

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> Tensor:
        x = self._normalized(obs)
        return torch.cat([self.encoder(x[..., : self.teacher_dim]), _cols(x, self.prop_ranges)], -1)

    def as_jit(self) -> nn.Module:
        raise NotImplementedError("export the teacher with policy.export (ONNX, contract C2)")

    def as_onnx(self, verbose: bool = False) -> nn.Module:
        raise NotImplementedError("export the teacher with policy.export (ONNX, contract C2)")


class StudentPolicy(nn.Module):
    """The deployable student (see the module doc), with rsl_rl's model interface for the
    stage-2 PPO (step mode with an internal recurrent state, Gaussian actions).

    Recurrent state: (h_depth (B, 64), h_priv (B, 256))."""

    is_recurrent: bool = True

    def __init__(
        self,
        layout: Mapping,
        num_actions: int = 23,
        latent_dim: int = 256,
        actor_hidden_dims: tuple[int, ...] | list[int] = (512, 256, 256),
        activation: str = "elu",
        depth_channels: tuple[int, ...] | list[int] = (16, 32, 32),
        depth_embed_dim: int = 64,
        depth_hidden_dim: int = 64,
        object_embed_dim: int = 256,
        object_hidden_dims: tuple[int, ...] | list[int] = (256, 256),
        priv_hidden_dim: int = 256,
        burn_in_fraction: float = 0.25,
        init_std: float = 1.0,
        obs_normalization: bool = True,
        output_init_scale: float = 1.0,
    ) -> None:
        super().__init__()
        lay = PolicyLayout.from_dict(layout)
        self.layout = lay
        self.num_actions = num_actions
        self.burn_in_fraction = burn_in_fraction
        p = lay.prop_dim
        self.obs_normalization = obs_normalization
        self.prop_normalizer = EmpiricalNormalization(p) if obs_normalization else nn.Identity()
        self.depth_encoder = DepthEncoder(
            lay.depth_shape,
            tuple(depth_channels),
            embed_dim=depth_embed_dim,
            hidden_dim=depth_hidden_dim,
        )
        self.object_adapter = ObjectAdapter(
            p, depth_hidden_dim, lay.object_state_dim, object_embed_dim, tuple(object_hidden_dims)
        )
        self.privilege_adapter = PrivilegeAdapter(
            p + 3 * lay.template_points, priv_hidden_dim, latent_dim
        )
        self.actor = MLP(latent_dim + p, num_actions, actor_hidden_dims, activation)
        scale_output_layer(self.actor, output_init_scale)
        self.distribution = GaussianDistribution(num_actions, init_std=init_std)
        self.hidden: tuple[Tensor, Tensor] | None = None
        self.last_object_state: Tensor | None = None

    # -- pure functions of inputs and state (training, rollouts and the export) ---------

    def zero_state(self, batch: int, device=None) -> tuple[Tensor, Tensor]:
        dev = device if device is not None else next(self.parameters()).device
        return (
            torch.zeros(batch, self.depth_encoder.hidden_dim, device=dev),
            torch.zeros(batch, self.privilege_adapter.hidden_dim, device=dev),
        )

    def _split(self, student: Tensor) -> tuple[Tensor, Tensor]:
        prop = self.prop_normalizer(
            _cols(student, self.layout.prop_ranges).reshape(-1, self.layout.prop_dim)
        )
        prop = prop.reshape(*student.shape[:-1], -1)
        a, b = self.layout.template_range
        return prop, student[..., a:b]

    def core_step(self, student: Tensor, depth: Tensor, h_depth: Tensor, h_priv: Tensor):
        """One step: (action mean (B, A), s_obj_hat (B, k), z_priv_hat (B, 256), h_depth,
        h_priv) from the student group (B, D_s), depth (B, 1, 36, 64) and the state."""
        prop, tpl = self._split(student)
        z_d, h_depth = self.depth_encoder.step(self.depth_encoder.features(depth), h_depth)
        s_obj = self.object_adapter(prop, z_d)
        geo = transformed_template(
            s_obj, tpl, self.layout.object_pos_range, self.layout.object_rot6d_range
        )
        z, h_priv = self.privilege_adapter.step(torch.cat([prop, geo], -1), h_priv)
        mean = self.actor(torch.cat([z, prop], -1))
        return mean, s_obj, z, h_depth, h_priv

    def sequence(
        self, student: Tensor, depth: Tensor, dones: Tensor, state: tuple[Tensor, Tensor]
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Over a rollout chunk: (action mean (T, B, A), s_obj_hat (T, B, k), z_priv_hat
        (T, B, 256)) from student (T, B, D_s), depth (T, B, 1, H, W), dones (T, B) (done
        after step t: the state restarts before step t + 1) and the state at step 0.
        The Privilege Adapter's first int(T * burn_in_fraction) steps are detached."""
        steps = student.shape[0]
        done = dones.reshape(steps, -1).bool()
        starts = torch.zeros_like(done)
        starts[1:] = done[:-1]
        prop, tpl = self._split(student)
        feat = self.depth_encoder.features(depth)
        h = state[0]
        z_depth = []
        for t in range(steps):
            h = h * (~starts[t]).to(h.dtype).unsqueeze(-1)
            z_t, h = self.depth_encoder.step(feat[t], h)
            z_depth.append(z_t)
        s_obj = self.object_adapter(prop, torch.stack(z_depth))
        geo = transformed_template(
            s_obj, tpl, self.layout.object_pos_range, self.layout.object_rot6d_range
        )
        burn_in = int(steps * self.burn_in_fraction)
        z = self.privilege_adapter.sequence(torch.cat([prop, geo], -1), state[1], starts, burn_in)
        mean = self.actor(torch.cat([z, prop], -1))
        return mean, s_obj, z

    # -- rsl_rl model interface (step mode keeps the state) ------------------------------

    def forward(
        self, obs: TensorDict, masks=None, hidden_state=None, stochastic_output: bool = False
    ) -> Tensor:
        names = self.layout.names
        student, depth = obs[names.student_group], obs[names.depth_group]
        if self.hidden is None:
            self.hidden = self.zero_state(student.shape[0], student.device)
        mean, s_obj, _, h_d, h_p = self.core_step(student, depth.float(), *self.hidden)
        self.hidden = (h_d, h_p)
        self.last_object_state = s_obj
        if stochastic_output:
            self.distribution.update(mean)
            return self.distribution.sample()
        return mean

    def reset(self, dones: Tensor | None = None, hidden_state=None) -> None:
        if dones is None or self.hidden is None:
            self.hidden = None if hidden_state is None else hidden_state
            return
        keep = (dones == 0).to(self.hidden[0].dtype).unsqueeze(-1)
        self.hidden = (self.hidden[0] * keep, self.hidden[1] * keep)

    def get_hidden_state(self) -> tuple[Tensor, Tensor] | None:
        return self.hidden

    def state_or_zeros(self, batch: int, device) -> tuple[Tensor, Tensor]:
        if self.hidden is None:
            return self.zero_state(batch, device)
        return (self.hidden[0].clone(), self.hidden[1].clone())

    def detach_hidden_state(self, dones=None) -> None:
        if self.hidden is not None:
            self.hidden = (self.hidden[0].detach(), self.hidden[1].detach())

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            s = obs[self.layout.names.student_group]
            self.prop_normalizer.update(
                _cols(s, self.layout.prop_ranges).reshape(-1, self.layout.prop_dim)
            )

    @property
    def output_mean(self) -> Tensor:
        return self.distribution.mean

    @property
    def output_std(self) -> Tensor:
        if self.distribution._distribution is None:
            return self.distribution.std_param.detach()
        return self.distribution.std

    @property
    def output_entropy(self) -> Tensor:
        return self.distribution.entropy

    @property
    def output_distribution_params(self) -> tuple[Tensor, ...]:
        return self.distribution.params

    def get_output_log_prob(self, outputs: Tensor) -> Tensor:
        return self.distribution.log_prob(outputs)

    def get_kl_divergence(self, old_params, new_params) -> Tensor:
        return self.distribution.kl_divergence(old_params, new_params)
