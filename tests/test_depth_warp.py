"""The depth camera on the Warp backend (sim/depth_warp.py), on Warp's CPU device: the clean
image equals the CPU sensor's (`sim.depth.render_depth`), and the noise pipeline's
statistics are those of `sim.depth.DepthNoise`."""

from __future__ import annotations

import dataclasses
import math
import time

import mujoco
import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp")

from sim.depth import (  # noqa: E402
    DepthCameraConfig,
    DepthNoiseConfig,
    make_ray_model,
    render_depth,
    robot_geom_mask,
    visual_only_mask,
)
from sim.depth_warp import WarpDepthCamera  # noqa: E402
from sim.scene import SceneConfig  # noqa: E402
from sim.warp_backend import WarpBackend  # noqa: E402

pytestmark = pytest.mark.slow

CLEAN = DepthCameraConfig(noise=DepthNoiseConfig.off())


def _poses(model: mujoco.MjModel, n: int) -> np.ndarray:
    """(n, nq): qpos0, then moved / turned / tilted robots with the arms in view."""
    q = np.tile(model.qpos0, (n, 1))
    jadr = {model.joint(j).name: model.jnt_qposadr[j] for j in range(model.njnt)}
    if n > 1:
        q[1, 0] += 0.3
        a = math.radians(30)
        q[1, 3:7] = (math.cos(a / 2), 0, 0, math.sin(a / 2))
        q[1, jadr["left_shoulder_pitch_joint"]] = -1.2
        q[1, jadr["left_elbow_joint"]] = 0.3
    if n > 2:
        a = math.radians(20)  # pitched forward
        q[2, 3:7] = (math.cos(a / 2), 0, math.sin(a / 2), 0)
        q[2, jadr["right_shoulder_pitch_joint"]] = -0.8
        q[2, jadr["waist_yaw_joint"]] = 0.4
    return q


def _cpu_depth(backend: WarpBackend, cfg: DepthCameraConfig) -> np.ndarray:
    """(N, H, W) the CPU sensor's clean image of each env's state (its qpos, float32)."""
    m = backend.model
    mask = robot_geom_mask(m, cfg.mount_body) | visual_only_mask(m)
    ray_model = make_ray_model(m, mask)
    data = mujoco.MjData(m)
    out = []
    for q in backend.qpos.double().numpy():
        data.qpos[:] = q
        mujoco.mj_forward(m, data)
        out.append(render_depth(m, data, cfg, ray_model=ray_model, exclude_geoms=mask))
    return np.stack(out)


def _assert_same_image(warp: np.ndarray, cpu: np.ndarray) -> None:
    assert warp.shape == cpu.shape
    np.testing.assert_array_equal(np.isinf(warp), np.isinf(cpu))
    hit = np.isfinite(cpu)
    np.testing.assert_allclose(warp[hit], cpu[hit], atol=1e-3)


@pytest.fixture(scope="module")
def g1():
    backend = WarpBackend(3, device="cpu")
    backend.reset(qpos=_poses(backend.model, 3))
    backend.step(torch.zeros(3, backend.num_actions))  # poses after a step (lazy refresh)
    return backend


def test_clean_image_matches_cpu(g1, capsys):
    cam = WarpDepthCamera(g1, CLEAN)
    depth = cam.render()
    assert depth.shape == (3, 36, 64) and depth.dtype == torch.float32
    cpu = _cpu_depth(g1, CLEAN)
    _assert_same_image(depth.numpy(), cpu)
    assert not np.array_equal(cpu[0], cpu[1])  # the poses differ
    assert np.isfinite(cpu).mean() > 0.5  # mostly the floor
    # update / observe without noise: the clamped image
    t = g1.time_s
    assert cam.update(t).all()
    obs = cam.observe(t)
    assert obs.shape == (3, 1, 36, 64)
    np.testing.assert_allclose(obs[:, 0].numpy(), np.clip(cpu, 0.1, 3.0), atol=1e-3)
    # mesh rays: not excluding the robot, its mesh geoms (hands, arms) are seen, as on the CPU
    none = np.zeros(g1.model.ngeom, bool)
    seen = WarpDepthCamera(g1, CLEAN, exclude_geoms=none).render().numpy()
    data = mujoco.MjData(g1.model)
    for e, q in enumerate(g1.qpos.double().numpy()):
        data.qpos[:] = q
        mujoco.mj_forward(g1.model, data)
        ref = render_depth(g1.model, data, CLEAN, exclude_geoms=none)
        assert (np.abs(ref - cpu[e]) > 0.01).sum() > 100  # robot pixels
        _assert_same_image(seen[e], ref)
    n = 5
    t0 = time.perf_counter()
    for _ in range(n):
        cam.render()
    ms = (time.perf_counter() - t0) / n * 1e3
    with capsys.disabled():
        print(f"\nwarp depth render (Warp CPU device, 3 envs, G1): {ms:.1f} ms per call")


