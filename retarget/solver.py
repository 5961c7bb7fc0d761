"""The batched retargeting solver: all frames of a clip in one damped Gauss-Newton
problem.

Per iteration, for all T frames at once: forward kinematics, the residuals of the point
and orientation tasks, one-sided penalties for the floor, the object and self-contact on
the robot's collision capsules (active set only), their sparse rows accumulated into
per-frame normal-equation blocks (numba kernels, `retarget._kernels`), the second
differences in time, and one banded Cholesky solve over the clip. Joint limits are kept
by projection. See docs/retargeting.md.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from hoidata import cband
from hoidata.banded import solve_spd_banded
from hoidata.filters import gaussian_filter1d_nearest
from hoidata.geometry import ConvexShape
from hoidata.kinematics import Kinematics, KinematicTree
from hoidata.rotations import quat_to_mat
from hoidata.scene import Scene
from retarget.config import SolverConfig  # noqa: F401  (its home was here)
from retarget.kernels import KERNELS as _k

REFERENCE_FPS = 30.0
"""The frame rate at which `SolverConfig.accel_weight` applies as given."""


@dataclasses.dataclass(frozen=True)
class PointTask:
    name: str
    body: int
    """Index in the kinematic tree."""
    local: np.ndarray
    """(3,) point in the body frame."""
    target_w: np.ndarray
    """(T, 3)."""
    weight: np.ndarray
    """(T,) cost per metre."""


@dataclasses.dataclass(frozen=True)
class OrientationTask:
    name: str
    body: int
    target_mat: np.ndarray
    """(T, 3, 3)."""
    weight: np.ndarray
    """(T,) cost per radian."""


@dataclasses.dataclass(frozen=True)
class CollisionGeometry:
    """The robot's collision geoms as segments with radii (spheres: zero length)."""

    body: np.ndarray
    """(G,) tree index of each geom's body."""
    a_local: np.ndarray
    """(G, 3) one end of the axis, body frame."""
    b_local: np.ndarray
    """(G, 3) the other end."""
    radius: np.ndarray
    """(G,)"""
    pairs: np.ndarray
    """(K, 2) geom pairs MuJoCo would collide (self-contact candidates)."""
    names: tuple[str, ...]

    @classmethod
    def from_scene(cls, scene: Scene, tree: KinematicTree) -> CollisionGeometry:
        model = scene.model
        index = {int(b): k for k, b in enumerate(tree.body_ids)}
        body, a, b, r, names = [], [], [], [], []
        for g in scene.robot_geom_ids:
            g = int(g)
            gtype = int(model.geom_type[g])
            pos = model.geom_pos[g]
            if gtype == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
                axis = quat_to_mat(model.geom_quat[g])[:, 2] * model.geom_size[g][1]
                a.append(pos - axis)
                b.append(pos + axis)
                r.append(model.geom_size[g][0])
            else:  # spheres exactly; other shapes by their bounding sphere
                a.append(pos.copy())
                b.append(pos.copy())
                r.append(
                    model.geom_size[g][0]
                    if gtype == int(mujoco.mjtGeom.mjGEOM_SPHERE)
                    else model.geom_rbound[g]
                )
            body.append(index[int(model.geom_bodyid[g])])
            names.append(model.geom(g).name)
        pairs = _self_pairs(model, scene.robot_geom_ids)
        return cls(
            body=np.array(body),
            a_local=np.array(a),
            b_local=np.array(b),
            radius=np.array(r),
            pairs=pairs,
            names=tuple(names),
        )


def _self_pairs(model: mujoco.MjModel, geoms: np.ndarray) -> np.ndarray:
    """Geom pairs MuJoCo's collision filter admits: compatible contype/conaffinity, other
    bodies, not parent and child, not excluded."""
    geoms = np.asarray(geoms, dtype=int)
    i, j = np.triu_indices(len(geoms), k=1)
    g1, g2 = geoms[i], geoms[j]
    b1, b2 = model.geom_bodyid[g1], model.geom_bodyid[g2]
    parent = model.body_parentid
    keep = (b1 != b2) & (parent[b1] != b2) & (parent[b2] != b1)
    signature = (np.minimum(b1, b2).astype(np.int64) << 16) + np.maximum(b1, b2)
    keep &= ~np.isin(signature, model.exclude_signature[: model.nexclude])
    ct, ca = model.geom_contype, model.geom_conaffinity
    keep &= ((ct[g1] & ca[g2]) != 0) | ((ct[g2] & ca[g1]) != 0)
    return np.stack([i[keep], j[keep]], axis=1).astype(int).reshape(-1, 2)


