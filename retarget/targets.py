"""From a human clip to per-frame IK targets in the robot's world.

1. Scale: the human is scaled uniformly by s = robot height / human height about the
   first frame's pelvis ground point (z about the floor).
2. Object: it keeps its real size. Its lowest point's height is scaled by s, so an
   object resting on the floor stays on it; while it is handled, its horizontal offset
   from the pelvis is kept at the human's (unscaled), so that it stays in front of the
   smaller robot where the hands hold it. The extra offset is held constant while the
   object rests, so a resting object does not move.
3. Feet: the sole's height is the human foot's clearance above its resting height,
   scaled; in stance the foot is locked in place (median position and heading of the
   stance) and blends in and out of the lock.
4. Hands: near the object, the robot's hand capsule is laid on the object's surface
   where the human's wrist and hand are, one capsule radius plus a margin off it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hoidata.clip import HOIClip
from hoidata.filters import gaussian_filter1d_nearest, maximum_filter1d_nearest
from hoidata.geometry import ConvexShape
from hoidata.rotations import (
    frame_from_axes,
    mat_to_quat,
    quat_apply,
    quat_conj,
    quat_from_yaw,
    quat_to_mat,
)
from retarget.config import RetargetConfig
from retarget.hands import human_hand_object_distance

SIDES = ("left", "right")


def hull(vertices: np.ndarray) -> ConvexShape:
    """The convex hull of a mesh (built once per distinct mesh in a process)."""
    from retarget.cache import convex_shape

    return convex_shape(vertices)


@dataclasses.dataclass
class Targets:
    """Per-frame targets (T frames) in the robot's world."""

    scale: float
    origin_xy: np.ndarray
    """(2,) the point of the floor the human is scaled about."""
    positions: dict[str, np.ndarray]
    """Target name -> (T, 3) positions."""
    position_weights: dict[str, np.ndarray]
    """Target name -> (T,) cost multipliers in [0, 1]."""
    orientations: dict[str, np.ndarray]
    """Target name -> (T, 4) wxyz."""
    object_pos_w: np.ndarray | None
    object_quat_w: np.ndarray | None
    hand_contact_weight: np.ndarray
    """(T, 2) blend of each hand (left, right) towards its surface target, 0 to 1."""
    human_wrist_dist_m: np.ndarray | None
    """(T, 2) the human's hand distances to the recorded object's surface (nearest
    hand joint)."""
    stance: np.ndarray
    """(T, 2) human foot stance flags (left, right)."""
    handled: np.ndarray
    """(T,) frames in which the object is handled (moving or lifted)."""
    terrain: object | None = None
    """The `hoidata.terrain.Terrain` the targets stand on (`retarget.terrain`); None: the
    floor z = 0 only."""
    human_hand_terrain_dist_m: np.ndarray | None = None
    """(T, 2) the human's hands' distances to the terrain in the clip's own world (a clip
    recorded on terrain, `terrain_frame = "human"`; else None)."""
    hand_terrain_weight: np.ndarray | None = None
    """(T, 2) blend of each hand towards the terrain's surface
    (`retarget.terrain_human.hands_on_terrain`; None without a recorded terrain)."""


def object_scale_base(obj) -> np.ndarray:
    """(3,) the point an object is scaled about, in its own frame: below the centre of its
    mesh's bounding box, on the plane of its lowest vertex as it lies in the first frame."""
    v = np.asarray(obj.mesh_vertices, dtype=np.float64)
    center = 0.5 * (v.min(axis=0) + v.max(axis=0))
    down_o = quat_to_mat(obj.quat_wxyz[0]).T @ np.array([0.0, 0.0, -1.0])
    return center + down_o * float(np.max((v - center) @ down_o))


def scale_object(clip: HOIClip, factor: float) -> HOIClip:
    """The clip with its object's mesh scaled by `factor` about the centre of its base: the
    point below the centre of its bounding box, on the plane of its lowest vertex as it
    lies in the first frame, in the object's frame. An object resting on the floor stays
    on it; the human's motion is unchanged."""
    obj = clip.object
    if factor == 1.0 or obj is None or not obj.has_mesh:
        return clip
    v = np.asarray(obj.mesh_vertices, dtype=np.float64)
    base = object_scale_base(obj)
    scaled = obj.with_mesh(base + factor * (v - base), obj.mesh_faces, obj.mesh_path)
    return clip.replace(objects=(scaled, *clip.objects[1:]))


