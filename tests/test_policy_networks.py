"""The VAIC networks: shapes and parameter counts against the paper's appendix, the
Privilege Adapter's burn-in detach, the template transform, and each loss decreasing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from hoidata.objects.template import (
    rot6d_to_matrix_torch,
    template_from_object_state_torch,
    template_in_frame_torch,
)
from hoidata.rotations_torch import quat_normalize, quat_to_matrix, quat_to_rot6d
from policy.layout import PolicyLayout
from policy.models import StudentPolicy, TeacherActor
from policy.networks import DepthEncoder, PrivilegeAdapter


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Small batches: one intra-op thread is fastest (and the machine is shared)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


P = 16  # template points
PROP = 381  # 5 x 61 proprioception history + 3 + 69 previous actions + 4 command
TEACHER = 1008
OBJ = 15


def _layout() -> PolicyLayout:
    return PolicyLayout(
        teacher_dim=TEACHER,
        critic_dim=TEACHER,
        student_dim=PROP + 3 * P,
        depth_shape=(1, 36, 64),
        object_state_dim=OBJ,
        prop_ranges=((0, PROP),),
        template_range=(PROP, PROP + 3 * P),
        object_pos_range=(0, 3),
        object_rot6d_range=(3, 9),
        critic_group="teacher",
    )


def _obs(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "teacher": torch.randn(n, TEACHER, generator=g),
            "student": torch.randn(n, PROP + 3 * P, generator=g),
            "depth": torch.rand(n, 1, 36, 64, generator=g) * 3.0,
            "object_state": torch.randn(n, OBJ, generator=g),
        },
        batch_size=[n],
    )


def _linear(i: int, o: int) -> int:
    return i * o + o


def _mlp(sizes: list[int]) -> int:
    return sum(_linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))


def _gru(i: int, h: int) -> int:
    return 3 * (i * h + h * h + 2 * h)


GAUSS = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}


def _teacher(obs):
    groups = {"actor": ["teacher", "student"], "critic": ["teacher"]}
    return TeacherActor(
        obs, groups, "actor", 23, layout=_layout().to_dict(), distribution_cfg=GAUSS
    )


def test_teacher_actor_and_critic_match_the_appendix():
    obs = _obs(4)
    actor = _teacher(obs)
    critic = MLPModel(
        obs,
        {"critic": ["teacher"]},
        "critic",
        1,
        hidden_dims=[512, 256, 128],
        activation="elu",
        obs_normalization=True,
    )
    out = actor(obs, stochastic_output=True)
    assert out.shape == (4, 23)
    assert critic(obs).shape == (4, 1)
    assert actor.encode(obs).shape == (4, 256)
    # actor MLP [512, 256, 256] ELU on [z_priv (256), s_prop], 23 outputs; std 1.0
    assert sum(p.numel() for p in actor.mlp.parameters()) == _mlp([256 + PROP, 512, 256, 256, 23])
    assert [type(m).__name__ for m in actor.mlp][1] == "ELU"
    torch.testing.assert_close(actor.output_std, torch.ones(4, 23))
    assert sum(p.numel() for p in critic.mlp.parameters()) == _mlp([TEACHER, 512, 256, 128, 1])
    assert sum(p.numel() for p in actor.encoder.parameters()) == _mlp([TEACHER, 512, 256, 256])


def test_student_shapes_and_parameter_counts():
    s = StudentPolicy(_layout().to_dict())
    obs = _obs(5)
    a = s(obs)
    assert a.shape == (5, 23) and s.last_object_state.shape == (5, OBJ)
    assert s.hidden[0].shape == (5, 64) and s.hidden[1].shape == (5, 256)
    d = s.depth_encoder
    convs = [m for m in d.cnn if isinstance(m, torch.nn.Conv2d)]
    assert [(c.kernel_size, c.stride) for c in convs] == [((5, 5), (2, 2))] * 3
    assert sum(isinstance(m, torch.nn.Mish) for m in d.cnn) == 3
    assert d.gru.hidden_size == 64 and d.norm.normalized_shape == (64,)
    assert sum(p.numel() for p in d.gru.parameters()) == _gru(64, 64)
    # 36x64 -> 18x32 -> 9x16 -> 5x8 with 32 channels, Linear to 64
    assert sum(p.numel() for p in d.embed.parameters()) == _linear(32 * 5 * 8, 64)
    oa = s.object_adapter
    assert sum(p.numel() for p in oa.head.parameters()) == _mlp([256 + 64, 256, 256, OBJ])
    pa = s.privilege_adapter
    assert pa.gru.hidden_size == 256
    assert sum(p.numel() for p in pa.gru.parameters()) == _gru(256, 256)
    assert sum(p.numel() for p in pa.out.parameters()) == _linear(256, 256)
    assert pa.pre[0].in_features == PROP + 3 * P
    # the student actor has the teacher actor's exact shape: its weights load both ways
    teacher = _teacher(obs)
    s.actor.load_state_dict(teacher.mlp.state_dict())
    teacher.mlp.load_state_dict(s.actor.state_dict())
    torch.testing.assert_close(
        s.actor(torch.ones(2, 256 + PROP)), teacher.mlp(torch.ones(2, 256 + PROP))
    )


def test_depth_encoder_feature_size_from_the_image():
    d = DepthEncoder((1, 36, 64))
    z, h = d.step(d.features(torch.zeros(3, 1, 36, 64)), torch.zeros(3, 64))
    assert z.shape == (3, 64) and h.shape == (3, 64)
    # LayerNorm output: zero mean, unit variance per row
    torch.testing.assert_close(z.mean(-1), torch.zeros(3), atol=1e-5, rtol=0)


def test_burn_in_detaches_the_first_quarter():
    torch.manual_seed(0)
    pa = PrivilegeAdapter(12, 32, 16)
    steps, b = 16, 3
    x = torch.randn(steps, b, 12, requires_grad=True)
    starts = torch.zeros(steps, b, dtype=torch.bool)
    z = pa.sequence(x, torch.zeros(b, 32), starts, burn_in=steps // 4)
    z.pow(2).sum().backward()
    g = x.grad.abs().sum(dim=(1, 2))
    assert torch.all(g[: steps // 4] == 0)
    assert torch.all(g[steps // 4 :] > 0)
    # the burnt-in outputs are the same values as without burn-in (only gradients differ)
    z_free = pa.sequence(x.detach(), torch.zeros(b, 32), starts, burn_in=0)
    torch.testing.assert_close(z.detach(), z_free.detach())


def test_student_sequence_equals_steps_with_resets():
    torch.manual_seed(1)
    s = StudentPolicy(_layout().to_dict())
    steps, n = 6, 3
    seq = [_obs(n, seed=k) for k in range(steps)]
    dones = torch.zeros(steps, n)
    dones[2, 1] = 1.0  # env 1 restarts at step 3
    s.reset()
    means = []
    for t in range(steps):
        means.append(s(seq[t]))
        s.reset(dones[t])
    stacked = torch.stack([o["student"] for o in seq])
    depth = torch.stack([o["depth"] for o in seq])
    mean, s_obj, z = s.sequence(stacked, depth, dones, s.zero_state(n))
    torch.testing.assert_close(mean, torch.stack(means), atol=1e-5, rtol=1e-5)
    assert s_obj.shape == (steps, n, OBJ) and z.shape == (steps, n, 256)


def test_template_transform_matches_the_quaternion_one():
    g = torch.Generator().manual_seed(3)
    q = quat_normalize(torch.randn(7, 4, generator=g))
    t = torch.randn(7, 3, generator=g)
    tpl = torch.randn(10, 3, generator=g)
    frame_p, frame_q = torch.zeros(7, 3), torch.tensor([[1.0, 0, 0, 0]]).expand(7, 4)
    ref = template_in_frame_torch(frame_p, frame_q, t, q, tpl)
    got = template_from_object_state_torch(t, quat_to_rot6d(q), tpl)
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)
    # an unnormalized 6D prediction still gives a rotation
    r = rot6d_to_matrix_torch(torch.randn(5, 6, generator=g) * 3)
    torch.testing.assert_close(
        r @ r.transpose(-1, -2), torch.eye(3).expand(5, 3, 3), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(5), atol=1e-5, rtol=0)
    torch.testing.assert_close(
        rot6d_to_matrix_torch(quat_to_rot6d(q)), quat_to_matrix(q), atol=1e-5, rtol=0
    )


def test_template_transform_finite_difference():
    g = torch.Generator().manual_seed(4)
    pos = torch.randn(2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    r6 = torch.randn(2, 6, generator=g, dtype=torch.float64, requires_grad=True)
    tpl = torch.randn(5, 3, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(
        lambda a, b: template_from_object_state_torch(a, b, tpl), (pos, r6)
    )


@pytest.mark.parametrize("loss", ["object", "privileged", "distill"])
def test_each_student_loss_decreases_on_a_fixed_batch(loss):
    torch.manual_seed(2)
    s = StudentPolicy(_layout().to_dict())
    steps, n = 4, 2
    seq = [_obs(n, seed=10 + k) for k in range(steps)]
    student = torch.stack([o["student"] for o in seq])
    depth = torch.stack([o["depth"] for o in seq])
    target = {
        "object": torch.stack([o["object_state"] for o in seq]),
        "privileged": torch.randn(steps, n, 256),
        "distill": torch.randn(steps, n, 23) * 0.5,
    }[loss]
    opt = torch.optim.Adam(s.parameters(), lr=1e-3)
    dones = torch.zeros(steps, n)
    history = []
    for _ in range(15):
        mean, s_obj, z = s.sequence(student, depth, dones, s.zero_state(n))
        out = {"object": s_obj, "privileged": z, "distill": mean}[loss]
        value = torch.nn.functional.mse_loss(out, target)
        opt.zero_grad()
        value.backward()
        opt.step()
        history.append(value.item())
    assert history[-1] < 0.7 * history[0], history
    assert np.isfinite(history).all()
