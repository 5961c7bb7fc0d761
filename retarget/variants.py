"""Variants of a human-object clip for robustness checks: the same interaction mirrored,
performed by a taller or shorter subject, with the object's track offset, or slower.

Each function returns a new, validated `HOIClip` (the mesh stays attached); none of them
tunes anything to a clip. The box-scale variants are not clip edits but a retargeting
setting (`RetargetConfig.object_scale`): the human's clip stays as recorded and the
robot holds a scaled copy of the object. Used by tests/test_robustness.py and by
bench/retarget.py to build its batch.
"""

from __future__ import annotations

import re

import numpy as np

from hoidata.clip import HOIClip, ObjectTrack
from hoidata.geometry import ConvexShape
from hoidata.resample import quat_continuous
from hoidata.rotations import mat_to_quat, quat_slerp, quat_to_mat

_SIDE_PATTERNS: tuple[tuple[str, str], ...] = (
    (r"^L_", "R_"),
    (r"^R_", "L_"),
    (r"^left", "right"),
    (r"^right", "left"),
    (r"^Left", "Right"),
    (r"^Right", "Left"),
)


def mirror_name(name: str) -> str:
    """The joint name of the other side ('L_Wrist' <-> 'R_Wrist', 'left_x' <-> 'right_x');
    unchanged for joints on the midline."""
    for pattern, repl in _SIDE_PATTERNS:
        if re.match(pattern, name):
            return re.sub(pattern, repl, name, count=1)
    return name


def _ground_origin(clip: HOIClip) -> np.ndarray:
    p = clip.role_pos_w("pelvis")[0]
    return np.array([p[0], p[1], 0.0])


def _object_lowest_z(obj: ObjectTrack) -> np.ndarray:
    """(T,) height of the object's lowest hull point in each frame."""
    verts = ConvexShape.from_vertices(obj.mesh_vertices).triangles.reshape(-1, 3)
    return obj.pos_w[:, 2] + (quat_to_mat(obj.quat_wxyz) @ verts.T)[:, 2, :].min(axis=1)


def mirrored(clip: HOIClip) -> HOIClip:
    """The mirror image: every position reflected in the subject's sagittal plane (the
    vertical plane through the first frame's pelvis, normal to its hips' axis), the left
    and right joints' labels swapped (so that 'L_Wrist' is again the left wrist of the
    mirrored body), and the object and its mesh reflected (faces re-wound outward)."""
    left = clip.role_pos_w("left_hip")[0] - clip.role_pos_w("right_hip")[0]
    n = np.array([left[0], left[1], 0.0])
    n /= np.linalg.norm(n)
    c = clip.role_pos_w("pelvis")[0]
    reflect = np.eye(3) - 2.0 * np.outer(n, n)

    def mirror_points(p: np.ndarray) -> np.ndarray:
        return p - 2.0 * ((p - c) @ n)[..., None] * n

    joints = mirror_points(clip.joint_pos_w)
    index = {name: k for k, name in enumerate(clip.joint_names)}
    swap = [index.get(mirror_name(name), k) for k, name in enumerate(clip.joint_names)]
    joints = joints[:, swap]
    objects = []
    for obj in clip.objects:
        # World points R v + p map to reflect (R v + p): a proper rotation reflect R M0 of
        # the mesh reflected in its own frame by M0 = diag(1, -1, 1).
        m0 = np.diag([1.0, -1.0, 1.0])
        rot = reflect @ quat_to_mat(obj.quat_wxyz) @ m0
        verts = None if obj.mesh_vertices is None else obj.mesh_vertices @ m0
        faces = None if obj.mesh_faces is None else obj.mesh_faces[:, [0, 2, 1]].copy()
        objects.append(
            ObjectTrack(
                name=obj.name,
                pos_w=mirror_points(obj.pos_w),
                quat_wxyz=mat_to_quat(rot),
                mesh_vertices=verts,
                mesh_faces=faces,
                mesh_path=obj.mesh_path,
            )
        )
    return clip.replace(
        name=f"{clip.name}_mirror", joint_pos_w=np.ascontiguousarray(joints), objects=tuple(objects)
    )


