"""The student's depth camera on the GPU backend: `sim.depth` for all envs of a `WarpBackend`.

`WarpDepthCamera` renders the same 64 x 36 z-depth image as `sim.depth.DepthSensor`, for every
world of a `sim.warp_backend.WarpBackend` at once and without leaving the device:

- the camera pose of each env is built in torch from the mount body's `xpos` / `xmat` in
  MuJoCo Warp's `Data` (zero-copy views), the mount offset and pitch, and the env's episode
  pose noise; the ray directions of each env come from its (noisy) intrinsics;
- all N x H x W rays are cast in one `mujoco_warp.rays` launch (primitives, meshes and height
  fields; `bodyexclude` = the mount body) in a shallow copy of the device model whose
  `geom_group` puts the excluded geoms (the robot, and with `collision_geoms_only` the
  visual-only geoms: `robot_geom_mask | visual_only_mask`, as `DepthSensor`) in group 5,
  masked out, as `sim.depth.make_ray_model` does on the CPU;
- the noise pipeline (`sim.depth.DepthNoise`: episode pose / intrinsics / bias, per frame
  Gaussian noise, clamp, quantization, dropout, per observation delay from a ring buffer) is
  the same, in torch with one seeded `torch.Generator` on the device.

Timing as `DepthSensor`: each env has a 60 Hz clock; `update(time_s)` renders a frame for
the envs whose tick has come (at most one per call), stamped with their time, and
`observe(time_s)` delivers the latest frame rendered at or before the time, delayed. Called
once per 50 Hz policy step (as `sim.task` does) every call renders. All envs are cast in each
rendering call (one launch); only the due envs keep the frame.

The random numbers are not the CPU sensor's (torch instead of numpy, one generator for all
envs): the distributions and their order are the same, the draws are not.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from hoidata.errors import ConfigError
from sim.depth import (
    RAY_EXCLUDE_GROUP,
    CameraIntrinsics,
    DepthCameraConfig,
    _body_id,
    mount_rotation,
    robot_geom_mask,
    visual_only_mask,
)

if TYPE_CHECKING:
    from sim.warp_backend import WarpBackend

_DEFAULT_CFG = DepthCameraConfig()


def _rotvec_to_mat(rv: torch.Tensor) -> torch.Tensor:
    """(K, 3) rotation vectors -> (K, 3, 3) rotation matrices (Rodrigues)."""
    angle = rv.norm(dim=-1, keepdim=True)
    k = rv / angle.clamp_min(1e-12)
    zero = torch.zeros_like(k[:, 0])
    kx = torch.stack(
        [
            torch.stack([zero, -k[:, 2], k[:, 1]], -1),
            torch.stack([k[:, 2], zero, -k[:, 0]], -1),
            torch.stack([-k[:, 1], k[:, 0], zero], -1),
        ],
        1,
    )
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    eye = torch.eye(3, dtype=rv.dtype, device=rv.device).expand_as(kx)
    return eye + s * kx + (1 - c) * kx @ kx


class WarpDepthCamera:
    """The depth camera of every env of a `WarpBackend`, on the backend's device."""

    def __init__(
        self,
        backend: WarpBackend,
        cfg: DepthCameraConfig = _DEFAULT_CFG,
        seed: int = 0,
        *,
        exclude_geoms: np.ndarray | None = None,
    ) -> None:
        """`seed` seeds the torch generator of all noise draws (episode and per frame).
        `exclude_geoms`: (ngeom,) bool, the geoms the camera does not see (default, as
        `DepthSensor`: the robot, `robot_geom_mask`, and with `cfg.collision_geoms_only`
        the visual-only geoms, `visual_only_mask`); the mount body is always excluded."""
        self.backend = backend
        self.cfg = cfg
        self.noise = cfg.noise
        self.num_envs = n = backend.num_envs
        self.device = dev = backend.torch_device
        self.generator = torch.Generator(device=dev)
        self.generator.manual_seed(int(seed))
        h, w = cfg.height, cfg.width
        self.num_rays = h * w
        self.buffer_len = self.noise.max_delay_steps + 4
        """Frames kept per env (as `DepthNoise`'s ring buffer)."""
        self.nominal = CameraIntrinsics.from_config(cfg)
        self.num_rendered = torch.zeros(n, dtype=torch.int64, device=dev)
        """(N,) frames rendered since each env's reset."""
        self.last_delay = torch.zeros(n, dtype=torch.int64, device=dev)
        """(N,) the delay (frames) of the last observation."""
        self.delay = torch.zeros(n, dtype=torch.int64, device=dev)
        """(N,) each env's episode delay (frames), drawn at reset: monotonic in time."""
        # episode draws (filled by reset)
        self.pose_pos_m = torch.zeros((n, 3), device=dev)
        self.pose_rotvec_rad = torch.zeros((n, 3), device=dev)
        self.intrinsics = torch.zeros((n, 4), dtype=torch.float64, device=dev)
        """(N, 4) fx, fy, cx, cy of each env (pixels)."""
        self.bias_m = torch.zeros(n, device=dev)
        self._dirs_c = torch.zeros((n, self.num_rays, 3), device=dev)
        self._dirs_b = torch.zeros((n, self.num_rays, 3), device=dev)
        self._pos_b = torch.zeros((n, 3), device=dev)
        self._frames = torch.zeros((n, self.buffer_len, h, w), device=dev)
        self._times = torch.full((n, self.buffer_len), math.inf, dtype=torch.float64, device=dev)
        self._count = torch.zeros(n, dtype=torch.int64, device=dev)
        self._next_s = torch.full((n,), -math.inf, dtype=torch.float64, device=dev)
        self._arange_n = torch.arange(n, device=dev)
        self.last_depth: torch.Tensor | None = None
        """(N, H, W) the clean z-depth of the last rendering call (inf: no hit)."""
        if not cfg.zero_fill:
            self._setup_rays(exclude_geoms)
        self.reset()

    # -- ray casting ------------------------------------------------------------------

    def _setup_rays(self, exclude_geoms: np.ndarray | None) -> None:
        b, cfg = self.backend, self.cfg
        wp, mjw = b._wp, b._mjw
        self._wp, self._mjw = wp, mjw
        model = b.model
        self.mount_body_id = _body_id(model, cfg.mount_body)
        if exclude_geoms is None:
            mask = robot_geom_mask(model, cfg.mount_body)
            if cfg.collision_geoms_only:
                mask = mask | visual_only_mask(model)
        else:
            mask = np.asarray(exclude_geoms, dtype=bool)
            if mask.shape != (model.ngeom,):
                raise ConfigError(f"exclude_geoms must have shape ({model.ngeom},)")
        if np.any(model.geom_group[~mask] == RAY_EXCLUDE_GROUP):
            raise ConfigError(
                f"geom group {RAY_EXCLUDE_GROUP} is used by scene geoms; "
                "the depth camera needs it for the excluded geoms"
            )
        self.exclude_geoms = mask
        group = np.asarray(model.geom_group, dtype=np.int32).copy()
        group[mask] = RAY_EXCLUDE_GROUP
        n, r = self.num_envs, self.num_rays
        with wp.ScopedDevice(b.device):
            self._geom_group = wp.array(group, dtype=int, device=b.device)
            self._bodyexclude = wp.full(r, self.mount_body_id, dtype=int, device=b.device)
            groups = [1] * 6
            groups[RAY_EXCLUDE_GROUP] = 0
            self._geomgroup = mjw._src.types.vec6(*groups)
        self._pnt = torch.zeros((n, r, 3), device=self.device)
        self._vec = torch.zeros((n, r, 3), device=self.device)
        self._dist = torch.zeros((n, r), device=self.device)
        self._geomid = torch.zeros((n, r), dtype=torch.int32, device=self.device)
        self._normal = torch.zeros((n, r, 3), device=self.device)
        vec3 = wp.vec3
        self._wp_pnt = wp.from_torch(self._pnt, dtype=vec3)
        self._wp_vec = wp.from_torch(self._vec, dtype=vec3)
        self._wp_dist = wp.from_torch(self._dist)
        self._wp_geomid = wp.from_torch(self._geomid)
        self._wp_normal = wp.from_torch(self._normal, dtype=vec3)
        self._xpos = wp.to_torch(b.wp_data.xpos)
        self._xmat = wp.to_torch(b.wp_data.xmat)

    def _ray_model(self) -> Any:
        """A shallow copy of the backend's current device model with the excluded geoms in
        group `RAY_EXCLUDE_GROUP` (made per call: `set_dynamics` may replace model arrays)."""
        rm = copy.copy(self.backend.wp_model)
        rm.geom_group = self._geom_group
        return rm

    def render(self) -> torch.Tensor:
        """(N, H, W) clean z-depth of every env's current state (m, float32; inf where a ray
        hits nothing within `max_ray_m`), with each env's episode pose and intrinsics noise.

        Reads the mount body's pose from the backend (recomputed first if a step made it
        stale, like the body accessors)."""
        if self.cfg.zero_fill:
            raise ConfigError("zero_fill: the depth camera renders nothing")
        b, cfg, wp = self.backend, self.cfg, self._wp
        b._refresh()  # current xpos / xmat / geom_xpos / geom_xmat (a no-op when fresh)
        bid = self.mount_body_id
        rot = self._xmat[:, bid]  # (N, 3, 3) body -> world
        pos = self._xpos[:, bid] + (rot @ self._pos_b[..., None])[..., 0]
        self._pnt.copy_(pos[:, None, :].expand_as(self._pnt))
        torch.matmul(self._dirs_b, rot.transpose(1, 2), out=self._vec)
        with wp.ScopedDevice(b.device):
            self._mjw.rays(
                self._ray_model(),
                b.wp_data,
                self._wp_pnt,
                self._wp_vec,
                self._geomgroup,
                True,
                self._bodyexclude,
                self._wp_dist,
                self._wp_geomid,
                self._wp_normal,
            )
        dist = self._dist
        dist = torch.where((dist < 0) | (dist > cfg.max_ray_m), math.inf, dist)
        depth = (dist * self._dirs_c[..., 2]).view(self.num_envs, cfg.height, cfg.width)
        self.last_depth = depth
        return depth

    # -- episodes -----------------------------------------------------------------------

    def _ids(self, env_ids: Sequence[int] | np.ndarray | torch.Tensor | None) -> torch.Tensor:
        if env_ids is None:
            return self._arange_n
        if isinstance(env_ids, torch.Tensor):
            return env_ids.to(self.device, torch.int64).reshape(-1)
        return torch.as_tensor(np.asarray(env_ids, dtype=np.int64).reshape(-1), device=self.device)

    def _uniform(self, *shape: int) -> torch.Tensor:
        """U(-1, 1) draws from the generator."""
        u = torch.rand(shape, generator=self.generator, device=self.device, dtype=torch.float64)
        return 2 * u - 1

    def reset(self, env_ids: Sequence[int] | np.ndarray | torch.Tensor | None = None) -> None:
        """New episode for envs `env_ids` (default all): new pose / intrinsics / bias draws
        (as `DepthNoise.reset`), empty frame buffer, a frame at the next `update`."""
        ids = self._ids(env_ids)
        k = int(ids.shape[0])
        if k == 0:
            return
        nz, k0, cfg = self.noise, self.nominal, self.cfg
        pos = self._uniform(k, 3) * nz.pose_pos_noise_m
        rv = self._uniform(k, 3) * math.radians(nz.pose_rot_noise_deg)
        f = 1 + self._uniform(k, 2) * nz.focal_noise_frac
        c = self._uniform(k, 2) * nz.principal_point_noise_frac
        bias = self._uniform(k) * nz.bias_range_m
        intr = torch.stack(
            [
                k0.fx * f[:, 0],
                k0.fy * f[:, 1],
                k0.cx + c[:, 0] * cfg.width,
                k0.cy + c[:, 1] * cfg.height,
            ],
            -1,
        )
        self.pose_pos_m[ids] = pos.float()
        self.pose_rotvec_rad[ids] = rv.float()
        self.intrinsics[ids] = intr
        self.bias_m[ids] = bias.float()
        # ray directions in the camera frame (as sim.depth.ray_directions), float64
        u = (torch.arange(cfg.width, device=self.device, dtype=torch.float64) + 0.5)[None, :]
        v = (torch.arange(cfg.height, device=self.device, dtype=torch.float64) + 0.5)[None, :]
        u = (u - intr[:, 2:3]) / intr[:, 0:1]  # (k, W)
        v = (v - intr[:, 3:4]) / intr[:, 1:2]  # (k, H)
        d = torch.stack(
            torch.broadcast_tensors(u[:, None, :], v[:, :, None], torch.ones_like(u[:, None, :])),
            -1,
        )  # (k, H, W, 3)
        d = (d / d.norm(dim=-1, keepdim=True)).reshape(k, -1, 3)
        # as sim.depth.camera_pose_w: the position error is in the nominal camera frame,
        # the rotation error turns the camera frame
        rot_nom = torch.as_tensor(mount_rotation(cfg.pitch_deg), device=self.device)
        rot_bc = rot_nom @ _rotvec_to_mat(rv)  # (k, 3, 3) camera -> mount body
        mount = torch.as_tensor(cfg.mount_pos_m, dtype=torch.float64, device=self.device)
        pos_b = mount + (rot_nom @ pos[..., None])[..., 0]
        self._dirs_c[ids] = d.float()
        self._dirs_b[ids] = (d @ rot_bc.transpose(1, 2)).float()
        self._pos_b[ids] = pos_b.float()
        self._count[ids] = 0
        self._times[ids] = math.inf
        self._next_s[ids] = -math.inf
        self.num_rendered[ids] = 0
        self.last_delay[ids] = 0
        m = self.noise.max_delay_steps
        self.delay[ids] = torch.randint(
            0, m + 1, (len(ids),), generator=self.generator, device=self.device
        )

    # -- frames -------------------------------------------------------------------------

    def corrupt(self, depth: torch.Tensor) -> torch.Tensor:
        """One frame's noise for every env (`DepthNoise.corrupt`): (N, H, W) clean z-depth
        -> (N, H, W) float32 observed depth."""
        cfg, nz, g = self.cfg, self.noise, self.generator
        d = depth.float()
        if nz.gaussian_sigma_m:
            noise = torch.randn(d.shape, generator=g, device=self.device) * nz.gaussian_sigma_m
        else:
            noise = 0.0
        d = torch.where(torch.isfinite(d), d + noise + self.bias_m[:, None, None], cfg.far_m)
        d = d.clamp(cfg.near_m, cfg.far_m)
        if nz.quant_bins > 1:
            step = (cfg.far_m - cfg.near_m) / (nz.quant_bins - 1)
            d = cfg.near_m + torch.round((d - cfg.near_m) / step) * step
            d = d.clamp(cfg.near_m, cfg.far_m)
        if nz.normalize:
            d = (d - cfg.near_m) / (cfg.far_m - cfg.near_m)
        if nz.dropout_prob > 0:
            drop = torch.rand(d.shape, generator=g, device=self.device) < nz.dropout_prob
            d = torch.where(drop, nz.dropout_value_m, d)
        return d

    def update(self, time_s: torch.Tensor) -> torch.Tensor:
        """Render a frame for the envs whose 60 Hz tick has come at `time_s` ((N,), each env's
        simulated time, e.g. `backend.time_s`): at most one per call, stamped with the time,
        as `DepthSensor.update`. Returns (N,) bool: which envs rendered. With `zero_fill`
        nothing is rendered."""
        n = self.num_envs
        if self.cfg.zero_fill:
            return torch.zeros(n, dtype=torch.bool, device=self.device)
        t = torch.as_tensor(time_s, device=self.device).to(torch.float64).reshape(n)
        due = t + 1e-9 >= self._next_s
        frame = self.corrupt(self.render())
        slot = self._count % self.buffer_len
        rows = self._arange_n
        self._frames[rows, slot] = torch.where(due[:, None, None], frame, self._frames[rows, slot])
        self._times[rows, slot] = torch.where(due, t, self._times[rows, slot])
        self._count += due.long()
        self.num_rendered += due.long()
        period = 1.0 / self.cfg.rate_hz
        nxt = (torch.floor(t / period + 1e-6) + 1) * period
        self._next_s = torch.where(due, nxt, self._next_s)
        return due

    def observe(self, time_s: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) float32 on the device: each env's latest frame rendered at or before
        `time_s` ((N,)), delayed by the episode's U{0..max_delay_steps} frames (clamped to the oldest
        kept), as `DepthSensor.observe`; zeros with `zero_fill` or before the first frame."""
        cfg, n, kbuf = self.cfg, self.num_envs, self.buffer_len
        if cfg.zero_fill:
            return torch.zeros((n, 1, cfg.height, cfg.width), device=self.device)
        t = torch.as_tensor(time_s, device=self.device).to(torch.float64).reshape(n)
        kept = torch.clamp(self._count, max=kbuf)
        # chronological position j of the kept frames -> slot (count - kept + j) % K
        j = torch.arange(kbuf, device=self.device)
        slots = (self._count[:, None] - kept[:, None] + j[None, :]) % kbuf
        times = torch.gather(self._times, 1, slots)
        valid = j[None, :] < kept[:, None]
        latest = ((times <= t[:, None] + 1e-9) & valid).sum(1) - 1
        self.last_delay = torch.where(latest >= 0, self.delay, 0)
        pos = torch.clamp(latest - self.last_delay, min=0)
        slot = torch.gather(slots, 1, pos[:, None])[:, 0]
        out = self._frames[self._arange_n, slot]
        out = torch.where((latest >= 0)[:, None, None], out, 0.0)
        return out[:, None].clone()


class WarpTaskCamera:
    """`sim.backend.DepthCamera` of a `WarpBackend`: a `WarpDepthCamera` read at the
    backend's time."""

    def __init__(self, backend: WarpBackend, cfg: DepthCameraConfig, seed: int = 0) -> None:
        self.backend = backend
        self.camera = WarpDepthCamera(backend, cfg, seed=seed)

    def reset(self, env_ids) -> None:
        self.camera.reset(env_ids)

    def observe(self) -> torch.Tensor:
        t = self.backend.time_s
        self.camera.update(t)
        return self.camera.observe(t)
