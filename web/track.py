"""A track: one motion file with everything a frame update needs precomputed by numpy.

`build_track` computes the world pose of every visual geom in every frame (the motion's
`body_pos_w` / `body_quat_w` composed with the geom's pose in its body), the per-geom
contact flags, the object's pose and speed and the skeleton's bones, so a frame update is
array indexing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from hoidata.motion import RobotMotion
from hoidata.rotations import quat_apply, quat_mul, quat_normalize
from web.geoms import VisualGeom
from web.skeleton import skeleton_bones


def geom_world_poses(
    body_pos_w: np.ndarray,
    body_quat_w: np.ndarray,
    body_index: np.ndarray,
    local_pos: np.ndarray,
    local_quat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """World poses of geoms, all frames at once: p = p_b + q_b * p_g, q = q_b * q_g.

    body_pos_w (T, B, 3), body_quat_w (T, B, 4) wxyz, body_index (G,) the body of each
    geom, local_pos (G, 3), local_quat (G, 4). Returns float32 (T, G, 3), (T, G, 4).
    """
    qb = quat_normalize(body_quat_w[:, body_index])
    pos = body_pos_w[:, body_index] + quat_apply(qb, local_pos[None])
    quat = quat_normalize(quat_mul(qb, local_quat[None]))
    return pos.astype(np.float32), quat.astype(np.float32)


@dataclasses.dataclass
class TrackData:
    """One motion file, with everything a frame update needs precomputed."""

    label: str
    path: Path | None
    motion: RobotMotion
    fps: float
    num_frames: int
    geom_visible: np.ndarray
    """(G,) bool: the geom's body is in the motion."""
    geom_pos: np.ndarray
    """(T, G, 3) float32 world positions of the visual geoms."""
    geom_quat: np.ndarray
    """(T, G, 4) float32 world orientations, wxyz."""
    geom_contact: np.ndarray | None
    """(T, G) bool: the geom's body touches the object, or None (no labels)."""
    contact_source: str
    pelvis_pos: np.ndarray
    """(T, 3) root position (for the follow camera)."""
    object_pos: np.ndarray | None
    object_quat: np.ndarray | None
    object_speed: np.ndarray | None
    """(T,) m/s, finite differences."""
    human: np.ndarray | None
    """(T, J, 3) float32 source skeleton joints."""
    bones: np.ndarray
    """(E, 2) joint pairs."""
    commands: dict[str, np.ndarray] | None = None
    quality: dict[str, Any] | None = None
    notes: tuple[str, ...] = ()
    """Problems with sidecars (unreadable files), for the GUI."""
    geoms: tuple[VisualGeom, ...] = ()
    """The visual geoms the poses are of."""

    def frame_at_time(self, t_s: float) -> int:
        return int(np.clip(round(t_s * self.fps), 0, self.num_frames - 1))

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps


def _contact_flags(
    motion: RobotMotion, geoms: tuple[VisualGeom, ...], contacts: dict[str, Any]
) -> np.ndarray:
    """(T, G) per-geom flags at the motion's frames from labels at their own rate."""
    labels = contacts["body_object_contact"]
    fps_c = float(contacts["fps"])
    t = motion.num_frames
    if not np.isfinite(fps_c) or fps_c <= 0:
        fps_c = motion.fps * labels.shape[0] / max(t, 1)
    kc = np.clip(np.rint(np.arange(t) / motion.fps * fps_c).astype(np.int64), 0, len(labels) - 1)
    col = {n: i for i, n in enumerate(contacts["body_names"])}
    out = np.zeros((t, len(geoms)), dtype=bool)
    for g, geom in enumerate(geoms):
        i = col.get(geom.body)
        if i is not None:
            out[:, g] = labels[kc, i]
    return out


def build_track(
    motion: RobotMotion,
    geoms: tuple[VisualGeom, ...],
    *,
    label: str = "",
    path: Path | None = None,
    contacts: dict[str, Any] | None = None,
    contacts_name: str = "",
    commands: dict[str, np.ndarray] | None = None,
    quality: dict[str, Any] | None = None,
    notes: tuple[str, ...] = (),
) -> TrackData:
    """Precompute a motion for display (vectorized over all frames)."""
    body_idx = {n: i for i, n in enumerate(motion.body_names)}
    visible = np.array([g.body in body_idx for g in geoms], dtype=bool)
    index = np.array([body_idx.get(g.body, 0) for g in geoms], dtype=np.int64)
    if geoms:
        local_pos = np.stack([g.pos for g in geoms])
        local_quat = np.stack([g.quat for g in geoms])
        pos, quat = geom_world_poses(
            motion.body_pos_w, motion.body_quat_w, index, local_pos, local_quat
        )
    else:  # no robot to draw (a preview for the plots)
        pos = np.zeros((motion.num_frames, 0, 3), np.float32)
        quat = np.zeros((motion.num_frames, 0, 4), np.float32)
    geom_contact = None
    source = "none (no contact labels)"
    if contacts is not None:
        geom_contact = _contact_flags(motion, geoms, contacts)
        source = contacts_name or "contacts file"
    elif "hand_contact_weight" in motion.extras:
        w = np.asarray(motion.extras["hand_contact_weight"], dtype=np.float64)
        if w.shape == (motion.num_frames, 2):
            geom_contact = np.zeros((motion.num_frames, len(geoms)), dtype=bool)
            for g, geom in enumerate(geoms):
                for side, col in (("left", 0), ("right", 1)):
                    if geom.body.startswith(side) and "wrist" in geom.body:
                        geom_contact[:, g] = w[:, col] >= 0.5
            source = "motion extra/hand_contact_weight >= 0.5 (no contacts file)"
    obj_pos = obj_quat = obj_speed = None
    if motion.has_object:
        obj_pos = motion.object_pos_w.astype(np.float64)
        obj_quat = quat_normalize(motion.object_quat_w)
        if motion.num_frames > 1:
            obj_speed = np.linalg.norm(np.gradient(obj_pos, 1.0 / motion.fps, axis=0), axis=-1)
        else:
            obj_speed = np.zeros(1)
    human = None
    bones = np.zeros((0, 2), dtype=np.int64)
    if motion.human_joint_pos_w is not None and len(motion.human_joint_names):
        human = motion.human_joint_pos_w.astype(np.float32)
        bones = skeleton_bones(motion.human_joint_names, motion.human_joint_pos_w[0])
    return TrackData(
        label=label or (path.name if path else "motion"),
        path=path,
        motion=motion,
        fps=float(motion.fps),
        num_frames=motion.num_frames,
        geom_visible=visible,
        geom_pos=pos,
        geom_quat=quat,
        geom_contact=geom_contact,
        contact_source=source,
        pelvis_pos=motion.root_pos_w.astype(np.float64),
        object_pos=obj_pos,
        object_quat=obj_quat,
        object_speed=obj_speed,
        human=human,
        bones=bones,
        commands=commands,
        quality=quality,
        notes=notes,
        geoms=geoms,
    )
