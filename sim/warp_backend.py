"""A batched GPU simulation backend on MuJoCo Warp, with the CPU backend's interface.

`WarpBackend` holds the same scene as `sim.cpu_backend.CpuBackend` (one `MjModel`, put on the
device once with `mujoco_warp.put_model`) and `num_envs` worlds in one `mujoco_warp.Data`
(`make_data(nworld=num_envs)`). Everything in the loop stays on the device: actions come in
as torch tensors (numpy is accepted and copied over), the joint targets are computed in
torch on the device, written into `Data.ctrl` through a zero-copy `wp.to_torch` view, and the
`decimation` physics substeps run as `mujoco_warp.step` calls, captured once into a CUDA graph
on a GPU (one graph launch per policy step). The PD law runs in MuJoCo's position actuators
at every substep, as on the CPU (`sim.scene`).

Accessors return torch tensors on the device (copies; `state(copy=False)` gives the live
views). Body states are recomputed lazily (`kinematics`, `com_pos`, `com_vel` and, for the
contact forces, `rne_postconstraint`; a second CUDA graph) on the first body accessor after a
step, exactly like the CPU backend, so they match `qpos` / `qvel`.

Differences from the CPU backend: float32 instead of float64 (trajectories agree to float32
accuracy over short horizons, then drift apart as any two float implementations of a
contact-rich system do; `tests/test_warp_backend.py`), accessors return device tensors, and
the contact and constraint buffers have fixed sizes (a pool of `nconmax * N` contacts shared
by the worlds, `njmax` constraint rows per world): `overflow` reports a world that ran out. The CPU device of Warp runs the same
code (slowly), which is how the tests check it without a GPU. See docs/warp.md.

Domain randomization (`sim.randomization`), as on the CPU: `WarpBackend(...,
randomization=cfg)` or `set_dynamics(params)` builds each env's model on the host exactly as
`CpuBackend` does (a model copy, `apply_params`, which ends in `mj_setConst`), and writes the
changed fields into batched (N, ...) copies of the device model's fields (`BATCHED_FIELDS`;
MuJoCo Warp reads field[worldid % field.shape[0]]), so every world gets the CPU path's values,
derived constants included. `geom_priority` is not batchable in MuJoCo Warp 4.0.0: it stays
one array shared by the worlds (the randomization sets it the same way in every env), and
mesh vertices are not per world either, so a mesh object's `object_scale` must stay 1 (a
`ConfigError` says so). `apply_push` adds a root velocity change on the device. Without randomization the device
model keeps its shared (1, ...) fields.

Warp and MuJoCo Warp are imported when a `WarpBackend` is made, never by `sim` itself; a
missing install raises `ConfigError` naming the `gpu` extra.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
import torch

from hoidata.errors import ConfigError
from sim.backend import BackendBase
from sim.randomization import MESH_FIELDS, RANDOMIZED_FIELDS
from sim.scene import SceneConfig, SimScene, build_scene
from sim.state import SimState, StateLayout

if TYPE_CHECKING:
    from sim.randomization import DynamicsParams, RandomizationConfig

DEFAULT_NCONMAX = 96
"""Contacts per world: the standing G1 on a floor has 28 (4 rows each, pyramidal cones)."""
DEFAULT_NJMAX = 384
"""Constraint rows per world (the standing G1: 112 contact rows plus joint limits)."""

BATCHED_FIELDS = tuple(
    # written by sim.randomization.apply_params (geom_priority and the mesh fields: one array
    # for all worlds in MuJoCo Warp 4.0.0, see `set_dynamics`)
    f
    for f in RANDOMIZED_FIELDS
    if f != "geom_priority" and f not in MESH_FIELDS
) + (
    # derived by mj_setConst from the above
    "body_subtreemass",
    "body_invweight0",
    "dof_invweight0",
    "actuator_acc0",
    "tendon_invweight0",
    "tendon_length0",
    "cam_pos0",
    "cam_poscom0",
    "cam_mat0",
    "light_pos0",
    "light_poscom0",
    "light_dir0",
)
"""MuJoCo Warp `Model` fields that `set_dynamics` gives a leading per-world dimension (all are
batchable, a `*` first dimension, in mujoco_warp 4.0.0). A field is batched only once some
env's value differs from the shared model's. `apply_params` also writes `geom_priority`,
which is not batchable: it stays shared, and all envs must agree on it."""


def _import_warp() -> tuple[Any, Any]:
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as exc:
        raise ConfigError(
            f"the GPU backend needs MuJoCo Warp ({exc}); install it with pip install -e '.[gpu]'"
        ) from None
    return wp, mjw


class WarpBackend(BackendBase):
    """`num_envs` copies of one scene, stepped by MuJoCo Warp on one device."""

    accepts_torch = True
    name = "warp"

    def __init__(
        self,
        num_envs: int,
        scene_cfg: SceneConfig | None = None,
        seed: int = 0,
        *,
        scene: SimScene | None = None,
        device: str | None = None,
        nconmax: int = DEFAULT_NCONMAX,
        njmax: int = DEFAULT_NJMAX,
        use_graph: bool | None = None,
        deterministic: bool = False,
        check_finite: bool = True,
        randomization: RandomizationConfig | None = None,
    ) -> None:
        """`scene_cfg` / `scene` / `seed` as for `CpuBackend`. `device`: a Warp device
        ("cuda", "cuda:1", "cpu"; default Warp's preferred device, a GPU when there is one).
        `nconmax` / `njmax`: contacts / constraint rows allocated per world. `use_graph`:
        capture the substeps in a CUDA graph (default: on a GPU). `deterministic`: MuJoCo
        Warp's sorted contacts and invariant atomics (`DeterminismType.ALL`; the CPU device
        is deterministic anyway). `check_finite`: raise `ConfigError` on non-finite targets
        like the CPU backend (one device-to-host sync per step; False skips it).
        `randomization`: draw per-env dynamics from it with `self.rng`, as `CpuBackend` does
        (the same draws for the same seed), and write them into the device model
        (`set_dynamics`); the draws are in `self.params`."""
        wp, mjw = _import_warp()
        self._wp, self._mjw = wp, mjw
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        for name, value in (("nconmax", nconmax), ("njmax", njmax)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
        self.scene = scene if scene is not None else build_scene(scene_cfg or SceneConfig())
        self.model = self.scene.model
        m = self.model
        if m.nu != len(self.scene.joint_names):
            raise ConfigError(f"the scene has {m.nu} actuators, expected one per joint")
        self.num_envs = num_envs
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.decimation = self.scene.decimation
        self.check_finite = check_finite
        wp.init()
        try:
            self.device = wp.get_device(device)
        except (RuntimeError, ValueError) as exc:
            raise ConfigError(f"no Warp device {device!r}: {exc}") from None
        self.torch_device = torch.device(wp.device_to_torch(self.device))
        self.use_graph = self.device.is_cuda if use_graph is None else bool(use_graph)
        if self.use_graph and not self.device.is_cuda:
            raise ConfigError("use_graph needs a CUDA device")
        with wp.ScopedDevice(self.device):
            self.wp_model = mjw.put_model(m)
            if deterministic:
                self.wp_model.opt.deterministic = int(mjw.DeterminismType.ALL)
            if self.device.is_cuda and not wp.is_conditional_graph_supported():
                # CUDA < 12.4: the solver's loops cannot be conditional graph nodes
                self.wp_model.opt.graph_conditional = False
            self.wp_data = mjw.make_data(m, nworld=num_envs, nconmax=nconmax, njmax=njmax)
        self.nconmax, self.njmax = nconmax, njmax
        d, dev = self.wp_data, self.torch_device
        view = wp.to_torch
        # Zero-copy views of the device arrays (MuJoCo Warp updates them in place).
        self._qpos = view(d.qpos)
        self._qvel = view(d.qvel)
        self._ctrl = view(d.ctrl)
        self._time = view(d.time)
        self._act_force = view(d.actuator_force)
        self._xpos = view(d.xpos)
        self._xquat = view(d.xquat)
        self._cvel = view(d.cvel)
        self._subtree_com = view(d.subtree_com)
        self._cfrc_ext = view(d.cfrc_ext)
        self._nacon = view(d.nacon)
        self._con_world = view(d.contact.worldid)
        self._overflow = view(d.overflow)

        def idx(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(a, dtype=np.int64), device=dev)

        self._jq = idx(self.scene.joint_qpos_adr)
        self._jd = idx(self.scene.joint_dof_adr)
        self._act = idx(self.scene.action_joint_ids)
        self._act_q = idx(self.scene.joint_qpos_adr[self.scene.action_joint_ids])
        self._root = idx(m.body_rootid[1:])
        self._qpos0 = torch.as_tensor(m.qpos0, dtype=torch.float32, device=dev).expand(
            num_envs, m.nq
        )
        """(N, nq) each env's default reset qpos (its model's qpos0)."""
        self.params: DynamicsParams | None = None
        self._info = None
        self._dyn: dict[str, np.ndarray] | None = None
        self._priority: np.ndarray | None = None
        self._root_dof = None
        for j in range(m.njnt):
            if (
                m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
                and m.jnt_bodyid[j] == self.scene.robot_body_ids[0]
            ):
                self._root_dof = int(m.jnt_dofadr[j])
        self._targets = torch.zeros((num_envs, len(self.scene.joint_names)), device=dev)
        self._ncon = torch.zeros(num_envs, dtype=torch.int64, device=dev)
        self._con_slots = torch.arange(self._con_world.shape[0], device=dev)
        self.body_names = tuple(m.body(b).name for b in range(1, m.nbody))
        self._fresh = False
        # a push or new dynamics since the last refresh: the next refresh recomputes the
        # body states only, the last substep's contact forces and counts are kept
        self._keep_forces = False
        self._step_graph = self._refresh_graph = None
        if randomization is not None:
            from sim.randomization import sample_params

            self.set_dynamics(sample_params(randomization, self.model_info, self.rng, num_envs))
        if self.use_graph:
            self._capture()
        self.reset()

    def close(self) -> None:
        """Nothing to stop (the CPU backend's `close` stops its thread pool)."""

    # -- device work ----------------------------------------------------------------

    def _substeps(self) -> None:
        m, d, step = self.wp_model, self.wp_data, self._mjw.step
        for _ in range(self.decimation):
            step(m, d)

    def _refresh_kernels(self) -> None:
        mjw, m, d = self._mjw, self.wp_model, self.wp_data
        mjw.kinematics(m, d)
        mjw.com_pos(m, d)
        mjw.com_vel(m, d)
        mjw.rne_postconstraint(m, d)

    def _capture(self, warmup: bool = True) -> None:
        """Compile every kernel (`warmup`: one throw-away step and refresh; `reset`
        follows), then capture the substeps and the refresh as CUDA graphs."""
        wp = self._wp
        with wp.ScopedDevice(self.device):
            if warmup:
                self._substeps()
                self._refresh_kernels()
            wp.synchronize_device(self.device)
            with wp.ScopedCapture(device=self.device) as cap:
                self._substeps()
            self._step_graph = cap.graph
            with wp.ScopedCapture(device=self.device) as cap:
                self._refresh_kernels()
            self._refresh_graph = cap.graph

    def _run(self, graph: Any, fallback: Any) -> None:
        wp = self._wp
        with wp.ScopedDevice(self.device):
            if graph is not None:
                wp.capture_launch(graph)
            else:
                fallback()

    def _refresh(self) -> None:
        """Body states and contact forces of the current qpos / qvel (and the last
        substep's constraint forces), once per step."""
        if self._fresh:
            return
        kept = (self._cfrc_ext.clone(), self._ncon.clone()) if self._keep_forces else None
        self._run(self._refresh_graph, self._refresh_kernels)
        valid = self._con_slots < self._nacon[0]
        world = torch.where(valid, self._con_world.long(), self.num_envs)
        counts = torch.zeros(self.num_envs + 1, dtype=torch.int64, device=self.torch_device)
        counts.scatter_add_(0, world, torch.ones_like(world))
        self._ncon.copy_(counts[: self.num_envs])
        if kept is not None:
            self._cfrc_ext.copy_(kept[0])
            self._ncon.copy_(kept[1])
        self._fresh = True

    def _hold_forces(self) -> None:
        """Before a push or new dynamics: take the last substep's contact forces and
        counts now (`_refresh`) and keep them through the body-state refresh that follows
        (which would recompute them from the constraint forces the data holds), as the CPU
        backend does."""
        self._refresh()
        self._keep_forces = True

    # -- domain randomization -------------------------------------------------------

    @property
    def model_info(self):
        """`sim.randomization.ModelInfo` of the scene (built once, from the shared model)."""
        if self._info is None:
            from sim.randomization import model_info

            self._info = model_info(self.scene)
        return self._info

    def set_dynamics(
        self,
        params: DynamicsParams,
        env_ids: Sequence[int] | np.ndarray | torch.Tensor | None = None,
    ) -> None:
        """Give envs `env_ids` (default all) `params`' dynamics (`params` holds all N envs),
        as `CpuBackend.set_dynamics` does: each env's model is built on the host (a copy of
        the scene's model, `sim.randomization.apply_params`), and its `BATCHED_FIELDS` are
        written into the device model's per-world arrays. It takes effect at the next step;
        `reset` starts from the env's qpos0. `geom_priority` is shared by all worlds in
        MuJoCo Warp 4.0.0 (not batchable): a `ConfigError` if envs would disagree on it
        (friction randomized in some envs only, e.g. a first call with a few `env_ids`).
        Mesh data (vertices, BVHs) is shared by all worlds too: a `ConfigError` if a mesh
        object's `object_scale` is not 1 (use `RandomizationConfig(object_scale=None)`)."""
        from sim.randomization import apply_params

        if params.num_envs != self.num_envs:
            raise ConfigError(
                f"params hold {params.num_envs} envs, the backend has {self.num_envs}"
            )
        m = self.model
        nominal = params.info.nominal
        if any(nominal[k].shape != getattr(m, k).shape for k in nominal) or (
            params.info.joint_names != self.scene.joint_names
        ):
            raise ConfigError("params were sampled for another scene (see env.model_info)")
        ids = self._ids(env_ids).cpu().numpy()
        info = params.info
        if len(info.object_mesh_ids) and (params.object_scale[ids] != 1.0).any():
            raise ConfigError(
                "object_scale cannot scale a mesh object on the GPU backend: MuJoCo Warp "
                "4.0.0 holds one copy of the mesh vertices and BVHs for all worlds; use "
                "RandomizationConfig(object_scale=None) with WarpBackend (or the CpuBackend)"
            )
        fields = [f for f in BATCHED_FIELDS if hasattr(m, f) and getattr(m, f).size]
        n = self.num_envs
        dyn = self._dyn or {
            f: np.broadcast_to(getattr(m, f), (n, *getattr(m, f).shape)).copy() for f in fields
        }
        priority = (
            self._priority if self._priority is not None else np.tile(m.geom_priority, (n, 1))
        ).copy()
        new = {f: dyn[f].copy() for f in fields}
        work = copy.copy(m)
        for i in ids:
            apply_params(work, params, int(i))
            for f in fields:
                new[f][i] = getattr(work, f)
            priority[i] = work.geom_priority
        if (priority != priority[:1]).any():
            raise ConfigError(
                "geom_priority is not batchable in MuJoCo Warp 4.0.0 (one array for all "
                "worlds), and these dynamics would give the envs different priorities "
                "(friction randomized in some envs only): set the dynamics of all envs "
                "(env_ids=None) first"
            )
        self._hold_forces()
        self._write_device(new, priority[0])
        self._dyn, self._priority = new, priority
        self._qpos0 = torch.as_tensor(new["qpos0"], dtype=torch.float32, device=self.torch_device)
        self.params = params
        self._fresh = False

    def _write_device(self, host: dict[str, np.ndarray], priority: np.ndarray) -> None:
        """Copy the (N, ...) host fields into the device model: in place where a field is
        already batched (a captured CUDA graph stays valid), as a new (N, ...) array where
        some env differs from the shared value (then the graphs are captured again)."""
        wp, wm, n = self._wp, self.wp_model, self.num_envs
        replaced = False
        with wp.ScopedDevice(self.device):
            for f, value in host.items():
                cur = getattr(wm, f)
                if cur.shape[0] == 1 and n > 1 and (value == getattr(self.model, f)).all():
                    continue  # the same in every env: keep the shared array
                data = value.reshape((n, *cur.shape[1:], *getattr(cur.dtype, "_shape_", ())))
                arr = wp.array(data, dtype=cur.dtype, device=self.device)
                if cur.shape[0] == n:
                    wp.copy(cur, arr)
                else:
                    arr._is_batched = True
                    setattr(wm, f, arr)
                    replaced = True
            if not np.array_equal(wm.geom_priority.numpy(), priority):
                src = wp.array(priority.astype(np.int32), dtype=wm.geom_priority.dtype)
                wp.copy(wm.geom_priority, src)
        if replaced and self._step_graph is not None:
            self._capture(warmup=False)

    def apply_push(
        self,
        env_ids: Sequence[int] | np.ndarray | torch.Tensor | None,
        delta_lin_vel_w: np.ndarray | torch.Tensor,
    ) -> None:
        """Add `delta_lin_vel_w` (K, 3) or (3,), world, m/s, to the robot root's linear
        velocity in envs `env_ids` (None: all), on the device: the whole robot gets this
        velocity change (joint velocities are relative). Takes effect at the next step."""
        if self._root_dof is None:
            raise ConfigError("apply_push needs a floating-base robot (fixed_base=False)")
        ids = self._ids(env_ids)
        k = len(ids)
        dv = torch.as_tensor(delta_lin_vel_w, dtype=torch.float32, device=self.torch_device)
        if tuple(dv.shape) not in ((3,), (k, 3)):
            raise ConfigError(
                f"delta_lin_vel_w must have shape (3,) or ({k}, 3), got {tuple(dv.shape)}"
            )
        if not bool(torch.isfinite(dv).all()):
            raise ConfigError("delta_lin_vel_w must be finite")
        a = self._root_dof
        self._hold_forces()
        # index_add_: a repeated env id gets each of its pushes, as on the CPU
        self._qvel[:, a : a + 3].index_add_(0, ids, dv.expand(k, 3).contiguous())
        self._fresh = False

    # -- reset and step -------------------------------------------------------------

    def _ids(self, env_ids: Sequence[int] | np.ndarray | torch.Tensor | None) -> torch.Tensor:
        if env_ids is None:
            return torch.arange(self.num_envs, device=self.torch_device)
        if isinstance(env_ids, torch.Tensor):
            ids = env_ids.detach().to("cpu", torch.int64).reshape(-1).numpy()
        else:
            ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ConfigError(f"env_ids must be in [0, {self.num_envs}), got {ids.tolist()}")
        return torch.as_tensor(ids, device=self.torch_device)

    def _rows(self, x: Any, default: torch.Tensor, k: int, name: str) -> torch.Tensor:
        width = default.shape[-1]
        if x is None:
            return default.expand(k, width)
        x = torch.as_tensor(x, dtype=torch.float32, device=self.torch_device)
        if x.shape not in ((width,), (k, width)):
            raise ConfigError(f"reset {name} must have shape ({width},) or ({k}, {width})")
        return x.expand(k, width)

    def reset(
        self,
        env_ids: Sequence[int] | np.ndarray | torch.Tensor | None = None,
        qpos: np.ndarray | torch.Tensor | None = None,
        qvel: np.ndarray | torch.Tensor | None = None,
    ) -> None:
        """Reset envs `env_ids` (default all) to `qpos` (K, nq) or (nq,) and `qvel`
        (K, nv) or (nv,) (defaults: each env's model qpos0, zero velocity), then `forward`.
        The joint targets become the reset joint positions. No substep has run in a reset
        env: its joint torques, contact forces and contact count read zero until its next
        step, as on the CPU. The other envs keep their state, and their joint torques and
        contact forces still read the last substep's."""
        ids = self._ids(env_ids)
        k = len(ids)
        if k == 0:
            return
        m = self.model
        qpos_t = self._rows(qpos, self._qpos0[ids], k, "qpos")
        qvel_t = self._rows(qvel, torch.zeros_like(self._qvel[0]), k, "qvel")
        if not bool(torch.isfinite(qpos_t).all() and torch.isfinite(qvel_t).all()):
            raise ConfigError("reset qpos / qvel must be finite")
        assert qpos_t.shape[-1] == m.nq and qvel_t.shape[-1] == m.nv
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.torch_device)
        mask[ids] = True

        def write() -> None:
            self._qpos[ids] = qpos_t
            self._qvel[ids] = qvel_t

        self._reset_masked(mask, write)

    def reset_where(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """`reset` of the envs where `mask` (N,) bool is set, to their rows of `qpos`
        (N, nq) and `qvel` (N, nv) (finite; the other rows are not read), with no host
        sync (`sim.backend.Backend.reset_where`)."""
        n, m = self.num_envs, self.model
        mask = torch.as_tensor(mask, dtype=torch.bool, device=self.torch_device)
        qpos = torch.as_tensor(qpos, dtype=torch.float32, device=self.torch_device)
        qvel = torch.as_tensor(qvel, dtype=torch.float32, device=self.torch_device)
        if mask.shape != (n,) or qpos.shape != (n, m.nq) or qvel.shape != (n, m.nv):
            raise ConfigError(
                f"reset_where takes mask ({n},), qpos ({n}, {m.nq}) and qvel ({n}, {m.nv}); "
                f"got {tuple(mask.shape)}, {tuple(qpos.shape)}, {tuple(qvel.shape)}"
            )

        def write() -> None:
            self._qpos.copy_(torch.where(mask[:, None], qpos, self._qpos))
            self._qvel.copy_(torch.where(mask[:, None], qvel, self._qvel))

        self._reset_masked(mask, write)

    def _reset_masked(self, mask: torch.Tensor, write) -> None:
        """`mjw.reset_data` of the envs in `mask`, `write()` of their qpos and qvel, their
        joint targets at the new joint positions, `forward`; the last-substep outputs of
        the others kept, those of the reset envs zeroed."""
        keep = ~mask
        # `forward` recomputes every world: keep the others' last-substep outputs.
        self._refresh()
        saved = [(t, t.clone()) for t in (self._act_force, self._cfrc_ext, self._ncon)]
        wp, mjw = self._wp, self._mjw
        with wp.ScopedDevice(self.device):
            mjw.reset_data(self.wp_model, self.wp_data, reset=wp.from_torch(mask))
            write()
            rows = mask[:, None]
            self._targets.copy_(torch.where(rows, self._qpos[:, self._jq], self._targets))
            self._ctrl.copy_(torch.where(rows, self._targets, self._ctrl))
            mjw.forward(self.wp_model, self.wp_data)
        self._fresh = self._keep_forces = False
        self._refresh()
        for live, old in saved:
            # (no substep has run in a reset env: zero, as on the CPU)
            live.copy_(torch.where(keep.reshape(-1, *([1] * (old.dim() - 1))), old, 0))

    def _as_device(self, x: Any, shape: tuple[int, int], name: str) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float32, device=self.torch_device)
        if tuple(x.shape) != shape:
            raise ConfigError(f"{name} must have shape {shape}, got {tuple(x.shape)}")
        return x

    def step(self, actions: np.ndarray | torch.Tensor) -> None:
        """One policy step (decimation physics substeps) with `actions` (N, A): joint
        target residuals, q_target = q + actions for the action joints (q the joint
        positions now); the wrist joints keep their targets."""
        a = self._as_device(actions, (self.num_envs, self.num_actions), "actions")
        self._targets[:, self._act] = self._qpos[:, self._act_q] + a
        self._advance()

    def step_targets(self, q_target: np.ndarray | torch.Tensor) -> None:
        """One policy step holding absolute joint targets `q_target` (N, J)."""
        self._targets.copy_(self._as_device(q_target, tuple(self._targets.shape), "q_target"))
        self._advance()

    def _advance(self) -> None:
        if self.check_finite and not bool(torch.isfinite(self._targets).all()):
            raise ConfigError("joint targets must be finite")
        self._ctrl.copy_(self._targets)
        self._run(self._step_graph, self._substeps)
        self._fresh = self._keep_forces = False

    # -- state (torch tensors on the device) -----------------------------------------

    @property
    def qpos(self) -> torch.Tensor:
        """(N, nq) MuJoCo qpos (root pos, root quat wxyz, joints, then any object)."""
        return self._qpos.clone()

    @property
    def qvel(self) -> torch.Tensor:
        """(N, nv) MuJoCo qvel (root linear velocity world, root angular velocity local)."""
        return self._qvel.clone()

    @property
    def joint_pos(self) -> torch.Tensor:
        """(N, J) actuated joint positions, rad."""
        return self._qpos[:, self._jq]

    @property
    def joint_vel(self) -> torch.Tensor:
        """(N, J) actuated joint velocities, rad/s."""
        return self._qvel[:, self._jd]

    @property
    def joint_targets(self) -> torch.Tensor:
        """(N, J) the PD targets of the last step."""
        return self._targets.clone()

    @property
    def time_s(self) -> torch.Tensor:
        """(N,) simulated time of each env."""
        return self._time.clone()

    @property
    def body_pos_w(self) -> torch.Tensor:
        """(N, B, 3) body frame origins, world, m."""
        self._refresh()
        return self._xpos[:, 1:].clone()

    @property
    def body_quat_w(self) -> torch.Tensor:
        """(N, B, 4) body orientations, world, wxyz."""
        self._refresh()
        return self._xquat[:, 1:].clone()

    @property
    def body_ang_vel_w(self) -> torch.Tensor:
        """(N, B, 3) body angular velocities, world axes, rad/s."""
        self._refresh()
        return self._cvel[:, 1:, :3].clone()

    @property
    def body_lin_vel_w(self) -> torch.Tensor:
        """(N, B, 3) linear velocities of the body frame origins, world, m/s."""
        self._refresh()
        w = self._cvel[:, 1:, :3]
        arm = self._xpos[:, 1:] - self._subtree_com[:, self._root]
        return self._cvel[:, 1:, 3:] + torch.cross(w, arm, dim=-1)

    @property
    def contact_force_w(self) -> torch.Tensor:
        """(N, B, 3) net contact force on each body, world, N (from the last physics
        substep's constraint solve; `rne_postconstraint`'s `cfrc_ext`)."""
        self._refresh()
        return self._cfrc_ext[:, 1:, 3:].clone()

    @property
    def num_contacts(self) -> torch.Tensor:
        """(N,) number of contacts in each env after the last substep (int64)."""
        self._refresh()
        return self._ncon.clone()

    @property
    def joint_torque(self) -> torch.Tensor:
        """(N, J) actuator torques of the last physics substep, N m."""
        return self._act_force.clone()

    @property
    def overflow(self) -> torch.Tensor:
        """(N,) MuJoCo Warp's overflow bitmask per world (`mujoco_warp.OverflowType`), kept
        since the world's last reset; nonzero: its physics dropped constraint rows (more than
        `njmax`, NEFC) or contacts (the pool of `nconmax * N` contacts shared by all worlds
        ran out, NARROWPHASE / BROADPHASE, flagged in every world)."""
        return self._overflow.clone()

    def depth_camera(self, cfg, seed: int = 0):
        """The batched depth camera of every env (`sim.backend.DepthCamera`)."""
        from sim.depth_warp import WarpTaskCamera

        return WarpTaskCamera(self, cfg, seed)

    def packed_state(self) -> tuple[torch.Tensor, StateLayout]:
        """`sim.backend.Backend.packed_state`: the live views packed (one copy)."""
        return self._pack(self.state(copy=False))

    def state(self, dtype: torch.dtype = torch.float32, *, copy: bool = True) -> SimState:
        """The batched state as torch tensors on the device (`sim.state.SimState`).
        `copy=False` (with float32) returns the live zero-copy views where the field is a
        plain slice of a MuJoCo Warp array (qpos, qvel, time, torques, body poses, contact
        forces): they change with the next `step` / `reset`."""
        self._refresh()

        def t(x: torch.Tensor) -> torch.Tensor:
            y = x.to(dtype)
            return y.clone() if copy and y.data_ptr() == x.data_ptr() else y

        return SimState(
            qpos=t(self._qpos),
            qvel=t(self._qvel),
            joint_pos=t(self._qpos[:, self._jq]),
            joint_vel=t(self._qvel[:, self._jd]),
            joint_targets=t(self._targets),
            joint_torque=t(self._act_force),
            body_pos_w=t(self._xpos[:, 1:]),
            body_quat_w=t(self._xquat[:, 1:]),
            body_lin_vel_w=t(self.body_lin_vel_w),
            body_ang_vel_w=t(self._cvel[:, 1:, :3]),
            contact_force_w=t(self._cfrc_ext[:, 1:, 3:]),
            time_s=t(self._time),
        )