def human_scale(clip: HOIClip, robot_height_m: float, config: RetargetConfig) -> float:
    if config.scale is not None:
        return float(config.scale)
    height = config.human_height_m or clip.subject_height_m or clip.estimated_height_m()
    return float(robot_height_m / height)


def _scale_points(p: np.ndarray, s: float, origin_xy: np.ndarray) -> np.ndarray:
    out = np.array(p, dtype=np.float64, copy=True)
    out[..., :2] = origin_xy + s * (out[..., :2] - origin_xy)
    out[..., 2] *= s
    return out


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) runs of True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0], strict=True))


def _frames_to(mask: np.ndarray) -> np.ndarray:
    """(T,) how many frames each frame is from the nearest True frame of `mask` (which has
    at least one)."""
    frames = np.arange(len(mask))
    idx = np.flatnonzero(mask)
    pos = np.searchsorted(idx, frames)
    before = np.abs(frames - idx[np.clip(pos - 1, 0, len(idx) - 1)])
    after = np.abs(idx[np.clip(pos, 0, len(idx) - 1)] - frames)
    return np.minimum(before, after)


def contact_blend(
    dist_m: np.ndarray, near_m: float, far_m: float, fps: float, lead_frames: int
) -> np.ndarray:
    """How much each hand is in contact with a surface, from the human hand's distances
    `dist_m` (T, K) to it: 1 within `near_m`, 0 beyond `far_m`, smoothstep between; then
    reached `lead_frames` (at 30 fps; the same duration at `fps`) before the human's and
    kept as long after, so that a smoothed motion is in contact in every frame the human
    is. The object's blend (`RetargetConfig.contact_near_m` / `contact_far_m`) and the
    terrain's (`retarget.terrain_human.hands_on_terrain`)."""
    b = np.clip((far_m - np.asarray(dist_m, dtype=np.float64)) / (far_m - near_m), 0.0, 1.0)
    beta = b * b * (3 - 2 * b)
    n_lead = _frames_at(fps, lead_frames)
    if n_lead > 0:
        beta = maximum_filter1d_nearest(beta, size=2 * n_lead + 1, axis=0)
    return beta


def _frames_at(fps: float, frames_at_30: int) -> int:
    """A span given in frames at 30 fps, in frames at `fps` (the same duration)."""
    return max(int(round(frames_at_30 * fps / 30.0)), 1 if frames_at_30 > 0 else 0)


def _drop_short(mask: np.ndarray, min_len: int) -> np.ndarray:
    """Remove True runs and then False runs shorter than min_len."""
    out = mask.copy()
    for a, b in _segments(out):
        if b - a < min_len:
            out[a:b] = False
    for a, b in _segments(~out):
        if b - a < min_len and a > 0 and b < len(out):
            out[a:b] = True
    return out


def pelvis_torso_frames(clip: HOIClip) -> tuple[np.ndarray, np.ndarray]:
    """(T, 4) wxyz orientations of the human pelvis and torso frames (x fwd, y left, z up)."""
    lhip, rhip = clip.role_pos_w("left_hip"), clip.role_pos_w("right_hip")
    lsho, rsho = clip.role_pos_w("left_shoulder"), clip.role_pos_w("right_shoulder")
    hip_mid, sho_mid = 0.5 * (lhip + rhip), 0.5 * (lsho + rsho)
    spine = clip.role_pos_w("spine") if clip.has_role("spine") else sho_mid
    pelvis_up = spine - hip_mid
    pelvis_left = lhip - rhip
    pelvis_rot = frame_from_axes(np.cross(pelvis_left, pelvis_up), pelvis_up)
    neck = clip.role_pos_w("neck") if clip.has_role("neck") else sho_mid
    torso_up = neck - hip_mid
    torso_left = lsho - rsho
    torso_rot = frame_from_axes(np.cross(torso_left, torso_up), torso_up)
    return mat_to_quat(pelvis_rot), mat_to_quat(torso_rot)


