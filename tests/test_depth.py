"""The depth camera (sim/depth.py): analytic scenes, self-exclusion, noise, the G1 scene."""

from __future__ import annotations

import dataclasses
import math
import time

import mujoco
import numpy as np
import pytest

from sim.depth import (
    CameraIntrinsics,
    DepthCameraConfig,
    DepthNoise,
    DepthNoiseConfig,
    DepthSensor,
    camera_pose_w,
    make_ray_model,
    ray_directions,
    render_depth,
    robot_geom_mask,
)

CLEAN = DepthNoiseConfig.off()


def _scene(h: float, extra: str = "", robot: str = "") -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A floor, a 'robot' (torso_link at height h with a sphere around the camera and an
    arm box right under it, both to be excluded) and extra world geoms."""
    xml = f"""
    <mujoco>
      <worldbody>
        <geom name="floor" type="plane" size="0 0 0.05"/>
        {extra}
        <body name="torso_link" pos="0 0 {h}">
          <geom name="torso" type="sphere" size="0.1" contype="0" conaffinity="0"/>
          <body name="arm" pos="0 0 -0.3">
            <geom name="arm" type="box" size="0.3 0.3 0.02" contype="0" conaffinity="0"/>
          </body>
          {robot}
        </body>
      </worldbody>
    </mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _cfg(**kw) -> DepthCameraConfig:
    kw.setdefault("mount_pos_m", (0.0, 0.0, 0.0))
    kw.setdefault("noise", CLEAN)
    return DepthCameraConfig(**kw)


@pytest.mark.parametrize("fast", [False, True])
def test_straight_down_sees_floor_at_height_not_itself(fast):
    h = 1.3
    model, data = _scene(h)
    cfg = _cfg(pitch_deg=90.0)
    mask = robot_geom_mask(model, cfg.mount_body)
    assert mask.sum() == 2  # torso sphere and arm box, not the floor
    ray_model = make_ray_model(model, mask) if fast else None
    depth = render_depth(model, data, cfg, ray_model=ray_model)
    assert depth.shape == (36, 64) and depth.dtype == np.float32
    np.testing.assert_allclose(depth, h, atol=1e-6)


def test_pitched_48_over_floor_matches_analytic():
    h = 1.27
    model, data = _scene(h)
    cfg = _cfg(pitch_deg=48.0, max_ray_m=20.0)
    depth = render_depth(model, data, cfg)
    dirs = ray_directions(cfg)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-12)
    # Angle of each ray below the horizon, from the camera frame: pitch the ray down.
    p = math.radians(48.0)
    down = dirs[..., 1] * math.cos(p) + dirs[..., 2] * math.sin(p)  # -z_world component
    assert np.all(down > 0)  # every ray sees the floor (48 - 29 = 19 deg at the top)
    expected = h / down * dirs[..., 2]  # ray length h / sin(below horizon), times cos(axis)
    np.testing.assert_allclose(depth, expected, rtol=1e-6)
    # Rows farther up see farther; the centre pixel's z-depth is h / sin(48 deg).
    assert np.all(np.diff(depth[:, 0]) < 0)
    pos, rot = camera_pose_w(model, data, cfg)
    np.testing.assert_allclose(pos, [0, 0, h])
    np.testing.assert_allclose(rot[:, 2], [math.cos(p), 0, -math.sin(p)], atol=1e-12)
    np.testing.assert_allclose(rot[:, 0], [0, -1, 0], atol=1e-12)  # x right


def test_box_in_front_at_known_distance():
    dist = 1.5
    box = f'<geom name="wall" type="box" pos="{dist + 0.05} 0 1.0" size="0.05 0.4 0.3"/>'
    model, data = _scene(1.0, extra=box)
    cfg = _cfg(pitch_deg=0.0)
    depth = render_depth(model, data, cfg)
    # The wall spans +-0.4 m (y) and +-0.3 m (z) at 1.5 m: the central pixels see it.
    k = CameraIntrinsics.from_config(cfg)
    u = np.arange(cfg.width) + 0.5 - k.cx
    v = np.arange(cfg.height) + 0.5 - k.cy
    sees = (np.abs(v)[:, None] * dist / k.fy < 0.29) & (np.abs(u)[None, :] * dist / k.fx < 0.39)
    assert sees.sum() > 100
    np.testing.assert_allclose(depth[sees], dist, atol=1e-6)
    assert np.all(depth[~sees] > dist)  # around it: the floor (or nothing) farther away


def test_self_exclusion_continues_past_many_robot_bodies():
    # More robot bodies in front of the camera, some of them overlapping.
    robot = (
        '<body name="hand" pos="0.3 0 0"><geom type="capsule" size="0.05 0.2"'
        ' contype="0" conaffinity="0"/>'
        '<body name="finger" pos="0.1 0 0"><geom type="sphere" size="0.08"'
        ' contype="0" conaffinity="0"/></body></body>'
    )
    wall = '<geom name="wall" type="box" pos="2.05 0 1.0" size="0.05 2 2"/>'
    model, data = _scene(1.0, extra=wall, robot=robot)
    cfg = _cfg(pitch_deg=0.0)
    slow = render_depth(model, data, cfg)
    fast = render_depth(
        model, data, cfg, ray_model=make_ray_model(model, robot_geom_mask(model, "torso_link"))
    )
    np.testing.assert_allclose(slow[10:26], 2.0, atol=1e-6)  # rows that see the wall
    np.testing.assert_allclose(fast, slow, atol=1e-6)
    # Not excluding: the hand is seen.
    seen = render_depth(model, data, cfg, exclude_geoms=np.zeros(model.ngeom, bool))
    assert seen.min() < 0.5


