"""Retargeting onto terrain: a flat-ground clip's targets lifted onto a terrain.

`--terrain FILE` gives the terrain in the motion's world frame; `--onto stairs|slope`
generates the simulator's staircase or slope (`hoidata.terrain.generated_terrain`) after
turning the clip so that it travels along +x from the origin (`travel_frame_clip`), the
frame in which the simulator builds its terrain. Then, on the robot's targets
(`lift_targets`):

1. Stance feet on treads (stairs only): a stance foot whose sole would straddle a step
   edge is moved along x onto the tread under its centre, `foot_margin_m` from the edges;
   the swing between two stances blends the shifts linearly.
2. Feet: each stance's support height is the terrain's height under the sole's centre,
   raised by the most any point of the sole's footprint stands above the plane there (an
   edge under the sole lifts it). In swing the sole's base height rises from the last
   stance's height to the highest terrain under the swept footprint in the first 35 % of
   the swing and falls to the next stance's height in the last 35 %; the human's own
   clearance comes on top. The feet are tilted to the terrain's normal (slopes).
3. Body: hips, shoulders, elbows, wrists and free hands are raised by the mean of the two
   feet's support heights (linear across a swing), smoothed with sigma 0.1 s; the knees by
   the mean of that and their foot's base height.
4. Object: while it rests it is raised by the terrain's highest point under its base
   (one resting on the floor is put with its lowest point on the terrain; a resting object
   does not move); while it is handled, by the body's height, reached
   over 0.5 s after lift-off and left over 0.5 s before set-down. Hand targets on its
   surface move with it.

The solver keeps every collision capsule out of the terrain (`retarget.terrain_penalty`).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from hoidata.clip import HOIClip
from hoidata.errors import ConfigError
from hoidata.filters import gaussian_filter1d_nearest, maximum_filter1d_nearest
from hoidata.rotations import frame_from_axes, mat_to_quat, quat_from_yaw, quat_mul, quat_to_mat
from hoidata.terrain import Terrain, generated_terrain
from retarget.targets import SIDES, Targets, _frames_to, _segments
from retarget.terrain_config import OntoConfig

SWING_RISE = 0.35
"""Share of a swing over which the sole rises to (and, at its end, falls from) the
highest terrain it passes."""
BODY_SIGMA_S = 0.1
OBJECT_RAMP_S = 0.5
MIN_TRAVEL_M = 0.2


@dataclasses.dataclass(frozen=True)
class Footprint:
    """The sole's rectangle in the foot frame, relative to the foot site (metres)."""

    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float

    def samples(self, xy: np.ndarray, yaw: np.ndarray, n: tuple[int, int] = (5, 3)) -> np.ndarray:
        """(T, S, 2) world points covering the footprint of feet at xy (T, 2), yaw (T,)."""
        u = np.linspace(self.x_lo, self.x_hi, n[0])
        v = np.linspace(self.y_lo, self.y_hi, n[1])
        local = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
        c, s = np.cos(yaw), np.sin(yaw)
        rx = c[:, None] * local[None, :, 0] - s[:, None] * local[None, :, 1]
        ry = s[:, None] * local[None, :, 0] + c[:, None] * local[None, :, 1]
        return xy[:, None, :] + np.stack([rx, ry], axis=-1)

    def x_extent(self, yaw: float) -> tuple[float, float]:
        """(lowest, highest) world-x offset of the sole's corners from the site."""
        c, s = math.cos(yaw), math.sin(yaw)
        xs = [c * x - s * y for x in (self.x_lo, self.x_hi) for y in (self.y_lo, self.y_hi)]
        return min(xs), max(xs)


def foot_footprint(model: mujoco.MjModel, geom_ids, body_name: str, site_name: str) -> Footprint:
    """The rectangle under a foot body's collision capsules/spheres, about its site."""
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
    pts = []
    for g in geom_ids:
        g = int(g)
        if model.geom_bodyid[g] != body:
            continue
        r = float(model.geom_size[g][0])
        ax = np.zeros(3)
        if int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
            ax = quat_to_mat(model.geom_quat[g])[:, 2] * model.geom_size[g][1]
        for end in (model.geom_pos[g] - ax, model.geom_pos[g] + ax):
            for dx, dy in ((-r, 0), (r, 0), (0, -r), (0, r)):
                pts.append(end[:2] + (dx, dy))
    if not pts:
        raise ConfigError(f"the robot's foot body '{body_name}' has no collision geoms")
    p = np.array(pts) - model.site_pos[site][:2]
    return Footprint(
        float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())
    )


