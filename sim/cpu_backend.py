"""A batched CPU simulation backend: one MjModel, `num_envs` MjData, numpy in and out.

The interface is deliberately narrow (rsl_rl style): `reset`, `step`, and batched state
accessors returning numpy arrays with the environment index first. Shapes: N envs,
nq / nv the scene's qpos / qvel sizes, B bodies (MuJoCo order without the world body,
`body_names`), A = 23 actions, J = 29 joints.

Per policy step, Python does one vectorized target computation for all envs, then per
env one ctrl write and one `mj_step(model, data, nstep=decimation)` (on `num_threads`
threads if asked): the PD law runs in
MuJoCo's position actuators at every substep (see `sim.scene`), so no Python runs per
physics substep. Body states are recomputed lazily (`mj_kinematics`, `mj_comPos`,
`mj_comVel`) on the first body accessor after a step, so they match `qpos` / `qvel`, and
only for the envs that changed since (a reset of K envs recomputes K). The whole state lives
in one preallocated (N, width) float64 buffer (`_buf`, named views into it); `state()` makes
one float32 copy of it and hands out views of that copy (one conversion per call).

MuJoCo is deterministic on one thread: two backends with the same scene, seed, resets and
actions hold bit-identical states. The seed drives `self.rng` (for randomized resets and
domain randomization); physics itself draws no random numbers.

Domain randomization (`sim.randomization`): by default all envs share the scene's one
model. `CpuBackend(..., randomization=cfg)` or `set_dynamics(params)` gives each env its own
`MjModel` copy (`self.models[i]`) with its randomized dynamics; `apply_push` adds a root
velocity change. Without randomization `self.models` holds the shared model N times.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import torch

from hoidata.errors import ConfigError
from sim.backend import BackendBase
from sim.scene import SceneConfig, SimScene, build_scene
from sim.state import SimState, StateLayout

if TYPE_CHECKING:
    from sim.randomization import DynamicsParams, RandomizationConfig


#: What `CpuBackend._reset_data` keeps of a freshly reset MjData.
_RESET_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


class CpuBackend(BackendBase):
    """`num_envs` copies of one scene, stepped on the CPU (`sim.backend.Backend`)."""

    name = "cpu"

    def __init__(
        self,
        num_envs: int,
        scene_cfg: SceneConfig | None = None,
        seed: int = 0,
        *,
        scene: SimScene | None = None,
        num_threads: int = 1,
        randomization: RandomizationConfig | None = None,
    ) -> None:
        """`scene_cfg` builds the scene (default `SceneConfig()`), or pass a built `scene`
        to share one. `num_threads > 1` steps contiguous chunks of envs on a thread pool
        (`mj_step` releases the GIL); each env's trajectory is the same either way.
        `randomization`: draw per-env dynamics from it with `self.rng`
        (`sim.randomization.sample_params`) and give each env its own model
        (`set_dynamics`); the draws are in `self.params`."""
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.scene = scene if scene is not None else build_scene(scene_cfg or SceneConfig())
        self.model = self.scene.model
        self.num_envs = num_envs
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.decimation = self.scene.decimation
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self.models: list[mujoco.MjModel] = [self.model] * num_envs
        """The model of each env (the shared `self.model` unless `set_dynamics` ran)."""
        self.params: DynamicsParams | None = None
        self._info = None
        m = self.model
        self._jq = self.scene.joint_qpos_adr
        self._act = self.scene.action_joint_ids
        self._act_q = self._jq[self._act]
        nb, nj = m.nbody - 1, len(self._jq)
        # one buffer of the whole state, float64, env axis first; the fields are views
        widths = {
            "qpos": (m.nq,),
            "qvel": (m.nv,),
            "joint_targets": (nj,),
            "joint_torque": (nj,),
            "body_pos_w": (nb, 3),
            "body_quat_w": (nb, 4),
            "cvel": (nb, 6),
            "subtree_com": (nb, 3),
            "contact_force_w": (nb, 3),
            "time_s": (),
        }
        self._slots: dict[str, tuple[slice, tuple[int, ...]]] = {}
        start = 0
        for name, shape in widths.items():
            size = int(np.prod(shape)) if shape else 1
            self._slots[name] = (slice(start, start + size), shape)
            start += size
        self._buf = np.zeros((num_envs, start))
        self._qpos = self._view("qpos")
        self._qvel = self._view("qvel")
        self._targets = self._view("joint_targets")
        self._xpos = self._view("body_pos_w")
        self._xquat = self._view("body_quat_w")
        self._cvel = self._view("cvel")
        self._cfrc = self._view("contact_force_w")
        self._subtree_com = self._view("subtree_com")  # (of each body's root: v_body from cvel)
        self._ncon = np.zeros(num_envs, dtype=np.int64)
        # envs whose body states are older than their qpos / qvel (the contact forces and
        # torques are the last substep's, taken in the step; zero after a reset)
        self._bodies_stale = np.ones(num_envs, dtype=bool)
        self._maybe_stale = True
        """False only when no env's bodies are stale (one Python test instead of an array
        search in every `packed_state`)."""
        # envs whose data holds `mj_step1`'s results for their current model and state (the
        # next step starts with `mj_step2`; see `_advance_envs`)
        self._step1_done = np.zeros(num_envs, dtype=bool)
        # each env's state right after `mj_resetData` on its model (`_reset_data`)
        self._fresh_state: list[tuple[mujoco.MjModel, np.ndarray] | None] = [None] * num_envs
        self._torque = self._view("joint_torque")
        self._time = self._buf[:, self._slots["time_s"][0]]  # (N, 1): a view of the buffer
        self._layout = _BufferLayout.of_buffer(
            self._slots, start, self._jq, self.scene.joint_dof_adr
        )
        self.body_names = tuple(m.body(b).name for b in range(1, m.nbody))
        self._root = m.body_rootid[1:]
        # each env's MjData arrays the step loop reads, as numpy views taken once (an
        # MjData's arrays live as long as it does; an attribute read builds a new view)
        self._io = [_DataViews(d) for d in self.datas]
        if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
            raise ConfigError(f"num_threads must be an integer >= 1, got {num_threads!r}")
        self.num_threads = min(num_threads, num_envs)
        self._pool = None
        self._chunks = [np.arange(num_envs)]
        if self.num_threads > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(self.num_threads, thread_name_prefix="vaic-sim")
            self._chunks = np.array_split(np.arange(num_envs), self.num_threads)
        self._root_dof = None
        for j in range(m.njnt):
            if (
                m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
                and m.jnt_bodyid[j] == self.scene.robot_body_ids[0]
            ):
                self._root_dof = int(m.jnt_dofadr[j])
        if randomization is not None:
            from sim.randomization import sample_params

            self.set_dynamics(sample_params(randomization, self.model_info, self.rng, num_envs))
        self.reset()

    def _view(self, name: str, buf: np.ndarray | None = None):
        """Field `name` of the state buffer `buf` (default `_buf`, numpy or torch), (N, ...)."""
        buf = self._buf if buf is None else buf
        sl, shape = self._slots[name]
        return buf[:, sl].reshape((buf.shape[0], *shape))

    def _mark_stale(self, ids=None) -> None:
        """Body states of envs `ids` (None: all) must be recomputed (a new model or a
        push: the last substep's contact forces and torques stay what they were)."""
        if ids is None:
            ids = slice(None)
        self._bodies_stale[ids] = True
        self._maybe_stale = True
        self._step1_done[ids] = False

    def close(self) -> None:
        """Stop the thread pool (if any)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    # -- domain randomization -------------------------------------------------------

    @property
    def model_info(self):
        """`sim.randomization.ModelInfo` of the scene (built once, from the shared model)."""
        if self._info is None:
            from sim.randomization import model_info

            self._info = model_info(self.scene)
        return self._info

    def set_dynamics(
        self, params: DynamicsParams, env_ids: Sequence[int] | np.ndarray | None = None
    ) -> None:
        """Give envs `env_ids` (default all) their own model copy with `params`' values
        (`params` holds all N envs; `sim.randomization.apply_params`). It takes effect at
        the next step; `reset` starts from the new model's qpos0 (e.g. a scaled object's
        height). Joint offsets and the action delay are the task's (see `sim.randomization`)."""
        from sim.randomization import apply_params

        if params.num_envs != self.num_envs:
            raise ConfigError(
                f"params hold {params.num_envs} envs, the backend has {self.num_envs}"
            )
        nominal = params.info.nominal
        if any(nominal[k].shape != getattr(self.model, k).shape for k in nominal) or (
            params.info.joint_names != self.scene.joint_names
        ):
            raise ConfigError("params were sampled for another scene (see env.model_info)")
        ids = self._ids(env_ids)
        models = list(self.models)
        for i in ids:
            if models[i] is self.model:
                models[i] = copy.copy(self.model)
            apply_params(models[i], params, int(i))
        self.models = models
        self.params = params
        self._mark_stale(ids)

    def apply_push(
        self, env_ids: Sequence[int] | np.ndarray | None, delta_lin_vel_w: np.ndarray
    ) -> None:
        """Add `delta_lin_vel_w` (K, 3) or (3,), world, m/s, to the robot root's linear
        velocity in envs `env_ids` (None: all): the whole robot gets this velocity change
        (joint velocities are relative). Takes effect at the next step."""
        if self._root_dof is None:
            raise ConfigError("apply_push needs a floating-base robot (fixed_base=False)")
        ids = self._ids(env_ids)
        dv = np.broadcast_to(np.asarray(delta_lin_vel_w, dtype=np.float64), (len(ids), 3))
        if not np.isfinite(dv).all():
            raise ConfigError("delta_lin_vel_w must be finite")
        a = self._root_dof
        pushed = np.flatnonzero(np.any(dv != 0.0, axis=1))  # (a zero push changes nothing)
        for k in pushed.tolist():
            d = self.datas[ids[k]]
            d.qvel[a : a + 3] += dv[k]
            self._qvel[ids[k]] = d.qvel
        self._mark_stale(ids[pushed])

    # -- reset and step -------------------------------------------------------------

    def _ids(self, env_ids: Sequence[int] | np.ndarray | None) -> np.ndarray:
        if env_ids is None:
            return np.arange(self.num_envs)
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ConfigError(f"env_ids must be in [0, {self.num_envs}), got {ids.tolist()}")
        return ids

    def reset(
        self,
        env_ids: Sequence[int] | np.ndarray | None = None,
        qpos: np.ndarray | None = None,
        qvel: np.ndarray | None = None,
    ) -> None:
        """Reset envs `env_ids` (default all) to `qpos` (K, nq) or (nq,) and `qvel`
        (K, nv) or (nv,) (defaults: each env's model's qpos0, zero velocity). The joint
        targets become the reset joint positions. No substep has run in a reset env yet:
        its joint torques, contact forces and contact count read zero until its next step
        (`sim.backend.Backend.reset`)."""
        ids = self._ids(env_ids)
        m = self.model
        if qpos is None:
            qpos = np.array([self.models[i].qpos0 for i in ids.tolist()]).reshape(-1, m.nq)
        qpos = np.broadcast_to(np.asarray(qpos, float), (len(ids), m.nq))
        qvel = np.broadcast_to(
            np.zeros(m.nv) if qvel is None else np.asarray(qvel, float), (len(ids), m.nv)
        )
        if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            raise ConfigError("reset qpos / qvel must be finite")
        self._reset_rows(ids.tolist(), qpos, qvel, rows=range(len(ids)))

    def reset_where(self, mask: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """`reset` of the envs where `mask` (N,) bool is set, each to its own row of `qpos`
        (N, nq) and `qvel` (N, nv) (the other rows are not read; the masked ones must be
        finite): the task's restart of the envs a step finished, with the reference states
        it computed for every env."""
        m, n = self.model, self.num_envs
        mask, qpos, qvel = np.asarray(mask), np.asarray(qpos), np.asarray(qvel)
        if (
            mask.dtype != np.bool_
            or mask.shape != (n,)
            or qpos.shape != (n, m.nq)
            or qvel.shape != (n, m.nv)
        ):
            raise ConfigError(
                f"reset_where takes mask ({n},) bool, qpos ({n}, {m.nq}) and qvel ({n}, "
                f"{m.nv}); got {mask.shape} {mask.dtype}, {qpos.shape}, {qvel.shape}"
            )
        ids = np.flatnonzero(mask)
        if not (np.isfinite(qpos[ids]).all() and np.isfinite(qvel[ids]).all()):
            raise ConfigError("reset qpos / qvel must be finite")
        ids = ids.tolist()
        self._reset_rows(ids, qpos, qvel, rows=ids)

    def _reset_rows(self, ids: list[int], qpos: np.ndarray, qvel: np.ndarray, rows) -> None:
        """Env `ids[k]` to `qpos[rows[k]]`, `qvel[rows[k]]`.

        Only the kinematics run (`mj_kinematics`, `mj_comPos`, `mj_comVel`: the body
        states the observation reads), not `mj_forward`: the env's next step is a whole
        `mj_step`, as in a bare loop restarted with `mj_setState`, so a reset costs no
        collision detection or constraint solve of its own (0.13 ms per env for the G1 and
        a box, against 0.01 ms). Without a solve there are no contact forces or torques
        of the reset state to report: they read zero until the next step (IsaacLab's
        contact sensor zeroes its forces on reset the same way)."""
        datas, models, io, jq = self.datas, self.models, self._io, self._jq
        targets, cfrc, ncon, torque = self._targets, self._cfrc, self._ncon, self._torque
        time_s, done1 = self._time, self._step1_done
        for i, k in zip(ids, rows, strict=True):
            d, mi, v = datas[i], models[i], io[i]
            self._reset_data(i, mi, d)
            v.qpos[:] = qpos[k]
            v.qvel[:] = qvel[k]
            targets[i] = v.qpos[jq]
            v.ctrl[:] = targets[i]
            self._recompute_bodies(i)
            self._qpos[i] = v.qpos
            self._qvel[i] = v.qvel
            cfrc[i] = 0.0
            ncon[i] = 0
            torque[i] = 0.0
            time_s[i] = 0.0
            done1[i] = False  # (its next step is a whole mj_step)

    def _reset_data(self, i: int, mi: mujoco.MjModel, d: mujoco.MjData) -> None:
        """`mj_resetData` for env `i`: its first reset on a model runs it and keeps the
        integration state it leaves (`mjSTATE_INTEGRATION`: time, qpos, qvel, act, warm
        start, controls, applied forces, mocap, equality flags, plugin and user data); later
        resets on the same model set that state back (`mj_setState`), a few arrays instead
        of `mj_resetData`'s clearing of the whole MjData (0.13 ms per reset for the G1 and a
        box). Every other array of MjData is derived from that state: the kinematics after the
        reset and the env's next `mj_step` recompute them (tests/test_sim.py compares both
        resets bit for bit)."""
        fresh = self._fresh_state[i]
        if fresh is not None and fresh[0] is mi:
            mujoco.mj_setState(mi, d, fresh[1], _RESET_STATE)
            return
        mujoco.mj_resetData(mi, d)
        state = np.empty(mujoco.mj_stateSize(mi, _RESET_STATE))
        mujoco.mj_getState(mi, d, state, _RESET_STATE)
        self._fresh_state[i] = (mi, state)

    def step(self, actions: np.ndarray) -> None:
        """One policy step (decimation physics substeps) with `actions` (N, A): joint
        target residuals, q_target = q + actions for the action joints (q the joint
        positions now); the wrist joints keep their targets."""
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, self.num_actions):
            raise ConfigError(
                f"actions must have shape ({self.num_envs}, {self.num_actions}), got {actions.shape}"
            )
        targets = self._qpos[:, self._act_q] + actions
        # (the joint positions are finite: resets check theirs, and MuJoCo resets an env
        # whose state diverges; non-finite targets are non-finite actions)
        if not np.isfinite(targets).all():
            raise ConfigError("actions must be finite")
        self._targets[:, self._act] = targets
        self._advance()

    def step_targets(self, q_target: np.ndarray) -> None:
        """One policy step holding absolute joint targets `q_target` (N, J)."""
        q_target = np.asarray(q_target, dtype=np.float64)
        if q_target.shape != self._targets.shape:
            raise ConfigError(
                f"q_target must have shape {self._targets.shape}, got {q_target.shape}"
            )
        if not np.isfinite(q_target).all():
            raise ConfigError("joint targets must be finite")
        self._targets[:] = q_target
        self._advance()

    def _advance(self) -> None:
        if self._pool is None:
            self._advance_envs(self._chunks[0])
        else:
            for _ in self._pool.map(self._advance_envs, self._chunks):
                pass
        self._maybe_stale = False  # (every env stepped: its bodies are fresh)

    def _advance_envs(self, ids: np.ndarray) -> None:
        """Step envs `ids` `decimation` substeps and take their state, in one loop.

        `mj_step` is `mj_step1` (positions and velocities: kinematics, centre of mass,
        collisions) then `mj_step2` (forces, constraint solve, integration), and leaves the
        derived quantities one substep old. So the loop ends each policy step with the
        next substep's `mj_step1`, whose body poses and velocities are those of the new
        state, and begins the next policy step with `mj_step2`: the same physics as
        `mj_step` x decimation (the same calls on the same states; `bench/sim.py` checks
        the final qpos against a bare `mj_step` loop), with no extra kinematics pass. The
        contact forces (`mj_rnePostConstraint`), contact count and actuator forces are
        taken from the last substep before that `mj_step1`."""
        models, n, datas, io = self.models, self.decimation, self.datas, self._io
        qpos, qvel, targets = self._qpos, self._qvel, self._targets
        xpos, xquat, cvel, com, root = (
            self._xpos,
            self._xquat,
            self._cvel,
            self._subtree_com,
            self._root,
        )
        cfrc, ncon, torque, time_s = self._cfrc, self._ncon, self._torque, self._time
        step, step1, step2 = mujoco.mj_step, mujoco.mj_step1, mujoco.mj_step2
        post = mujoco.mj_rnePostConstraint
        done1 = self._step1_done
        for i in ids.tolist():
            d, mi, v = datas[i], models[i], io[i]
            v.ctrl[:] = targets[i]
            if done1[i]:
                step2(mi, d)
                if n > 1:
                    step(mi, d, n - 1)
            else:
                step(mi, d, n)
            post(mi, d)
            cfrc[i] = v.cfrc_ext
            ncon[i] = d.ncon
            torque[i] = v.actuator_force
            time_s[i] = d.time
            step1(mi, d)
            qpos[i] = v.qpos
            qvel[i] = v.qvel
            xpos[i] = v.xpos  # (`_take_bodies`, inline)
            xquat[i] = v.xquat
            cvel[i] = v.cvel
            v.subtree_com.take(root, axis=0, out=com[i])
        self._bodies_stale[ids] = False
        done1[ids] = True

    # -- state ----------------------------------------------------------------------

    @property
    def qpos(self) -> np.ndarray:
        """(N, nq) MuJoCo qpos (root pos, root quat wxyz, joints, then any object)."""
        return self._qpos.copy()

    @property
    def qvel(self) -> np.ndarray:
        """(N, nv) MuJoCo qvel (root linear velocity world, root angular velocity local)."""
        return self._qvel.copy()

    @property
    def joint_pos(self) -> np.ndarray:
        """(N, J) actuated joint positions, rad."""
        return self._qpos[:, self._jq].copy()

    @property
    def joint_vel(self) -> np.ndarray:
        """(N, J) actuated joint velocities, rad/s."""
        return self._qvel[:, self.scene.joint_dof_adr].copy()

    @property
    def joint_targets(self) -> np.ndarray:
        """(N, J) the PD targets of the last step."""
        return self._targets.copy()

    @property
    def time_s(self) -> np.ndarray:
        """(N,) simulated time of each env."""
        return self._time[:, 0].copy()

    def _refresh_bodies(self) -> None:
        if not self._maybe_stale:
            return
        for i in np.flatnonzero(self._bodies_stale).tolist():
            self._recompute_bodies(i)
        self._maybe_stale = False

    def _recompute_bodies(self, i: int) -> None:
        """Env `i`'s body states from its qpos / qvel (`mj_kinematics`, `mj_comPos`,
        `mj_comVel`), into its MjData and the state buffer."""
        d, mi = self.datas[i], self.models[i]
        mujoco.mj_kinematics(mi, d)
        mujoco.mj_comPos(mi, d)
        mujoco.mj_comVel(mi, d)
        self._take_bodies(i, self._io[i])

    def _take_bodies(self, i: int, v: _DataViews) -> None:
        """Env `i`'s body states from its data's views `v`, fresh after the kinematics or
        `mj_step1`."""
        self._xpos[i] = v.xpos
        self._xquat[i] = v.xquat
        self._cvel[i] = v.cvel
        v.subtree_com.take(self._root, axis=0, out=self._subtree_com[i])
        self._bodies_stale[i] = False

    @property
    def body_pos_w(self) -> np.ndarray:
        """(N, B, 3) body frame origins, world, m."""
        self._refresh_bodies()
        return self._xpos.copy()

    @property
    def body_quat_w(self) -> np.ndarray:
        """(N, B, 4) body orientations, world, wxyz."""
        self._refresh_bodies()
        return self._xquat.copy()

    @property
    def body_ang_vel_w(self) -> np.ndarray:
        """(N, B, 3) body angular velocities, world axes, rad/s."""
        self._refresh_bodies()
        return self._cvel[..., :3].copy()

    @property
    def body_lin_vel_w(self) -> np.ndarray:
        """(N, B, 3) linear velocities of the body frame origins, world, m/s."""
        self._refresh_bodies()
        w = self._cvel[..., :3]
        return self._cvel[..., 3:] + np.cross(w, self._xpos - self._subtree_com)

    @property
    def contact_force_w(self) -> np.ndarray:
        """(N, B, 3) net contact force on each body, world, N (from the last physics
        substep's constraint solve; `mj_rnePostConstraint`'s `cfrc_ext`; zero after a
        reset)."""
        return self._cfrc.copy()

    @property
    def num_contacts(self) -> np.ndarray:
        """(N,) number of active contacts in each env after the last substep (zero after a
        reset)."""
        return self._ncon.copy()

    @property
    def joint_torque(self) -> np.ndarray:
        """(N, J) actuator torques of the last physics substep, N m."""
        return self._torque.copy()

    def depth_camera(self, cfg, seed: int = 0) -> CpuDepthCamera:
        """The depth camera of every env (`sim.backend.DepthCamera`): one `DepthSensor` per
        env, rendered in the env's own model."""
        return CpuDepthCamera(self, cfg, seed)

    def _fill(self) -> np.ndarray:
        """Bring every field of the state buffer up to date; the buffer (N, width)."""
        self._refresh_bodies()
        return self._buf

    def state(self, dtype: torch.dtype = torch.float32) -> SimState:
        """The batched state as torch tensors on the CPU (`sim.state.SimState`): views of
        one fresh `dtype` copy of the state buffer (later steps do not change it)."""
        data, layout = self.packed_state(dtype)
        return layout.unpack(data)

    def packed_state(self, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, StateLayout]:
        """The state buffer as one fresh `dtype` (N, width) tensor and its layout
        (`sim.backend.Backend.packed_state`): one copy; the joint states and the bodies'
        linear velocities are computed from it in `unpack` (`_BufferLayout`)."""
        buf = self._fill()
        if dtype == torch.float32:  # (numpy's cast is one pass and a fresh array)
            return torch.from_numpy(buf.astype(np.float32)), self._layout
        return torch.from_numpy(buf).to(dtype, copy=True), self._layout