def _noise_cfg(**kw) -> DepthCameraConfig:
    return DepthCameraConfig(noise=DepthNoiseConfig(**kw))


def test_normalized_output_in_100_levels():
    """The paper: quantized into 100 bins after clamping to [0.1, 3.0] m and normalizing."""
    noise = DepthNoise(_noise_cfg(dropout_prob=0.0, gaussian_sigma_m=0.0), seed=3)
    clean = np.linspace(-1.0, 5.0, 36 * 64).reshape(36, 64).astype(np.float32)
    d = noise.corrupt(clean)
    assert d.min() == 0.0 and d.max() == pytest.approx(1.0)
    np.testing.assert_allclose(d * 99, np.round(d * 99), atol=1e-4)
    metres = DepthNoise(_noise_cfg(dropout_prob=0.0, gaussian_sigma_m=0.0, normalize=False), 3)
    np.testing.assert_allclose(d, (metres.corrupt(clean) - 0.1) / 2.9, atol=1e-6)


def test_clamp_quantize_dropout_bias():
    cfg = _noise_cfg(normalize=False)
    noise = DepthNoise(cfg, seed=3)
    assert -0.15 <= noise.bias_m <= 0.15
    clean = np.linspace(-1.0, 5.0, 36 * 64).reshape(36, 64).astype(np.float32)
    clean[0, :5] = np.inf  # no hit
    frames = [noise.corrupt(clean) for _ in range(20)]
    stack = np.stack(frames)
    dropped = stack == 0.0
    assert abs(dropped.mean() - 0.1) < 0.01  # 46080 pixels
    valid = stack[~dropped]
    assert valid.min() >= 0.1 - 1e-6 and valid.max() <= 3.0 + 1e-6
    levels = np.linspace(0.1, 3.0, 100)
    assert np.abs(valid[:, None] - levels[None, :]).min(axis=1).max() < 1e-5
    assert len(np.unique(valid)) <= 100
    assert np.all(stack[:, 0, :5][~dropped[:, 0, :5]] == np.float32(3.0))  # inf -> far
    # Bias: constant over the episode (the mean error of mid-range pixels), new at reset.
    mid = (clean > 0.5) & (clean < 2.5)
    err = (stack - clean)[:, mid][~dropped[:, mid]]
    assert abs(err.mean() - noise.bias_m) < 0.005
    biases = []
    for seed in range(50):
        noise.reset(seed)
        biases.append(noise.bias_m)
    assert np.all(np.abs(biases) <= 0.15) and np.ptp(biases) > 0.2


def test_quantization_and_clamp_without_noise():
    cfg = DepthCameraConfig(noise=DepthNoiseConfig.off(quant_bins=100))
    noise = DepthNoise(cfg, seed=0)
    d = noise.corrupt(np.array([[0.0, 0.1, 0.114, 0.13, 1.56, 3.0, 9.0]], np.float32))
    step = 2.9 / 99
    np.testing.assert_allclose(
        d[0], [0.1, 0.1, 0.1, 0.1 + step, 0.1 + 50 * step, 3.0, 3.0], atol=1e-6
    )


def test_delay_per_episode_within_zero_to_four_frames_and_monotonic():
    cfg = _noise_cfg()
    noise = DepthNoise(cfg, seed=1)
    delays = []
    for seed in range(60):
        noise.reset(seed)
        for k in range(10):  # frame k holds value k
            noise.push(k / 60, np.full((36, 64), float(k), np.float32))
        seen = []
        for _ in range(5):
            frame = noise.read(9 / 60 + 0.001)  # latest at or before: frame 9
            seen.append(9 - int(frame[0, 0]))
            assert seen[-1] == noise.last_delay == noise.delay
        assert len(set(seen)) == 1  # one delay per episode
        delays.append(seen[0])
        # frames never go back in time as the policy's time advances
        times = np.arange(2, 12) / 60 + 0.001  # the buffer keeps frames 2..9
        values = [noise.read(t)[0, 0] for t in times]
        assert all(b >= a for a, b in zip(values, values[1:], strict=False))
    assert set(delays) == {0, 1, 2, 3, 4}
    assert noise.read(-0.01) is None
    # Without delay: the latest frame at or before the time, never a later one.
    off = DepthNoise(DepthCameraConfig(noise=CLEAN), seed=0)
    for k in range(5):
        off.push(k / 60, np.full((2, 2), float(k), np.float32))
    assert off.read(2 / 60)[0, 0] == 2.0 and off.read(2.5 / 60)[0, 0] == 2.0