def rescaled_subject(clip: HOIClip, factor: float) -> HOIClip:
    """A subject `factor` times as tall doing the same thing with the same object: the
    skeleton scaled about the first frame's pelvis ground point, the subject height with
    it; the object keeps its size and follows the body (its horizontal position scaled
    about the same point, its lowest point's height above the floor scaled), so that the
    hands of a taller subject hold it wider apart than it is, as a real subject of other
    proportions would in the data."""
    o = _ground_origin(clip)
    joints = o + factor * (clip.joint_pos_w - o)
    objects = []
    for obj in clip.objects:
        pos = obj.pos_w.copy()
        pos[:, :2] = o[:2] + factor * (pos[:, :2] - o[:2])
        if obj.mesh_vertices is not None:
            lift = np.maximum(_object_lowest_z(obj), 0.0)
            pos[:, 2] += (factor - 1.0) * lift
        objects.append(ObjectTrack(obj.name, pos, obj.quat_wxyz.copy(), obj.mesh_vertices,
                                   obj.mesh_faces, obj.mesh_path))  # fmt: skip
    height = None if clip.subject_height_m is None else clip.subject_height_m * factor
    tag = f"{'taller' if factor > 1 else 'shorter'}{round(abs(factor - 1) * 100)}"
    return clip.replace(
        name=f"{clip.name}_{tag}",
        joint_pos_w=joints,
        objects=tuple(objects),
        subject_height_m=height,
    )


def offset_object(clip: HOIClip, offset_m: tuple[float, float, float]) -> HOIClip:
    """The object's whole track shifted by `offset_m` (world frame), the human unchanged:
    a calibration error between the body and object capture."""
    d = np.asarray(offset_m, dtype=np.float64)
    objects = tuple(
        ObjectTrack(
            obj.name,
            obj.pos_w + d,
            obj.quat_wxyz.copy(),
            obj.mesh_vertices,
            obj.mesh_faces,
            obj.mesh_path,
        )  # fmt: skip
        for obj in clip.objects
    )
    cm = "_".join(f"{round(100 * x):d}" for x in d)
    return clip.replace(name=f"{clip.name}_offset{cm}", objects=objects)


def time_stretched(clip: HOIClip, factor: float) -> HOIClip:
    """The same interaction `factor` times as long at the same frame rate (joints and
    object positions interpolated linearly, orientations by slerp)."""
    t_src = clip.num_frames
    count = int(round((t_src - 1) * factor)) + 1
    s = np.clip(np.arange(count) / factor, 0.0, t_src - 1)
    i0 = np.minimum(np.floor(s).astype(int), t_src - 2)
    a = s - i0

    def lerp(x: np.ndarray) -> np.ndarray:
        w = a.reshape((-1,) + (1,) * (x.ndim - 1))
        return (1.0 - w) * x[i0] + w * x[i0 + 1]

    objects = []
    for obj in clip.objects:
        q = quat_continuous(obj.quat_wxyz)
        objects.append(ObjectTrack(obj.name, lerp(obj.pos_w), quat_slerp(q[i0], q[i0 + 1], a),
                                   obj.mesh_vertices, obj.mesh_faces, obj.mesh_path))  # fmt: skip
    return clip.replace(
        name=f"{clip.name}_slow{round(100 * factor)}",
        joint_pos_w=lerp(clip.joint_pos_w),
        objects=tuple(objects),
    )


#: The object shapes of `reshaped_object`.
OBJECT_SHAPES: tuple[str, ...] = ("cylinder", "flat")


def _up_axis(obj: ObjectTrack) -> int:
    """The axis of the object's own frame nearest the world's up in the first frame."""
    return int(np.argmax(np.abs(quat_to_mat(obj.quat_wxyz[0]).T @ np.array([0.0, 0.0, 1.0]))))