def test_box_in_view_matches_cpu(tmp_path):
    from hoidata.objects.library import build_object

    box = build_object("box", tmp_path, seed=1, template_points=16)
    scene_cfg = SceneConfig(object_folder=box.folder, object_pos=(0.6, 0.0, box.rest_height_m))
    backend = WarpBackend(2, scene_cfg, device="cpu")
    q = _poses(backend.model, 2)
    q[1, 0] += 0.1  # env 1 closer to the box, turned
    backend.reset(qpos=q)
    cam = WarpDepthCamera(backend, CLEAN)
    depth = cam.render().numpy()
    cpu = _cpu_depth(backend, CLEAN)
    _assert_same_image(depth, cpu)
    # the box is seen: nearer than the floor would be in the image's middle
    plain = _cpu_depth(WarpBackend(1, device="cpu"), CLEAN)[0]
    assert (np.abs(cpu[0] - plain) > 0.05).sum() > 50


def test_noise_statistics(g1):
    cfg = DepthCameraConfig(noise=DepthNoiseConfig(normalize=False))  # metres
    cam = WarpDepthCamera(g1, cfg, seed=3)
    assert (cam.bias_m.abs() <= 0.15).all()
    clean = np.clip(cam.render().numpy(), 0.1, 3.0)
    frames = []
    for k in range(15):
        t = torch.full((3,), k * 0.02)
        cam.update(t)
        frames.append(cam.corrupt(cam.last_depth).numpy())  # undelayed frames
        cam.observe(t)
    stack = np.stack(frames)  # (15, 3, H, W)
    dropped = stack == 0.0
    assert abs(dropped.mean() - 0.1) < 0.01
    valid = stack[~dropped]
    assert valid.min() >= 0.1 - 1e-6 and valid.max() <= 3.0 + 1e-6
    levels = np.linspace(0.1, 3.0, 100)
    assert np.abs(valid[:, None] - levels[None, :]).min(axis=1).max() < 1e-5
    # bias: one per env and episode (mean error of mid-range pixels)
    for e in range(3):
        mid = (clean[e] > 0.5) & (clean[e] < 2.5)
        err = (stack[:, e] - clean[e])[:, mid][~dropped[:, e][:, mid]]
        assert abs(err.mean() - float(cam.bias_m[e])) < 0.01
    old = cam.bias_m.clone()
    cam.reset([1])
    assert cam.bias_m[0] == old[0] and cam.bias_m[2] == old[2] and cam.bias_m[1] != old[1]
    assert int(cam.num_rendered[1]) == 0 and int(cam.num_rendered[0]) == 15
    # pose / intrinsics noise ranges
    cam.reset()
    assert (cam.pose_pos_m.abs() <= 0.01).all()
    assert (cam.pose_rotvec_rad.abs() <= math.radians(1.0) + 1e-7).all()
    k0 = cam.nominal
    fx, fy, cx, cy = cam.intrinsics.T
    assert ((fx / k0.fx - 1).abs() <= 0.02).all() and ((fy / k0.fy - 1).abs() <= 0.02).all()
    assert ((cx - 32).abs() <= 3.2).all() and ((cy - 18).abs() <= 1.8).all()


def test_delay_clock_determinism_zero_fill(g1):
    nz = dataclasses.replace(DepthNoiseConfig.off(), max_delay_steps=4)
    cfg = DepthCameraConfig(noise=nz)
    cam = WarpDepthCamera(g1, cfg, seed=1)

    def fake_render():  # the k-th frame kept (from 1) holds 0.1 + 0.01 k everywhere
        k = cam.num_rendered[:, None, None].float() + 1
        cam.last_depth = (0.1 + 0.01 * k).expand(3, 36, 64)
        return cam.last_depth

    cam.render = fake_render
    assert not cam.observe(torch.zeros(3)).any()  # no frame yet: zeros
    delays = []
    for step in range(200):  # 1 s of 5 ms substeps, observed at 50 Hz
        t = torch.full((3,), step * 0.005)
        cam.update(t)
        if step % 4 == 0 and step >= 40:
            obs = cam.observe(t)
            latest = int(cam.num_rendered[0])
            got = np.rint((obs[:, 0, 0, 0].numpy() - 0.1) / 0.01).astype(int)  # frame index
            delays.append((latest - got).tolist())
            assert (cam.last_delay.numpy() == latest - got).all()
    assert 55 <= int(cam.num_rendered[0]) <= 61  # 60 Hz on a 5 ms clock
    # one delay per env and episode (frames never go back in time), drawn in 0..4
    assert all(d == delays[0] for d in delays) and delays[0] == cam.delay.tolist()
    drawn = set()
    for _ in range(30):
        cam.reset()
        drawn |= set(cam.delay.tolist())
    assert drawn == {0, 1, 2, 3, 4}
    # determinism: the same seed gives the same noisy observations, another seed others
    obs = []
    for seed in (7, 7, 8):
        c = WarpDepthCamera(g1, DepthCameraConfig(), seed=seed)
        t = g1.time_s
        c.update(t)
        obs.append(c.observe(t))
    assert torch.equal(obs[0], obs[1]) and not torch.equal(obs[0], obs[2])
    zero = WarpDepthCamera(g1, dataclasses.replace(cfg, zero_fill=True))
    assert not zero.update(g1.time_s).any()
    z = zero.observe(g1.time_s)
    assert z.shape == (3, 1, 36, 64) and z.dtype == torch.float32 and not z.any()
