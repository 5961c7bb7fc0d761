"""The human's hands against the object: which joints make a hand, and how far each hand
is from the object's surface (the contact the retargeter keeps and the report checks)."""

from __future__ import annotations

import numpy as np

from hoidata.clip import HOIClip
from hoidata.errors import ClipError
from hoidata.geometry import ConvexShape
from hoidata.rotations import quat_apply, quat_conj
from retarget.cache import convex_shape

SIDES: tuple[str, str] = ("left", "right")
#: A human hand is on the object when one of its joints (wrist, hand, finger joints) is
#: within this of the object's surface, inside included.
HUMAN_HAND_CONTACT_M = 0.02

#: Finger words in joint names (SMPL-H: L_Index1, R_Thumb3, ...).
_FINGER_WORDS = ("index", "middle", "ring", "pinky", "little", "thumb", "finger")
_SIDE_PREFIXES = {"left": ("l_", "left"), "right": ("r_", "right")}


def hand_joint_indices(clip: HOIClip, side: str) -> list[int]:
    """Indices of the joints that make a human hand: the `<side>_wrist` and `<side>_hand`
    roles and every joint of that side named after a finger (SMPL-H's L_Index1 ...)."""
    out = [clip.joint_index(clip.roles[f"{side}_{r}"]) for r in ("wrist", "hand")
           if clip.has_role(f"{side}_{r}")]  # fmt: skip
    for k, name in enumerate(clip.joint_names):
        low = name.lower()
        if any(w in low for w in _FINGER_WORDS) and low.startswith(_SIDE_PREFIXES[side]):
            out.append(k)
    return sorted(set(out))


def human_hand_object_distance(clip: HOIClip, shape: ConvexShape | None = None) -> np.ndarray:
    """(T, 2) signed distance (metres, < 0 inside) of the human's left and right hand to
    the surface of the object's convex hull: per hand and frame, the smallest over its
    joints (`hand_joint_indices`: wrist, hand, fingers). A hand is on the object when this
    is <= HUMAN_HAND_CONTACT_M. `shape`: the object's hull, if already built."""
    obj = clip.object
    if obj is None or not obj.has_mesh:
        raise ClipError(
            "expected a clip with an object and its mesh to measure the hands' distance to it",
            path=clip.source or None,
            field="objects",
        )
    shape = convex_shape(obj.mesh_vertices) if shape is None else shape
    inv = quat_conj(obj.quat_wxyz)[:, None, :]
    out = np.empty((clip.num_frames, 2))
    for k, side in enumerate(SIDES):
        pts_w = clip.joint_pos_w[:, hand_joint_indices(clip, side)]
        pts_o = quat_apply(inv, pts_w - obj.pos_w[:, None, :])
        out[:, k] = shape.signed_distance(pts_o).min(axis=1)
    return out