@dataclasses.dataclass
class _Rows:
    """Penalty rows: normal . (J(p1 on body1) - J(p2 on body2)) in some frames (body2 -1:
    no second point), with their residuals and weights."""

    parts: list[tuple[np.ndarray, ...]] = dataclasses.field(default_factory=list)

    def add(self, frame, body1, p1, normal, err, weight, body2=None, p2=None):
        if len(frame):
            if body2 is None:
                body2, p2 = np.full(len(frame), -1), p1
            self.parts.append((frame, body1, p1, body2, p2, normal, err, weight))

    def accumulate(self, ab, grad, kin: Kinematics, chain, chain_len, scale: float = 1.0) -> None:
        if not self.parts:
            return
        frame, body1, p1, body2, p2, normal, err, w = (
            np.concatenate([p[k] for p in self.parts]) for k in range(8)
        )
        _k.accumulate_contact_rows(
            ab,
            grad,
            kin.xpos,
            kin.joint_anchor_w,
            kin.joint_axis_w,
            chain,
            chain_len,
            frame.astype(np.int64),
            body1.astype(np.int64),
            np.ascontiguousarray(p1, dtype=np.float64),
            body2.astype(np.int64),
            np.ascontiguousarray(p2, dtype=np.float64),
            np.ascontiguousarray(normal, dtype=np.float64),
            err.astype(np.float64),
            w.astype(np.float64) * scale,
        )


def _ancestor_chains(tree: KinematicTree) -> tuple[np.ndarray, np.ndarray]:
    """(B, depth) the hinges moving each body, padded with -1, and (B,) their counts."""
    mask = tree.body_ancestor_joints
    chain_len = mask.sum(axis=1).astype(np.int64)
    chain = np.full((len(mask), max(1, int(chain_len.max(initial=0)))), -1, dtype=np.int64)
    for b in range(len(mask)):
        joints = np.nonzero(mask[b])[0]
        chain[b, : len(joints)] = joints
    return chain, chain_len


#: Where along each capsule's axis the object penalty samples it (fractions from a to b).
_AXIS_SAMPLES = (0.0, 0.5, 1.0)
#: Settle check: hand samples this far beyond the contact distance get their capsule's own
#: distance (`BatchSolver._capsule_clearance`), by this many golden-section steps.
_SAMPLE_SLACK_M = 0.01
_GOLDEN_STEPS = 24


