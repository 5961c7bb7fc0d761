"""The student's depth camera: a 64 x 36 ray-cast depth image from the G1's torso camera.

A RealSense D435i (depth stream 87 deg x 58 deg) on `torso_link`, pitched 48 deg down, as
on the real G1 (Unitree's `d435_link`). The image is ray cast in MuJoCo with one
`mujoco.mj_multiRay` call (all rays share the camera's origin); the robot's own geoms are
excluded (see `render_depth`). Values are **z-depth** (distance along the optical axis,
what a RealSense reports), not ray length.

Camera frame: OpenCV / RealSense convention, **x right, y down, z forward** (optical
axis). Pixel (row v, column u), row 0 at the top, pixel centres at (u + 0.5, v + 0.5).

Noise (`DepthNoise`, numpy, one seeded `np.random.Generator`): per episode (at `reset`)
camera pose, intrinsics, a depth bias and a delay of 0-4 camera frames (read from a ring
buffer of past frames); per frame Gaussian noise, clamping to [near, far], normalizing to
[0, 1], quantization to 100 levels and pixel dropout.

`DepthSensor` ties them: `reset(seed)`, `update(model, data, time_s)` (renders at most one
frame per call, at 60 Hz), `observe(policy_time_s)` (the latest frame rendered at or before
the policy's time, delayed). `zero_fill=True` (stage 1) renders nothing and observes zeros.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import math

import mujoco
import numpy as np

from hoidata.errors import ConfigError

# Unitree G1 URDF (g1_29dof): joint `d435_joint` on `torso_link`,
# origin xyz="0.0576235 0.01753 0.42987" rpy="0 0.8307767 0" (0.83 rad = 47.6 deg).
G1_D435_OFFSET_M = (0.0576235, 0.01753, 0.42987)


@dataclasses.dataclass(frozen=True)
class DepthNoiseConfig:
    """The noise pipeline's settings (all zero: `DepthNoiseConfig.off()`)."""

    pose_pos_noise_m: float = 0.01
    """Camera mount position error, per episode, uniform in +-this per axis (m)."""
    pose_rot_noise_deg: float = 1.0
    """Camera mount rotation error, per episode: a rotation vector uniform in +-this per
    axis of the camera frame (deg)."""
    focal_noise_frac: float = 0.02
    """Focal lengths fx, fy (hence the field of view), per episode, each scaled by
    1 + U(-f, f)."""
    principal_point_noise_frac: float = 0.05
    """Principal point (cx, cy), per episode, shifted by U(-f, f) times the image width /
    height (the 'aperture' centre)."""
    max_delay_steps: int = 4
    """Per episode (drawn at reset, then fixed: frames never go back in time), the frame
    delivered is U{0..max} camera frames older than the latest one rendered at or before
    the policy's time (clamped to the oldest kept)."""
    gaussian_sigma_m: float = 0.05
    """Per frame and pixel, additive Gaussian noise of this standard deviation (m)."""
    bias_range_m: float = 0.15
    """Per episode, one additive depth bias U(-b, b) for the whole image (m)."""
    dropout_prob: float = 0.1
    """Per frame and pixel, the probability that the pixel is invalid."""
    dropout_value_m: float = 0.0
    """The value of an invalid pixel (a RealSense reports 0 for 'no depth'), in the output's
    unit (normalized: 0, i.e. the near end); applied after clamping, normalizing and
    quantization."""
    quant_bins: int = 100
    """Quantize to this many levels, evenly spaced from near to far inclusive
    (0 or 1: no quantization)."""
    normalize: bool = True
    """Deliver (d - near) / (far - near) in [0, 1] (the paper: quantized "after clamping to
    [0.1, 3.0] m and normalizing"); False: metres."""

    def __post_init__(self) -> None:
        for name in (
            "pose_pos_noise_m",
            "pose_rot_noise_deg",
            "focal_noise_frac",
            "principal_point_noise_frac",
            "gaussian_sigma_m",
            "bias_range_m",
        ):
            if not getattr(self, name) >= 0:
                raise ConfigError(
                    f"DepthNoiseConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        if not 0 <= self.dropout_prob <= 1:
            raise ConfigError(
                f"DepthNoiseConfig.dropout_prob must be in [0, 1], got {self.dropout_prob}"
            )
        if self.max_delay_steps < 0 or self.quant_bins < 0:
            raise ConfigError("DepthNoiseConfig.max_delay_steps and quant_bins must be >= 0")

    @classmethod
    def off(cls, quant_bins: int = 0) -> DepthNoiseConfig:
        """No noise, no delay, no dropout (clamping always applies)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, 0.0, quant_bins, normalize=False)


@dataclasses.dataclass(frozen=True)
class DepthCameraConfig:
    """The depth camera: image, optics, mount, range, rate and noise."""

    width: int = 64
    """Image width (pixels)."""
    height: int = 36
    """Image height (pixels)."""
    hfov_deg: float = 87.0
    """Horizontal field of view: the D435i depth stream's 87 deg (x 58 deg vertical)."""
    vfov_deg: float = 58.0
    """Vertical field of view (D435i depth: 58 deg). With 64 x 36 pixels (16:9) the pixels
    are not square: fx = 32 / tan(43.5 deg) = 33.7, fy = 18 / tan(29 deg) = 32.5."""
    mount_body: str = "torso_link"
    """The body the camera is fixed to."""
    mount_pos_m: tuple[float, float, float] = G1_D435_OFFSET_M
    """Camera origin in the mount body's frame (x forward, y left, z up): the real G1's
    D435 (Unitree URDF `d435_joint`), 0.058 m forward, 0.018 m left, 0.430 m up of
    `torso_link`, in front of the head."""
    pitch_deg: float = 48.0
    """Optical axis pitched this far below the mount body's x axis (90: straight down)."""
    near_m: float = 0.1
    """Clamp depth below this (m)."""
    far_m: float = 3.0
    """Clamp depth above this (m); a ray that hits nothing within `max_ray_m` reads far."""
    max_ray_m: float = 10.0
    """Ray casting cutoff (m of ray length): nothing farther is seen."""
    rate_hz: float = 60.0
    """Camera frame rate. The 50 Hz policy reads the latest frame rendered at or before its
    time (then delayed, see `DepthNoiseConfig.max_delay_steps`)."""
    noise: DepthNoiseConfig = DepthNoiseConfig()
    """The noise pipeline (`DepthNoiseConfig.off()` for clean images)."""
    collision_geoms_only: bool = True
    """See only collision geoms (contype or conaffinity set), not visual-only ones: an
    object's display mesh (e.g. 27 k faces for the OMOMO box) costs about 15x its convex
    collision parts per frame, and the collision shape is what the policy interacts with."""
    zero_fill: bool = False
    """Stage 1: nothing is rendered; `DepthSensor.observe` returns zeros of (height, width),
    so the policy's input tensor keeps its shape."""

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"depth image size must be >= 1, got {self.width} x {self.height}")
        if not (0 < self.hfov_deg < 180 and 0 < self.vfov_deg < 180):
            raise ConfigError(
                f"depth FOV must be in (0, 180) deg, got {self.hfov_deg} x {self.vfov_deg}"
            )
        if not (0 <= self.near_m < self.far_m):
            raise ConfigError(f"need 0 <= near_m < far_m, got {self.near_m}, {self.far_m}")
        if not self.rate_hz > 0:
            raise ConfigError(f"rate_hz must be positive, got {self.rate_hz}")


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (principal point in pixel-edge coordinates: the image
    spans [0, width] x [0, height], pixel centres at +0.5)."""

    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_config(cls, cfg: DepthCameraConfig) -> CameraIntrinsics:
        """The nominal intrinsics: the FOV over the image, principal point at the centre."""
        fx = 0.5 * cfg.width / math.tan(math.radians(cfg.hfov_deg) / 2)
        fy = 0.5 * cfg.height / math.tan(math.radians(cfg.vfov_deg) / 2)
        return cls(fx, fy, 0.5 * cfg.width, 0.5 * cfg.height)


@dataclasses.dataclass(frozen=True)
class PoseNoise:
    """A camera mount error: position offset (m) and rotation vector (rad), both in the
    camera frame."""

    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


def ray_directions(
    cfg: DepthCameraConfig, intrinsics: CameraIntrinsics | None = None
) -> np.ndarray:
    """(H, W, 3) unit ray directions in the camera frame (x right, y down, z forward).

    The z component of each is the cosine of its angle to the optical axis, so a hit at ray
    length r has z-depth r * d_z."""
    k = intrinsics or CameraIntrinsics.from_config(cfg)
    u = (np.arange(cfg.width) + 0.5 - k.cx) / k.fx
    v = (np.arange(cfg.height) + 0.5 - k.cy) / k.fy
    d = np.empty((cfg.height, cfg.width, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def mount_rotation(pitch_deg: float) -> np.ndarray:
    """(3, 3) camera frame -> mount body frame: the columns are the camera's x (right),
    y (down), z (optical axis) in the body frame (x forward, y left, z up), the optical
    axis pitched `pitch_deg` below the body's x axis."""
    p = math.radians(pitch_deg)
    z = np.array([math.cos(p), 0.0, -math.sin(p)])
    x = np.array([0.0, -1.0, 0.0])
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _rotvec_to_mat(rv: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    k = rv / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def camera_pose_w(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    cfg: DepthCameraConfig,
    pose_noise: PoseNoise | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The camera's world pose: position (3,) and rotation (3, 3) camera -> world (columns:
    the camera's x right, y down, z forward in the world).

    Reads `data.xpos` / `data.xmat` of the mount body: they must be current
    (`mj_kinematics` or `mj_forward` after changing qpos; after `mj_step` they are those of
    the last substep's start)."""
    bid = _body_id(model, cfg.mount_body)
    body_pos = data.xpos[bid]
    body_rot = data.xmat[bid].reshape(3, 3)
    rot_bc = mount_rotation(cfg.pitch_deg)
    pos_b = np.asarray(cfg.mount_pos_m, dtype=float)
    if pose_noise is not None:
        pos_b = pos_b + rot_bc @ np.asarray(pose_noise.pos_m, dtype=float)
        rot_bc = rot_bc @ _rotvec_to_mat(np.asarray(pose_noise.rotvec_rad, dtype=float))
    return body_pos + body_rot @ pos_b, body_rot @ rot_bc


def _body_id(model: mujoco.MjModel, name: str) -> int:
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
        raise ConfigError(f"depth camera mount body '{name}' is not in the model")
    return int(bid)


def robot_geom_mask(model: mujoco.MjModel, mount_body: str) -> np.ndarray:
    """(ngeom,) bool: the geoms of the mount body's kinematic tree (the robot)."""
    root = model.body_rootid[_body_id(model, mount_body)]
    if root == 0:  # mounted on the world: exclude the mount body only
        return model.geom_bodyid == _body_id(model, mount_body)
    return model.body_rootid[model.geom_bodyid] == root


RAY_EXCLUDE_GROUP = 5
"""The geom group that `make_ray_model` moves the excluded (robot) geoms to."""


def visual_only_mask(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) bool: geoms that collide with nothing (contype and conaffinity 0)."""
    return (model.geom_contype == 0) & (model.geom_conaffinity == 0)


def make_ray_model(model: mujoco.MjModel, exclude_geoms: np.ndarray) -> mujoco.MjModel:
    """A copy of `model` for ray casting only: the `exclude_geoms` ((ngeom,) bool) moved to
    geom group `RAY_EXCLUDE_GROUP`, which `render_depth(ray_model=...)` masks out, so one
    `mj_multiRay` skips the whole robot (about 4x faster than continuing self-hits in
    Python). It shares nothing with `model`: rebuild it if the model's geoms change
    (sizes, positions, meshes); `MjData` of `model` is used with it unchanged."""
    if np.any(model.geom_group[~exclude_geoms] == RAY_EXCLUDE_GROUP):
        raise ConfigError(
            f"geom group {RAY_EXCLUDE_GROUP} is used by scene geoms; "
            "the depth camera's ray model needs it for the robot"
        )
    ray_model = copy.copy(model)
    ray_model.geom_group[exclude_geoms] = RAY_EXCLUDE_GROUP
    return ray_model


def render_depth(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    cfg: DepthCameraConfig,
    intrinsics: CameraIntrinsics | None = None,
    pose_noise: PoseNoise | None = None,
    *,
    exclude_geoms: np.ndarray | None = None,
    directions: np.ndarray | None = None,
    ray_model: mujoco.MjModel | None = None,
) -> np.ndarray:
    """(H, W) float32 z-depth (m) along the optical axis, before noise; `inf` where a ray
    hits nothing within `cfg.max_ray_m`.

    One `mj_multiRay` from the camera origin over all geom groups and static geoms, with
    the mount body excluded (`bodyexclude`); a ray whose first hit is another excluded
    geom (`exclude_geoms`, (ngeom,) bool, default the robot: `robot_geom_mask`) is
    continued past it with `mj_ray`, so the robot never sees itself. `directions`: a
    precomputed `ray_directions(cfg, intrinsics)`. `ray_model`: a `make_ray_model` copy
    to cast in (the robot masked out by geom group; the Python continuation then never
    runs). Poses are read from `data` as they are
    (see `camera_pose_w`)."""
    dirs_c = directions if directions is not None else ray_directions(cfg, intrinsics)
    pos, rot = camera_pose_w(model, data, cfg, pose_noise)
    dirs_w = np.ascontiguousarray((dirs_c.reshape(-1, 3) @ rot.T), dtype=np.float64)
    n = dirs_w.shape[0]
    geomid = np.full(n, -1, dtype=np.int32)
    dist = np.full(n, -1.0)
    mount = _body_id(model, cfg.mount_body)
    pnt = np.ascontiguousarray(pos, dtype=np.float64)
    groups = None
    if ray_model is not None:
        model = ray_model
        groups = np.ones(6, dtype=np.uint8)
        groups[RAY_EXCLUDE_GROUP] = 0
    mujoco.mj_multiRay(
        model, data, pnt, dirs_w.reshape(-1), groups, 1, mount, geomid, dist, None, n, cfg.max_ray_m
    )
    if exclude_geoms is None:
        exclude_geoms = robot_geom_mask(model, cfg.mount_body)
    hit_self = np.flatnonzero((geomid >= 0) & exclude_geoms[np.maximum(geomid, 0)])
    if hit_self.size:
        gid = np.zeros(1, dtype=np.int32)
        for i in hit_self:
            vec = dirs_w[i]
            travelled = float(dist[i])
            g = int(geomid[i])
            result = -1.0
            for _ in range(32):  # step through the robot's geoms
                start = pnt + (travelled + 1e-6) * vec
                r = mujoco.mj_ray(model, data, start, vec, None, 1, int(model.geom_bodyid[g]), gid)
                if r < 0:
                    break
                travelled += 1e-6 + r
                g = int(gid[0])
                if travelled > cfg.max_ray_m:
                    break
                if not exclude_geoms[g]:
                    result = travelled
                    break
            dist[i] = result
    dist[(dist < 0) | (dist > cfg.max_ray_m)] = np.inf
    return (dist.reshape(cfg.height, cfg.width) * dirs_c[..., 2]).astype(np.float32)


class DepthNoise:
    """The noise pipeline, in numpy with one `np.random.Generator`.

    `reset(seed)` draws the episode's camera pose error, intrinsics and bias;
    `corrupt(depth)` applies, per frame: + N(0, sigma) + bias, clamp to [near, far]
    (no-hit `inf` -> far), quantize to `quant_bins` levels, dropout -> `dropout_value_m`.
    `push(time_s, frame)` / `read(time_s)` keep a ring buffer of past frames and deliver
    the latest one rendered at or before `time_s`, delayed by the episode's U{0..max} frames."""

    def __init__(self, cfg: DepthCameraConfig, seed: int | None = None) -> None:
        self.cfg = cfg
        self.noise = cfg.noise
        self.nominal = CameraIntrinsics.from_config(cfg)
        self.reset(seed)

    def reset(self, seed: int | np.random.Generator | None = None) -> None:
        """New episode: a new generator (from `seed`), new pose/intrinsics/bias, empty
        frame buffer."""
        self.rng = np.random.default_rng(seed)
        nz, k, r = self.noise, self.nominal, self.rng
        self.pose_noise = PoseNoise(
            tuple(r.uniform(-1, 1, 3) * nz.pose_pos_noise_m),
            tuple(r.uniform(-1, 1, 3) * math.radians(nz.pose_rot_noise_deg)),
        )
        f = 1 + r.uniform(-1, 1, 2) * nz.focal_noise_frac
        c = r.uniform(-1, 1, 2) * nz.principal_point_noise_frac
        self.intrinsics = CameraIntrinsics(
            k.fx * f[0], k.fy * f[1], k.cx + c[0] * self.cfg.width, k.cy + c[1] * self.cfg.height
        )
        self.bias_m = float(r.uniform(-1, 1) * nz.bias_range_m)
        self.frames: collections.deque[tuple[float, np.ndarray]] = collections.deque(
            maxlen=nz.max_delay_steps + 4
        )
        self.delay = int(r.integers(0, nz.max_delay_steps + 1)) if nz.max_delay_steps else 0
        """The episode's frame delay."""
        self.last_delay = 0

    def corrupt(self, depth: np.ndarray) -> np.ndarray:
        """One frame's noise: (H, W) clean z-depth -> (H, W) float32 observed depth."""
        cfg, nz, r = self.cfg, self.noise, self.rng
        d = np.asarray(depth, dtype=np.float64)
        noise = r.standard_normal(d.shape) * nz.gaussian_sigma_m if nz.gaussian_sigma_m else 0.0
        d = np.where(np.isfinite(d), d + noise + self.bias_m, cfg.far_m)
        d = np.clip(d, cfg.near_m, cfg.far_m)
        if nz.quant_bins > 1:
            step = (cfg.far_m - cfg.near_m) / (nz.quant_bins - 1)
            d = cfg.near_m + np.round((d - cfg.near_m) / step) * step
            d = np.clip(d, cfg.near_m, cfg.far_m)
        if nz.normalize:
            d = (d - cfg.near_m) / (cfg.far_m - cfg.near_m)
        if nz.dropout_prob > 0:
            d = np.where(r.random(d.shape) < nz.dropout_prob, nz.dropout_value_m, d)
        return d.astype(np.float32)

    def push(self, time_s: float, frame: np.ndarray) -> None:
        """Keep a rendered (corrupted) frame with its render time."""
        self.frames.append((float(time_s), frame))

    def read(self, time_s: float) -> np.ndarray | None:
        """The latest frame rendered at or before `time_s`, delayed by the episode's
        `delay` frames (monotonic in time); None if there is none yet."""
        times = [t for t, _ in self.frames]
        latest = int(np.searchsorted(times, time_s + 1e-9, side="right")) - 1
        if latest < 0:
            return None
        self.last_delay = self.delay
        return self.frames[max(latest - self.last_delay, 0)][1]


class DepthSensor:
    """One env's depth camera: render at `rate_hz`, corrupt, buffer, deliver to the policy.

    The env calls `update(model, data, time_s)` whenever its state advances (each physics
    substep gives frames within 5 ms of the 60 Hz clock; once per 50 Hz policy step gives
    one frame per step), and `observe(policy_time_s)` at each policy step."""

    def __init__(
        self,
        cfg: DepthCameraConfig = DepthCameraConfig(),
        seed: int | None = None,
        *,
        fast: bool = True,
    ) -> None:
        """`fast`: cast in a `make_ray_model` copy of the model (built at the first update
        with a model; call `invalidate()` after changing the model's geoms)."""
        self.cfg = cfg
        self.fast = fast
        self._ray_model: mujoco.MjModel | None = None
        self.noise = DepthNoise(cfg, seed)
        self._mask_for: tuple[int, np.ndarray] | None = None
        self.reset(seed)

    def reset(self, seed: int | np.random.Generator | None = None) -> None:
        """New episode: new noise draws (seeded), empty buffer, render at the next update."""
        self.noise.reset(seed)
        self.directions = ray_directions(self.cfg, self.noise.intrinsics)
        self._next_s = -math.inf
        self.num_rendered = 0

    def invalidate(self) -> None:
        """Forget the cached robot mask and ray model (after editing the model's geoms)."""
        self._mask_for = None
        self._ray_model = None

    def update(self, model: mujoco.MjModel, data: mujoco.MjData, time_s: float) -> bool:
        """Render a frame if one is due at `time_s` (at most one per call); True if it did."""
        if self.cfg.zero_fill or time_s + 1e-9 < self._next_s:
            return False
        if self._mask_for is None or self._mask_for[0] != id(model):
            mask = robot_geom_mask(model, self.cfg.mount_body)
            if self.cfg.collision_geoms_only:
                mask = mask | visual_only_mask(model)
            self._mask_for = (id(model), mask)
            self._ray_model = make_ray_model(model, mask) if self.fast else None
        depth = render_depth(
            model,
            data,
            self.cfg,
            self.noise.intrinsics,
            self.noise.pose_noise,
            exclude_geoms=self._mask_for[1],
            directions=self.directions,
            ray_model=self._ray_model,
        )
        self.noise.push(time_s, self.noise.corrupt(depth))
        self.num_rendered += 1
        period = 1.0 / self.cfg.rate_hz
        self._next_s = (math.floor(time_s / period + 1e-6) + 1) * period
        return True

    def observe(self, policy_time_s: float) -> np.ndarray:
        """(H, W) float32: the latest frame rendered at or before `policy_time_s`, delayed;
        zeros with `zero_fill` or before the first frame."""
        frame = None if self.cfg.zero_fill else self.noise.read(policy_time_s)
        if frame is None:
            return np.zeros((self.cfg.height, self.cfg.width), dtype=np.float32)
        return frame.copy()
