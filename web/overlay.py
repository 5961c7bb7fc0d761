"""What an evaluation episode adds to the scene: the predicted object state s_obj_hat drawn
as the template points T(s_obj_hat, P) (a marker where the run has no mesh to sample P
from), and a second policy's robot and object on the same motion for comparison, posed at
the same time as the main track."""

from __future__ import annotations

import numpy as np

from web.drawing import OBJECT_RGB, RobotDrawing
from web.geoms import VisualGeom
from web.track import TrackData

PREDICTION_RGB = (230, 30, 200)
COMPARE_RGB = (40, 170, 110)
COMPARE_OPACITY = 0.85
PREDICTION_POINT_M = 0.02


class PredictionOverlay:
    """s_obj_hat as points (T, P, 3) or a marker at positions (T, 3); hidden at samples
    without a prediction (the reset)."""

    def __init__(
        self,
        scene,
        name: str,
        fps: float,
        points_w: np.ndarray | None,
        pos_w: np.ndarray | None,
    ):
        self.fps = float(fps)
        self.points_w = points_w
        self.pos_w = pos_w
        self.handle = None
        if points_w is not None:
            first = next((p for p in points_w if np.isfinite(p).all()), points_w[0] * 0)
            self.handle = scene.add_point_cloud(
                name,
                np.nan_to_num(first).astype(np.float32),
                PREDICTION_RGB,
                point_size=PREDICTION_POINT_M,
                point_shape="circle",
                precision="float32",
            )
        elif pos_w is not None:
            self.handle = scene.add_icosphere(name, radius=0.04, color=PREDICTION_RGB)
        self.visible = True

    def show_time(self, t_s: float) -> None:
        if self.handle is None:
            return
        src = self.points_w if self.points_w is not None else self.pos_w
        k = int(np.clip(round(t_s * self.fps), 0, len(src) - 1))
        ok = bool(np.isfinite(src[k]).all())
        self.handle.visible = self.visible and ok
        if not ok:
            return
        if self.points_w is not None:
            self.handle.points = src[k]
        else:
            self.handle.position = tuple(float(x) for x in src[k])

    def remove(self) -> None:
        if self.handle is not None:
            self.handle.remove()
            self.handle = None


class CompareView:
    """A second rollout's robot and object, shifted sideways by `offset_m` (+y) so both
    robots are seen; posed at the main track's time."""

    def __init__(self, scene, geoms: tuple[VisualGeom, ...], track: TrackData, offset_m: float):
        self.track = track
        self.offset = np.array([0.0, float(offset_m), 0.0])
        self.robot = RobotDrawing(
            scene,
            "/compare/robot",
            geoms,
            color=COMPARE_RGB,
            opacity=COMPARE_OPACITY,
            shadows=False,
        )
        self.robot.set_visible(True, track.geom_visible)
        self.object = None
        m = track.motion
        if m.has_object and m.object_mesh_vertices is not None and len(m.object_mesh_faces):
            self.object = scene.add_mesh_simple(
                "/compare/object",
                m.object_mesh_vertices.astype(np.float32),
                m.object_mesh_faces.astype(np.uint32),
                color=OBJECT_RGB,
                opacity=COMPARE_OPACITY,
                cast_shadow=False,
            )
        elif m.has_object:
            self.object = scene.add_icosphere("/compare/object", radius=0.05, color=OBJECT_RGB)
        self.prediction: PredictionOverlay | None = None

    def show_time(self, t_s: float) -> None:
        tr = self.track
        k = tr.frame_at_time(t_s)
        self.robot.update(tr.geom_pos[k] + self.offset, tr.geom_quat[k], None)
        if self.object is not None and tr.object_pos is not None:
            self.object.position = tuple(float(x) for x in tr.object_pos[k] + self.offset)
            self.object.wxyz = tuple(float(x) for x in tr.object_quat[k])
        if self.prediction is not None:
            self.prediction.show_time(t_s)

    def remove(self) -> None:
        self.robot.remove()
        if self.object is not None:
            self.object.remove()
        if self.prediction is not None:
            self.prediction.remove()