def _cylinder(center: np.ndarray, axis: int, radius: float, height: float, sections: int = 48):
    """(vertices, faces) of a closed cylinder about `axis` through `center`, faces wound
    outward."""
    ang = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    u, w = [k for k in range(3) if k != axis]
    ring = np.zeros((sections, 3))
    ring[:, u], ring[:, w] = radius * np.cos(ang), radius * np.sin(ang)
    bottom, top = ring.copy(), ring.copy()
    bottom[:, axis], top[:, axis] = -0.5 * height, 0.5 * height
    caps = np.zeros((2, 3))
    caps[:, axis] = (-0.5 * height, 0.5 * height)
    verts = center + np.concatenate([bottom, top, caps])
    i = np.arange(sections)
    j = (i + 1) % sections
    nb, nt = 2 * sections, 2 * sections + 1
    faces = np.concatenate([
        np.stack([i, j, sections + j], axis=1), np.stack([i, sections + j, sections + i], axis=1),
        np.stack([np.full(sections, nb), j, i], axis=1),
        np.stack([np.full(sections, nt), sections + i, sections + j], axis=1),
    ])  # fmt: skip
    # (u, w, axis) may be a left-handed triple: then every face is wound inward.
    if np.linalg.det(np.eye(3)[[u, w, axis]]) < 0:
        faces = faces[:, [0, 2, 1]]
    return verts, faces


def reshaped_object(clip: HOIClip, shape: str) -> HOIClip:
    """The same interaction with an object of another shape on the same track, centred
    on the object's bounding box: "cylinder", upright (about the object's axis nearest the
    world's up in the first frame), as tall as the object, its radius half the larger
    horizontal extent, so that the hands on the box's sides are on its surface; "flat",
    the object 0.8x as tall, squashed about its lowest vertex in the first frame (it
    rests where the object rested). The human is unchanged."""
    if shape not in OBJECT_SHAPES:
        raise ValueError(
            f"unknown object shape '{shape}'; valid shapes: {', '.join(OBJECT_SHAPES)}"
        )
    objects = []
    for obj in clip.objects:
        if obj.mesh_vertices is None:
            objects.append(obj)
            continue
        v = np.asarray(obj.mesh_vertices, dtype=np.float64)
        lo, hi = v.min(axis=0), v.max(axis=0)
        center, extent, up = 0.5 * (lo + hi), hi - lo, _up_axis(obj)
        if shape == "cylinder":
            radius = 0.5 * max(extent[k] for k in range(3) if k != up)
            verts, faces = _cylinder(center, up, radius, float(extent[up]))
        else:
            squash = np.where(np.arange(3) == up, 0.8, 1.0)
            # about the vertex lowest in the world in the first frame: it stays where it is
            world_z = (v @ quat_to_mat(obj.quat_wxyz[0]).T)[:, 2]
            base = center.copy()
            base[up] = v[int(np.argmin(world_z)), up]
            verts, faces = base + (v - base) * squash, np.asarray(obj.mesh_faces)
        objects.append(ObjectTrack(f"{obj.name}_{shape}", obj.pos_w.copy(), obj.quat_wxyz.copy(),
                                   verts, faces, None))  # fmt: skip
    return clip.replace(name=f"{clip.name}_{shape}", objects=tuple(objects))


#: The suite's clip variants (name suffix -> function of the clip); with the box-scale
#: settings of `ROBUSTNESS_OBJECT_SCALES` they make the robustness suite.
def robustness_variants(clip: HOIClip) -> list[HOIClip]:
    """The shared clip and its variants: mirrored, subject 15 % taller and shorter, the
    object's track offset by (3, -3, 0) cm, 1.5x slower."""
    return [
        clip,
        mirrored(clip),
        rescaled_subject(clip, 1.15),
        rescaled_subject(clip, 0.85),
        offset_object(clip, (0.03, -0.03, 0.0)),
        time_stretched(clip, 1.5),
    ]


#: Object scales of the suite (the paper's box-scale randomization range, 0.5 to 1.2).
ROBUSTNESS_OBJECT_SCALES: tuple[float, ...] = (0.5, 1.2)
