"""The HOI tracking task: the G1 follows retargeted reference motions with their object.

`TrackingEnv(cfg, num_envs, seed)` is an rsl-rl-lib 5.5.1 `VecEnv` (docs/task.md lists every
observation term and its width, docs/rewards.md every reward term):

    obs = env.get_observations()            # TensorDict of groups, batch_size [N]
    obs, reward, done, extras = env.step(actions)   # actions (N, 23) joint-target residuals
    env.observation_layout["teacher"]["object_state"]  # -> slice into obs["teacher"]

Observations, rewards, terminations and resets are written once, in torch, on the
backend's batched state (`sim.state.SimState`): the CPU backend (`sim.cpu_backend`) or
the GPU one (`sim.warp_backend`). References (`sim.reference`) are concatenated into one
motion library on the task's device; each env holds a motion index and a frame index.

- Reset: a random reference (uniform over clips) at a random frame (uniform over all but the
  last), robot and object put in the reference's state (positions and velocities).
- Step: the action goes to the backend (after the action delay, with domain
  randomization), the frame index advances by one (policy and references at the one
  50 Hz rate, `commands.stream.POLICY_FPS`; a reference at another rate is refused).
- Terminations (`sim.terminations`): a fall, the object lost during contact, and the
  clip's end (a time-out, reported in `extras["time_outs"]`). Done envs are reset inside
  `step`; the observations returned are those after the reset.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor

from commands.stream import POLICY_FPS
from hoidata.errors import ConfigError
from hoidata.objects.library import ObjectAsset, build_object, load_object
from hoidata.objects.template import template_from_pose_torch
from hoidata.rotations_torch import quat_apply_inverse, small_matmul
from sim import observations as obs_terms
from sim import rewards as rw
from sim import terminations as term
from sim.aot import AotFunction, used_inputs
from sim.backend import Backend
from sim.depth import DepthCameraConfig
from sim.draws import DrawBlock
from sim.frames import RootFrame, rot6d_of, tilt_from_gravity
from sim.randomization import (
    GRAVITY_M_S2,
    ActionDelay,
    PushSchedule,
    RandomizationConfig,
    privileged_vector,
    resample_envs,
    sample_params,
)
from sim.reference import ReferenceMotion, load_reference
from sim.scene import FOOT_BODIES, HAND_BODIES, SceneConfig
from sim.state import SimState
from sim.terrain import TerrainConfig, terrain_config_from_file, terrain_height_torch

#: The effector bodies of contact observations and rewards (`commands.contacts.EFFECTORS`).
EFFECTOR_BODIES = (*HAND_BODIES, *FOOT_BODIES)


class _StepOut(NamedTuple):
    """What a step's tensor work returns (`TrackingEnv._step_terms`): N envs, T reward
    terms; the done envs already started over where a field says so."""

    terminated: Tensor
    """(N,) bool: fell or lost the object."""
    time_outs: Tensor
    """(N,) bool: the clip ended (and the env did not fail)."""
    done: Tensor
    """(N,) bool: terminated or timed out."""
    reward: Tensor
    """(N,) the weighted sum of the terms."""
    weighted: Tensor
    """(T, N) each term times its weight, in `_reward_names` order."""
    logged: Tensor
    """(T + 2,) rsl_rl's log: each term's mean, the fell and object-lost fractions."""
    finished: Tensor
    """(T + 1,) the finished episodes' mean sums and mean length (zero where none did)."""
    air_time: Tensor
    """(N, 2) the feet's air time (zero for the done envs)."""
    last_actions: Tensor
    """(N, H, A) the action history with this step's actions (zero for the done envs)."""
    episode_sum: Tensor
    """(T, N) the running episodes' sums (zero for the done envs)."""
    fell: Tensor
    """(N,) bool."""
    object_lost: Tensor
    """(N,) bool."""
    motion: Tensor
    """(N,) each env's motion (a new one for the done envs)."""
    frame: Tensor
    """(N,) each env's frame, advanced by the step (the new start for the done envs)."""
    episode_length: Tensor
    """(N,) policy steps of each env's episode, advanced by the step (0 for the done envs)."""
    num_done: Tensor
    """() int64: how many envs are done (`done.sum()`: one read, no index search, tells the
    step whether any env starts over)."""
    qpos: Tensor | None
    """(N, nq) float64 the reference state at `motion` / `frame` (compiled; eager None:
    the step computes the done envs' only)."""
    qvel: Tensor | None
    """(N, nv) float64, as `qpos`."""


@dataclasses.dataclass(frozen=True)
class _StepFrames:
    """What every term of one `SimState` reads, computed once (`TrackingEnv._frames`)."""

    root: RootFrame
    body_pos_w: Tensor
    body_lin_vel_w: Tensor
    body_ang_vel_w: Tensor
    obj: RootFrame | None
    """The object's frame (None without an object)."""


def _heading_points_w(root_pos_w: Tensor, heading_xy: Tensor, points_b: Tensor) -> Tensor:
    """`observations.heading_points_w` with the root's heading direction given."""
    fwd = heading_xy / torch.linalg.vector_norm(heading_xy, dim=-1, keepdim=True).clamp(min=1e-9)
    c, s = fwd[:, 0:1], fwd[:, 1:2]
    px, py = points_b[None, :, 0], points_b[None, :, 1]
    return torch.stack(
        [root_pos_w[:, 0:1] + c * px - s * py, root_pos_w[:, 1:2] + s * px + c * py], -1
    )


def _lin_vel(root_lin_vel_w: Tensor, heading_xy: Tensor, cmd: Tensor, sigma: float) -> Tensor:
    """`rewards.lin_vel` with the root's heading direction given (its x axis' world xy)."""
    h = heading_xy / torch.sqrt(
        torch.clamp((heading_xy * heading_xy).sum(-1, keepdim=True), min=1e-24)
    )
    c, s = h[:, 0], h[:, 1]
    vx, vy = root_lin_vel_w[:, 0], root_lin_vel_w[:, 1]
    err = torch.stack([c * vx + s * vy, -s * vx + c * vy], dim=-1) - cmd
    return rw.kernel((err * err).sum(-1), sigma)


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
    """The simulated terrain. None: the terrain `vaic retarget --onto` wrote beside the
    motions (`<motion>.terrain.xml`, `terrain_beside_motions`) where there is one, else a
    flat floor."""
    randomize_terrain_scale: bool = False
    """Draw the terrain's scale (slope angle, step height) in `randomization.terrain_scale`
    (0.8-1.2 without randomization) from the seed: one scale per task (all its envs share
    one scene); several tasks with different seeds cover the range."""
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
    """Gaussian sigma on the student's proprioception (`tab:obs_space`: 0.015)."""
    student_ang_vel_noise: float = 0.05
    """Gaussian sigma on the student's base angular velocity, rad/s (`tab:obs_space`: 0.05)."""
    teacher_object_noise: float = 0.01
    """Gaussian sigma on the teacher's relative object state (`tab:obs_space`: 0.01)."""
    teacher_contact_noise: float = 0.01
    """Gaussian sigma on the teacher's future reference contact positions, m (0.01)."""
    height_scan_m: tuple[float, float, float] = (1.0, 0.6, 0.1)
    """The teacher's terrain height scan: length (x), width (y) and spacing of the grid in
    the heading frame, m (11 x 7 = 77 points; legged_gym's measured points at 0.1 m)."""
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
    """Reward weights (`rw.stage_weights(stage)`; default: the table's, stage 2)."""
    reward_params: rw.RewardParams = rw.RewardParams()
    """The sigmas and thresholds of the reward terms (docs/rewards.md)."""
    randomization: RandomizationConfig | None = None
    """Domain randomization (docs/randomization.md): dynamics per env (redrawn at each
    reset), the action delay, pushes, encoder offsets. None: nominal dynamics, no delay, no
    pushes. The training configs (`training_config`) turn it on."""
    device: str = "cpu"
    """torch device of observations, rewards and the motion library."""
    action_scale_effort_fraction: float | None = 0.25
    """The joint-target residual per unit of action, as a fraction f of each joint's effort
    limit over its nominal stiffness: dq_j = f * effort_j / kp_j * a_j, so that a unit
    action asks for the torque f * effort_j (BeyondMimic's and mjlab's G1 action scale,
    f = 0.25). The paper gives q_target = q_t + dq and an initial action std of 1.0 but no
    scale: unscaled, std 1.0 is 1 rad of noise on every target (docs/task.md). None:
    dq = a in radians."""
    compile: bool = False
    """Compile the per-step tensor work (terminations, rewards and observations, two
    graphs) ahead of time (`sim.aot`: `torch.export`, then AOTInductor): the same values
    (float rounding aside) in a few fused C++ kernels instead of some 600 small torch
    calls, and no guard checks per call. The first env of a task compiles them (about a
    minute and a half on 2 CPU cores; gcc is needed); they are cached under
    `<cache_dir>/graphs`, so later envs and processes of the same task and shapes load them
    in milliseconds. The training presets and `bench/sim.py` turn it on (docs/sim.md)."""

    def __post_init__(self) -> None:
        if self.history_steps < 1 or self.action_history < 0:
            raise ConfigError(
                f"history_steps must be >= 1 and action_history >= 0, got "
                f"{self.history_steps} and {self.action_history}"
            )
        if not self.future_steps or min(self.future_steps) < 1:
            raise ConfigError(f"future_steps must be positive integers, got {self.future_steps}")
        f = self.action_scale_effort_fraction
        if f is not None and not (np.isfinite(f) and f > 0):
            raise ConfigError(f"action_scale_effort_fraction must be > 0 or None, got {f}")
        if self.template_points < 1:
            raise ConfigError(f"template_points must be >= 1, got {self.template_points}")
        length, width, spacing = self.height_scan_m
        if not (length >= 0 and width >= 0 and spacing > 0):
            raise ConfigError(
                f"height_scan_m must be (length >= 0, width >= 0, spacing > 0), got {self.height_scan_m}"
            )


