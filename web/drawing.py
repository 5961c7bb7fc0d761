"""Drawing in viser: the robot's visual meshes added once and moved per frame."""

from __future__ import annotations

import numpy as np

from hoidata.errors import VaicError
from web.geoms import VisualGeom

# Colours (RGB 0-255).
CONTACT_RGB = (255, 110, 20)
GHOST_RGB = (70, 140, 255)
GHOST_CONTACT_RGB = (255, 60, 160)
OBJECT_RGB = (196, 150, 98)
SKELETON_RGB = (20, 170, 90)
GHOST_OPACITY = 0.35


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