def test_sensor_rate_determinism_and_zero_fill():
    model, data = _scene(1.3)
    cfg = DepthCameraConfig(mount_pos_m=(0.0, 0.0, 0.0), pitch_deg=60.0)
    a, b = DepthSensor(cfg, seed=7), DepthSensor(cfg, seed=7)
    obs_a, obs_b = [], []
    for step in range(200):  # 1 s of 5 ms substeps, observed at 50 Hz
        t = step * 0.005
        a.update(model, data, t)
        b.update(model, data, t)
        if step % 4 == 0:
            obs_a.append(a.observe(t))
            obs_b.append(b.observe(t))
    assert 55 <= a.num_rendered <= 61  # 60 Hz on a 5 ms clock
    np.testing.assert_array_equal(np.stack(obs_a), np.stack(obs_b))
    other = DepthSensor(cfg, seed=8)
    other.update(model, data, 0.0)
    assert not np.array_equal(other.observe(0.0), obs_a[0])
    a.reset(7)  # same seed, same episode draws
    assert a.noise.bias_m == b.noise.bias_m
    zero = DepthSensor(dataclasses.replace(cfg, zero_fill=True), seed=0)
    assert not zero.update(model, data, 0.0)
    z = zero.observe(0.0)
    assert z.shape == (36, 64) and z.dtype == np.float32 and not z.any()


def test_pose_and_intrinsics_noise_ranges():
    cfg = _noise_cfg()
    k0 = CameraIntrinsics.from_config(cfg)
    for seed in range(20):
        n = DepthNoise(cfg, seed=seed)
        assert np.all(np.abs(n.pose_noise.pos_m) <= 0.01)
        assert np.all(np.abs(n.pose_noise.rotvec_rad) <= math.radians(1.0))
        assert abs(n.intrinsics.fx / k0.fx - 1) <= 0.02 and abs(n.intrinsics.fy / k0.fy - 1) <= 0.02
        assert (
            abs(n.intrinsics.cx - k0.cx) <= 0.05 * 64 and abs(n.intrinsics.cy - k0.cy) <= 0.05 * 36
        )


@pytest.fixture(scope="module")
def g1():
    from sim.scene import build_scene

    scene = build_scene()
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    return scene, data


def test_g1_scene_sees_floor(g1):
    scene, data = g1
    model = scene.model
    cfg = DepthCameraConfig(noise=CLEAN)
    mask = robot_geom_mask(model, cfg.mount_body)
    assert not mask[scene.floor_geom_id]
    assert set(np.flatnonzero(mask)) == set(
        np.flatnonzero(np.isin(model.geom_bodyid, scene.robot_body_ids))
    )
    depth = render_depth(model, data, cfg)
    fast = render_depth(model, data, cfg, ray_model=make_ray_model(model, mask))
    np.testing.assert_allclose(fast, depth, atol=1e-6)
    assert depth.shape == (36, 64)
    lower = depth[18:]
    assert np.all((lower > 0.5) & (lower < 3.0))
    pos, _ = camera_pose_w(model, data, cfg)
    assert 1.1 < pos[2] < 1.4  # head height of the standing G1
    # The sensor with the full noise pipeline: valid pixels in [0.1, 3] m, dropouts 0.
    sensor = DepthSensor(DepthCameraConfig(), seed=0)
    sensor.update(model, data, 0.0)
    obs = sensor.observe(0.0)
    assert obs.shape == (36, 64) and ((obs == 0) | ((obs >= 0.1) & (obs <= 3.0))).all()


def test_g1_frame_time(g1, capsys):
    scene, data = g1
    sensor = DepthSensor(DepthCameraConfig(), seed=0)
    sensor.update(scene.model, data, 0.0)  # builds the ray model
    n = 50
    t0 = time.perf_counter()
    for k in range(1, n + 1):
        sensor.update(scene.model, data, k / 60)
    per_frame_ms = (time.perf_counter() - t0) / n * 1e3
    with capsys.disabled():
        print(f"\ndepth frame (G1 scene, one env, noise included): {per_frame_ms:.2f} ms")
    assert sensor.num_rendered == n + 1
    assert per_frame_ms < 50


def test_sensor_sees_collision_geoms_only_by_default():
    # a collision wall at 1.5 m, and a visual-only panel in front of it at 1.0 m
    wall = '<geom name="wall" type="box" pos="1.55 0 1.0" size="0.05 0.4 0.3"/>'
    panel = (
        '<geom name="panel" type="box" pos="1.05 0 1.0" size="0.01 0.4 0.3" '
        'contype="0" conaffinity="0" group="2"/>'
    )
    model, data = _scene(1.0, extra=wall + panel)
    centre = {}
    for only in (True, False):
        sensor = DepthSensor(_cfg(pitch_deg=0.0, collision_geoms_only=only))
        assert sensor.update(model, data, 0.0)
        centre[only] = float(sensor.observe(0.0)[18, 32])
    assert centre[True] == pytest.approx(1.5, abs=1e-5)
    assert centre[False] == pytest.approx(1.04, abs=1e-5)
