"""The HOI tracking task: the G1 follows retargeted reference motions with their object.

`TrackingEnv(cfg, num_envs, seed)` is a vectorized environment with a narrow rsl_rl-style
interface (see docs/task.md for every observation term and its width):

    obs = env.reset()                       # dict of observation groups, (N, D) each
    obs, reward, done, extras = env.step(actions)   # actions (N, 23) joint-target residuals

Observations, rewards, terminations and resets are written once, in torch, on the
backend's batched state (`sim.state.SimState`): the CPU backend (`sim.cpu_backend`) or
the GPU one (`sim.warp_backend`). References (`sim.reference`) are concatenated into one
motion library on the task's device; each env holds a motion index and a frame index.

- Reset: a random reference (uniform over clips) at a random frame (uniform over all but the
  last), robot and object put in the reference's state (positions and velocities).
- Step: the action goes to the backend (after the action delay, with domain
  randomization), the frame index advances by one (policy and references at 50 Hz).
- Terminations (`sim.terminations`): a fall, the object lost during contact, and the
  clip's end (a time-out, reported in `extras["time_outs"]`). Done envs are reset inside
  `step`; the observations returned are those after the reset.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from hoidata.errors import ConfigError
from hoidata.objects.library import ObjectAsset, build_object, load_object
from hoidata.rotations_torch import quat_apply, quat_apply_inverse, quat_conj, quat_mul
from sim import observations as obs_terms
from sim import rewards as rw
from sim import terminations as term
from sim.depth import DepthCameraConfig, DepthSensor
from sim.randomization import (
    ActionDelay,
    PushSchedule,
    RandomizationConfig,
    model_info,
    privileged_vector,
    sample_params,
)
from sim.reference import ReferenceMotion, load_reference
from sim.scene import FOOT_BODIES, HAND_BODIES, SceneConfig
from sim.terrain import TerrainConfig

#: Vertical contact force on a foot above which it is in contact, N.
FOOT_CONTACT_FORCE_N = 5.0
#: Contact force on a hand above which it touches something, N.
HAND_CONTACT_FORCE_N = 1.0
#: A touching hand within this distance of the object's template counts as touching it, m.
HAND_OBJECT_DISTANCE_M = 0.1


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """The tracking task: what to track, what to observe, when to stop."""

    motions: tuple[Path, ...] = ()
    """Retargeted motion files (`vaic retarget` outputs); they must share one object."""
    object_folder: Path | None = None
    """The object's asset folder (`vaic objects build`); None: built from the first motion's
    mesh with `object_mass_kg` into the cache folder."""
    object_mass_kg: float = 2.0
    """Mass given to an object built from a motion's mesh, kg (the paper's boxes: 1-2 kg)."""
    cache_dir: Path | None = None
    """Where objects built from meshes are kept; None: $VAIC_CACHE or ~/.cache/vaic."""
    terrain: TerrainConfig | None = None
    """None: flat floor only."""
    randomize_terrain_scale: bool = False
    """Draw the terrain's scale (slope angle, step height) in 0.8-1.2 from the seed: one
    scale per task (all its envs share one scene); several tasks with different seeds
    cover the range."""
    future_steps: tuple[int, ...] = (1, 2, 5, 10)
    """Future reference frames in the teacher's observation, in policy steps."""
    history_steps: int = 5
    """Proprioceptive history length (both groups), policy steps."""
    action_history: int = 3
    """Previous actions in the student's observation."""
    template_points: int = 64
    """Points of the object's template in the observations (the first points of its FPS
    order, itself an even spread)."""
    student_proprio_noise: float = 0.015
    """U(-n, n) on the student's proprioception (joint positions and velocities, gravity)."""
    student_ang_vel_noise: float = 0.05
    """U(-n, n) on the student's base angular velocity, rad/s."""
    teacher_object_noise: float = 0.01
    """U(-n, n) on the teacher's relative object pose and velocity."""
    depth: DepthCameraConfig = DepthCameraConfig(zero_fill=True)
    """The student's depth camera; `zero_fill=True` (stage 1) gives all-zero images and
    casts no rays."""
    fall_height_error_m: float = term.FALL_HEIGHT_ERROR_M
    """Termination: pelvis height error to the reference, m."""
    fall_tilt_rad: float = term.FALL_TILT_RAD
    """Termination: roll/pitch error to the reference, rad."""
    object_lost_m: float = term.OBJECT_LOST_M
    """Termination while c = 1: object position error in the root frame, m."""
    random_start: bool = True
    """Reset to a random frame (False: the first frame)."""
    rewards: rw.RewardWeights = rw.RewardWeights()
    """Reward weights."""
    randomization: RandomizationConfig | None = None
    """Domain randomization (docs/randomization.md): dynamics drawn per env at start-up,
    the action delay, pushes, encoder offsets. None: nominal dynamics, no delay, no pushes
    (the teacher's dynamics entries are then the nominal values)."""
    device: str = "cpu"
    """torch device of observations, rewards and the motion library."""

    def __post_init__(self) -> None:
        if self.history_steps < 1 or self.action_history < 0:
            raise ConfigError(
                f"history_steps must be >= 1 and action_history >= 0, got "
                f"{self.history_steps} and {self.action_history}"
            )
        if not self.future_steps or min(self.future_steps) < 1:
            raise ConfigError(f"future_steps must be positive integers, got {self.future_steps}")
        if self.template_points < 1:
            raise ConfigError(f"template_points must be >= 1, got {self.template_points}")