def travel_frame_clip(clip: HOIClip) -> tuple[HOIClip, float, np.ndarray]:
    """(clip, yaw, origin_xy): the clip turned and moved so that its first frame's pelvis
    stands over the origin and its pelvis travels (first to last frame) along +x; a clip
    that travels less than 0.2 m faces +x with its first frame's pelvis instead."""
    pelvis = clip.role_pos_w("pelvis")
    origin = pelvis[0, :2].copy()
    d = pelvis[-1, :2] - origin
    if np.linalg.norm(d) >= MIN_TRAVEL_M:
        yaw = math.atan2(d[1], d[0])
    else:
        from retarget.targets import pelvis_torso_frames

        fwd = quat_to_mat(pelvis_torso_frames(clip)[0][0])[:, 0]
        yaw = math.atan2(fwd[1], fwd[0])
    rot = quat_to_mat(quat_from_yaw(np.array(-yaw)))

    def move(p: np.ndarray) -> np.ndarray:
        q = np.array(p, dtype=np.float64, copy=True)
        q[..., :2] -= origin
        return q @ rot.T

    turn = quat_from_yaw(np.array(-yaw))
    objects = tuple(
        dataclasses.replace(
            o,
            pos_w=move(o.pos_w),
            quat_wxyz=quat_mul(np.broadcast_to(turn, o.quat_wxyz.shape), o.quat_wxyz),
        )
        for o in clip.objects
    )
    return clip.replace(joint_pos_w=move(clip.joint_pos_w), objects=objects), yaw, origin


def _yaw_of(quat: np.ndarray) -> np.ndarray:
    x = quat_to_mat(quat)[..., :, 0]
    return np.unwrap(np.arctan2(x[..., 1], x[..., 0]))


def _stance_segments(stance: np.ndarray) -> list[tuple[int, int]]:
    return [(int(a), int(b)) for a, b in _segments(stance)]


def _piecewise(segs, values, t_count: int) -> np.ndarray:
    """(T,) `values[i]` over segment i, linear between segments, constant at the ends."""
    out = np.empty(t_count)
    frames = np.arange(t_count)
    knots_t, knots_v = [], []
    for (a, b), v in zip(segs, values, strict=True):
        knots_t += [a, b - 1]
        knots_v += [v, v]
    out[:] = np.interp(frames, knots_t, knots_v)
    return out


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _footprint_top(terrain: Terrain, fp: Footprint, xy: np.ndarray, yaw: np.ndarray):
    """(support height (T,), normal at the centre (T, 3)) of soles at xy, yaw: the
    height at the centre, raised by the most a footprint point stands above the plane
    through the centre."""
    h_c, n_c = terrain.surface_at(xy)
    pts = fp.samples(xy, yaw)
    h_s = terrain.height_at(pts)
    d = pts - xy[:, None, :]
    plane = (
        h_c[:, None] - (n_c[:, None, 0] * d[..., 0] + n_c[:, None, 1] * d[..., 1]) / n_c[:, None, 2]
    )
    return h_c + np.maximum(0.0, (h_s - plane).max(axis=1)), n_c


def terrain_span(targets: Targets, fp: Footprint, onto: OntoConfig) -> tuple[float, float]:
    """(x0, x1): the terrain may start at x0, just beyond both feet's first stances, and
    its top must be reached by x1, just before both feet's last stances (margins
    `foot_margin_m`)."""
    stances = [s for s in _stances(targets) if s]
    if not stances:
        raise ConfigError("the clip has no foot stance to place a terrain after")
    x0 = max(x + fp.x_extent(yaw)[1] for _, x, yaw in (min(s) for s in stances))
    x1 = min(x + fp.x_extent(yaw)[0] for _, x, yaw in (max(s) for s in stances))
    return x0 + onto.foot_margin_m, x1 - onto.foot_margin_m


def place_terrain(targets: Targets, fp: Footprint, onto: OntoConfig) -> dict:
    """The generated terrain's start, steps and ramp length for these targets: it starts
    beyond the first stances and (unless given) its top platform begins before the last
    ones; stairs start where the stance feet need the least shifting onto treads
    (searched in steps of tread / 20)."""
    x0, x1 = terrain_span(targets, fp, onto)
    start = onto.start_x_m if onto.start_x_m is not None else x0
    if onto.kind == "slope":
        length = onto.slope_length_m if onto.slope_length_m is not None else x1 - start
        if length <= 0.05:
            raise ConfigError(
                f"the clip's stances leave no room for a ramp ({length:.2f} m between the "
                "first and the last); give --config.onto.slope-length-m"
            )
        return {"start_x_m": start, "slope_length_m": length}
    steps = onto.num_steps
    if steps is None:
        steps = int(math.floor((x1 - start) / onto.tread_m)) + 1
        if steps < 2:
            raise ConfigError(
                f"the clip travels too little for a step of tread {onto.tread_m} m between its "
                "first and last stances; give --config.onto.num-steps or a shorter tread"
            )
    if onto.start_x_m is None:
        slack = (
            onto.tread_m if onto.num_steps is not None else (x1 - x0) - (steps - 1) * onto.tread_m
        )
        stances = _stances(targets)
        best, best_cost = x0, math.inf
        for j in range(21):
            s = x0 + j * max(slack, 0.0) / 20
            cost = sum(
                abs(_tread_shift(x, yaw, s, fp, onto, steps)) for st in stances for _, x, yaw in st
            )
            if cost < best_cost - 1e-9:
                best, best_cost = s, cost
        start = best
    return {"start_x_m": start, "num_steps": steps}


