"""What the viewer draws in one viser scene: the robot, the object, the human skeleton,
a translucent ghost of a second track, a second robot to compare with, and the predicted
object state (template points). Poses come precomputed (web.track); a frame update is
array indexing and one pose assignment per handle (web.drawing)."""

from __future__ import annotations

import dataclasses

import numpy as np

from web.drawing import (
    GHOST_CONTACT_RGB,
    GHOST_OPACITY,
    GHOST_RGB,
    OBJECT_RGB,
    SKELETON_RGB,
    RobotDrawing,
)
from web.geoms import VisualGeom
from web.track import TrackData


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
