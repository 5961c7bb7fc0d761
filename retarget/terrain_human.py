"""A clip recorded on terrain (`--terrain FILE --config.terrain-frame human`): the terrain
is in the human's world, and the human already stands on it.

The retargeter's own ground model is the floor z = 0: the feet's stance is found by their
height above their resting height, the sole's target is its clearance scaled, and
`retarget.terrain.lift_targets` lifts a flat-ground clip onto a terrain in the robot's
world. A clip recorded on stairs or boxes breaks the first of these (a foot standing on a
step reads as airborne, the issue's climbing clip: feet "airborne" 76 % of the time). So
such a clip is first brought to flat ground, in the human's world (`flatten_clip`), by the
inverse of the lift's model, and then retargeted like a flat clip onto the terrain scaled
into the robot's world (`Terrain.scaled`, by the human's scale about the same ground
point, so the scaled body stands on the scaled terrain):

1. Feet: a foot is in stance where it is within `stance_height_m` of the terrain under it
   (the highest surface under its ankle, toe and their midpoint, against its own resting
   height over the terrain, as on flat ground) and slower than `stance_speed_mps`. Its
   support height is the median terrain height under it over each stance, linear across a
   swing (the terrain under it where it never stands). The ankle and toe joints come down
   by their foot's support height.
2. Body: every other joint comes down by the mean of the two feet's support heights,
   smoothed with sigma `BODY_SIGMA_S` (the lift's body model), the knees by the mean of that
   and their foot's.
3. Object: while it rests (slower than `REST_SPEED_MPS` for `REST_MIN_S`), by the terrain's
   height under its lowest points (an object standing on a step comes down to the floor);
   while it moves, by the body's; ramped over `OBJECT_RAMP_S` after it starts and before
   it stops. A hand within `HAND_NEAR_M` of the object comes down with the object (its
   wrist, hand and finger joints; the elbow half way), so the hands' distances to the
   object, what the contact detection reads, are the recorded ones.

4. Hands on the terrain: after the lift, where the recorded hand touches the terrain,
   the robot's hand target is laid on the scaled terrain (`hands_on_terrain`).

The motion file keeps the recorded human joints (`human_joint_pos_w`); the terrain written
beside it is the scaled one the robot stands on.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hoidata.clip import HOIClip
from hoidata.filters import gaussian_filter1d_nearest
from hoidata.rotations import quat_to_mat
from hoidata.terrain import Terrain
from retarget.config import RetargetConfig
from retarget.hands import HUMAN_HAND_CONTACT_M, hand_joint_indices, human_hand_object_distance
from retarget.targets import (
    SIDES,
    Targets,
    _drop_short,
    _frames_at,
    _frames_to,
    _segments,
    contact_blend,
)
from retarget.terrain import BODY_SIGMA_S, OBJECT_RAMP_S, _piecewise, _smoothstep

#: An object rests where its centre is slower than this (m/s) ...
REST_SPEED_MPS = 0.05
#: ... for at least this long (s).
REST_MIN_S = 0.3
#: A hand this close to the object (its nearest joint to the object's hull, m) moves
#: with the object's offset instead of the body's.
HAND_NEAR_M = 0.10


def support_heights(clip: HOIClip, terrain: Terrain, cfg: RetargetConfig) -> np.ndarray:
    """(T, 2) each foot's support height over the floor in the human's world (step 1)."""
    t_count, fps = clip.num_frames, clip.fps
    out = np.zeros((t_count, 2))
    for k, side in enumerate(SIDES):
        ankle, toe = clip.role_pos_w(f"{side}_ankle"), clip.role_pos_w(f"{side}_toe")
        center = 0.5 * (ankle + toe)
        under = np.max(
            [terrain.height_at(p[:, :2]) for p in (ankle, toe, center)], axis=0
        )  # (T,) the highest surface under the foot
        rel = np.minimum(ankle[:, 2], toe[:, 2]) - under
        clearance = np.maximum(rel - np.percentile(rel, 5), 0.0)
        speed = np.linalg.norm(np.gradient(center[:, :2], axis=0), axis=1) * fps
        stance = (clearance < cfg.stance_height_m) & (speed < cfg.stance_speed_mps)
        stance = _drop_short(stance, _frames_at(fps, 3))
        segs = _segments(stance)
        if segs:
            out[:, k] = _piecewise(segs, [float(np.median(under[a:b])) for a, b in segs], t_count)
        else:
            out[:, k] = gaussian_filter1d_nearest(under, sigma=2.0)
    return out


def _ramp(active: np.ndarray, frames: float) -> np.ndarray:
    """(T,) 1 inside `active` frames, falling smoothly to 0 over `frames` outside."""
    if not active.any():
        return np.zeros(len(active))
    return 1.0 - _smoothstep(_frames_to(active) / max(frames, 1.0))


def _object_offset(clip: HOIClip, terrain: Terrain, body: np.ndarray) -> np.ndarray | None:
    """(T,) how far the object comes down (step 3); None without an object."""
    obj = clip.object
    if obj is None:
        return None
    fps, t_count = clip.fps, clip.num_frames
    speed = np.linalg.norm(np.gradient(obj.pos_w, axis=0), axis=1) * fps
    rest = _drop_short(speed < REST_SPEED_MPS, max(int(round(REST_MIN_S * fps)), 1))
    if obj.mesh_vertices is not None:
        rot = quat_to_mat(obj.quat_wxyz)
        verts = obj.pos_w[:, None, :] + np.einsum("tij,vj->tvi", rot, obj.mesh_vertices)
        low = verts[..., 2] < verts[..., 2].min(axis=1, keepdims=True) + 0.01
        under = np.array(
            [terrain.height_at(v[m, :2]).max() for v, m in zip(verts, low, strict=True)]
        )
    else:
        under = terrain.height_at(obj.pos_w[:, :2])
    segs = _segments(rest)
    if not segs:
        return body.copy()
    resting = _piecewise(segs, [float(np.median(under[a:b])) for a, b in segs], t_count)
    w = _ramp(rest, OBJECT_RAMP_S * fps)
    return w * resting + (1 - w) * body


def flatten_clip(clip: HOIClip, terrain: Terrain, cfg: RetargetConfig) -> HOIClip:
    """The clip brought to flat ground (module doc), in the human's world."""
    fps = clip.fps
    support = support_heights(clip, terrain, cfg)
    body = gaussian_filter1d_nearest(support.mean(axis=1), sigma=max(BODY_SIGMA_S * fps, 1.0))
    off = np.tile(body[:, None], (1, len(clip.joint_names)))  # (T, J)
    obj_off = _object_offset(clip, terrain, body)
    for k, side in enumerate(SIDES):
        for role in ("ankle", "toe"):
            off[:, clip.joint_index(clip.roles[f"{side}_{role}"])] = support[:, k]
        off[:, clip.joint_index(clip.roles[f"{side}_knee"])] = 0.5 * (body + support[:, k])
    if obj_off is not None and clip.object.has_mesh:
        near = human_hand_object_distance(clip) < HAND_NEAR_M  # (T, 2), recorded
        for k, side in enumerate(SIDES):
            beta = _ramp(near[:, k], 0.25 * fps)
            hand = beta * obj_off + (1 - beta) * body
            off[:, hand_joint_indices(clip, side)] = hand[:, None]
            elbow = clip.joint_index(clip.roles[f"{side}_elbow"])
            off[:, elbow] = 0.5 * (hand + body)
    pos = clip.joint_pos_w.copy()
    pos[..., 2] -= off
    objects = clip.objects
    if obj_off is not None:
        first = clip.objects[0]
        moved = first.pos_w.copy()
        moved[:, 2] -= obj_off
        objects = (dataclasses.replace(first, pos_w=moved), *clip.objects[1:])
    return clip.replace(joint_pos_w=pos, objects=objects)