@dataclasses.dataclass(frozen=True)
class _BufferLayout(StateLayout):
    """The CPU backend's state buffer: MuJoCo's fields as they are (qpos, qvel, cvel, each
    body's subtree centre of mass, ...); `unpack` takes the joint states out of qpos / qvel
    and computes the bodies' linear velocities, so that inside a compiled step it is all
    in the graph and `packed_state` is one copy."""

    joint_qpos: tuple[int, ...] = ()
    """The qpos columns of the J joints."""
    joint_dof: tuple[int, ...] = ()
    """The qvel columns of the J joints."""
    joint_qpos_span: tuple[int, int] | None = None
    """(first, end) of `joint_qpos` where its columns are consecutive (G1: 7-36): two
    constants for a compiled graph to check instead of J."""
    joint_dof_span: tuple[int, int] | None = None
    """(first, end) of `joint_dof`, as `joint_qpos_span`."""

    @classmethod
    def of_buffer(cls, slots: dict, width: int, joint_qpos, joint_dof) -> _BufferLayout:
        rows = []
        for name, (sl, shape) in slots.items():
            field = {"cvel": "body_ang_vel_w"}.get(name, name)
            rows.append((field, sl.start, sl.stop, shape, 3 if name == "cvel" else None))
            if name == "cvel":  # the whole of it too (its linear half, at the subtree com)
                rows.append(("cvel", sl.start, sl.stop, shape, None))
        return cls(
            slots=tuple(rows),
            width=width,
            joint_qpos=tuple(int(i) for i in joint_qpos),
            joint_dof=tuple(int(i) for i in joint_dof),
            joint_qpos_span=_span(joint_qpos),
            joint_dof_span=_span(joint_dof),
        )

    def fields(self, data: torch.Tensor) -> dict[str, torch.Tensor]:
        f = super().fields(data)
        cvel, com = f.pop("cvel"), f.pop("subtree_com")
        f["joint_pos"] = _columns(f["qpos"], self.joint_qpos, self.joint_qpos_span)
        f["joint_vel"] = _columns(f["qvel"], self.joint_dof, self.joint_dof_span)
        # the velocity of the body frame's origin: v_com + w x (x - com)
        w = cvel[..., :3]
        f["body_lin_vel_w"] = cvel[..., 3:] + torch.cross(w, f["body_pos_w"] - com, dim=-1)
        return f