def _foot_targets(
    clip: HOIClip, s: float, origin_xy: np.ndarray, cfg: RetargetConfig, sole_offset_m: float
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    fps = clip.fps
    positions, orientations, weights = {}, {}, {}
    stance_all = np.zeros((clip.num_frames, 2), dtype=bool)
    feet = []
    for k, side in enumerate(SIDES):
        ankle, toe = clip.role_pos_w(f"{side}_ankle"), clip.role_pos_w(f"{side}_toe")
        clearance = np.minimum(
            ankle[:, 2] - np.percentile(ankle[:, 2], 5), toe[:, 2] - np.percentile(toe[:, 2], 5)
        )
        clearance = np.maximum(clearance, 0.0)
        center = 0.5 * (ankle + toe)
        speed = np.linalg.norm(np.gradient(center[:, :2], axis=0), axis=1) * fps
        stance = (clearance < cfg.stance_height_m) & (speed < cfg.stance_speed_mps)
        stance = _drop_short(stance, _frames_at(fps, 3))
        stance_all[:, k] = stance
        feet.append((side, ankle, toe, clearance, center, stance))
    for k, (side, ankle, toe, clearance, center, stance) in enumerate(feet):
        xy = origin_xy + s * (center[:, :2] - origin_xy)
        fwd = toe[:, :2] - ankle[:, :2]
        yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
        z = s * clearance
        lock_w = np.zeros(clip.num_frames)
        locked_xy = xy.copy()
        locked_yaw = yaw.copy()
        n_blend = _frames_at(fps, max(cfg.stance_blend_frames, 0))
        for a, b in _segments(stance):
            mid_xy = np.median(xy[a:b], axis=0)
            mid_yaw = float(np.median(yaw[a:b]))
            lo, hi = max(0, a - n_blend), min(clip.num_frames, b + n_blend)
            for t in range(lo, hi):
                w = 1.0 if a <= t < b else 1.0 - (a - t if t < a else t - b + 1) / (n_blend + 1)
                if w > lock_w[t]:
                    lock_w[t] = w
                    locked_xy[t] = mid_xy
                    locked_yaw[t] = mid_yaw
            z[a:b] = 0.0
        xy = lock_w[:, None] * locked_xy + (1 - lock_w[:, None]) * xy
        yaw = lock_w * locked_yaw + (1 - lock_w) * yaw
        # The swing floor only where the other foot stands: it never makes both float.
        floor = _swing_floor(stance, cfg.swing_clearance_m, _frames_at(fps, 2))
        z = np.maximum(z, np.where(stance_all[:, 1 - k], floor, 0.0))
        weights[f"{side}_foot"] = np.ones(clip.num_frames)
        positions[f"{side}_foot"] = np.column_stack([xy, z + sole_offset_m])
        orientations[f"{side}_foot"] = quat_from_yaw(yaw)
    return positions, orientations, weights, stance_all


def _swing_floor(stance: np.ndarray, clearance_m: float, rise_frames: int) -> np.ndarray:
    """(T,) the lowest sole height of a foot out of stance: `clearance_m`, reached over
    `rise_frames` after lift-off and left over as many before touch-down (0 in stance,
    and everywhere for a foot that is never in stance). A foot leaves the floor before it
    travels instead of skimming it. Applied only in frames where the other foot is in
    stance."""
    t_count = len(stance)
    if not stance.any() or clearance_m <= 0:
        return np.zeros(t_count)
    gap = _frames_to(stance)  # frames to the nearest stance frame
    return clearance_m * np.clip(gap / max(rise_frames, 1), 0.0, 1.0)


def _object_map(
    clip: HOIClip,
    s: float,
    origin_xy: np.ndarray,
    cfg: RetargetConfig,
    shape: ConvexShape,
    recorded_shape: ConvexShape | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(object_pos_w (T, 3), object_quat_w (T, 4), handled (T,)) in the robot's world.

    `shape` is the object the robot holds; when it is a scaled copy of `recorded_shape`,
    it is moved away from (or towards) the pelvis by as much as its side facing the
    pelvis grew (or shrank), so that the body keeps its distance to the object."""
    obj = clip.object
    pos, quat = obj.pos_w, obj.quat_wxyz
    rot = quat_to_mat(quat)
    verts_o = shape.triangles.reshape(-1, 3)
    lowest = pos[:, 2] + (rot[:, 2, :] @ verts_o.T).min(axis=1)  # (the z row alone)
    lift = np.maximum(lowest, 0.0)
    speed = np.linalg.norm(np.gradient(pos, axis=0), axis=1) * clip.fps
    handled = (speed > cfg.object_moving_speed_mps) | (lift > cfg.object_lifted_m)
    handled = _drop_short(handled, _frames_at(clip.fps, 3))
    pelvis_xy = clip.role_pos_w("pelvis")[:, :2]
    offset = (1.0 - s) * (pos[:, :2] - pelvis_xy)
    if recorded_shape is not None and recorded_shape is not shape:
        away = pos[:, :2] - pelvis_xy
        away /= np.maximum(np.linalg.norm(away, axis=1, keepdims=True), 1e-9)
        rec_w = rot[:, :2, :] @ recorded_shape.triangles.reshape(-1, 3).T  # (T, 2, V)
        verts_w = rot[:, :2, :] @ verts_o.T  # (T, 2, V)
        toward_new = np.max(-np.einsum("td,tdv->tv", away, verts_w), axis=1)
        toward_rec = np.max(-np.einsum("td,tdv->tv", away, rec_w), axis=1)
        offset = offset + (toward_new - toward_rec)[:, None] * away
    held = np.zeros_like(offset)
    segs = _segments(handled)
    if segs:
        frames = np.arange(clip.num_frames)
        inside = np.zeros(clip.num_frames, dtype=bool)
        for a, b in segs:
            inside[a:b] = True
        held[inside] = offset[inside]
        known = frames[inside]
        for d in range(2):
            held[~inside, d] = np.interp(frames[~inside], known, offset[inside, d])
        held = gaussian_filter1d_nearest(held, sigma=max(1.0, clip.fps / 15), axis=0)
    out = np.empty_like(pos)
    out[:, :2] = origin_xy + s * (pos[:, :2] - origin_xy) + held
    out[:, 2] = pos[:, 2] - (1.0 - s) * lift
    return out, quat.copy(), handled


def _hand_targets(
    clip: HOIClip,
    s: float,
    origin_xy: np.ndarray,
    cfg: RetargetConfig,
    shape: ConvexShape | None,
    obj_pos_r: np.ndarray | None,
    obj_quat_r: np.ndarray | None,
    hand_radius_m: float,
    recorded_shape: ConvexShape | None = None,
    scale_base_o: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray | None]:
    """Targets 'wrist', 'hand_a' (capsule start) and 'hand_b' (capsule end) per side.

    How much a hand is in contact comes from the human's whole hand (its nearest joint:
    wrist, hand or finger) against the object as recorded (`recorded_shape`), so that it
    depends neither on where the wrist joint sits in a subject's hand nor on a scaled
    object. The surface targets lie on `shape` (the object the robot holds), nearest the
    human's wrist and hand joints; for a scaled object those are first scaled with it
    about `scale_base_o` (a hand on a side stays on that side)."""
    out: dict[str, np.ndarray] = {}
    t = clip.num_frames
    beta = np.zeros((t, 2))
    dist = None
    if shape is not None:
        recorded = shape if recorded_shape is None else recorded_shape
        dist = human_hand_object_distance(clip, recorded)
    for side in SIDES:
        wrist = clip.role_pos_w(f"{side}_wrist")
        elbow = clip.role_pos_w(f"{side}_elbow")
        hand = (
            clip.role_pos_w(f"{side}_hand")
            if clip.has_role(f"{side}_hand")
            else wrist + 0.4 * (wrist - elbow)
        )
        out[f"{side}_wrist"] = _scale_points(wrist, s, origin_xy)
        out[f"{side}_hand_free"] = _scale_points(hand, s, origin_xy)
        if shape is None:
            continue
        obj = clip.object
        inv = quat_conj(obj.quat_wxyz)
        wrist_o = quat_apply(inv, wrist - obj.pos_w)
        hand_o = quat_apply(inv, hand - obj.pos_w)
        if scale_base_o is not None:
            wrist_o = scale_base_o + cfg.object_scale * (wrist_o - scale_base_o)
            hand_o = scale_base_o + cfg.object_scale * (hand_o - scale_base_o)
        sw, _, nw = shape.closest_points(wrist_o)
        sh, _, nh = shape.closest_points(hand_o)
        off = hand_radius_m + cfg.hand_surface_margin_m
        a_o = sw + nw * off
        b_o = sh + nh * off
        out[f"{side}_hand_a"] = obj_pos_r + quat_apply(obj_quat_r, a_o)
        out[f"{side}_hand_b"] = obj_pos_r + quat_apply(obj_quat_r, b_o)
    if dist is not None:
        beta = contact_blend(
            dist, cfg.contact_near_m, cfg.contact_far_m, clip.fps, cfg.contact_lead_frames
        )
    return out, beta, dist


def build_targets(
    clip: HOIClip,
    cfg: RetargetConfig,
    *,
    robot_height_m: float,
    sole_offset_m: float,
    hand_radius_m: float,
) -> Targets:
    s = human_scale(clip, robot_height_m, cfg)
    origin_xy = clip.role_pos_w("pelvis")[0, :2].copy()
    t = clip.num_frames
    positions: dict[str, np.ndarray] = {}
    weights: dict[str, np.ndarray] = {}
    orientations: dict[str, np.ndarray] = {}

    pelvis_q, torso_q = pelvis_torso_frames(clip)
    orientations["pelvis"] = pelvis_q
    orientations["torso"] = torso_q
    for side in SIDES:
        for role in ("hip", "knee", "shoulder", "elbow"):
            positions[f"{side}_{role}"] = _scale_points(
                clip.role_pos_w(f"{side}_{role}"), s, origin_xy
            )
            weights[f"{side}_{role}"] = np.ones(t)

    foot_pos, foot_ori, foot_w, stance = _foot_targets(clip, s, origin_xy, cfg, sole_offset_m)
    positions.update(foot_pos)
    orientations.update(foot_ori)
    weights.update(foot_w)

    shape = recorded = obj_pos = obj_quat = base = None
    handled = np.zeros(t, dtype=bool)
    obj = clip.object
    if obj is not None and obj.has_mesh:
        recorded = hull(obj.mesh_vertices)
        shape = recorded
        if cfg.object_scale != 1.0:
            base = object_scale_base(obj)
            shape = hull(scale_object(clip, cfg.object_scale).object.mesh_vertices)
        obj_pos, obj_quat, handled = _object_map(clip, s, origin_xy, cfg, shape, recorded)
    hands, beta, dist = _hand_targets(
        clip, s, origin_xy, cfg, shape, obj_pos, obj_quat, hand_radius_m, recorded, base
    )
    for k, side in enumerate(SIDES):
        positions[f"{side}_wrist"] = hands[f"{side}_wrist"]
        weights[f"{side}_wrist"] = 1.0 - beta[:, k]
        free_b = hands[f"{side}_hand_free"]
        if shape is not None:
            positions[f"{side}_hand_a"] = hands[f"{side}_hand_a"]
            weights[f"{side}_hand_a"] = beta[:, k]
            bk = beta[:, k, None]
            positions[f"{side}_hand_b"] = bk * hands[f"{side}_hand_b"] + (1 - bk) * free_b
            weights[f"{side}_hand_b"] = np.ones(t)
            # Scaled elbows may fall inside the real-size object: let go of them in contact.
            weights[f"{side}_elbow"] = 1.0 - 0.8 * beta[:, k]
        else:
            positions[f"{side}_hand_b"] = free_b
            weights[f"{side}_hand_b"] = np.ones(t)
    return Targets(
        scale=s,
        origin_xy=origin_xy,
        positions=positions,
        position_weights=weights,
        orientations=orientations,
        object_pos_w=obj_pos,
        object_quat_w=obj_quat,
        hand_contact_weight=beta,
        human_wrist_dist_m=dist,
        stance=stance,
        handled=handled,
    )