def human_hand_terrain_distance(clip: HOIClip, terrain: Terrain) -> np.ndarray:
    """(T, 2) signed distance (m, < 0 inside) of the human's left and right hand to the
    terrain in the clip's own world: per hand and frame, the smallest over its joints
    (`hand_joint_indices`), as `human_hand_object_distance` does for the object."""
    out = np.empty((clip.num_frames, 2))
    for k, side in enumerate(SIDES):
        pts = clip.joint_pos_w[:, hand_joint_indices(clip, side)]  # (T, H, 3)
        dist, _ = terrain.closest(pts.reshape(-1, 3))
        out[:, k] = dist.reshape(pts.shape[:2]).min(axis=1)
    return out


#: A human hand this close to the terrain (its nearest joint, m; inside counts) is on it:
#: the robot's hand is laid on the scaled terrain's surface (the report's contact
#: threshold, `retarget.hands.HUMAN_HAND_CONTACT_M`) ...
TERRAIN_HAND_NEAR_M = HUMAN_HAND_CONTACT_M
#: ... and beyond this it follows the scaled human hand alone (smoothstep between). Tighter
#: than the object's band (`RetargetConfig.contact_far_m`, 10 cm): a hand passing a few
#: centimetres over a step is not reaching for it.
TERRAIN_HAND_FAR_M = 0.05


def hands_on_terrain(
    targets: Targets,
    terrain: Terrain,
    human_dist_m: np.ndarray,
    cfg: RetargetConfig,
    fps: float,
    hand_radius_m: float,
) -> Targets:
    """The hands' targets laid on the terrain where the human's hands touch it.

    `terrain` is the robot's (scaled) terrain, `human_dist_m` (T, 2) the human's hands'
    distances to the terrain in the clip's own world (`human_hand_terrain_distance`). Per
    hand, a blend b in [0, 1] (1 within `TERRAIN_HAND_NEAR_M`, 0 beyond
    `TERRAIN_HAND_FAR_M`, leading and lagging by `cfg.contact_lead_frames` as the object's
    does; a hand on the object is the object's first) moves the hand's capsule end target
    ('<side>_hand_b') onto the terrain's nearest surface, one capsule radius plus
    `cfg.hand_surface_margin_m` off it along the surface normal. The blends are kept in
    `Targets.hand_terrain_weight`, and the solver weighs the target as the object's
    contact (`BatchWeights.hands_contact` at b = 1)."""
    beta = contact_blend(
        human_dist_m, TERRAIN_HAND_NEAR_M, TERRAIN_HAND_FAR_M, fps, cfg.contact_lead_frames
    )
    beta = beta * (1.0 - targets.hand_contact_weight)
    pos = dict(targets.positions)
    off = hand_radius_m + cfg.hand_surface_margin_m
    for k, side in enumerate(SIDES):
        name = f"{side}_hand_b"
        if not beta[:, k].any():
            continue
        p = pos[name]
        dist, normal = terrain.closest(p)
        dist = np.where(np.isfinite(dist), dist, off)  # (no piece at all: stays)
        on = p + (off - dist)[:, None] * normal
        pos[name] = p + beta[:, k, None] * (on - p)
    return dataclasses.replace(targets, positions=pos, hand_terrain_weight=beta)
