"""What the viewer draws: the robot's visual meshes, the object, the human skeleton and a
translucent ghost of a second track, posed per frame.

At load, `build_track` precomputes with numpy the world pose of every visual geom in
every frame (the motion's `body_pos_w` / `body_quat_w` composed with the geom's pose in
its body), the per-geom contact flags, the object's pose and the skeleton's bones, so a
frame update is array indexing and one position / orientation assignment per viser
handle. The meshes are added once (`RobotDrawing`), from the same MJCF the pipeline
uses: visual geoms are the geoms that collide with nothing (contype == conaffinity == 0;
group 2 in the G1).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from hoidata.errors import RobotError, VaicError
from hoidata.motion import RobotMotion
from hoidata.robot import RobotSource, resolve_robot_xml
from hoidata.rotations import quat_apply, quat_mul, quat_normalize

# Colours (RGB 0-255).
CONTACT_RGB = (255, 110, 20)
GHOST_RGB = (70, 140, 255)
GHOST_CONTACT_RGB = (255, 60, 160)
OBJECT_RGB = (196, 150, 98)
SKELETON_RGB = (20, 170, 90)
GHOST_OPACITY = 0.35


@dataclasses.dataclass(frozen=True)
class VisualGeom:
    """One visual geom of the robot, as a triangle mesh in its geom frame."""

    name: str
    body: str
    """Name of the body it is attached to."""
    pos: np.ndarray
    """(3,) geom position in the body frame."""
    quat: np.ndarray
    """(4,) geom orientation in the body frame, wxyz."""
    vertices: np.ndarray
    """(V, 3) float32, geom frame."""
    faces: np.ndarray
    """(F, 3) uint32."""
    rgb: tuple[int, int, int]


def robot_source_for(motion: RobotMotion) -> RobotSource:
    """The robot a motion was made for (its `robot` field), else the default G1."""
    ident = motion.robot or ""
    if ident.startswith("menagerie:") and "/" in ident:
        name, entry = ident[len("menagerie:") :].split("/", 1)
        return RobotSource(menagerie_name=name, menagerie_entry=entry)
    if ident and Path(ident).is_file():
        return RobotSource(xml=Path(ident))
    return RobotSource()


def _primitive_mesh(gtype: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    import trimesh

    g = mujoco.mjtGeom
    if gtype == int(g.mjGEOM_BOX):
        m = trimesh.creation.box(extents=2.0 * size[:3])
    elif gtype == int(g.mjGEOM_SPHERE):
        m = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif gtype == int(g.mjGEOM_CAPSULE):
        m = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[12, 12])
    elif gtype == int(g.mjGEOM_CYLINDER):
        m = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=16)
    else:
        return None
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


@functools.lru_cache(maxsize=4)
def _visual_geoms_of(xml_path: str) -> tuple[VisualGeom, ...]:
    try:
        model = mujoco.MjModel.from_xml_path(xml_path)
    except Exception as exc:
        raise RobotError(f"MuJoCo could not compile the robot: {exc}", path=xml_path) from None
    out = []
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            continue
        body = int(model.geom_bodyid[g])
        if body == 0:
            continue  # the world's own geoms (floors, markers)
        gtype = int(model.geom_type[g])
        if gtype == int(mujoco.mjtGeom.mjGEOM_MESH):
            mesh = int(model.geom_dataid[g])
            va, vn = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
            fa, fn = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
            verts = np.array(model.mesh_vert[va : va + vn], dtype=np.float32)
            faces = np.array(model.mesh_face[fa : fa + fn], dtype=np.uint32)
            name = model.geom(g).name or model.mesh(mesh).name or f"geom_{g}"
        else:
            prim = _primitive_mesh(gtype, np.asarray(model.geom_size[g]))
            if prim is None:
                continue
            verts, faces = prim
            name = model.geom(g).name or f"geom_{g}"
        rgba = np.asarray(model.geom_rgba[g], dtype=np.float64)
        if int(model.geom_matid[g]) >= 0:
            rgba = np.asarray(model.mat_rgba[int(model.geom_matid[g])], dtype=np.float64)
        out.append(
            VisualGeom(
                name=name,
                body=model.body(body).name,
                pos=np.array(model.geom_pos[g], dtype=np.float64),
                quat=np.array(model.geom_quat[g], dtype=np.float64),
                vertices=verts,
                faces=faces,
                rgb=tuple(int(round(255 * c)) for c in rgba[:3]),
            )
        )
    if not out:
        raise RobotError("the robot model has no visual geoms to draw", path=xml_path)
    return tuple(out)


def simplify_mesh(
    vertices: np.ndarray, faces: np.ndarray, cell_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: merge the vertices in each `cell_m` grid cell into their mean and
    drop the triangles that collapse. Fast (numpy), crude, keeps the silhouette; for
    software WebGL, where the full G1 meshes (about 390k triangles) take ~1 s a frame."""
    if cell_m <= 0:
        raise VaicError(f"the mesh simplification cell must be > 0 m, got {cell_m}")
    v = np.asarray(vertices, dtype=np.float64)
    key = np.floor(v / cell_m).astype(np.int64)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, v)
    merged /= counts[:, None]
    f = inverse[np.asarray(faces, dtype=np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return merged.astype(np.float32), f[keep].astype(np.uint32)


@functools.lru_cache(maxsize=8)
def _simplified(xml_path: str, cell_m: float) -> tuple[VisualGeom, ...]:
    out = []
    for g in _visual_geoms_of(xml_path):
        verts, faces = simplify_mesh(g.vertices, g.faces, cell_m)
        if len(faces) == 0:  # a part smaller than a cell: keep it whole
            verts, faces = g.vertices, g.faces
        out.append(dataclasses.replace(g, vertices=verts, faces=faces))
    return tuple(out)


def robot_visual_geoms(
    source: RobotSource = RobotSource(), simplify_m: float | None = None
) -> tuple[VisualGeom, ...]:
    """The visual geoms of the robot (cached per MJCF file); with `simplify_m`, their
    meshes simplified by vertex clustering on a grid of that cell size (metres)."""
    xml = str(resolve_robot_xml(source))
    if simplify_m:
        return _simplified(xml, float(simplify_m))
    return _visual_geoms_of(xml)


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


# -- the human skeleton ----------------------------------------------------------------
_SMPL_PARENTS = {
    "L_Hip": "Pelvis",
    "R_Hip": "Pelvis",
    "Torso": "Pelvis",
    "Spine1": "Pelvis",
    "L_Knee": "L_Hip",
    "R_Knee": "R_Hip",
    "Spine": "Torso",
    "Spine2": "Spine1",
    "L_Ankle": "L_Knee",
    "R_Ankle": "R_Knee",
    "Chest": "Spine",
    "Spine3": "Spine2",
    "L_Toe": "L_Ankle",
    "R_Toe": "R_Ankle",
    "L_Foot": "L_Ankle",
    "R_Foot": "R_Ankle",
    "Neck": "Chest",
    "L_Thorax": "Chest",
    "R_Thorax": "Chest",
    "L_Collar": "Spine3",
    "R_Collar": "Spine3",
    "Head": "Neck",
    "L_Shoulder": "L_Thorax",
    "R_Shoulder": "R_Thorax",
    "L_Elbow": "L_Shoulder",
    "R_Elbow": "R_Shoulder",
    "L_Wrist": "L_Elbow",
    "R_Wrist": "R_Elbow",
    "L_Hand": "L_Wrist",
    "R_Hand": "R_Wrist",
}


def skeleton_bones(names: tuple[str, ...], joints0: np.ndarray) -> np.ndarray:
    """(E, 2) joint index pairs to draw as bones.

    Known SMPL / OMOMO names use their parent table (fingers `<side>_<finger><k>` hang
    from the wrist); any other joint is joined to its nearest joint already in the tree
    (a minimum spanning tree of the first frame's positions).
    """
    index = {n: i for i, n in enumerate(names)}
    parent: dict[int, int] = {}
    for i, n in enumerate(names):
        p = _SMPL_PARENTS.get(n)
        if p is None and len(n) > 3 and n[:2] in ("L_", "R_") and n[-1].isdigit():
            k = int(n[-1])
            p = f"{n[:2]}Wrist" if k == 1 else f"{n[:-1]}{k - 1}"
            if p not in index and k == 1:
                p = f"{n[:2]}Hand" if f"{n[:2]}Hand" in index else None
        if p is not None and p in index:
            parent[i] = index[p]
    # Attach the rest (and disconnected parts) by a minimum spanning tree.
    n = len(names)
    if n <= 1:
        return np.zeros((0, 2), dtype=np.int64)
    adj: dict[int, set[int]] = {i: set() for i in range(n)}
    for c, p in parent.items():
        adj[c].add(p)
        adj[p].add(c)
    comp = -np.ones(n, dtype=np.int64)
    for s in range(n):
        if comp[s] >= 0:
            continue
        stack = [s]
        comp[s] = s
        while stack:
            u = stack.pop()
            for v in adj[u]:
                if comp[v] < 0:
                    comp[v] = s
                    stack.append(v)
    edges = [(c, p) for c, p in parent.items()]
    d = np.linalg.norm(joints0[:, None] - joints0[None], axis=-1)
    while len(set(comp.tolist())) > 1:
        root = comp[index.get("Pelvis", 0)]
        inside = comp == root
        sub = d[np.ix_(inside, ~inside)]
        a, b = np.unravel_index(np.argmin(sub), sub.shape)
        ia, ib = np.flatnonzero(inside)[a], np.flatnonzero(~inside)[b]
        edges.append((int(ib), int(ia)))
        comp[comp == comp[ib]] = root
    return np.asarray(edges, dtype=np.int64).reshape(-1, 2)


# -- sidecar files -----------------------------------------------------------------------
def read_contacts(path: Path) -> dict[str, Any]:
    """fps, body_names (n robot bodies) and body_object_contact (T, n) bool."""
    try:
        with np.load(path, allow_pickle=False) as z:
            contact = np.asarray(z["body_object_contact"]).astype(bool)
            names = tuple(str(x) for x in z["body_names"])
            fps = float(z["fps"]) if "fps" in z.files else float("nan")
    except Exception as exc:
        raise VaicError(f"{path}: unreadable contacts file: {type(exc).__name__}: {exc}") from None
    if contact.ndim != 2 or len(names) < contact.shape[1]:
        raise VaicError(f"{path}: body_object_contact {contact.shape} vs {len(names)} body names")
    return {"fps": fps, "body_names": names[: contact.shape[1]], "body_object_contact": contact}


def read_quality(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except Exception as exc:
        raise VaicError(f"{path}: unreadable quality report: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise VaicError(f"{path}: the quality report is not a JSON object")
    return data


# -- a track: one motion file, precomputed -----------------------------------------------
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
    local_pos = np.stack([g.pos for g in geoms])
    local_quat = np.stack([g.quat for g in geoms])
    pos, quat = geom_world_poses(
        motion.body_pos_w, motion.body_quat_w, index, local_pos, local_quat
    )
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


# -- drawing in viser ----------------------------------------------------------------------
def _make_set_pose():
    """A setter of a scene node's position and orientation.

    viser's public setters (`handle.position = ...`, `handle.wxyz = ...`) compare each
    value with `np.allclose` before queueing it (~40 us each, most of a frame's time with
    70 meshes). With viser's message classes available (viser 1.1.1, pinned), the fast
    path writes the handle's state and queues the same two messages directly; otherwise
    it falls back to the public setters. The caller skips unchanged poses itself.
    """
    try:
        from viser import _messages

        set_position = _messages.SetPositionMessage
        set_orientation = _messages.SetOrientationMessage
    except (ImportError, AttributeError):  # pragma: no cover - another viser
        set_position = set_orientation = None

    def public(handle, pos, wxyz) -> None:
        handle.position = pos
        handle.wxyz = wxyz

    def fast(handle, pos, wxyz) -> None:
        impl = getattr(handle, "_impl", None)
        api = getattr(impl, "api", None)
        queue = getattr(api, "_queue_scene_message", None)
        if queue is None or impl.removed:
            public(handle, pos, wxyz)
            return
        impl.position[:] = pos
        impl.wxyz[:] = wxyz
        queue(set_position(impl.name, tuple(pos)))
        queue(set_orientation(impl.name, tuple(wxyz)))

    return public if set_position is None else fast


set_pose = _make_set_pose()


class RobotDrawing:
    """The robot's visual meshes as viser mesh handles, added once and moved per frame.

    Touching geoms are shown in `contact_color`, by one of two means:

    - `contact_mode="color"` (the live viewer): the mesh's colour is changed;
    - `contact_mode="swap"` (HTML replays): each geom has a second, contact-coloured
      mesh (the same vertex buffers, stored once in a recording), and the two swap
      visibility. viser 1.1.1's recording player loses a node's later pose updates once
      a recorded colour update has hit it, so recordings never update colours.
    """

    def __init__(
        self,
        scene,
        prefix: str,
        geoms: tuple[VisualGeom, ...],
        *,
        color: tuple[int, int, int] | None = None,
        contact_color: tuple[int, int, int] = CONTACT_RGB,
        opacity: float | None = None,
        shadows: bool = True,
        visible: bool = True,
        contact_mode: str = "color",
    ):
        if contact_mode not in ("color", "swap"):
            raise VaicError(f"contact_mode must be 'color' or 'swap', got '{contact_mode}'")
        self.geoms = geoms
        self._base = [color or g.rgb for g in geoms]
        self._contact_color = contact_color
        self._contact = np.zeros(len(geoms), dtype=bool)
        self._visible = visible
        self._geom_visible = np.ones(len(geoms), dtype=bool)
        self._last_pos = np.full((len(geoms), 3), np.nan)
        self._last_quat = np.full((len(geoms), 4), np.nan)

        def add(name: str, g: VisualGeom, rgb, vis: bool):
            return scene.add_mesh_simple(
                name,
                g.vertices,
                g.faces,
                color=rgb,
                opacity=opacity,
                cast_shadow=shadows,
                receive_shadow=shadows,
                visible=vis,
            )

        self.handles = [
            add(f"{prefix}/{i:02d}_{g.name}", g, self._base[i], visible)
            for i, g in enumerate(geoms)
        ]
        self.contact_handles = None
        if contact_mode == "swap":
            self.contact_handles = [
                add(f"{prefix}_contact/{i:02d}_{g.name}", g, contact_color, False)
                for i, g in enumerate(geoms)
            ]

    def set_visible(self, visible: bool, geom_visible: np.ndarray | None = None) -> None:
        self._visible = visible
        if geom_visible is not None:
            self._geom_visible = geom_visible
        show = np.asarray(self._geom_visible, dtype=bool) & bool(visible)
        if self.contact_handles is None:
            for h, v in zip(self.handles, show, strict=True):
                h.visible = bool(v)
            return
        for h, c, v, touching in zip(
            self.handles, self.contact_handles, show, self._contact, strict=True
        ):
            h.visible = bool(v and not touching)
            c.visible = bool(v and touching)

    def update(self, pos: np.ndarray, quat: np.ndarray, contact: np.ndarray | None) -> None:
        """Pose every geom: pos (G, 3), quat (G, 4) wxyz; contact (G,) bool colours.

        Only geoms whose pose changed are sent (one vectorized comparison)."""
        pos = np.asarray(pos, dtype=np.float64)
        quat = np.asarray(quat, dtype=np.float64)
        want = np.zeros(len(self.handles), dtype=bool) if contact is None else np.asarray(contact)
        switched = want != self._contact
        moved = np.any(pos != self._last_pos, axis=1) | np.any(quat != self._last_quat, axis=1)
        swap = self.contact_handles is not None
        if swap:
            moved |= switched  # the newly shown mesh gets the pose first
        idx = np.flatnonzero(moved)
        if len(idx):
            pos_l, quat_l = pos[idx].tolist(), quat[idx].tolist()
            for j, i in enumerate(idx.tolist()):
                h = self.contact_handles[i] if swap and want[i] else self.handles[i]
                set_pose(h, pos_l[j], quat_l[j])
            self._last_pos[idx] = pos[idx]
            self._last_quat[idx] = quat[idx]
        changed = np.flatnonzero(switched)
        self._contact = want.copy()
        if not len(changed):
            return
        if swap:
            self.set_visible(self._visible)
        else:
            for i in changed:
                self.handles[i].color = self._contact_color if want[i] else self._base[i]

    def remove(self) -> None:
        for h in self.handles + (self.contact_handles or []):
            h.remove()


@dataclasses.dataclass
class ViewOptions:
    show_skeleton: bool = True
    overlay_skeleton: bool = False
    """Draw the skeleton where it was recorded (on the robot) instead of beside it."""
    skeleton_offset_m: float = 1.0
    """Sideways (+y) shift of the skeleton when it is drawn beside the robot."""
    show_ghost: bool = True
    show_contacts: bool = True
    show_object: bool = True


class SceneView:
    """The robot, its object and skeleton, and the ghost track, in one viser scene."""

    def __init__(
        self,
        scene,
        geoms: tuple[VisualGeom, ...],
        *,
        shadows: bool = True,
        contact_mode: str = "color",
    ):
        self.scene = scene
        self.geoms = geoms
        self.shadows = shadows
        self.options = ViewOptions()
        self.robot = RobotDrawing(
            scene, "/robot", geoms, shadows=shadows, contact_mode=contact_mode
        )
        self.ghost_robot = RobotDrawing(
            scene,
            "/ghost/robot",
            geoms,
            color=GHOST_RGB,
            contact_color=GHOST_CONTACT_RGB,
            opacity=GHOST_OPACITY,
            shadows=False,
            visible=False,
            contact_mode=contact_mode,
        )
        self.main: TrackData | None = None
        self.ghost: TrackData | None = None
        self._object = None
        self._ghost_object = None
        self._bones = None
        self._joints = None
        self.frame = 0

    # -- content -----------------------------------------------------------------------
    def _object_mesh(self, track: TrackData, name: str, ghost: bool):
        m = track.motion
        if not m.has_object:
            return None
        if m.object_mesh_vertices is not None and len(m.object_mesh_faces):
            verts = m.object_mesh_vertices.astype(np.float32)
            faces = m.object_mesh_faces.astype(np.uint32)
            if ghost:
                return self.scene.add_mesh_simple(
                    name, verts, faces, color=GHOST_RGB, opacity=GHOST_OPACITY, cast_shadow=False
                )
            return self.scene.add_mesh_simple(
                name,
                verts,
                faces,
                color=OBJECT_RGB,
                cast_shadow=self.shadows,
                receive_shadow=self.shadows,
            )
        return self.scene.add_icosphere(
            name, radius=0.05, color=GHOST_RGB if ghost else OBJECT_RGB
        )  # no mesh in the file: a marker at the object's frame

    def set_tracks(self, main: TrackData, ghost: TrackData | None = None) -> None:
        """Show `main` (and `ghost` translucent); replaces the object and skeleton."""
        for h in (self._object, self._ghost_object, self._bones, self._joints):
            if h is not None:
                h.remove()
        self._object = self._ghost_object = self._bones = self._joints = None
        self.main, self.ghost = main, ghost
        self._object = self._object_mesh(main, "/object", ghost=False)
        if ghost is not None:
            self._ghost_object = self._object_mesh(ghost, "/ghost/object", ghost=True)
        if main.human is not None:
            j0 = main.human[0]
            if len(main.bones):
                self._bones = self.scene.add_line_segments(
                    "/skeleton/bones",
                    j0[main.bones].astype(np.float32),
                    SKELETON_RGB,
                    thickness=0.012,
                )
            self._joints = self.scene.add_point_cloud(
                "/skeleton/joints",
                j0.astype(np.float32),
                SKELETON_RGB,
                point_size=0.025,
                point_shape="circle",
                precision="float32",
            )
        self.apply_options()
        self.show_frame(min(self.frame, main.num_frames - 1))

    def apply_options(self) -> None:
        o = self.options
        main = self.main
        if main is None:
            return
        self.robot.set_visible(True, main.geom_visible)
        ghost_on = self.ghost is not None and o.show_ghost
        self.ghost_robot.set_visible(
            ghost_on, None if self.ghost is None else self.ghost.geom_visible
        )
        if self._object is not None:
            self._object.visible = o.show_object
        if self._ghost_object is not None:
            self._ghost_object.visible = ghost_on and o.show_object
        offset = (0.0, 0.0, 0.0) if o.overlay_skeleton else (0.0, o.skeleton_offset_m, 0.0)
        for h in (self._bones, self._joints):
            if h is not None:
                h.visible = o.show_skeleton
                h.position = offset
        self.show_frame(self.frame)

    # -- per frame -----------------------------------------------------------------------
    def show_frame(self, k: int) -> None:
        """Pose everything at frame k of the main track (the ghost at the same time)."""
        main = self.main
        if main is None:
            return
        k = int(np.clip(k, 0, main.num_frames - 1))
        self.frame = k
        o = self.options
        contact = (
            main.geom_contact[k] if (o.show_contacts and main.geom_contact is not None) else None
        )
        self.robot.update(main.geom_pos[k], main.geom_quat[k], contact)
        if self._object is not None and main.object_pos is not None:
            self._object.position = main.object_pos[k]
            self._object.wxyz = main.object_quat[k]
        if main.human is not None and o.show_skeleton:
            joints = main.human[k]
            if self._bones is not None:
                self._bones.points = joints[main.bones]
            if self._joints is not None:
                self._joints.points = joints
        ghost = self.ghost
        if ghost is not None and o.show_ghost:
            kg = ghost.frame_at_time(k / main.fps)
            gc = (
                ghost.geom_contact[kg]
                if (o.show_contacts and ghost.geom_contact is not None)
                else None
            )
            self.ghost_robot.update(ghost.geom_pos[kg], ghost.geom_quat[kg], gc)
            if self._ghost_object is not None and ghost.object_pos is not None:
                self._ghost_object.position = ghost.object_pos[kg]
                self._ghost_object.wxyz = ghost.object_quat[kg]

    def remove(self) -> None:
        """Remove everything this view added to the scene."""
        for h in (self._object, self._ghost_object, self._bones, self._joints):
            if h is not None:
                h.remove()
        self._object = self._ghost_object = self._bones = self._joints = None
        self.robot.remove()
        self.ghost_robot.remove()
        self.main = self.ghost = None

    def touching_bodies(self, k: int | None = None) -> list[str]:
        """Names of the main robot's bodies drawn as touching at frame k (default: now)."""
        main = self.main
        if main is None or main.geom_contact is None:
            return []
        k = self.frame if k is None else k
        return sorted({self.geoms[g].body for g in np.flatnonzero(main.geom_contact[k])})