def _span(cols) -> tuple[int, int] | None:
    """(first, end) of column indices where they are consecutive, else None."""
    cols = [int(i) for i in cols]
    if cols and cols == list(range(cols[0], cols[0] + len(cols))):
        return cols[0], cols[0] + len(cols)
    return None


def _columns(x: torch.Tensor, cols: tuple[int, ...], span: tuple[int, int] | None) -> torch.Tensor:
    """x[:, cols] (a slice where `span` gives them as one)."""
    return x[:, list(cols)] if span is None else x[:, span[0] : span[1]]


class _DataViews:
    """The arrays of one `MjData` the step loop reads, as numpy views into it (the world
    body dropped)."""

    __slots__ = (
        "ctrl",
        "qpos",
        "qvel",
        "xpos",
        "xquat",
        "cvel",
        "subtree_com",
        "cfrc_ext",
        "actuator_force",
    )

    def __init__(self, d: mujoco.MjData) -> None:
        self.ctrl = d.ctrl
        self.qpos = d.qpos
        self.qvel = d.qvel
        self.xpos = d.xpos[1:]
        self.xquat = d.xquat[1:]
        self.cvel = d.cvel[1:]
        self.subtree_com = d.subtree_com
        self.cfrc_ext = d.cfrc_ext[1:, 3:]
        self.actuator_force = d.actuator_force


class CpuDepthCamera:
    """`sim.backend.DepthCamera` of a `CpuBackend`: a `sim.depth.DepthSensor` per env."""

    def __init__(self, backend: CpuBackend, cfg, seed: int = 0) -> None:
        from sim.depth import DepthSensor

        self.backend = backend
        self.cfg = cfg
        self._rng = np.random.default_rng(seed)
        self.sensors = [
            DepthSensor(cfg, seed=int(self._rng.integers(2**31))) for _ in range(backend.num_envs)
        ]

    def reset(self, env_ids) -> None:
        """New episodes (new noise draws and delay) for `env_ids`."""
        for i in np.asarray(torch.as_tensor(env_ids).cpu()).reshape(-1).tolist():
            self.sensors[i].reset(int(self._rng.integers(2**31)))

    def observe(self) -> torch.Tensor:
        """(N, 1, H, W) float32: each env's frame at its current time (rendered if due)."""
        b = self.backend
        frames = []
        for i, sensor in enumerate(self.sensors):
            d = b.datas[i]
            sensor.update(b.models[i], d, float(d.time))
            frames.append(sensor.observe(float(d.time)))
        return torch.from_numpy(np.stack(frames)[:, None])