class BatchSolver:
    """Solves a whole clip at once; see the module docstring."""

    iterations_run: int = 0
    """Iterations of the last pass of the last `solve` on every frame (the fine pass, or
    the solve from the start)."""
    coarse_iterations_run: int = 0
    """Iterations of the last `solve`'s coarse pass (0: none)."""
    fell_back: bool = False
    """Whether the last `solve` fell back to every frame from the start."""
    settle_failures: dict[str, float] | None = None
    """What the last pass's last settle check found unsettled (`_unsettled`); {}:
    settled; None: not checked."""

    _support: np.ndarray | None = None
    """(G,) which geoms the settle check's terrain depth leaves out (`solve`'s
    `support_geoms`); None: none."""

    compiled_object_rows: bool = True
    """The exact object penalty's candidate search in one compiled kernel
    (`hoidata._kernels.hull_near_samples`); False: the NumPy reference it is tested
    against."""

    def __init__(
        self,
        tree: KinematicTree,
        geometry: CollisionGeometry,
        joint_range: np.ndarray,
        qpos0: np.ndarray,
        cfg: SolverConfig,
    ):
        self.tree = tree
        self.geometry = geometry
        self.joint_range = joint_range
        self.qpos0 = qpos0
        self.cfg = cfg

    def solve(
        self,
        q_init: np.ndarray,
        point_tasks: list[PointTask],
        orientation_tasks: list[OrientationTask],
        fps: float,
        object_shape: ConvexShape | None = None,
        object_pos_w: np.ndarray | None = None,
        object_quat_w: np.ndarray | None = None,
        progress=None,
        terrain=None,
        hand_contact: tuple[tuple[np.ndarray, np.ndarray], ...] = (),
        support_geoms: np.ndarray | None = None,
    ) -> np.ndarray:
        """(T, nq) joint positions for the clip, from q_init (T, nq): `iterations` on
        every frame, then the settle check past them (`_unsettled`). Coarse to fine in
        time with `SolverConfig.coarse_stride` k > 1 (and a clip of at least three coarse
        frames): `coarse_iterations` on every k-th frame, the penalties starting and
        ramping up in them, the result interpolated to every frame, then
        `fine_iterations` on every frame with the penalties at full weight and the
        settle check past them; where either pass is still unsettled at
        `max_iterations`, the clip is solved on every frame from q_init after all
        (`fell_back`). `terrain` (a `hoidata.terrain.Terrain`) adds its penalty
        (`retarget.terrain_penalty`). `hand_contact`: per hand, (its geoms' indices in
        `geometry`, (T,) the frames in which it must touch the object), for the settle
        check. `support_geoms`: indices in `geometry` of the legs' geoms, which the
        settle check's terrain depth leaves out (the terrain pass after the solve lifts
        them out of it, as the floor pass does out of the floor)."""
        cfg = self.cfg
        self._support = None
        if support_geoms is not None:
            self._support = np.zeros(len(self.geometry.radius), dtype=bool)
            self._support[np.asarray(support_geoms, dtype=int)] = True
        t_count = len(q_init)
        stride = max(int(cfg.coarse_stride), 1)
        frames = coarse_frames(t_count, stride)
        self.coarse_iterations_run = 0
        self.fell_back = False
        scene_args = (object_shape, object_pos_w, object_quat_w, terrain)
        if stride == 1 or len(frames) < 3:
            return self._iterate(
                q_init, point_tasks, orientation_tasks, fps, *scene_args, hand_contact,
                cfg.iterations, cfg.max_iterations, cfg.penalty_start, cfg.penalty_ramp,
                progress, 0, cfg.iterations,
            )  # fmt: skip
        total = cfg.coarse_iterations + cfg.fine_iterations
        q_coarse = self._iterate(
            q_init[frames],
            [dataclasses.replace(p, target_w=p.target_w[frames], weight=p.weight[frames])
             for p in point_tasks],
            [dataclasses.replace(o, target_mat=o.target_mat[frames], weight=o.weight[frames])
             for o in orientation_tasks],
            fps / stride,
            object_shape,
            None if object_pos_w is None else object_pos_w[frames],
            None if object_quat_w is None else object_quat_w[frames],
            terrain,
            tuple((geoms, on[frames]) for geoms, on in hand_contact),
            cfg.coarse_iterations, cfg.max_iterations, cfg.penalty_start, cfg.penalty_ramp,
            progress, 0, total,
        )  # fmt: skip
        self.coarse_iterations_run = done = self.iterations_run
        if not self.settle_failures:
            q = self._iterate(
                interpolate_frames(q_coarse, frames, t_count),
                point_tasks, orientation_tasks, fps, *scene_args, hand_contact,
                cfg.fine_iterations, cfg.max_iterations, 0, 1,
                progress, done, done + cfg.fine_iterations,
            )  # fmt: skip
            if not self.settle_failures:
                return q
            done += self.iterations_run
        # Unsettled at `max_iterations` (coarse or fine; the last check is the one before
        # the last step, so this errs towards falling back): the clip is solved on every
        # frame from the start, as with coarse_stride 1 (the result whether or not that
        # settles, checked only where `max_iterations` exceeds `iterations`).
        self.fell_back = True
        return self._iterate(
            q_init, point_tasks, orientation_tasks, fps, *scene_args, hand_contact,
            cfg.iterations, cfg.max_iterations, cfg.penalty_start, cfg.penalty_ramp,
            progress, done, done + cfg.iterations,
        )  # fmt: skip

    def _iterate(
        self,
        q_init: np.ndarray,
        point_tasks: list[PointTask],
        orientation_tasks: list[OrientationTask],
        fps: float,
        object_shape: ConvexShape | None,
        object_pos_w: np.ndarray | None,
        object_quat_w: np.ndarray | None,
        terrain,
        hand_contact: tuple,
        iterations: int,
        max_iterations: int,
        penalty_start: int,
        penalty_ramp: int,
        progress,
        progress_done: int,
        progress_total: int,
    ) -> np.ndarray:
        """Gauss-Newton iterations on the frames of q_init: `iterations`, then on while
        unsettled up to `max_iterations` (`_unsettled`), the penalties off before
        `penalty_start` and ramping up over `penalty_ramp` iterations. Progress is
        reported as progress_done + the iteration, of progress_total."""
        cfg, tree = self.cfg, self.tree
        self._terrain = terrain
        self._object = None
        self._object_samples = self._segments = None
        q = np.array(q_init, dtype=np.float64, copy=True)
        t_count, nv = q.shape[0], tree.nv
        task_body = np.array([p.body for p in point_tasks], dtype=int)
        task_local = np.array([p.local for p in point_tasks]).reshape(-1, 3)
        task_target = (
            np.stack([p.target_w for p in point_tasks], axis=1).astype(np.float64)
            if point_tasks
            else None
        )
        task_weight = (
            np.stack([p.weight for p in point_tasks], axis=1).astype(np.float64)
            if point_tasks
            else None
        )
        ori_weight = (
            np.stack([o.weight for o in orientation_tasks], axis=1).astype(np.float64)
            if orientation_tasks
            else None
        )
        obj_rot = None if object_quat_w is None else quat_to_mat(object_quat_w)
        if object_shape is not None:
            self._object = (object_shape, object_pos_w, obj_rot)
        # A squared second difference per frame shrinks as dt^4 against a task residual:
        # (fps / 30)^4 keeps the smoothing of a motion the same at any frame rate.
        accel_w = cfg.accel_weight**2 * (fps / REFERENCE_FPS) ** 4
        banded = _BandedSystem(t_count, nv, accel_w)
        planes = None if object_shape is None else object_planes(object_shape)
        lo, hi = self.joint_range[:, 0], self.joint_range[:, 1]
        chain, chain_len = _ancestor_chains(tree)
        ori_body = np.array([o.body for o in orientation_tasks], dtype=np.int64)
        ori_target = np.array([o.target_mat for o in orientation_tasks], dtype=np.float64)
        diag = np.full((t_count, nv), cfg.damping)
        wn = cfg.neutral_weight**2
        diag[:, 6:] += wn
        self.iterations_run = 0
        # (None: not checked, `max_iterations` <= `iterations`; {}: settled)
        self.settle_failures = None
        budget = max(iterations, max_iterations)
        for it in range(budget):
            kin = tree.forward(q)
            hess = np.zeros((t_count, nv, nv))  # upper triangles
            grad = np.zeros((t_count, nv))
            frac = (it - penalty_start + 1) / max(penalty_ramp, 1)
            ramp = 0.0 if frac <= 0 else min(1.0, 0.01 ** (1.0 - min(frac, 1.0)))
            penalty_args = (chain, chain_len, planes, object_shape, object_pos_w, obj_rot)
            settling = it >= iterations
            if settling:
                # Past the iterations asked for: stop when the penalties and the contact
                # points are settled (`_unsettled`), else iterate on (the penalties first
                # here, so that a settled clip pays for them alone).
                if ramp > 0:
                    depths = self._penalties(kin, hess, grad, ramp, *penalty_args)
                    self.settle_failures = self._unsettled(depths, hand_contact, t_count)
                else:  # the penalties have not started yet: nothing is settled
                    self.settle_failures = {"penalties_off": 1.0}
                if not self.settle_failures:
                    break
            if point_tasks:
                _k.accumulate_point_tasks(
                    hess,
                    grad,
                    kin.xpos,
                    kin.xmat,
                    kin.joint_anchor_w,
                    kin.joint_axis_w,
                    chain,
                    chain_len,
                    task_body,
                    task_local,
                    task_target,
                    task_weight,
                )
            if orientation_tasks:
                err = _k.orientation_errors(ori_target, kin.xmat, ori_body)
                _k.accumulate_orientation_tasks(
                    hess, grad, kin.joint_axis_w, chain, chain_len, ori_body, err, ori_weight
                )
            if ramp > 0 and not settling:
                self._penalties(kin, hess, grad, ramp, *penalty_args)
            # A weak neutral pose, LM damping, and smoothness in time (banded solve).
            grad[:, 6:] += wn * (self.qpos0[7:] - q[:, 7:])
            step = banded.solve(hess, diag, grad, _k.tangent_velocity(q))
            step = np.clip(step, -cfg.max_step, cfg.max_step)
            q = tree.integrate(q, step)
            q[:, 7:] = np.clip(q[:, 7:], lo, hi)
            self.iterations_run = it + 1
            if progress is not None:
                done = progress_done + it + 1
                progress(done, max(progress_total, done))
        return q

    def _unsettled(self, depths, hand_contact, t_count: int) -> dict[str, float]:
        """What keeps a solution from being done, name -> amount: a capsule's deepest
        overlap with the object (metres, `_capsule_depth`) or the self penalty's beyond
        `settle_depth_m`, or the share of
        a hand's contact frames (`hand_contact`) in which none of its capsules comes
        within `settle_contact_m` of the object, beyond `settle_contact_miss` (by the
        capsules' axis samples, and by a capsule's own distance where its samples lie
        just beyond), or the terrain penalty's deepest overlap of a geom other than the
        legs' beyond `settle_depth_m` (`retarget.terrain_penalty.terrain_rows`). Empty
        when settled. The floor and the legs in the terrain are left out: the floor and
        terrain passes after the solve lift the motion out of them."""
        cfg = self.cfg
        rows = self._object_samples  # None: not measured (the plane-only penalty)
        depths = dict(depths)
        if rows is not None and depths.get("object") is not None:
            depths["object"] = self._capsule_depth(rows)
        out = {
            k: float(depths[k])
            for k in ("object", "self", "terrain")
            if depths.get(k) is not None and depths[k] > cfg.settle_depth_m
        }
        for k, (geoms, frames) in enumerate(hand_contact):
            if not frames.any() or self._object is None or rows is None:
                continue
            near = np.full(t_count, np.inf)
            frame, geom, clearance = rows[:3]
            mine = np.isin(geom, geoms)
            np.minimum.at(near, frame[mine], clearance[mine])
            # An axis sample's distance can overstate the capsule's (where it crosses an
            # edge): frames whose samples lie a little beyond get the capsule's own.
            unsure = np.flatnonzero(frames & (near > cfg.settle_contact_m)
                                    & (near < cfg.settle_contact_m + _SAMPLE_SLACK_M))  # fmt: skip
            if len(unsure):
                near[unsure] = self._capsule_clearance(unsure[:, None], geoms).min(axis=1)
            miss = float(np.mean(near[frames] > cfg.settle_contact_m))
            if miss > cfg.settle_contact_miss:
                out[f"hand{k}_off"] = miss
        return out

    def _capsule_depth(self, rows: tuple) -> float:
        """The deepest overlap (metres, >= 0) of a capsule with the object, from the
        penalty's axis samples `rows` (frame, geom, clearance, sample index, slope along
        the axis): exact for every capsule whose samples leave room for more than
        `settle_depth_m` between them. The clearance along an axis is convex (a signed
        distance to a convex hull), so it is never below the tangent line at a sample
        (its value, and the normal's component along the axis as the slope); the least
        of the largest of those lines over the axis bounds a capsule's depth. Capsules
        whose bound allows more than `settle_depth_m` get their least distance along the
        axis (`_capsule_clearance`). Capsules without any sample within the penalty's
        reach are left out."""
        frame, geom, clearance, index, slope = rows
        deepest = max(0.0, -float(clearance.min(initial=0.0)))
        if len(frame) == 0:
            return deepest
        g_count = self.geometry.radius.shape[0]
        pairs, slot = np.unique(frame * g_count + geom, return_inverse=True)
        k_count = len(_AXIS_SAMPLES)
        vals = np.full((len(pairs), k_count), -np.inf)  # a missing sample: no line
        grad = np.zeros((len(pairs), k_count))
        vals[slot, index] = clearance
        grad[slot, index] = slope
        at = np.array(_AXIS_SAMPLES)
        # the lines' maximum is convex and piecewise linear: its least value on [0, 1]
        # is at an end or where two lines cross
        points = [np.zeros(len(pairs)), np.ones(len(pairs))]
        with np.errstate(divide="ignore", invalid="ignore"):  # lines of missing samples
            for i in range(k_count):
                for j in range(i + 1, k_count):
                    den = grad[:, i] - grad[:, j]
                    num = vals[:, j] - vals[:, i] + grad[:, i] * at[i] - grad[:, j] * at[j]
                    cross = np.where(np.isfinite(num) & (den != 0), num / den, 0.0)
                    points.append(np.clip(cross, 0.0, 1.0))
        s = np.stack(points, axis=1)  # (P, S)
        lines = vals[:, None, :] + grad[:, None, :] * (s[:, :, None] - at)  # (P, S, K)
        bound = lines.max(axis=2).min(axis=1)
        unsure = np.flatnonzero(bound < -self.cfg.settle_depth_m)
        if len(unsure):
            exact = self._capsule_clearance(pairs[unsure] // g_count, pairs[unsure] % g_count)
            deepest = max(deepest, -float(exact.min()))
        return deepest

    def _capsule_clearance(self, frames: np.ndarray, geoms: np.ndarray) -> np.ndarray:
        """Distance of each geom's capsule to the object's hull in a frame, for frames and
        geoms that broadcast against each other (frames (F, 1), geoms (G,): (F, G); both
        (N,): N pairs): the least hull distance along its axis (convex in the axis
        parameter: found by golden-section search, `hoidata._kernels.segment_hull_distance`)
        less its radius."""
        from hoidata.kernels import KERNELS

        shape, obj_pos, obj_rot = self._object
        a_w, b_w = self._segments
        frames, geoms = np.broadcast_arrays(frames, geoms)
        a = a_w[frames, geoms]  # (..., 3)
        d = b_w[frames, geoms] - a
        pos, rot = obj_pos[frames], obj_rot[frames]
        dist = KERNELS.segment_hull_distance(
            np.ascontiguousarray(a.reshape(-1, 3)),
            np.ascontiguousarray(d.reshape(-1, 3)),
            np.ascontiguousarray(pos.reshape(-1, 3), dtype=np.float64),
            np.ascontiguousarray(rot.reshape(-1, 3, 3), dtype=np.float64),
            shape._tris_c,
            shape._normals_c,
            shape._offsets_c,
            _GOLDEN_STEPS,
        )
        return dist.reshape(frames.shape) - self.geometry.radius[geoms]

    # -- penalties -----------------------------------------------------------------------
    def _band_weights(self, err: np.ndarray, weight: float) -> np.ndarray:
        return np.where(err > 0, weight**2, self.cfg.band_weight_fraction * weight**2)

    def _penalties(
        self, kin, hess, grad, ramp, chain, chain_len, planes, shape, obj_pos, obj_rot
    ) -> dict[str, float | None]:
        """The floor, object and self penalties' rows, scaled by `ramp`, into hess, grad;
        returns the object and self penalties' deepest overlaps in metres (None where not
        measured: the plane-only object penalty)."""
        cfg, g = self.cfg, self.geometry
        a_w, b_w = _k.geom_segments(kin.xpos, kin.xmat, g.body, g.a_local, g.b_local)
        self._segments = (a_w, b_w)
        half = 0.5 * np.linalg.norm(g.b_local - g.a_local, axis=-1)
        common = (hess, grad, kin.xpos, kin.joint_anchor_w, kin.joint_axis_w, chain, chain_len)
        _k.floor_rows(*common, a_w, b_w, g.body, g.radius, ramp * cfg.floor_weight**2)
        depths: dict[str, float | None] = {}
        self._object_samples = None
        if getattr(self, "_terrain", None) is not None:
            from retarget.terrain_penalty import terrain_rows

            rows = _Rows()
            depths["terrain"] = terrain_rows(self, a_w, b_w, rows, self._terrain)
            rows.accumulate(hess, grad, kin, chain, chain_len, scale=ramp)
        if planes is not None:
            if cfg.exact_object_distance:
                rows = _Rows()
                self._object_samples = self._object_rows(
                    kin, a_w, b_w, half, rows, shape, planes, obj_pos, obj_rot
                )
                rows.accumulate(hess, grad, kin, chain, chain_len, scale=ramp)
            else:
                normals, offsets, center_o, radius_o = planes
                w = ramp * cfg.object_weight**2
                _k.object_rows(
                    *common,
                    a_w,
                    b_w,
                    g.body,
                    g.radius,
                    half,
                    obj_pos,
                    obj_rot,
                    normals,
                    offsets,
                    center_o,
                    radius_o,
                    cfg.object_margin_m,
                    cfg.object_margin_m + cfg.penalty_band_m,
                    w,
                    cfg.band_weight_fraction * w,
                )
        if self._object_samples is not None:  # the deepest sample's overlap
            depths["object"] = max(0.0, -float(self._object_samples[2].min(initial=0.0)))
        if len(g.pairs):
            w = ramp * cfg.self_weight**2
            depths["self"] = _k.self_rows(
                *common,
                a_w,
                b_w,
                g.body,
                g.radius,
                half,
                g.pairs,
                cfg.self_margin_m,
                cfg.self_margin_m + cfg.penalty_band_m,
                w,
                cfg.band_weight_fraction * w,
            )
        return depths

    def _object_rows(self, kin, a_w, b_w, half, rows, shape, planes, obj_pos, obj_rot) -> tuple:
        """`exact_object_distance`: penalties on capsule axis samples closer to the
        object than the margin (half: the capsules' half lengths (G,)). Planes pick the candidates cheaply (a plane distance never
        exceeds the true distance); the exact closest points on the hull then give a
        distance and normal that are continuous across edges and corners. Returns the
        samples within reach: (frame, geom, clearance in metres, index in _AXIS_SAMPLES,
        the clearance's derivative along the axis: normal . (b - a), per unit of the axis
        parameter)."""
        g = self.geometry
        samples = (np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0),
                   np.zeros(0, dtype=int), np.zeros(0))  # fmt: skip
        normals, offsets, center_o, radius_o = planes
        margin = self.cfg.object_margin_m
        reach = margin + self.cfg.penalty_band_m
        if self.cfg.exact_object_distance and self.compiled_object_rows:
            from hoidata.kernels import KERNELS

            found = KERNELS.hull_near_samples(
                np.ascontiguousarray(a_w),
                np.ascontiguousarray(b_w),
                np.ascontiguousarray(g.radius, dtype=np.float64),
                np.ascontiguousarray(half, dtype=np.float64),
                np.ascontiguousarray(center_o, dtype=np.float64),
                float(radius_o),
                np.ascontiguousarray(obj_pos, dtype=np.float64),
                np.ascontiguousarray(obj_rot, dtype=np.float64),
                np.array(_AXIS_SAMPLES),
                np.ascontiguousarray(normals, dtype=np.float64),
                np.ascontiguousarray(offsets, dtype=np.float64),
                shape._tris_c,
                shape._normals_c,
                shape._offsets_c,
                float(reach),
            )
            count = found[0]
            if count == 0:
                return samples
            frame, geom, point_w, sdist, n_w, index, slope = (x[:count] for x in found[1:])
            err = np.maximum(0.0, margin - sdist)
            w = self._band_weights(err, self.cfg.object_weight)
            # The rows in the order the NumPy path below adds them (by axis sample, then
            # frame and geom), so that both accumulate the same sums.
            rows.add(frame, g.body[geom], point_w, n_w, err, w)
            return frame, geom, sdist, index, slope
        # The candidates: capsules whose bounding sphere comes within reach of the object's.
        mid_w = 0.5 * (a_w + b_w)
        center_w = obj_pos + np.einsum("tij,j->ti", obj_rot, center_o)
        near_t, near_g = np.nonzero(
            np.linalg.norm(mid_w - center_w[:, None], axis=-1) < radius_o + half + g.radius + reach
        )
        if len(near_t) == 0:
            return samples
        for k_frac, frac in enumerate(_AXIS_SAMPLES):
            p_w = a_w[near_t, near_g] + frac * (b_w[near_t, near_g] - a_w[near_t, near_g])  # (N, 3)
            p_o = np.einsum("nji,nj->ni", obj_rot[near_t], p_w - obj_pos[near_t])
            plane_d = p_o @ normals.T + offsets
            bound = np.max(plane_d, axis=-1) - g.radius[near_g]
            sel = np.nonzero(bound < reach)[0]
            frame, geom = near_t[sel], near_g[sel]
            if len(frame) == 0:
                continue
            sdist = bound[sel]
            if self.cfg.exact_object_distance:
                _, sdist, n_o = shape.closest_points(p_o[sel])
                sdist = sdist - g.radius[geom]
            else:
                n_o = normals[np.argmax(plane_d[sel], axis=-1)]
            keep = sdist < reach
            frame, geom, sdist, n_o = frame[keep], geom[keep], sdist[keep], n_o[keep]
            point_w = p_w[sel][keep]
            if len(frame) == 0:
                continue
            n_w = np.einsum("nij,nj->ni", obj_rot[frame], n_o)
            slope = np.einsum("ni,ni->n", n_w, b_w[frame, geom] - a_w[frame, geom])
            found = (frame, geom, sdist, np.full(len(frame), k_frac), slope)
            samples = tuple(np.concatenate(ab) for ab in zip(samples, found, strict=True))
            err = np.maximum(0.0, margin - sdist)
            w = self._band_weights(err, self.cfg.object_weight)
            rows.add(frame, g.body[geom], point_w, n_w, err, w)
        return samples