def _stances(targets: Targets) -> list[list[tuple[int, float, float]]]:
    """Per foot: (mid frame, x, yaw) of each stance of the robot's foot targets."""
    out = []
    for k, side in enumerate(SIDES):
        pos = targets.positions[f"{side}_foot"]
        yaw = _yaw_of(targets.orientations[f"{side}_foot"])
        out.append(
            [
                ((a + b) // 2, float(pos[(a + b) // 2, 0]), float(yaw[(a + b) // 2]))
                for a, b in _stance_segments(targets.stance[:, k])
            ]
        )
    return out


def _tread_shift(
    x: float, yaw: float, start: float, fp: Footprint, onto: OntoConfig, n: int
) -> float:
    """The shift along x that puts a sole centred at x on the tread under its centre
    (stairs of n steps from `start`)."""
    lo_off, hi_off = fp.x_extent(yaw)
    m, w = onto.foot_margin_m, onto.tread_m
    if x < start:
        lo, hi = -math.inf, start
    else:
        k = min(int(math.floor((x - start) / w)) + 1, n)
        lo = start + (k - 1) * w
        hi = start + k * w if k < n else math.inf
    x_min, x_max = lo + m - lo_off, hi - m - hi_off
    if x_min > x_max:
        raise ConfigError(
            f"onto.tread_m = {w} m is shorter than the robot's sole ({hi_off - lo_off:.3f} m) "
            f"plus twice onto.foot_margin_m"
        )
    return float(np.clip(x, x_min, x_max) - x)


def onto_terrain(targets: Targets, onto: OntoConfig, fp: Footprint) -> Terrain:
    """The generated terrain for `onto`, placed for these targets (travel along +x)."""
    place = place_terrain(targets, fp, onto)
    return generated_terrain(
        onto.kind,
        slope_deg=onto.grade_deg,
        slope_length_m=float(place.get("slope_length_m", onto.slope_length_m or 3.0)),
        step_height_m=onto.step_height_m,
        step_width_m=onto.tread_m,
        num_steps=int(place.get("num_steps", onto.num_steps or 6)),
        start_x_m=float(place["start_x_m"]),
        width_m=onto.width_m,
        platform_length_m=onto.platform_length_m,
    )


def lift_targets(
    targets: Targets,
    terrain: Terrain,
    fps: float,
    fp: Footprint,
    object_vertices: np.ndarray | None = None,
    onto: OntoConfig | None = None,
) -> Targets:
    """The targets lifted onto the terrain (module doc). `onto` with kind 'stairs' also
    moves stance feet onto the treads; `object_vertices` (V, 3) are the held object's
    (hull) vertices in its frame."""
    t_count = len(targets.stance)
    pos = {k: v.copy() for k, v in targets.positions.items()}
    ori = dict(targets.orientations)
    base = np.zeros((t_count, 2))
    support = np.zeros((t_count, 2))
    frames = np.arange(t_count)
    for k, side in enumerate(SIDES):
        name = f"{side}_foot"
        segs = _stance_segments(targets.stance[:, k])
        yaw = _yaw_of(ori[name])
        if onto is not None and onto.kind == "stairs" and segs:
            start, steps = terrain.sim_config["start_x_m"], terrain.sim_config["num_steps"]
            shifts = [
                _tread_shift(
                    float(pos[name][(a + b) // 2, 0]),
                    float(yaw[(a + b) // 2]),
                    start,
                    fp,
                    onto,
                    steps,
                )
                for a, b in segs
            ]
            pos[name][:, 0] += _piecewise(segs, shifts, t_count)
        xy = pos[name][:, :2]
        top, normal = _footprint_top(terrain, fp, xy, yaw)
        if not segs:
            base[:, k] = gaussian_filter1d_nearest(top, sigma=2.0)
            support[:, k] = base[:, k]
        else:
            heights = []
            for a, b in segs:
                mid = (a + b) // 2
                heights.append(float(top[mid]))
                normal[a:b] = normal[mid]
            support[:, k] = _piecewise(segs, heights, t_count)
            b_k = support[:, k].copy()
            for (_a0, b0), (a1, _b1), h0, h1 in zip(
                segs[:-1], segs[1:], heights[:-1], heights[1:], strict=True
            ):
                swing = slice(b0, a1)
                n = a1 - b0
                if n <= 0:
                    continue
                peak = max(h0, h1, float(top[swing].max()))
                u = (frames[swing] - b0 + 1) / (n + 1)
                up = h0 + (peak - h0) * _smoothstep(u / SWING_RISE)
                down = peak + (h1 - peak) * _smoothstep((u - 1 + SWING_RISE) / SWING_RISE)
                b_k[swing] = np.where(u < 0.5, up, down)
            # Before the first and after the last stance: the terrain under the foot.
            a_first, b_last = segs[0][0], segs[-1][1]
            b_k[:a_first] = np.maximum(b_k[:a_first], top[:a_first])
            b_k[b_last:] = np.maximum(b_k[b_last:], top[b_last:])
            base[:, k] = b_k
        pos[name][:, 2] += base[:, k]
        n_s = gaussian_filter1d_nearest(normal, sigma=2.0, axis=0)
        n_s /= np.linalg.norm(n_s, axis=-1, keepdims=True)
        if np.abs(n_s[:, 2] - 1.0).max() > 1e-9:
            fwd = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(t_count)], axis=-1)
            ori[name] = mat_to_quat(frame_from_axes(fwd, n_s))
    body = gaussian_filter1d_nearest(support.mean(axis=1), sigma=max(BODY_SIGMA_S * fps, 1.0))

    obj_pos = targets.object_pos_w
    obj_off = body.copy()
    if obj_pos is not None and object_vertices is not None:
        obj_off = _object_offset(targets, terrain, body, fps, np.asarray(object_vertices))
        obj_pos = obj_pos.copy()
        obj_pos[:, 2] += obj_off
    beta = targets.hand_contact_weight
    for name in pos:
        if name.endswith("_foot"):
            continue
        side = 0 if name.startswith("left") else 1
        if name.endswith("_knee"):
            off = 0.5 * (body + base[:, side])
        elif name.endswith("_hand_a"):
            off = obj_off
        elif name.endswith("_hand_b") and targets.object_pos_w is not None:
            off = beta[:, side] * obj_off + (1 - beta[:, side]) * body
        else:
            off = body
        pos[name][:, 2] += off
    return dataclasses.replace(targets, positions=pos, orientations=ori, object_pos_w=obj_pos)


def _object_offset(
    targets: Targets, terrain: Terrain, body: np.ndarray, fps: float, verts_o: np.ndarray
) -> np.ndarray:
    """(T,) the object's lift: the terrain under its base while it rests, the body's
    while it is handled (ramped over OBJECT_RAMP_S at each end)."""
    t_count = len(body)
    handled = np.asarray(targets.handled, dtype=bool)
    rest_segs = _stance_segments(~handled)
    if not rest_segs:
        return body.copy()
    rot = quat_to_mat(targets.object_quat_w)
    offs = []
    for a, b in rest_segs:
        mid = (a + b) // 2
        v = targets.object_pos_w[mid] + verts_o @ rot[mid].T
        low = v[:, 2] < v[:, 2].min() + 0.01
        lo, hi = v[low, :2].min(axis=0), v[low, :2].max(axis=0)
        grid = np.stack(
            np.meshgrid(np.linspace(lo[0], hi[0], 7), np.linspace(lo[1], hi[1], 7)), axis=-1
        ).reshape(-1, 2)
        # On the floor (its lowest point within 2 cm of z = 0): that point onto the terrain.
        z_low = float(v[:, 2].min())
        offs.append(float(terrain.height_at(grid).max()) - (z_low if z_low < 0.02 else 0.0))
    rest = _piecewise(rest_segs, offs, t_count)
    w = _smoothstep(_frames_to(~handled) / max(OBJECT_RAMP_S * fps, 1.0))
    off = w * body + (1 - w) * rest
    # Never inside the terrain: lift by the deepest vertex under the surface, smoothly.
    for _ in range(3):
        v = targets.object_pos_w[:, None, :] + np.einsum("tij,vj->tvi", rot, verts_o)
        v[..., 2] += off[:, None]
        need = np.maximum(0.0, (terrain.height_at(v[..., :2]) - v[..., 2]).max(axis=1))
        need[~handled] = 0.0  # a resting object already stands on the terrain
        if need.max() <= 1e-4:
            break
        sigma = max(OBJECT_RAMP_S * fps / 4, 1.0)
        env = maximum_filter1d_nearest(need, size=int(6 * sigma) | 1)
        # The smooth envelope fades out with w towards the rests (a resting object stays
        # where it is); the frames next to a rest get their own need (it grows from 0).
        smooth = w * (gaussian_filter1d_nearest(env, sigma=sigma) + 1e-3)
        off = off + np.maximum(smooth, np.where(need > 0, need + 1e-3, 0.0))
    return off
