"""The VAIC student's building blocks, as the paper's appendix "Network Architecture" gives
them (sizes in `tab:ppo_params`); where it is silent the choice is named here and in
docs/training.md.

Shapes: B batch (envs), T time; recurrent state tensors are (B, H) (batch first, as the
exported policy file carries them) and become (1, B, H) only inside nn.GRU.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hoidata.objects.template import template_from_object_state_torch


def mlp(sizes: list[int], activation: type[nn.Module], last_activation: bool) -> nn.Sequential:
    """Linear layers through `sizes` (input, hidden..., output), `activation` between them and,
    with `last_activation`, after the last."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_activation:
            layers.append(activation())
    return nn.Sequential(*layers)


def _conv_out(size: int, kernel: int, stride: int, padding: int) -> int:
    return (size + 2 * padding - kernel) // stride + 1


class DepthEncoder(nn.Module):
    """Temporal depth encoder: 3 Conv2d (kernel 5, stride 2, Mish), flatten, Linear to 64
    (Mish), GRU (hidden 64, no burn-in), LayerNorm: depth (B, 1, 36, 64) m -> z_depth (B, 64).

    Choices where the paper is silent: channels 16, 32, 32 and padding 2 (36x64 -> 18x32
    -> 9x16 -> 5x8); the image is divided by `max_depth_m` (3.0, the camera's far clamp) so
    that its values lie in [0, 1] and the zero-injected stage-1 image stays zero."""

    def __init__(
        self,
        image_shape: tuple[int, int, int] = (1, 36, 64),
        channels: tuple[int, ...] = (16, 32, 32),
        kernel: int = 5,
        stride: int = 2,
        embed_dim: int = 64,
        hidden_dim: int = 64,
        max_depth_m: float = 3.0,
    ) -> None:
        super().__init__()
        c, h, w = image_shape
        layers: list[nn.Module] = []
        for out in channels:
            layers += [nn.Conv2d(c, out, kernel, stride, padding=kernel // 2), nn.Mish()]
            c, h, w = (
                out,
                _conv_out(h, kernel, stride, kernel // 2),
                _conv_out(w, kernel, stride, kernel // 2),
            )
        self.cnn = nn.Sequential(*layers, nn.Flatten())
        self.embed = nn.Sequential(nn.Linear(c * h * w, embed_dim), nn.Mish())
        self.gru = nn.GRU(embed_dim, hidden_dim)
        self.norm = nn.LayerNorm(hidden_dim)
        self.hidden_dim = hidden_dim
        self.scale = 1.0 / max_depth_m

    def features(self, depth: Tensor) -> Tensor:
        """Per-frame spatial embedding (..., 64) of depth (..., 1, 36, 64); no recurrence."""
        lead = depth.shape[:-3]
        x = self.cnn(depth.reshape(-1, *depth.shape[-3:]).float() * self.scale)
        return self.embed(x).reshape(*lead, -1)

    def step(self, feat: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
        """One GRU step: (z_depth (B, 64), new state (B, 64)) from features (B, 64)."""
        out, h_new = self.gru(feat.unsqueeze(0), h.unsqueeze(0))
        return self.norm(out[0]), h_new[0]


class ObjectAdapter(nn.Module):
    """s_obj_hat = f(z_depth, s_prop, v, c): an MLP embeds proprioception and commands to 256
    (hidden [256], Mish), concatenated with z_depth (64) an MLP [256, 256] (Mish) outputs the
    object state."""

    def __init__(
        self,
        prop_dim: int,
        depth_dim: int,
        out_dim: int,
        embed_dim: int = 256,
        hidden: tuple[int, ...] = (256, 256),
    ) -> None:
        super().__init__()
        self.embed = mlp([prop_dim, embed_dim, embed_dim], nn.Mish, last_activation=True)
        self.head = mlp([embed_dim + depth_dim, *hidden, out_dim], nn.Mish, last_activation=False)

    def forward(self, prop: Tensor, z_depth: Tensor) -> Tensor:
        return self.head(torch.cat([self.embed(prop), z_depth], -1))


def transformed_template(
    s_obj: Tensor, template: Tensor, pos: tuple[int, int], rot6d: tuple[int, int]
) -> Tensor:
    """s_geo = T(s_obj, P), flattened (..., 3P): the template (..., 3P, object frame) posed at
    the object state's position and 6D orientation (`hoidata.objects.template`, the one
    transform of the project)."""
    pts = template.reshape(*template.shape[:-1], -1, 3)
    geo = template_from_object_state_torch(
        s_obj[..., pos[0] : pos[1]], s_obj[..., rot6d[0] : rot6d[1]], pts
    )
    return geo.reshape(*geo.shape[:-2], -1)


class PrivilegeAdapter(nn.Module):
    """z_priv_hat = f(s_prop, s_geo_hat, v, c): an MLP (hidden [256], Mish) pre-processes the
    inputs to 256, a GRU (hidden 256) runs on them, the GRU output plus the MLP output (the
    residual skip) goes through a final Linear to the 256-D latent."""

    def __init__(self, in_dim: int, hidden_dim: int = 256, latent_dim: int = 256) -> None:
        super().__init__()
        self.pre = mlp([in_dim, hidden_dim, hidden_dim], nn.Mish, last_activation=True)
        self.gru = nn.GRU(hidden_dim, hidden_dim)
        self.out = nn.Linear(hidden_dim, latent_dim)
        self.hidden_dim = hidden_dim

    def step(self, x: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
        """One step: (z_priv_hat (B, 256), new state (B, 256)) from inputs (B, in_dim)."""
        pre = self.pre(x)
        out, h_new = self.gru(pre.unsqueeze(0), h.unsqueeze(0))
        return self.out(out[0] + pre), h_new[0]

    def sequence(self, x: Tensor, h0: Tensor, starts: Tensor, burn_in: int) -> Tensor:
        """z_priv_hat (T, B, 256) over a sequence x (T, B, in_dim) from state h0 (B, 256).

        `starts` (T, B) bool: an episode starts at that step (its state restarts from zero).
        The first `burn_in` steps (the paper's T/4) run without gradients: their outputs are
        detached and no gradient reaches their inputs or, through the recurrent state, the
        steps before; the later steps start from the burnt-in state."""
        pre = self.pre(x)
        h = h0
        outs = []
        for t in range(x.shape[0]):
            keep = (~starts[t]).to(h.dtype).unsqueeze(-1)
            if t < burn_in:
                with torch.no_grad():
                    o, h = self.gru(pre[t].detach().unsqueeze(0), (h * keep).detach().unsqueeze(0))
                    outs.append(o[0] + pre[t].detach())
                h = h[0]
            else:
                o, h = self.gru(pre[t].unsqueeze(0), (h * keep).unsqueeze(0))
                h = h[0]
                outs.append(o[0] + pre[t])
        z = self.out(torch.stack(outs))
        if burn_in > 0:
            z = torch.cat([z[:burn_in].detach(), z[burn_in:]])
        return z