def training_config(
    stage: int,
    motions: Sequence[Path] = (),
    *,
    object_kind: str = "box",
    **overrides,
) -> TaskConfig:
    """The task of a training stage, as the paper trains it: stage 1 (teacher) with the
    stage-1 reward weights and zero-filled depth, stage 2 (student) with the table's weights
    and the depth camera rendered; both with the domain randomization of `tab:domain_rand`
    for the object's kind ('box', 'cart', 'skateboard', 'mesh') and random start frames."""
    weights = rw.stage_weights(stage)
    return TaskConfig(
        motions=tuple(Path(p) for p in motions),
        rewards=weights,
        randomization=RandomizationConfig.paper(object_kind),
        depth=DepthCameraConfig(zero_fill=stage == 1),
        random_start=True,
        **overrides,
    )


def terrain_beside_motions(motions: Sequence[Path]) -> TerrainConfig | None:
    """The terrain the motions were retargeted onto: `<motion stem>.terrain.xml` beside each
    motion file (`vaic retarget --onto` writes it), read by `terrain_config_from_file`;
    None when no motion has one. A task simulates one terrain, so the motions must all have
    the same one or none; a terrain file the simulator cannot build (a `--terrain FILE`
    retarget) is an error rather than a flat floor under references made for it."""
    found: dict[Path, TerrainConfig | None] = {}
    for m in map(Path, motions):
        path = m.with_name(m.stem + ".terrain.xml")
        found[m] = terrain_config_from_file(path) if path.is_file() else None
    kinds = set(found.values())
    if len(kinds) > 1:
        listing = ", ".join(f"{m.name}: {t.kind if t else 'flat'}" for m, t in found.items())
        raise ConfigError(
            f"the motions were retargeted onto different terrains ({listing}); one task "
            "simulates one terrain: split them into several tasks"
        )
    return next(iter(kinds), None)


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
    foot_contact: Tensor
    effector_contact: Tensor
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
    """N envs tracking references (see the module doc); an rsl-rl-lib 5.5.1 `VecEnv`.

    Observation groups (a `TensorDict`, batch size [N]; terms in `observation_layout`):

    - `teacher` (N, D_t): privileged (`tab:obs_space`'s Teacher rows); `critic` is the
      same tensor;
    - `student` (N, D_s): what the robot can sense (the Student rows);
    - `depth` (N, 1, 36, 64): the student's normalized depth (zeros with `zero_fill`);
    - `object_state` (N, 15): s_obj without noise, in the root (pelvis) frame: the Object
      Adapter's target (`object_state_frame`).
    """

    object_state_frame = "root"
    """The frame of the `object_state` group: the robot's root (pelvis) frame."""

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
        # compiled, the tensor work always runs in inference mode (rsl_rl's collection loop
        # steps in it): one kind of tensor in and out, so the graphs compile once
        self._mode = torch.inference_mode if cfg.compile else contextlib.nullcontext
        with self._mode():
            self._build(cfg, num_envs, seed, backend, references, num_threads)

    def _build(self, cfg, num_envs, seed, backend, references, num_threads) -> None:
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
        for r in self.references:
            if abs(r.fps - POLICY_FPS) > 1e-6:
                raise ConfigError(
                    f"{r.source}: the reference is at {r.fps:g} fps, the policy at "
                    f"{POLICY_FPS:g} Hz: load it with sim.reference.load_reference (resamples)"
                )
        objects = {r.object_name for r in self.references}
        if len(objects) > 1:
            raise ConfigError(
                f"the motions handle different objects ({', '.join(sorted(map(str, objects)))}); "
                "one task simulates one object: split them into several tasks"
            )
        asset = object_asset_for(self.references[0], cfg)
        self.object_asset = asset
        self.object_kind = "none" if asset is None else asset.kind
        terrain = cfg.terrain if cfg.terrain is not None else terrain_beside_motions(cfg.motions)
        dr = cfg.randomization
        if terrain is not None and cfg.randomize_terrain_scale:
            rng_t = np.random.default_rng(seed)
            if dr is not None and dr.terrain_scale is not None:
                terrain = dataclasses.replace(
                    terrain, scale=float(rng_t.uniform(*dr.terrain_scale))
                )
            else:
                terrain = terrain.randomize_scale(rng_t)
        self.terrain = terrain
        scene_cfg = SceneConfig(
            terrain=terrain,
            object_folder=None if asset is None else asset.folder,
            object_pos=None if asset is None else (0.0, 0.0, -10.0),
        )
        self.backend: Backend = _make_backend(backend, num_envs, scene_cfg, seed, num_threads, dr)
        b = self.backend
        if abs(b.step_dt_s * POLICY_FPS - 1.0) > 1e-9:
            raise ConfigError(
                f"the scene steps {b.step_dt_s:g} s per policy step, not 1/{POLICY_FPS:g} s"
            )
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
        ref_names = list(self.references[0].body_names)
        self._effectors = torch.tensor([names.index(n) for n in EFFECTOR_BODIES], device=dev)
        self._feet = self._effectors[2:]
        self._ref_effectors = torch.tensor(
            [ref_names.index(n) for n in EFFECTOR_BODIES], device=dev
        )
        self._robot_bodies = torch.tensor(
            [int(i) - 1 for i in scene.robot_body_ids], dtype=torch.long, device=dev
        )
        robot_names = [names[i] for i in self._robot_bodies.tolist()]
        lower = [
            k for k, n in enumerate(robot_names) if any(t in n for t in ("hip", "knee", "ankle"))
        ]
        upper = [
            k
            for k, n in enumerate(robot_names)
            if any(t in n for t in ("torso", "waist", "shoulder", "elbow", "wrist"))
        ]
        self._lower_sim = self._robot_bodies[lower]
        self._upper_sim = self._robot_bodies[upper]
        self._lower_ref = torch.tensor([ref_names.index(robot_names[k]) for k in lower], device=dev)
        self._upper_ref = torch.tensor([ref_names.index(robot_names[k]) for k in upper], device=dev)
        self._body_sim = torch.cat([self._upper_sim, self._lower_sim])
        self._body_ref = torch.cat([self._upper_ref, self._lower_ref])
        self._n_upper = len(upper)
        self._object_body = None if scene.object_body_id is None else scene.object_body_id - 1
        self._object_dof = None
        if scene.object_body_id is not None:
            self._object_dof = int(m.jnt_dofadr[m.body_jntadr[scene.object_body_id]])
        rp = cfg.reward_params
        jr = m.jnt_range[[m.joint(n).id for n in b.joint_names]]
        lo_t = torch.tensor(jr[:, 0], dtype=torch.float32, device=dev)
        hi_t = torch.tensor(jr[:, 1], dtype=torch.float32, device=dev)
        self._soft_lower, self._soft_upper = rw.soft_limits(lo_t, hi_t, rp.soft_joint_limit)
        act = scene.actuation
        self._kp0 = torch.as_tensor(act.stiffness, dtype=torch.float32, device=dev)
        self._kd0 = torch.as_tensor(act.damping, dtype=torch.float32, device=dev)
        self._effort = torch.as_tensor(act.effort_limit, dtype=torch.float32, device=dev)
        act_ids = torch.as_tensor(scene.action_joint_ids, dtype=torch.long, device=dev)
        frac = cfg.action_scale_effort_fraction
        if frac is None:
            scale = torch.ones(len(act_ids), device=dev)
        else:
            if not bool((self._kp0[act_ids] > 0).all()):
                raise ConfigError(
                    "action_scale_effort_fraction needs a stiffness > 0 on every action joint"
                )
            scale = frac * self._effort[act_ids] / self._kp0[act_ids]
        self.action_scale = scale
        """(A,) the joint-target residual of a unit action per action joint, rad
        (`TaskConfig.action_scale_effort_fraction`): the backend gets `action_scale * a`."""
        robot_mass = float(m.body_mass[scene.robot_body_ids].sum())
        self._weight_n = robot_mass * GRAVITY_M_S2
        self._default_joint_pos = torch.zeros(len(b.joint_names), device=dev)
        self._qpos0 = torch.as_tensor(m.qpos0, dtype=torch.float64, device=dev)
        self._nv = int(m.nv)
        self._jq = torch.as_tensor(scene.joint_qpos_adr, dtype=torch.long, device=dev)
        self._jd = torch.as_tensor(scene.joint_dof_adr, dtype=torch.long, device=dev)
        self._scan_b = obs_terms.height_scan_points_b(*cfg.height_scan_m).to(dev)
        self._future = torch.tensor(cfg.future_steps, device=dev)
        self._last_terminations: dict[str, Tensor] = {}
        if asset is not None:
            tpl = asset.template()[: cfg.template_points]
            self._template_o = torch.tensor(tpl, dtype=torch.float32, device=dev)
        else:
            self._template_o = torch.zeros((cfg.template_points, 3), device=dev)
        self._depth_cam = None
        self._zero_depth: Tensor | None = None
        if not cfg.depth.zero_fill:
            self._depth_cam = b.depth_camera(cfg.depth, seed=int(self._rng.integers(2**31)))
        n, a, j = num_envs, self.num_actions, len(b.joint_names)
        params = b.params
        if params is None:
            params = sample_params(RandomizationConfig.disabled(), b.model_info, self._rng, n)
        self._set_params(params)
        self._push = PushSchedule(
            n, dr or RandomizationConfig.disabled(), self.step_dt_s, device=dev, generator=self._gen
        )
        self._push_dv = torch.zeros((n, 3), device=dev)
        self._delay = None
        if dr is not None and dr.action_delay_ms is not None:
            self._delay = ActionDelay.from_config(
                dr, n, a, self.step_dt_s, device=dev, generator=self._gen
            )
        self.motion = torch.zeros(n, dtype=torch.long, device=dev)
        self.frame = torch.zeros(n, dtype=torch.long, device=dev)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=dev)
        """(N,) policy steps since each env's reset (rsl_rl's `episode_length_buf`). Each
        step replaces it (and `frame`, `motion`) by a new tensor; with `TaskConfig.compile`
        that is an inference tensor: assign a new tensor to change it (rsl_rl does), or
        write into it inside `torch.inference_mode()`."""
        self.last_actions = torch.zeros((n, max(cfg.action_history, 1), a), device=dev)
        self._applied = torch.zeros((n, a), device=dev)
        self._proprio_dim = 2 * j + 3
        self._hist = torch.zeros((n, cfg.history_steps, self._proprio_dim), device=dev)
        self._student_hist = torch.zeros_like(self._hist)
        self._air_time = torch.zeros((n, 2), device=dev)
        self._with_object = self._object_body is not None and self.lib.object_pos_w is not None
        self._reward_names = rw.term_names(with_object=self._with_object)
        """The reward terms of this task, in `rw.REWARD_TERMS` order (the rows of the
        stacked weighted terms)."""
        self._reward_weights = rw.weight_vector(cfg.rewards, self._reward_names).to(dev)
        self._episode_sum = torch.zeros((len(self._reward_names), n), device=dev)
        """(T, N) each reward term's (weighted) sum over the running episodes."""
        self._log_keys = (
            *(f"/reward/{k}" for k in self._reward_names),
            "/termination/fell",
            "/termination/object_lost",
        )
        self._episode_keys = (
            *(f"/episode_reward/{k}" for k in self._reward_names),
            "/episode_length",
        )
        dims = obs_terms.ObsDims(
            num_joints=j,
            num_actions=a,
            num_bodies=len(self._robot_bodies),
            num_future=len(cfg.future_steps),
            num_points=self._template_o.shape[0],
            history_steps=cfg.history_steps,
            action_history=cfg.action_history,
            num_effectors=len(EFFECTOR_BODIES),
            num_dynamics=self._dynamics.shape[1],
            num_scan=self._scan_b.shape[0],
        )
        self.observation_terms = obs_terms.observation_terms(
            dims,
            student_proprio_sigma=cfg.student_proprio_noise,
            student_ang_vel_sigma=cfg.student_ang_vel_noise,
            teacher_object_sigma=cfg.teacher_object_noise,
            teacher_contact_sigma=cfg.teacher_contact_noise,
        )
        self._noise = {(t.group, t.name): t.noise_sigma for t in self.observation_terms}
        # the noisy terms' Gaussian draws, one (N, width) draw per observation (columns in
        # this order), so that the observation's tensor work has no generator call inside
        k, e = len(cfg.future_steps), len(EFFECTOR_BODIES)
        widths = {
            ("student", "proprio_history"): self._proprio_dim,
            ("student", "base_ang_vel"): 3,
            ("teacher", "object_state"): 15,
            ("teacher", "contact_positions"): 3 * k * e,
        }
        self._noise_cols: dict[tuple[str, str], slice] = {}
        start = 0
        for key, w in widths.items():
            self._noise_cols[key] = slice(start, start + w)
            start += w
        self._noise_width = start
        # the step's draws, in blocks (`sim.draws`): new episode starts (N, 2) uniform, the
        # observation noise (N, noise width) standard normal
        self._start_draws = DrawBlock("uniform", (n, 2), self._gen, dev)
        self._noise_draws = DrawBlock("normal", (n, self._noise_width), self._gen, dev)
        # the step's tensor work; `TaskConfig.compile` replaces it and the observation's
        # (`_observe_core`) by graphs compiled ahead of time once the first reset made
        # every input
        self._step_core = self._step_terms
        self.graphs: dict[str, AotFunction] = {}
        """The ahead-of-time compiled graphs ("step", "observe"; empty when eager)."""
        layout = obs_terms.layout_of(self.observation_terms)
        d = cfg.depth
        layout["depth"] = {"depth": slice(0, d.height * d.width)}
        layout["critic"] = layout["teacher"]
        self.observation_layout: dict[str, dict[str, slice]] = layout
        """{group: {term: slice}}: obs[group][..., layout[group][term]] is the term (the
        depth group's one term indexes the flattened image)."""
        self._widths = {g: max(s.stop for s in t.values()) for g, t in layout.items()}
        # the state as the backend packs it (one tensor; `state` unpacks it when read)
        _, self._state_layout = b.packed_state()
        self._packed: Tensor | None = None
        self._step_packed: Tensor | None = None
        self._unpacked: tuple[Tensor | None, SimState | None] = (None, None)
        self._step_unpacked: tuple[Tensor | None, SimState | None] = (None, None)
        self.obs: TensorDict = TensorDict({}, batch_size=[n])
        self._built = False  # (the first reset: the dynamics were drawn with the backend)
        self.reset()
        self._built = True
        if cfg.compile:
            self._compile_graphs()

    # -- interface ---------------------------------------------------------------------

    @property
    def state(self) -> SimState:
        """The current `SimState` (after resets)."""
        if self._packed is not None and self._unpacked[0] is not self._packed:
            self._unpacked = (self._packed, self._state_layout.unpack(self._packed))
        return self._unpacked[1]

    @state.setter
    def state(self, s: SimState) -> None:
        """Set what `state` reads until the next step or reset (e.g. after driving the
        backend directly); the next step takes the backend's state again."""
        self._packed = None
        self._unpacked = (None, s)

    @property
    def step_state(self) -> SimState | None:
        """The `SimState` at the end of the last step, before done envs were reset (None
        before the first step)."""
        if self._step_packed is None:
            return None
        if self._step_unpacked[0] is not self._step_packed:
            self._step_unpacked = (self._step_packed, self._state_layout.unpack(self._step_packed))
        return self._step_unpacked[1]

    @property
    def episode_length(self) -> Tensor:
        """Alias of `episode_length_buf`."""
        return self.episode_length_buf

    @property
    def episode_sums(self) -> dict[str, Tensor]:
        """{reward term: (N,) its weighted sum over each env's running episode} (views)."""
        return dict(zip(self._reward_names, self._episode_sum.unbind(0), strict=True))

    @property
    def obs_shapes(self) -> dict[str, tuple[int, ...]]:
        """Shape of each observation group, env axis first."""
        return {k: tuple(v.shape) for k, v in self.obs.items()}

    def get_observations(self) -> TensorDict:
        """The current observation groups (rsl_rl's `VecEnv.get_observations`)."""
        return self.obs

    @property
    def max_episode_length(self) -> int:
        """The most policy steps an episode can last: the longest clip's frames - 1."""
        return int(self.lib.lengths.max()) - 1

    def reset(self, env_ids: Tensor | Sequence[int] | None = None) -> TensorDict:
        """Reset `env_ids` (default all) to reference states; returns the observations."""
        with self._mode():
            return self._reset(env_ids)

    def _reset(self, env_ids: Tensor | Sequence[int] | None) -> TensorDict:
        ids = (
            torch.arange(self.num_envs, device=self.device)
            if env_ids is None
            else torch.as_tensor(env_ids, dtype=torch.long, device=self.device).reshape(-1)
        )
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_envs):
            raise ConfigError(f"env_ids must be in [0, {self.num_envs}), got {ids.tolist()}")
        if ids.numel():
            self._reset_envs(ids)
        self._packed, _ = self.backend.packed_state()
        # no time passed: only the reset envs' histories restart, the others keep theirs
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        mask[ids] = True
        # (the observation zeroes the new episodes' applied actions and push)
        self.obs = self._observe(self._packed, reset_mask=mask, advance=False)
        return self.obs

    def step(self, actions: Tensor) -> tuple[TensorDict, Tensor, Tensor, dict]:
        """One policy step. actions (N, 23). Returns (observations, reward (N,), done (N,)
        bool, extras): extras["time_outs"] (N,) bool (clip ends, not failures),
        extras["log"] {"/reward/<term>": mean weighted term, "/termination/<reason>":
        fraction} (rsl_rl), extras["terminated"] (N,) bool, extras["terminations"]
        {"fell", "object_lost": (N,) bool}, extras["reward_terms"] {name: (N,)} (weighted)
        and, when envs finished, extras["episode"] {"/episode_reward/<term>": mean of the
        finished episodes' sums, "/episode_length": mean} (0-dim tensors). With
        `TaskConfig.compile` the tensors returned are inference tensors (clone them to use
        them in autograd)."""
        with self._mode():
            return self._step(actions)

    def _step(self, actions: Tensor) -> tuple[TensorDict, Tensor, Tensor, dict]:
        actions = torch.as_tensor(actions, dtype=torch.float32, device=self.device)
        if self.graphs:
            actions = actions.contiguous()  # (the compiled graph's layout)
        if actions.shape != (self.num_envs, self.num_actions):
            raise ConfigError(
                f"actions must have shape ({self.num_envs}, {self.num_actions}), "
                f"got {tuple(actions.shape)}"
            )
        # Non-finite actions are refused before anything changes: by the CPU backend
        # itself when nothing comes before its step (the same check, made once), here when
        # a delay would buffer them or a push would go first (on a GPU: the backend's
        # `check_finite`).
        if (
            (self._delay is not None or self._push.enabled)
            and self.device.type == "cpu"
            and not np.isfinite(actions.detach().numpy()).all()
        ):
            raise ConfigError("actions must be finite")
        # (the caller's tensor is never written: the observation zeroes the reset envs'
        # applied actions in its own copy)
        applied = actions if self._delay is None else self._delay.delay(actions)
        if self._push.enabled:
            # every env gets its dv (zero unless pushed now): no host sync to find the pushed
            _, dv = self._push.step()
            self._push_dv = dv
            self.backend.apply_push(None, self._to_backend(dv))
        self.backend.step(self._to_backend(applied * self.action_scale))
        self._applied = applied  # (after the backend took them: refused actions leave none)
        packed, _ = self.backend.packed_state()
        self._packed = self._step_packed = packed
        u = self._start_draws.next()
        # (the graph advances the frames and the episode lengths, and starts the done
        # envs over)
        o = self._step_core(
            packed,
            self.frame,
            self.motion,
            actions,
            self._air_time,
            self.last_actions,
            self._episode_sum,
            self.episode_length_buf,
            u,
        )
        self._air_time, self.last_actions, self._episode_sum = (
            o.air_time,
            o.last_actions,
            o.episode_sum,
        )
        self.motion, self.frame, self.episode_length_buf = o.motion, o.frame, o.episode_length
        done = o.done
        self._last_terminations = {"fell": o.fell, "object_lost": o.object_lost}
        log = dict(zip(self._log_keys, o.logged.unbind(0), strict=True))
        extras: dict = {
            "time_outs": o.time_outs,
            "log": log,
            "terminated": o.terminated,
            "terminations": self._last_terminations,
            "reward_terms": dict(zip(self._reward_names, o.weighted.unbind(0), strict=True)),
        }
        if int(o.num_done):
            ep = dict(zip(self._episode_keys, o.finished.unbind(0), strict=True))
            extras["episode"] = ep | log
            extras["episode_length"] = ep["/episode_length"]
            # the step's graph drew the new episodes' starts and zeroed their sums, lengths,
            # air time and last actions: what is left is the simulator's side
            if o.qpos is None:  # (eager: the done envs' reference states only)
                done_ids = torch.nonzero(done).reshape(-1)
                ref = self._ref(o.frame[done_ids], o.motion[done_ids], fields=self._RESET_FIELDS)
                self._restart(done_ids, *self.reference_state(ref))
            else:
                self._restart_where(done, o.qpos, o.qvel)
            self._packed, _ = self.backend.packed_state()
        self.obs = self._observe(self._packed, reset_mask=done)
        return self.obs, o.reward, done, extras

    def close(self) -> None:
        self.backend.close()

    # -- compiled graphs -----------------------------------------------------------------

    def _compile_graphs(self) -> None:
        """`TaskConfig.compile`: `_step_terms` and `_observe_terms` (advancing; an explicit
        `reset` observes eagerly) as `sim.aot.AotFunction`s. Each is a function of its
        arguments and of the env's and the motion library's tensors it reads (the
        randomized dynamics among them, redrawn per episode), passed in every call; the
        rest of what it reads (the configuration, the layouts) is fixed for the env's
        life and baked in."""
        n, dev = self.num_envs, self.device
        packed = self._packed
        step_args = (
            packed,
            self.frame,
            self.motion,
            torch.zeros((n, self.num_actions), device=dev),
            self._air_time,
            self.last_actions,
            self._episode_sum,
            self.episode_length_buf,
            torch.zeros((n, 2), device=dev),
        )
        observe_args = (
            packed,
            self.frame,
            self.motion,
            self._hist,
            self._student_hist,
            torch.zeros(n, dtype=torch.bool, device=dev),
            torch.zeros((n, self._noise_width), device=dev),
            self.last_actions,
            self._applied,
            self._push_dv,
        )

        def observe(env: TrackingEnv, *a: Tensor):
            return TrackingEnv._observe_terms(env, *a[:6], True, *a[6:])

        self._step_core = self._aot("step", TrackingEnv._step_terms, step_args)
        self._observe_core = self._aot("observe", observe, observe_args)

    def _graph_tensors(self) -> list[tuple[str, str]]:
        """("env" | "lib", name) of every tensor attribute of the env and its library."""
        found = [("env", k) for k, v in vars(self).items() if isinstance(v, Tensor)]
        found += [("lib", k) for k, v in vars(self.lib).items() if isinstance(v, Tensor)]
        return found

    def _tensors_named(self, names: Sequence[tuple[str, str]]) -> list[Tensor]:
        return [getattr(self if o == "env" else self.lib, a) for o, a in names]

    def _graph_view(
        self, names: Sequence[tuple[str, str]], tensors: Sequence[Tensor]
    ) -> TrackingEnv:
        """A shallow copy of the env whose tensor attributes `names` are `tensors`: what a
        graph's trace reads instead of the env's own."""
        view = object.__new__(TrackingEnv)
        view.__dict__.update(self.__dict__)
        lib = {}
        for (owner, name), t in zip(names, tensors, strict=True):
            if owner == "env":
                view.__dict__[name] = t
            else:
                lib[name] = t
        view.lib = dataclasses.replace(self.lib, **lib)
        return view

    def _aot(self, name: str, fn, args: tuple[Tensor, ...]):
        """`fn(env, *args)` compiled ahead of time as a function of `args` and of the env's
        tensors it reads (found by tracing it once on all of them); returns
        `core(*args)`, which passes those tensors as they are at each call."""
        k = len(args)

        def traced(names):
            return lambda *flat: fn(self._graph_view(names, flat[k:]), *flat[:k])

        every = self._graph_tensors()
        used = used_inputs(traced(every), (*args, *self._tensors_named(every)))[k:]
        names = tuple(c for c, u in zip(every, used, strict=True) if u)
        graph = AotFunction(
            traced(names),
            (*args, *self._tensors_named(names)),
            cache_dir=_cache_dir(self.cfg) / "graphs",
            name=f"task-{name}",
        )
        self.graphs[name] = graph
        tensors_named = self._tensors_named

        def core(*a: Tensor):
            return graph(*a, *tensors_named(names))

        return core

    # -- dynamics ----------------------------------------------------------------------

    def _set_params(self, params) -> None:
        """Take `params` (all envs): the teacher's dynamics vector, encoder offsets, PD
        gains of the torque-limit term, action delays, the scaled template."""
        dev = self.device
        self.params = params
        vec, self.dynamics_names = privileged_vector(params)
        self._dynamics = torch.as_tensor(vec, device=dev)
        self._joint_offset = torch.as_tensor(
            params.joint_offset_rad, dtype=torch.float32, device=dev
        )
        self._kp = self._kp0 * torch.as_tensor(params.kp_scale, dtype=torch.float32, device=dev)
        self._kd = self._kd0 * torch.as_tensor(params.kd_scale, dtype=torch.float32, device=dev)
        self._delays = torch.as_tensor(params.action_delay_steps, dtype=torch.long, device=dev)
        # the object as each env simulates it: the template scaled by the env's object scale
        scale = torch.as_tensor(params.object_scale, dtype=torch.float32, device=dev)
        self._template_env = self._template_o[None] * scale[:, None, None]

    # -- reference lookups -------------------------------------------------------------

    @property
    def object_body_index(self) -> int | None:
        """The object's index on the state's body axis (None without an object)."""
        return self._object_body

    def reference(self, frame: Tensor, motion: Tensor | None = None) -> dict[str, Tensor]:
        """The reference at `frame` (N,) or (N, K) of each env's motion (or of `motion`):
        joint_pos, joint_vel, body_pos_w, root_*, effector_pos_w, command_v, contact_phase,
        foot_contact, effector_contact, object_* (frames clamped to each clip)."""
        return self._ref(frame, motion)

    #: The reference fields the teacher reads at its future frames.
    _FUTURE_FIELDS = (
        "root_pos_w",
        "root_quat_w",
        "root_lin_vel_w",
        "joint_pos",
        "effector_pos_w",
        "effector_contact",
        "object_pos_w",
        "object_quat_w",
    )

    #: The reference fields a reset reads (`reference_state`).
    _RESET_FIELDS = (
        "joint_pos",
        "joint_vel",
        "root_pos_w",
        "root_quat_w",
        "root_lin_vel_w",
        "root_ang_vel_w",
        "object_pos_w",
        "object_quat_w",
        "object_lin_vel_w",
        "object_ang_vel_w",
    )

    def _ref(
        self, frame: Tensor, motion: Tensor | None = None, fields: tuple[str, ...] | None = None
    ) -> dict[str, Tensor]:
        """The reference at `frame` (N,) or (N, K) of each env's motion (`fields`: only
        those)."""
        motion = self.motion if motion is None else motion
        if frame.ndim == 2:
            g = self.lib.index(motion[:, None].expand_as(frame), frame)
        else:
            g = self.lib.index(motion, frame)
        lib = self.lib
        get = {
            "joint_pos": lambda: lib.joint_pos[g],
            "joint_vel": lambda: lib.joint_vel[g],
            "body_pos_w": lambda: lib.body_pos_w[g],
            "root_pos_w": lambda: lib.body_pos_w[g, 0],
            "root_quat_w": lambda: lib.body_quat_w[g, 0],
            "root_lin_vel_w": lambda: lib.body_lin_vel_w[g, 0],
            "root_ang_vel_w": lambda: lib.body_ang_vel_w[g, 0],
            "effector_pos_w": lambda: lib.body_pos_w[g[..., None], self._ref_effectors],
            "command_v": lambda: lib.command_v[g],
            "contact_phase": lambda: lib.contact_phase[g],
            "foot_contact": lambda: lib.foot_contact[g],
            "effector_contact": lambda: lib.effector_contact[g],
        }
        if lib.object_pos_w is not None:
            get["object_pos_w"] = lambda: lib.object_pos_w[g]
            get["object_quat_w"] = lambda: lib.object_quat_w[g]
            get["object_lin_vel_w"] = lambda: lib.object_lin_vel_w[g]
            get["object_ang_vel_w"] = lambda: lib.object_ang_vel_w[g]
        names = get if fields is None else [f for f in fields if f in get]
        return {k: get[k]() for k in names}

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

    def _draw_starts(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """Each env's next episode start from uniform draws `u` (N, 2): (motion (N,),
        frame (N,)), a random motion and (`TaskConfig.random_start`) a random frame of it,
        else its first."""
        num_motions = len(self.references)
        motion = (u[:, 0] * num_motions).long().clamp(max=num_motions - 1)
        if self.cfg.random_start:
            span = (self.lib.lengths[motion] - 1).clamp(min=1).float()
            frame = torch.floor(u[:, 1] * span).long()
        else:
            frame = torch.zeros_like(motion)
        return motion, frame

    def _reset_envs(self, ids: Tensor) -> None:
        """Start new episodes in envs `ids` (the step does the same in its graph)."""
        motion, frame = self._draw_starts(self._start_draws.next())
        motion, frame = motion[ids], frame[ids]
        self.motion[ids] = motion
        self.frame[ids] = frame
        self.episode_length_buf[ids] = 0
        self._episode_sum[:, ids] = 0.0
        self.last_actions[ids] = 0.0
        self._air_time = self._air_time.index_fill(0, ids, 0.0)
        qpos, qvel = self.reference_state(self._ref(frame, motion, fields=self._RESET_FIELDS))
        self._restart(ids, qpos, qvel)

    def _restart(self, ids: Tensor, qpos: Tensor, qvel: Tensor) -> None:
        """The simulator's side of new episodes in envs `ids`: new dynamics (where they
        are redrawn per episode), the reference state `qpos` (K, nq) and `qvel` (K, nv),
        the action delay, pushes and the depth camera."""
        self._redraw_dynamics(ids)
        self.backend.reset(
            self._to_backend(ids), qpos=self._to_backend(qpos), qvel=self._to_backend(qvel)
        )
        self._restart_schedules(ids)

    def _restart_where(self, mask: Tensor, qpos: Tensor, qvel: Tensor) -> None:
        """`_restart` of the envs in `mask` (N,) bool to their rows of `qpos` (N, nq) and
        `qvel` (N, nv): the backend takes the mask (`Backend.reset_where`), and the env
        indices are found only when dynamics, delays, pushes or depth restart with them."""
        ids = torch.nonzero(mask).reshape(-1) if self._restart_uses_ids else None
        if ids is not None:
            self._redraw_dynamics(ids)
        self.backend.reset_where(
            self._to_backend(mask), self._to_backend(qpos), self._to_backend(qvel)
        )
        if ids is not None:
            self._restart_schedules(ids)

    @property
    def _restart_uses_ids(self) -> bool:
        dr = self.cfg.randomization
        redraw = dr is not None and dr.redraw_per_episode
        return (
            redraw or self._delay is not None or self._push.enabled or self._depth_cam is not None
        )

    def _redraw_dynamics(self, ids: Tensor) -> None:
        """New dynamics for new episodes in envs `ids`, where they are redrawn per episode
        (not at construction: drawn there already)."""
        dr = self.cfg.randomization
        if dr is not None and dr.redraw_per_episode and self._built:
            ids_np = ids.cpu().numpy()
            params = resample_envs(self.params, dr, self._rng, ids_np)
            self.backend.set_dynamics(
                params, self._to_backend(ids) if self._backend_takes_torch else ids_np
            )
            self._set_params(params)

    def _restart_schedules(self, ids: Tensor) -> None:
        """The action delay, pushes and the depth camera of new episodes in envs `ids` (the
        observation zeroes the applied actions and the push of the envs it restarts)."""
        if self._delay is not None:
            self._delay.reset(ids, delays=self._delays[ids])
        self._push.reset(ids)
        if self._depth_cam is not None:
            self._depth_cam.reset(ids)

    # -- state -------------------------------------------------------------------------

    @property
    def _backend_takes_torch(self) -> bool:
        return self.backend.accepts_torch

    def _to_backend(self, x: Tensor):
        """x as the backend takes it: the tensor itself, or a numpy array on the host."""
        return x if self._backend_takes_torch else x.cpu().numpy()

    def _has_object(self, ref: dict[str, Tensor]) -> bool:
        return self._with_object and "object_pos_w" in ref

    # -- terminations ------------------------------------------------------------------

    def _frames(self, s) -> _StepFrames:
        """The quantities of state `s` every term reads (once per state and core)."""
        dev = self.device
        body_pos = s.body_pos_w.to(dev)
        body_quat = s.body_quat_w.to(dev)
        root = RootFrame.of(body_pos[:, 0], body_quat[:, 0])
        obj = None
        if self._object_body is not None:
            o = self._object_body
            obj = RootFrame.of(body_pos[:, o], body_quat[:, o])
        return _StepFrames(
            root=root,
            body_pos_w=body_pos,
            body_lin_vel_w=s.body_lin_vel_w.to(dev),
            body_ang_vel_w=s.body_ang_vel_w.to(dev),
            obj=obj,
        )

    @staticmethod
    def _ref_frames(ref: dict[str, Tensor]) -> tuple[RootFrame, RootFrame | None]:
        """The reference root (and object) frames of `ref`."""
        obj = None
        if "object_pos_w" in ref:
            obj = RootFrame.of(ref["object_pos_w"], ref["object_quat_w"])
        return RootFrame.of(ref["root_pos_w"], ref["root_quat_w"]), obj

    def _step_terms(
        self,
        packed: Tensor,
        frame: Tensor,
        motion: Tensor,
        actions: Tensor,
        air_time: Tensor,
        last_actions: Tensor,
        episode_sum: Tensor,
        episode_length: Tensor,
        u: Tensor,
    ) -> _StepOut:
        """The tensor work of a step after the physics (`TaskConfig.compile` compiles it),
        on the packed state `packed` at `frame` (N,) of `motion` (N,): the policy's
        `actions` (N, A), the feet's air time (N, 2), the last actions (N, H, A), the
        episodes' weighted reward sums (T, N) and lengths (N,), uniform draws `u` (N, 2)
        for new episode starts. `frame` and `episode_length` are those before the step: the
        step advances both by one. The done envs start over in the graph (their sums,
        lengths, air time, last actions, a new start and its reference state): `_StepOut`."""
        frame = frame + 1
        episode_length = episode_length + 1
        s = self._state_layout.unpack(packed)
        f = self._frames(s)
        ref = self._ref(frame, motion)
        fell, lost = self._terminated(f, ref)
        terminated = fell | lost
        # a fall on the clip's last frame is a failure, not a truncation to bootstrap from
        time_outs = term.clip_end(frame, self.lib.lengths[motion]) & ~terminated
        reward, weighted, air_time = self._rewards(f, s, ref, actions, terminated, air_time)
        done = terminated | time_outs
        # rsl_rl's log: each term's mean over the envs, the terminations' fractions
        logged = torch.cat([weighted.mean(1), torch.stack([fell, lost]).float().mean(1)])
        episode_sum = episode_sum + weighted
        w = done.float()
        count = w.sum().clamp(min=1.0)
        ended = torch.cat([(episode_sum * w).sum(1), (episode_length.float() * w).sum()[None]])
        finished = ended / count
        # the done envs start over (their reference state goes to the simulator)
        keep = (~done).float()
        episode_sum = episode_sum * keep
        air_time = air_time * keep[:, None]
        last_actions = torch.cat([actions[:, None], last_actions[:, :-1]], 1) * keep[:, None, None]
        new_motion, new_frame = self._draw_starts(u)
        motion = torch.where(done, new_motion, motion)
        frame = torch.where(done, new_frame, frame)
        episode_length = torch.where(done, torch.zeros_like(episode_length), episode_length)
        qpos = qvel = None
        if self.cfg.compile:
            # all envs' (a fixed size, in the graph); eager, the step takes the done envs'
            qpos, qvel = self.reference_state(self._ref(frame, motion, fields=self._RESET_FIELDS))
        return _StepOut(
            terminated=terminated,
            time_outs=time_outs,
            done=done,
            reward=reward,
            weighted=weighted,
            logged=logged,
            finished=finished,
            air_time=air_time,
            last_actions=last_actions,
            episode_sum=episode_sum,
            fell=fell,
            object_lost=lost,
            motion=motion,
            frame=frame,
            episode_length=episode_length,
            num_done=done.sum(),
            qpos=qpos,
            qvel=qvel,
        )

    def _terminated(self, f: _StepFrames, ref: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """(fell, object_lost) (N,) bool."""
        root = f.root
        ref_root, _ = self._ref_frames(ref)
        # term.fell on the shared rotation matrices (tests/test_frames.py)
        dz = torch.abs(root.pos_w[:, 2] - ref_root.pos_w[:, 2])
        tilt = tilt_from_gravity(root.gravity, ref_root.gravity)
        out = (dz > self.cfg.fall_height_error_m) | (tilt > self.cfg.fall_tilt_rad)
        lost = torch.zeros_like(out)
        if self._has_object(ref):
            # c_t = 1 while any effector of the object's kind holds it (hands or feet)
            obj_b = root.points(f.obj.pos_w[:, None])[:, 0]
            ref_b = ref_root.points(ref["object_pos_w"][:, None])[:, 0]
            lost = term.object_lost(obj_b, ref_b, ref["contact_phase"], self.cfg.object_lost_m)
        return out, lost

    # -- rewards -----------------------------------------------------------------------

    def _rewards(
        self, f: _StepFrames, s, ref, actions: Tensor, terminated: Tensor, air_time: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """(reward (N,), the weighted terms (T, N) in `_reward_names` order, the feet's new
        air time (N, 2))."""
        dev, p = self.device, self.cfg.reward_params
        root, body_pos = f.root, f.body_pos_w
        root_pos, root_quat = root.pos_w, root.quat_w
        root_lin = f.body_lin_vel_w[:, 0]
        root_ang = f.body_ang_vel_w[:, 0]
        q, qd = s.joint_pos.to(dev), s.joint_vel.to(dev)
        forces = s.contact_force_w.to(dev)
        foot_force = forces[:, self._feet]
        foot_contact = foot_force[..., 2] > p.foot_contact_force_n
        foot_pos = body_pos[:, self._feet]
        foot_height = foot_pos[..., 2] - terrain_height_torch(self.terrain, foot_pos[..., :2])
        cmd = ref["command_v"]

        rp, rq = ref["root_pos_w"], ref["root_quat_w"]
        ref_root, ref_obj = self._ref_frames(ref)
        # every tracked body in its own root frame, one rotation each (matrices: one matmul)
        body_b = root.points(body_pos[:, self._body_sim])
        ref_b = ref_root.points(ref["body_pos_w"][:, self._body_ref])
        nu = self._n_upper
        tau_pd = self._kp * (s.joint_targets.to(dev) - q) - self._kd * qd
        terms = {
            "lin_vel": _lin_vel(root_lin, root.heading_xy, cmd[:, :2], p.sigma_lin_vel),
            "yaw_vel": rw.yaw_vel(root_ang, cmd[:, 2], p.sigma_yaw_vel),
        }
        if self._has_object(ref):
            obj = f.obj
            terms["object_pos"] = rw.object_pos(obj.pos_w, ref["object_pos_w"], p.sigma_pos)
            terms["object_ori"] = rw.object_ori(obj.quat_w, ref["object_quat_w"], p.sigma_ori)
            # the reference contact points carried onto the actual object
            local = ref_obj.points(ref["effector_pos_w"])
            targets = small_matmul(local, obj.rot.transpose(-1, -2)) + obj.pos_w[:, None]
            terms["phase_contact"] = rw.phase_contact(
                ref["contact_phase"],
                ref["effector_contact"],
                body_pos[:, self._effectors],
                targets,
                forces[:, self._effectors],
                p.sigma_contact_pos,
                p.contact_force_n,
            )
        terms |= {
            "joint_pos": rw.joint_pos(q, ref["joint_pos"], p.sigma_joint_pos),
            "joint_vel": rw.joint_vel(qd, ref["joint_vel"], p.sigma_joint_vel),
            "upper_body_pos": rw.upper_body_pos(body_b[:, :nu], ref_b[:, :nu], p.sigma_pos),
            "lower_body_pos": rw.lower_body_pos(body_b[:, nu:], ref_b[:, nu:], p.sigma_pos),
            "root_pos": rw.root_pos(root_pos, rp, p.sigma_pos),
            "root_ori": rw.root_ori(root_quat, rq, p.sigma_ori),
            "feet_air_time": rw.feet_air_time(
                foot_contact,
                air_time,
                self.step_dt_s,
                cmd[:, :2],
                p.air_time_threshold_s,
                p.sigma_air_time,
                p.air_time_command_mps,
            ),
            "feet_slip": rw.feet_slip(f.body_lin_vel_w[:, self._feet], foot_contact),
            "feet_contact": rw.feet_contact(
                foot_contact, ref["foot_contact"], p.sigma_feet_contact
            ),
            "feet_air_lift": rw.feet_air_lift(foot_height, ref["foot_contact"], p.foot_lift_min_m),
            "impact_force": rw.impact_force(foot_force, self._weight_n, p.impact_force_bw),
            "action_rate": rw.action_rate(actions, self.last_actions[:, 0]),
            "joint_vel_l2": rw.joint_vel_l2(qd),
            "joint_limits": rw.joint_limits(q, self._soft_lower, self._soft_upper),
            "torque_limits": rw.torque_limits(tau_pd, self._effort),
            "survival": rw.survival(terminated),
        }
        air_time = rw.update_air_time(air_time, foot_contact, self.step_dt_s)
        weighted = (
            torch.stack([terms[k] for k in self._reward_names]) * self._reward_weights[:, None]
        )
        return weighted.sum(0), weighted, air_time

    # -- observations ------------------------------------------------------------------

    def _observe(self, packed: Tensor, reset_mask: Tensor, advance: bool = True) -> TensorDict:
        """The observations of the packed state `packed`. `advance`: a policy step passed (the histories
        shift by one); the histories of the envs in `reset_mask` (N,) bool restart from `s`
        either way."""
        n, dev = self.num_envs, self.device
        eps = self._noise_draws.next()
        args = (packed, self.frame, self.motion, self._hist, self._student_hist, reset_mask)
        rest = (eps, self.last_actions, self._applied, self._push_dv)
        if advance and self.graphs:
            out = self._observe_core(*args, *rest)  # (compiled advancing)
        else:
            out = self._observe_terms(*args, advance, *rest)
        # (new tensors: `_applied` may have been the caller's actions, never written)
        groups, self._hist, self._student_hist, self._applied, self._push_dv = out
        groups["critic"] = groups["teacher"]
        groups["depth"] = self._depth_images()
        return TensorDict(groups, batch_size=[n], device=dev)

    def _observe_terms(
        self,
        packed: Tensor,
        frame: Tensor,
        motion: Tensor,
        hist: Tensor,
        student_hist: Tensor,
        reset_mask: Tensor,
        advance: bool,
        eps: Tensor,
        last_actions: Tensor,
        applied: Tensor,
        push_dv: Tensor,
    ) -> tuple[dict[str, Tensor], Tensor, Tensor, Tensor, Tensor]:
        """The observation's tensor work (`TaskConfig.compile` compiles it): the groups
        teacher, student and object_state of the packed state at `frame` of `motion`, the new
        histories (N, H, P), and the applied actions (N, A) and push (N, 3) with the envs of
        `reset_mask` zeroed (no action applied, no push yet in a new episode; kept, so that a
        later explicit reset observes them as zero too). `eps` (N, noise width): standard
        normal draws of the noisy terms (`_noise_cols`)."""
        cfg, dev = self.cfg, self.device
        n = self.num_envs
        s = self._state_layout.unpack(packed)
        f = self._frames(s)
        root = f.root
        root_pos, rot = root.pos_w, root.rot
        joint_pos, joint_vel = s.joint_pos.to(dev), s.joint_vel.to(dev)
        joint_pos = joint_pos + self._joint_offset
        noise, cols = self._noise, self._noise_cols

        def noisy(x: Tensor, key: tuple[str, str]) -> Tensor:
            # obs_terms.gaussian_noise with the draw given: x + N(0, sigma^2)
            return x + eps[:, cols[key]] * noise[key]

        # obs_terms.proprioception on the shared rotation (tests/test_frames.py)
        proprio = torch.cat([joint_pos - self._default_joint_pos, joint_vel, root.gravity], -1)
        noisy_proprio = noisy(proprio, ("student", "proprio_history"))
        if advance:
            hist = torch.cat([proprio[:, None], hist[:, :-1]], 1)
            student_hist = torch.cat([noisy_proprio[:, None], student_hist[:, :-1]], 1)
        restart = reset_mask[:, None, None]
        # no action applied and no push yet in a new episode
        applied = torch.where(reset_mask[:, None], torch.zeros_like(applied), applied)
        push_dv = torch.where(reset_mask[:, None], torch.zeros_like(push_dv), push_dv)
        hist = torch.where(restart, proprio[:, None].expand_as(hist), hist)
        student_hist = torch.where(restart, noisy_proprio[:, None].expand_as(hist), student_hist)
        ref = self._ref(frame, motion)
        fut = self._ref(frame[:, None] + self._future[None], motion, fields=self._FUTURE_FIELDS)
        phase = frame.float() / (self.lib.lengths[motion] - 1).clamp(min=1).float()
        robot = self._robot_bodies
        # the root's and every robot body's [linear, angular] velocity in the root frame
        vel_b = root.axes(
            torch.stack([f.body_lin_vel_w[:, robot], f.body_ang_vel_w[:, robot]], 2)  # (N, B, 2, 3)
        )
        root_vel_b = root.axes(torch.stack([f.body_lin_vel_w[:, 0], f.body_ang_vel_w[:, 0]], 1))
        root_vel_b = root_vel_b.reshape(n, 6)
        k, e = len(cfg.future_steps), len(EFFECTOR_BODIES)
        # the future reference roots in the current root frame (obs_terms.future_reference)
        fut_rot = small_matmul(
            rot.transpose(-1, -2)[:, None],
            RootFrame.of(fut["root_pos_w"], fut["root_quat_w"]).rot,
        )  # (N, K, 3, 3)
        reference = torch.cat(
            [
                root.points(fut["root_pos_w"]),
                rot6d_of(fut_rot),
                root.axes(fut["root_lin_vel_w"]),
                fut["joint_pos"],
            ],
            -1,
        ).reshape(n, -1)
        if self._has_object(ref):
            o = f.obj
            # obs_terms.object_state_b: R_b = R_root^T R_obj
            rel = small_matmul(rot.transpose(-1, -2), o.rot)
            pos_b = root.points(o.pos_w[:, None])[:, 0]
            obj_vel_b = root.axes(
                torch.stack(
                    [
                        f.body_lin_vel_w[:, self._object_body],
                        f.body_ang_vel_w[:, self._object_body],
                    ],
                    1,
                )
            ).reshape(n, 6)
            obj = torch.cat([pos_b, rot6d_of(rel), obj_vel_b], -1)
            rel_t = rel.transpose(-1, -2)
            points = template_from_pose_torch(pos_b, rel, self._template_env).reshape(n, -1)
            # future reference contacts carried onto the object as it is now, in the root frame
            fut_obj_rot = RootFrame.of(fut["object_pos_w"], fut["object_quat_w"]).rot
            local = small_matmul(
                fut["effector_pos_w"] - fut["object_pos_w"][:, :, None], fut_obj_rot
            )
            targets_b = small_matmul(local.reshape(n, k * e, 3), rel_t) + pos_b[:, None]
        else:
            obj = torch.zeros((n, 15), device=dev)
            points = torch.zeros((n, 3 * self._template_o.shape[0]), device=dev)
            targets_b = root.points(fut["effector_pos_w"].reshape(n, k * e, 3))
        scan_xy = _heading_points_w(root_pos, root.heading_xy, self._scan_b)
        scan = root_pos[:, 2:3] - terrain_height_torch(self.terrain, scan_xy)
        forces = s.contact_force_w[:, self._effectors].to(dev)
        values = {
            "teacher": {
                "proprio_history": hist.reshape(n, -1),
                "root_velocity": root_vel_b,
                "body_velocity": vel_b.reshape(n, -1),
                "reference": reference,
                "motion_phase": phase[:, None],
                "object_state": noisy(obj, ("teacher", "object_state")),
                "object_points": points,
                "contact_positions": noisy(
                    targets_b.reshape(n, -1), ("teacher", "contact_positions")
                ),
                "contact_indicators": fut["effector_contact"].reshape(n, -1),
                "contact_phase": ref["contact_phase"][:, None],
                "applied_actions": applied,
                "joint_torques": s.joint_torque.to(dev),
                "effector_forces": root.axes(forces).reshape(n, -1),
                "push_velocity": root.axes(push_dv),
                "height_scan": scan,
                "dynamics": self._dynamics,
            },
            "student": {
                "proprio_history": student_hist.reshape(n, -1),
                "base_ang_vel": noisy(root_vel_b[:, 3:], ("student", "base_ang_vel")),
                "previous_actions": last_actions[:, : cfg.action_history].reshape(n, -1),
                "velocity_command": ref["command_v"],
                "contact_phase": ref["contact_phase"][:, None],
                "object_template": self._template_o.reshape(1, -1).expand(n, -1),
            },
            "object_state": {"object_state": obj},
        }
        groups = {g: self._assemble(g, v) for g, v in values.items()}
        return groups, hist, student_hist, applied, push_dv

    def _assemble(self, group: str, values: dict[str, Tensor]) -> Tensor:
        """The group's terms concatenated; `values` holds them in their declared order.
        Eagerly the order and widths are checked against `observation_layout` (a compiled
        graph runs the same code unchecked: reading the layout there would add a guard per
        term and slice to every call; tests/test_task_compile.py holds it to the eager)."""
        if not torch.compiler.is_compiling():
            layout = self.observation_layout[group]
            if tuple(values) != tuple(layout):
                raise AssertionError(
                    f"observation group {group}: terms {list(values)}, declared {list(layout)}"
                )
            for name, sl in layout.items():
                if values[name].shape[-1] != sl.stop - sl.start:
                    raise AssertionError(
                        f"observation term {group}/{name}: width {values[name].shape[-1]}, "
                        f"declared {sl.stop - sl.start}"
                    )
        return torch.cat(list(values.values()), -1)

    def _depth_images(self) -> Tensor:
        if self._depth_cam is None:
            # `DepthCameraConfig.zero_fill`: the same zero images every step (a fresh
            # 147 kB zero tensor per step cost 0.1-0.2 ms at 16 envs)
            if self._zero_depth is None:
                cfg = self.cfg.depth
                shape = (self.num_envs, 1, cfg.height, cfg.width)
                self._zero_depth = torch.zeros(shape, device=self.device)
            return self._zero_depth
        return self._depth_cam.observe().to(self.device)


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