def _cache_dir(cfg: TaskConfig) -> Path:
    if cfg.cache_dir is not None:
        return Path(cfg.cache_dir)
    env = os.environ.get("VAIC_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "vaic"


def object_asset_for(reference: ReferenceMotion, cfg: TaskConfig) -> ObjectAsset | None:
    """The object asset of the task: `cfg.object_folder`, or one built (once, cached by
    content) from the reference motion's mesh; None for motions without an object."""
    if cfg.object_folder is not None:
        return load_object(cfg.object_folder)
    m = reference.motion
    if m is None or not reference.has_object:
        return None
    if m.object_mesh_vertices is None or m.object_mesh_faces is None:
        raise ConfigError(
            f"{reference.source}: the motion has an object but no mesh; pass object_folder"
        )
    digest = hashlib.sha1()
    digest.update(np.ascontiguousarray(m.object_mesh_vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(m.object_mesh_faces, dtype=np.int64).tobytes())
    digest.update(repr(float(cfg.object_mass_kg)).encode())
    name = f"{m.object_name or 'object'}"
    root = _cache_dir(cfg) / "objects" / digest.hexdigest()[:16]
    if (root / name / "object.json").is_file():
        return load_object(root / name)
    from hoidata.objects.mesh_asset import write_obj

    root.mkdir(parents=True, exist_ok=True)
    mesh_path = root / f"{name}.obj"
    write_obj(mesh_path, m.object_mesh_vertices, m.object_mesh_faces)
    return build_object(mesh_path, root, name=name, mass_kg=cfg.object_mass_kg)


@dataclasses.dataclass(frozen=True)
class MotionLibrary:
    """All references concatenated along time (tensors on the task's device)."""

    names: tuple[str, ...]
    offsets: Tensor
    """(M,) long: first global frame of each motion."""
    lengths: Tensor
    """(M,) long: frames of each motion."""
    joint_pos: Tensor
    joint_vel: Tensor
    body_pos_w: Tensor
    body_quat_w: Tensor
    body_lin_vel_w: Tensor
    body_ang_vel_w: Tensor
    command_v: Tensor
    contact_phase: Tensor
    object_pos_w: Tensor | None
    object_quat_w: Tensor | None
    object_lin_vel_w: Tensor | None
    object_ang_vel_w: Tensor | None

    @classmethod
    def from_references(cls, refs: Sequence[ReferenceMotion], device: str) -> MotionLibrary:
        def cat(field: str) -> Tensor | None:
            values = [getattr(r, field) for r in refs]
            if any(v is None for v in values):
                return None
            return torch.cat(values).to(device)

        lengths = torch.tensor([r.num_frames for r in refs], dtype=torch.long, device=device)
        offsets = torch.cumsum(lengths, 0) - lengths
        fields = [f.name for f in dataclasses.fields(cls)][3:]
        return cls(
            names=tuple(r.name for r in refs),
            offsets=offsets,
            lengths=lengths,
            **{f: cat(f) for f in fields},
        )

    def index(self, motion: Tensor, frame: Tensor) -> Tensor:
        """Global frame indices of (motion, frame) pairs, frames clamped to each clip."""
        frame = torch.minimum(frame, self.lengths[motion] - 1).clamp(min=0)
        return self.offsets[motion] + frame


class TrackingEnv:
    """N envs tracking references (see the module doc). Observation groups (`obs_shapes`):

    - `teacher` (N, D_t): privileged, for the teacher policy and the critic;
    - `student` (N, D_s): what the robot can sense, for the student;
    - `depth` (N, 1, H, W): the student's depth image, m (zeros with `zero_fill`).
    """

    def __init__(
        self,
        cfg: TaskConfig,
        num_envs: int,
        seed: int = 0,
        *,
        backend: str = "cpu",
        references: Sequence[ReferenceMotion] | None = None,
        num_threads: int = 1,
    ) -> None:
        self.cfg = cfg
        self.device = torch.device(cfg.device)
        self.num_envs = num_envs
        if references is None:
            if not cfg.motions:
                raise ConfigError("TaskConfig.motions is empty: give at least one motion file")
            references = [load_reference(p) for p in cfg.motions]
        self.references = list(references)
        if not self.references:
            raise ConfigError("at least one reference motion is needed")
        objects = {r.object_name for r in self.references}
        if len(objects) > 1:
            raise ConfigError(
                f"the motions handle different objects ({', '.join(sorted(map(str, objects)))}); "
                "one task simulates one object: split them into several tasks"
            )
        asset = object_asset_for(self.references[0], cfg)
        self.object_asset = asset
        terrain = cfg.terrain
        if terrain is not None and cfg.randomize_terrain_scale:
            terrain = terrain.randomize_scale(np.random.default_rng(seed))
        self.terrain = terrain
        scene_cfg = SceneConfig(
            terrain=terrain,
            object_folder=None if asset is None else asset.folder,
            object_pos=None if asset is None else (0.0, 0.0, -10.0),
        )
        self.backend = _make_backend(
            backend, num_envs, scene_cfg, seed, num_threads, cfg.randomization
        )
        b = self.backend
        for r in self.references:
            if tuple(r.joint_names) != tuple(b.joint_names):
                raise ConfigError(f"{r.source}: joints differ from the simulated robot's")
        self.lib = MotionLibrary.from_references(self.references, cfg.device)
        self.num_actions = b.num_actions
        self.step_dt_s = b.step_dt_s
        scene = b.scene
        m = scene.model
        dev = self.device
        self._gen = torch.Generator(device="cpu").manual_seed(seed)
        self._rng = np.random.default_rng(seed)
        names = list(b.body_names)
        self._hands = torch.tensor([names.index(n) for n in HAND_BODIES], device=dev)
        self._feet = torch.tensor([names.index(n) for n in FOOT_BODIES], device=dev)
        self._ref_hands = torch.tensor(
            [self.references[0].body_names.index(n) for n in HAND_BODIES], device=dev
        )
        self._robot_bodies = torch.tensor(
            [int(i) - 1 for i in scene.robot_body_ids], dtype=torch.long, device=dev
        )
        self._object_body = None if scene.object_body_id is None else scene.object_body_id - 1
        self._object_dof = None
        if scene.object_body_id is not None:
            self._object_dof = int(m.jnt_dofadr[m.body_jntadr[scene.object_body_id]])
        jr = m.jnt_range[[m.joint(n).id for n in b.joint_names]]
        self._joint_lower = torch.tensor(jr[:, 0], dtype=torch.float32, device=dev)
        self._joint_upper = torch.tensor(jr[:, 1], dtype=torch.float32, device=dev)
        self._default_joint_pos = torch.zeros(len(b.joint_names), device=dev)
        self._qpos0 = torch.as_tensor(m.qpos0, dtype=torch.float64, device=dev)
        self._nv = int(m.nv)
        self._jq = torch.as_tensor(scene.joint_qpos_adr, dtype=torch.long, device=dev)
        self._jd = torch.as_tensor(scene.joint_dof_adr, dtype=torch.long, device=dev)
        self._last_terminations: dict[str, Tensor] = {}
        if asset is not None:
            tpl = asset.template()[: cfg.template_points]
            self._template_o = torch.tensor(tpl, dtype=torch.float32, device=dev)
        else:
            self._template_o = torch.zeros((cfg.template_points, 3), device=dev)
        # the depth camera: per env on the CPU backend, one batched camera on the GPU one
        self._warp_depth = None
        self._depth: list[DepthSensor] = []
        if getattr(b, "datas", None) is not None:
            self._depth = [
                DepthSensor(cfg.depth, seed=int(self._rng.integers(2**31))) for _ in range(num_envs)
            ]
        elif not cfg.depth.zero_fill:
            from sim.depth_warp import WarpDepthCamera

            self._warp_depth = WarpDepthCamera(b, cfg.depth, seed=int(self._rng.integers(2**31)))
        n, a, j = num_envs, self.num_actions, len(b.joint_names)
        dr = cfg.randomization
        params = getattr(b, "params", None)
        if params is None:
            info = getattr(b, "model_info", None) or model_info(b.scene)
            params = sample_params(RandomizationConfig.disabled(), info, self._rng, n)
        self.params = params
        vec, self.dynamics_names = privileged_vector(params)
        self._dynamics = torch.as_tensor(vec, device=dev)
        self._joint_offset = torch.as_tensor(
            params.joint_offset_rad, dtype=torch.float32, device=dev
        )
        # the object as each env simulates it: the template scaled by the env's object scale
        # (the teacher's template points and the hand-object test; the student sees the
        # canonical template)
        scale = torch.as_tensor(params.object_scale, dtype=torch.float32, device=dev)
        self._template_env = self._template_o[None] * scale[:, None, None]
        self._delay = None
        self._push = PushSchedule(
            n, dr or RandomizationConfig.disabled(), self.step_dt_s, device=dev, generator=self._gen
        )
        self._push_dv = torch.zeros((n, 3), device=dev)
        if dr is not None and dr.action_delay_ms is not None:
            self._delay = ActionDelay.from_config(
                dr, n, a, self.step_dt_s, device=dev, generator=self._gen
            )
            self._delays = torch.as_tensor(params.action_delay_steps, dtype=torch.long, device=dev)
        self.motion = torch.zeros(n, dtype=torch.long, device=dev)
        self.frame = torch.zeros(n, dtype=torch.long, device=dev)
        self.episode_length = torch.zeros(n, dtype=torch.long, device=dev)
        self.last_actions = torch.zeros((n, max(cfg.action_history, 1), a), device=dev)
        self._proprio_dim = 2 * j + 3
        self._hist = torch.zeros((n, cfg.history_steps, self._proprio_dim), device=dev)
        self._student_hist = torch.zeros_like(self._hist)
        self._prev_joint_vel = torch.zeros((n, j), device=dev)
        self._air_time = torch.zeros((n, 2), device=dev)
        self._episode_sums: dict[str, Tensor] = {}
        self.state = None
        """The current `SimState` (after resets)."""
        self.step_state = None
        """The `SimState` at the end of the last step, before done envs were reset."""
        self.obs: dict[str, Tensor] = {}
        self.reset()

    # -- interface ---------------------------------------------------------------------

    @property
    def obs_shapes(self) -> dict[str, tuple[int, ...]]:
        """Shape of each observation group, env axis first."""
        return {k: tuple(v.shape) for k, v in self.obs.items()}

    def get_observations(self) -> dict[str, Tensor]:
        """The current observation groups (rsl_rl's `VecEnv.get_observations`)."""
        return self.obs

    @property
    def max_episode_length(self) -> int:
        """The most policy steps an episode can last: the longest clip's frames - 1."""
        return int(self.lib.lengths.max()) - 1

    def reset(self, env_ids: Tensor | Sequence[int] | None = None) -> dict[str, Tensor]:
        """Reset `env_ids` (default all) to reference states; returns the observations."""
        ids = (
            torch.arange(self.num_envs, device=self.device)
            if env_ids is None
            else torch.as_tensor(env_ids, dtype=torch.long, device=self.device).reshape(-1)
        )
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_envs):
            raise ConfigError(f"env_ids must be in [0, {self.num_envs}), got {ids.tolist()}")
        if ids.numel():
            self._reset_envs(ids)
        self.state = self._state()
        # no time passed: only the reset envs' histories restart, the others keep theirs
        self.obs = self._observe(self.state, reset_ids=ids, advance=False)
        return self.obs

    def step(self, actions: Tensor) -> tuple[dict[str, Tensor], Tensor, Tensor, dict]:
        """One policy step. actions (N, 23). Returns (observations, reward (N,), done (N,)
        bool, extras) with extras["time_outs"] (N,) bool (clip ends, not failures),
        extras["terminated"] (N,) bool, extras["terminations"] {"fell", "object_lost": (N,)
        bool}, extras["reward_terms"] {name: (N,)} (weighted) and, when envs finished,
        extras["episode"] {name: 0-dim tensor, mean of the finished episodes' sums} and
        extras["episode_length"] (0-dim tensor)."""
        actions = torch.as_tensor(actions, dtype=torch.float32, device=self.device)
        if actions.shape != (self.num_envs, self.num_actions):
            raise ConfigError(
                f"actions must have shape ({self.num_envs}, {self.num_actions}), "
                f"got {tuple(actions.shape)}"
            )
        if self.device.type == "cpu" and not torch.isfinite(actions).all():
            raise ConfigError("actions must be finite")  # (on a GPU: the backend's check)
        applied = actions if self._delay is None else self._delay.delay(actions)
        if self._push.enabled:
            # every env gets its dv (zero unless pushed now): no host sync to find the pushed
            _, dv = self._push.step()
            self._push_dv = dv
            self.backend.apply_push(None, self._to_backend(dv))
        self.backend.step(self._to_backend(applied))
        self.frame += 1
        self.episode_length += 1
        prev = self.state
        state = self._state()
        self.state = state
        self.step_state = state
        ref = self._ref(self.frame)
        terminated = self._terminated(state, ref)
        # a fall on the clip's last frame is a failure, not a truncation to bootstrap from
        time_outs = term.clip_end(self.frame, self.lib.lengths[self.motion]) & ~terminated
        reward, weighted = self._rewards(state, prev, ref, actions, terminated)
        self.last_actions = torch.roll(self.last_actions, 1, dims=1)
        self.last_actions[:, 0] = actions
        for k, v in weighted.items():
            self._episode_sums[k] = self._episode_sums.get(k, torch.zeros_like(v)) + v
        done = terminated | time_outs
        extras: dict = {
            "time_outs": time_outs,
            "terminated": terminated,
            "terminations": self._last_terminations,
            "reward_terms": weighted,
        }
        done_ids = torch.nonzero(done).reshape(-1)
        if done_ids.numel():
            extras["episode"] = {k: v[done_ids].mean() for k, v in self._episode_sums.items()}
            extras["episode_length"] = self.episode_length[done_ids].float().mean()
            self._reset_envs(done_ids)
            self.state = self._state()
        self.obs = self._observe(self.state, reset_ids=done_ids)
        return self.obs, reward, done, extras

    def close(self) -> None:
        close = getattr(self.backend, "close", None)
        if close is not None:
            close()

    # -- reference lookups -------------------------------------------------------------

    def _ref(self, frame: Tensor, motion: Tensor | None = None) -> dict[str, Tensor]:
        """The reference at `frame` (N,) or (N, K) of each env's motion."""
        motion = self.motion if motion is None else motion
        if frame.ndim == 2:
            g = self.lib.index(motion[:, None].expand_as(frame), frame)
        else:
            g = self.lib.index(motion, frame)
        lib = self.lib
        out = {
            "joint_pos": lib.joint_pos[g],
            "joint_vel": lib.joint_vel[g],
            "root_pos_w": lib.body_pos_w[g, 0],
            "root_quat_w": lib.body_quat_w[g, 0],
            "root_lin_vel_w": lib.body_lin_vel_w[g, 0],
            "root_ang_vel_w": lib.body_ang_vel_w[g, 0],
            "hand_pos_w": lib.body_pos_w[g][..., self._ref_hands, :],
            "command_v": lib.command_v[g],
            "contact_phase": lib.contact_phase[g],
        }
        if lib.object_pos_w is not None:
            out["object_pos_w"] = lib.object_pos_w[g]
            out["object_quat_w"] = lib.object_quat_w[g]
            out["object_lin_vel_w"] = lib.object_lin_vel_w[g]
            out["object_ang_vel_w"] = lib.object_ang_vel_w[g]
        return out

    # -- reset -------------------------------------------------------------------------

    def reference_state(self, ref: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """MuJoCo (qpos (K, nq), qvel (K, nv)) float64 of reference frames `ref` (`_ref` of K
        frames): the robot and the object in the reference's poses and velocities. Free
        joints take their linear velocity in the world frame and their angular velocity in
        the body frame."""
        f64 = torch.float64
        k = ref["joint_pos"].shape[0]
        qpos = self._qpos0.expand(k, -1).clone()
        qvel = torch.zeros((k, self._nv), dtype=f64, device=self.device)
        root_q = ref["root_quat_w"]
        qpos[:, 0:3] = ref["root_pos_w"].to(f64)
        qpos[:, 3:7] = root_q.to(f64)
        qpos[:, self._jq] = ref["joint_pos"].to(f64)
        qvel[:, 0:3] = ref["root_lin_vel_w"].to(f64)
        qvel[:, 3:6] = quat_apply_inverse(root_q, ref["root_ang_vel_w"]).to(f64)
        qvel[:, self._jd] = ref["joint_vel"].to(f64)
        a = self.backend.scene.object_qpos_adr
        if a is not None and "object_pos_w" in ref:
            d = self._object_dof
            oq = ref["object_quat_w"]
            qpos[:, a : a + 3] = ref["object_pos_w"].to(f64)
            qpos[:, a + 3 : a + 7] = oq.to(f64)
            qvel[:, d : d + 3] = ref["object_lin_vel_w"].to(f64)
            qvel[:, d + 3 : d + 6] = quat_apply_inverse(oq, ref["object_ang_vel_w"]).to(f64)
        return qpos, qvel

    def _reset_envs(self, ids: Tensor) -> None:
        k = ids.numel()
        num_motions = len(self.references)
        motion = torch.randint(num_motions, (k,), generator=self._gen).to(self.device)
        if self.cfg.random_start:
            span = (self.lib.lengths[motion] - 1).clamp(min=1).float()
            u = torch.rand(k, generator=self._gen).to(self.device)
            frame = torch.floor(u * span).long()
        else:
            frame = torch.zeros(k, dtype=torch.long, device=self.device)
        self.motion[ids] = motion
        self.frame[ids] = frame
        self.episode_length[ids] = 0
        for v in self._episode_sums.values():
            v[ids] = 0.0
        ref = self._ref(frame, motion)
        qpos, qvel = self.reference_state(ref)
        self.backend.reset(
            self._to_backend(ids), qpos=self._to_backend(qpos), qvel=self._to_backend(qvel)
        )
        self.last_actions[ids] = 0.0
        if self._delay is not None:
            self._delay.reset(ids, delays=self._delays[ids])
        self._push.reset(ids)
        self._push_dv[ids] = 0.0
        self._air_time[ids] = 0.0
        self._prev_joint_vel[ids] = ref["joint_vel"]
        if self._warp_depth is not None:
            self._warp_depth.reset(ids)
        for i in ids.tolist() if self._depth else ():
            self._depth[i].reset(int(self._rng.integers(2**31)))

    # -- state -------------------------------------------------------------------------

    @property
    def _backend_takes_torch(self) -> bool:
        return getattr(self.backend, "accepts_torch", False)

    def _to_backend(self, x: Tensor):
        """x as the backend takes it: the tensor itself, or a numpy array on the host."""
        return x if self._backend_takes_torch else x.cpu().numpy()

    def _state(self):
        return self.backend.state()

    def _object_pose(self, s) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        o = self._object_body
        dev = self.device
        return (
            s.body_pos_w[:, o].to(dev),
            s.body_quat_w[:, o].to(dev),
            s.body_lin_vel_w[:, o].to(dev),
            s.body_ang_vel_w[:, o].to(dev),
        )

    # -- terminations ------------------------------------------------------------------

    def _terminated(self, s, ref: dict[str, Tensor]) -> Tensor:
        dev = self.device
        root_pos, root_quat = s.body_pos_w[:, 0].to(dev), s.body_quat_w[:, 0].to(dev)
        out = term.fell(
            root_pos,
            root_quat,
            ref["root_pos_w"],
            ref["root_quat_w"],
            self.cfg.fall_height_error_m,
            self.cfg.fall_tilt_rad,
        )
        terms = {"fell": out, "object_lost": torch.zeros_like(out)}
        if self._object_body is not None and "object_pos_w" in ref:
            op, _, _, _ = self._object_pose(s)
            obj_b = quat_apply_inverse(root_quat, op - root_pos)
            ref_b = quat_apply_inverse(ref["root_quat_w"], ref["object_pos_w"] - ref["root_pos_w"])
            terms["object_lost"] = term.object_lost(
                obj_b, ref_b, ref["contact_phase"], self.cfg.object_lost_m
            )
        self._last_terminations = terms
        return terms["fell"] | terms["object_lost"]

    # -- rewards -----------------------------------------------------------------------

    def _rewards(self, s, prev, ref, actions: Tensor, terminated: Tensor):
        dev = self.device
        root_pos, root_quat = s.body_pos_w[:, 0].to(dev), s.body_quat_w[:, 0].to(dev)
        root_lin = s.body_lin_vel_w[:, 0].to(dev)
        root_ang = s.body_ang_vel_w[:, 0].to(dev)
        joint_pos, joint_vel = s.joint_pos.to(dev), s.joint_vel.to(dev)
        forces = s.contact_force_w.to(dev)
        foot_contact = forces[:, self._feet, 2] > FOOT_CONTACT_FORCE_N
        air_time = self._air_time
        terms = {
            "track_lin_vel_xy": rw.track_lin_vel_xy(root_lin, root_quat, ref["command_v"][:, :2]),
            "track_yaw_rate": rw.track_yaw_rate(root_ang, ref["command_v"][:, 2]),
            "joint_pos_prior": rw.joint_pos_prior(joint_pos, ref["joint_pos"]),
            "root_height_prior": rw.root_height_prior(root_pos, ref["root_pos_w"][:, 2]),
            "root_roll_pitch_prior": rw.root_roll_pitch_prior(root_quat, ref["root_quat_w"]),
            "feet_air_time": rw.feet_air_time(
                foot_contact, air_time, self.step_dt_s, ref["command_v"][:, :2]
            ),
            "foot_slip": rw.foot_slip(s.body_lin_vel_w[:, self._feet].to(dev), foot_contact),
            "foot_orientation": rw.foot_orientation(s.body_quat_w[:, self._feet].to(dev)),
            "action_rate": rw.action_rate(actions, self.last_actions[:, 0]),
            "joint_torques": rw.joint_torques(s.joint_torque.to(dev)),
            "joint_acc": rw.joint_acc((joint_vel - self._prev_joint_vel) / self.step_dt_s),
            "joint_limits": rw.joint_limits(joint_pos, self._joint_lower, self._joint_upper),
            "alive": rw.alive(terminated),
        }
        self._air_time = rw.update_air_time(air_time, foot_contact, self.step_dt_s)
        self._prev_joint_vel = joint_vel
        if self._object_body is not None and "object_pos_w" in ref:
            op, oq, _, _ = self._object_pose(s)
            ref_obj_b = quat_apply_inverse(
                ref["root_quat_w"], ref["object_pos_w"] - ref["root_pos_w"]
            )
            rel_q = quat_mul(quat_conj(root_quat), oq)
            ref_rel_q = quat_mul(quat_conj(ref["root_quat_w"]), ref["object_quat_w"])
            hands = s.body_pos_w[:, self._hands].to(dev)
            targets = obs_terms.object_fixed_points_w(
                op, oq, ref["object_pos_w"], ref["object_quat_w"], ref["hand_pos_w"]
            )
            terms["object_pos_tracking"] = rw.object_pos_tracking(
                root_pos, root_quat, op, ref_obj_b
            )
            terms["object_ori_tracking"] = rw.object_ori_tracking(rel_q, ref_rel_q)
            terms["contact_proximity"] = rw.contact_proximity(hands, targets, ref["contact_phase"])
            terms["contact_outside_phase"] = rw.contact_outside_phase(
                self._hand_object_contact(s, op, oq), ref["contact_phase"]
            )
        return rw.compute_rewards(terms, self.cfg.rewards)

    def _object_points_w(self, object_pos_w: Tensor, object_quat_w: Tensor) -> Tensor:
        """(N, P, 3) the template points of each env's (scaled) object, world."""
        q = object_quat_w[:, None, :].expand(-1, self._template_o.shape[0], -1)
        return quat_apply(q, self._template_env) + object_pos_w[:, None, :]

    def _hand_object_contact(self, s, object_pos_w: Tensor, object_quat_w: Tensor) -> Tensor:
        """(N, 2) bool: a hand feels a contact force and is within `HAND_OBJECT_DISTANCE_M`
        of the object's template points."""
        dev = self.device
        forces = s.contact_force_w[:, self._hands].to(dev)
        touching = torch.linalg.vector_norm(forces, dim=-1) > HAND_CONTACT_FORCE_N
        pts = self._object_points_w(object_pos_w, object_quat_w)
        hands = s.body_pos_w[:, self._hands].to(dev)
        dist = torch.cdist(hands, pts).amin(-1)
        return touching & (dist < HAND_OBJECT_DISTANCE_M)

    # -- observations ------------------------------------------------------------------

    def _observe(self, s, reset_ids: Tensor, advance: bool = True) -> dict[str, Tensor]:
        """The observations of state `s`. `advance`: a policy step passed (the histories
        shift by one); the histories of `reset_ids` restart from `s` either way."""
        cfg, dev = self.cfg, self.device
        n = self.num_envs
        root_pos, root_quat = s.body_pos_w[:, 0].to(dev), s.body_quat_w[:, 0].to(dev)
        root_lin = s.body_lin_vel_w[:, 0].to(dev)
        root_ang = s.body_ang_vel_w[:, 0].to(dev)
        joint_pos, joint_vel = s.joint_pos.to(dev), s.joint_vel.to(dev)
        joint_pos = joint_pos + self._joint_offset
        proprio = obs_terms.proprioception(joint_pos, joint_vel, root_quat, self._default_joint_pos)
        noisy = obs_terms.uniform_noise(proprio, cfg.student_proprio_noise, self._gen)
        if advance:
            self._hist = torch.roll(self._hist, 1, dims=1)
            self._hist[:, 0] = proprio
            self._student_hist = torch.roll(self._student_hist, 1, dims=1)
            self._student_hist[:, 0] = noisy
        if reset_ids.numel():
            self._hist[reset_ids] = proprio[reset_ids, None]
            self._student_hist[reset_ids] = noisy[reset_ids, None]
        ref = self._ref(self.frame)
        fut_frames = self.frame[:, None] + torch.tensor(cfg.future_steps, device=dev)[None]
        fut = self._ref(fut_frames)
        phase = self.frame.float() / (self.lib.lengths[self.motion] - 1).clamp(min=1).float()
        root_vel_b = obs_terms.root_velocity_b(root_quat, root_lin, root_ang)
        robot = self._robot_bodies
        teacher = [
            self._hist.reshape(n, -1),
            root_vel_b,
            obs_terms.body_velocities_b(
                root_quat, s.body_lin_vel_w[:, robot].to(dev), s.body_ang_vel_w[:, robot].to(dev)
            ),
            obs_terms.future_reference(
                root_pos,
                root_quat,
                fut["root_pos_w"],
                fut["root_quat_w"],
                fut["root_lin_vel_w"],
                fut["joint_pos"],
            ),
            phase[:, None],
        ]
        forces = s.contact_force_w[:, self._hands].to(dev)
        if self._object_body is not None and "object_pos_w" in ref:
            op, oq, ov, ow = self._object_pose(s)
            obj = obs_terms.object_state_b(root_pos, root_quat, op, oq, ov, ow)
            teacher.append(obs_terms.uniform_noise(obj, cfg.teacher_object_noise, self._gen))
            pts_w = self._object_points_w(op, oq)
            teacher.append(obs_terms.points_b(root_pos, root_quat, pts_w))
            contacts_w = obs_terms.object_fixed_points_w(
                op, oq, ref["object_pos_w"], ref["object_quat_w"], ref["hand_pos_w"]
            )
        else:
            teacher.append(torch.zeros((n, 15 + 3 * self._template_o.shape[0]), device=dev))
            contacts_w = ref["hand_pos_w"]
        teacher += [
            obs_terms.points_b(root_pos, root_quat, contacts_w),
            ref["contact_phase"][:, None],
            obs_terms.forces_b(root_quat, forces),
            quat_apply_inverse(root_quat, self._push_dv),
            self._dynamics,
        ]
        student = [
            self._student_hist.reshape(n, -1),
            obs_terms.uniform_noise(
                obs_terms.root_velocity_b(root_quat, root_lin, root_ang)[:, 3:],
                cfg.student_ang_vel_noise,
                self._gen,
            ),
            self.last_actions[:, : cfg.action_history].reshape(n, -1),
            ref["command_v"],
            ref["contact_phase"][:, None],
            self._template_o.reshape(1, -1).expand(n, -1),
        ]
        return {
            "teacher": torch.cat(teacher, -1),
            "student": torch.cat(student, -1),
            "depth": self._depth_images(),
        }

    def _depth_images(self) -> Tensor:
        cfg = self.cfg.depth
        n = self.num_envs
        if cfg.zero_fill:
            return torch.zeros((n, 1, cfg.height, cfg.width), device=self.device)
        b = self.backend
        if self._warp_depth is not None:
            t = b.time_s
            self._warp_depth.update(t)
            return self._warp_depth.observe(t).to(self.device)
        datas = b.datas
        models = getattr(b, "models", None) or [b.model] * n
        frames = []
        for i in range(n):
            d = datas[i]
            self._depth[i].update(models[i], d, float(d.time))
            frames.append(self._depth[i].observe(float(d.time)))
        return torch.from_numpy(np.stack(frames)[:, None]).to(self.device)


def _make_backend(
    name: str,
    num_envs: int,
    scene_cfg: SceneConfig,
    seed: int,
    num_threads: int,
    randomization: RandomizationConfig | None,
):
    if name == "cpu":
        from sim.cpu_backend import CpuBackend

        return CpuBackend(
            num_envs, scene_cfg, seed=seed, num_threads=num_threads, randomization=randomization
        )
    if name == "warp":
        from sim.warp_backend import WarpBackend

        return WarpBackend(num_envs, scene_cfg, seed=seed, randomization=randomization)
    raise ConfigError(f"unknown backend '{name}'; valid backends: cpu, warp")