def coarse_frames(t_count: int, stride: int) -> np.ndarray:
    """The frames of the coarse pass: every `stride`-th frame and the last one. (The last
    interval can be shorter than the stride; the coarse pass's smoothing treats it as a
    full one, a bias at the clip's end that the fine pass, on every frame, does not
    have.)"""
    return np.unique(np.r_[np.arange(0, t_count, max(stride, 1)), t_count - 1]).astype(int)


def interpolate_frames(q_coarse: np.ndarray, frames: np.ndarray, t_count: int) -> np.ndarray:
    """(T, nq) joint positions on every frame from (F, nq) on `frames` (increasing, the
    first 0 and the last T - 1) of a floating base and hinge or slide joints (the G1's
    qpos: root position, root quaternion, joint angles): a cubic Hermite spline through the
    coarse frames (Catmull-Rom: at each coarse frame the slope of the line through its two
    neighbours, at the ends the slope of the end interval; the frames' own spacing, so the
    shorter last interval too), every coordinate on its own, the root quaternion (wxyz,
    columns 3:7) in its 4 components on one hemisphere, renormalized. Its velocity is
    continuous at the coarse frames, where a linear interpolation's jumps: the fine pass
    starts nearer the smooth solution (docs/retargeting.md, "Coarse to fine")."""
    q_coarse = np.array(q_coarse, dtype=np.float64, copy=True)
    quat = q_coarse[:, 3:7]
    flip = np.sum(quat[1:] * quat[:-1], axis=-1) < 0
    quat *= np.cumprod(np.r_[1.0, np.where(flip, -1.0, 1.0)])[:, None]
    x = np.asarray(frames, dtype=np.float64)
    slope = np.empty_like(q_coarse)  # per coarse frame, per frame
    slope[1:-1] = (q_coarse[2:] - q_coarse[:-2]) / (x[2:] - x[:-2])[:, None]
    slope[0] = (q_coarse[1] - q_coarse[0]) / (x[1] - x[0])
    slope[-1] = (q_coarse[-1] - q_coarse[-2]) / (x[-1] - x[-2])
    t = np.arange(t_count, dtype=np.float64)
    k = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)  # interval of t
    h = (x[k + 1] - x[k])[:, None]
    s = (t[:, None] - x[k][:, None]) / h
    s2, s3 = s * s, s * s * s
    out = (
        (2 * s3 - 3 * s2 + 1) * q_coarse[k]
        + (s3 - 2 * s2 + s) * h * slope[k]
        + (3 * s2 - 2 * s3) * q_coarse[k + 1]
        + (s3 - s2) * h * slope[k + 1]
    )
    out[frames] = q_coarse  # (exactly)
    out[:, 3:7] /= np.linalg.norm(out[:, 3:7], axis=-1, keepdims=True)
    return out


def object_planes(shape: ConvexShape) -> tuple:
    """What the object penalty needs of a hull (`BatchSolver._object_rows`): at most 64 of
    its face planes (`_unique_planes`: normals, offsets), the centre of its bounding box
    in the object frame and the radius about it that holds every vertex."""
    verts = shape.triangles.reshape(-1, 3)
    center_o = 0.5 * (verts.min(0) + verts.max(0))
    return (
        *_unique_planes(shape.plane_normals, shape.plane_offsets),
        center_o,
        float(np.linalg.norm(verts - center_o, axis=-1).max()),
    )


def _unique_planes(
    normals: np.ndarray, offsets: np.ndarray, count: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """At most `count` of the hull's face planes, spread by farthest-point sampling of
    their normals. Each is a supporting plane, so their intersection contains the hull:
    distances to it never overstate the clearance (conservative for penetration)."""
    if len(normals) <= count:
        return normals, offsets
    chosen = [int(np.argmax(offsets))]
    best = normals @ normals[chosen[0]]
    for _ in range(count - 1):
        k = int(np.argmin(best))
        chosen.append(k)
        best = np.maximum(best, normals @ normals[k])
    chosen = np.array(sorted(chosen))
    return normals[chosen], offsets[chosen]


class _BandedSystem:
    """(blockdiag(hess) + w kron(D^T D, I)) x = grad - w D^T a for the whole clip, with D
    the second difference in time and a the current accelerations: a symmetric banded
    system of bandwidth 2 nv, solved by banded Cholesky: the compiled one of
    `hoidata.cband`, else LAPACK's (`hoidata.banded`). Index maps are built once."""

    def __init__(self, t_count: int, nv: int, accel_w: float):
        self.t_count, self.nv, self.accel_w = t_count, nv, accel_w
        self.u = 2 * nv
        lib = cband.library()
        self.rows = cband.BandRows(lib, t_count, nv) if lib else None
        if self.rows is not None:
            return  # (it assembles the smoothness term itself)
        base = np.zeros((self.u + 1, t_count * nv), dtype=np.float32)
        if t_count >= 3 and accel_w > 0:
            d0, d1, d2 = np.zeros(t_count), np.zeros(t_count - 1), np.zeros(t_count - 2)
            d0[:-2] += 1.0
            d0[1:-1] += 4.0
            d0[2:] += 1.0
            d1[:-1] += -2.0
            d1[1:] += -2.0
            d2[:] = 1.0
            base[self.u] = accel_w * np.repeat(d0, nv)
            base[self.u - nv, nv:] = accel_w * np.repeat(d1, nv)
            base[self.u - 2 * nv, 2 * nv :] = accel_w * np.repeat(d2, nv)
        self.base = base

    def solve(
        self, hess: np.ndarray, diag: np.ndarray, grad: np.ndarray, vel: np.ndarray
    ) -> np.ndarray:
        """The step for the per-frame blocks hess (T, nv, nv, upper triangles used), the
        extra diagonal diag (T, nv) and the gradient grad (T, nv)."""
        t_count, nv = self.t_count, self.nv
        acc = np.diff(vel, axis=0)  # (T - 2, nv)
        dta = np.zeros((t_count, nv))
        if t_count >= 3 and self.accel_w > 0:
            dta[:-2] += acc
            dta[1:-1] -= 2 * acc
            dta[2:] += acc
        rhs = (grad - self.accel_w * dta).reshape(-1).astype(np.float32)
        # Single precision: a Gauss-Newton step needs no more, and it halves the time.
        if self.rows is not None:  # the compiled banded Cholesky (`hoidata.cband`)
            x = self.rows.solve(hess, diag, self.accel_w, rhs)
            return x.reshape(t_count, nv).astype(np.float64)
        ab = self.base.copy()
        _k.assemble_band(ab, hess, diag)
        x = solve_spd_banded(ab, rhs)
        return x.reshape(t_count, nv).astype(np.float64)


def _smoothed(q: np.ndarray, sigma: float) -> np.ndarray:
    out = gaussian_filter1d_nearest(q, sigma=sigma, axis=0)
    quat = q[:, 3:7].copy()
    flip = np.sum(quat[1:] * quat[:-1], axis=-1) < 0
    sign = np.cumprod(np.concatenate([[1.0], np.where(flip, -1.0, 1.0)]))
    quat *= sign[:, None]
    quat = gaussian_filter1d_nearest(quat, sigma=sigma, axis=0)
    out[:, 3:7] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    return out
