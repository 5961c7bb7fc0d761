"""The terrain step of `retarget.pipeline.prepare`: read or generate the terrain, lift
the targets onto it (`retarget.terrain.lift_targets`) and compile the IK scene with its
geoms (once per robot, object and terrain in a process)."""

from __future__ import annotations

import dataclasses

import numpy as np

from hoidata.clip import HOIClip
from hoidata.scene import Scene
from hoidata.terrain import Terrain, load_terrain
from retarget.config import RetargetConfig
from retarget.robot_map import RobotFrameMap
from retarget.targets import Targets
from retarget.terrain import foot_footprint, lift_targets, onto_terrain


def read_terrain(path: str) -> Terrain:
    """`load_terrain` once per file (path, size, mtime) in a process."""
    from pathlib import Path

    from retarget.cache import cached

    p = Path(path)
    stat = p.stat() if p.is_file() else None
    key = (str(p.resolve()), stat.st_size if stat else None, stat.st_mtime_ns if stat else None)
    return cached("terrain", key, lambda: load_terrain(p))


def terrain_targets(
    scene: Scene,
    targets: Targets,
    cfg: RetargetConfig,
    clip: HOIClip,
    obj,
    robot,
    frame_map: RobotFrameMap,
    hand_terrain_dist_m: np.ndarray | None = None,
) -> tuple[Scene, Targets]:
    """The IK scene with the terrain's geoms and the targets lifted onto it.
    `hand_terrain_dist_m` (T, 2): the human's hands' distances to a terrain recorded in the
    clip's own world; where a hand touches it the robot's is laid on the scaled terrain
    (`retarget.terrain_human.hands_on_terrain`)."""
    from retarget.cache import convex_shape
    from retarget.pipeline import ik_scene

    model = scene.model
    fp = foot_footprint(
        model,
        scene.robot_geom_ids,
        frame_map.name("foot_body", "left"),
        frame_map.name("foot_site", "left"),
    )
    if cfg.terrain is not None:
        terrain = read_terrain(cfg.terrain)
        if cfg.terrain_frame == "human":  # the human's world, scaled with the human
            terrain = terrain.scaled(targets.scale, targets.origin_xy)
        onto = None
    else:
        terrain = onto_terrain(targets, cfg.onto, fp)
        onto = cfg.onto
    with_object = obj is not None and obj.has_mesh
    verts = None
    if with_object and targets.object_pos_w is not None:
        verts = np.unique(convex_shape(obj.mesh_vertices).triangles.reshape(-1, 3), axis=0)
    lifted = lift_targets(targets, terrain, clip.fps, fp, verts, onto)
    scene_t, hand_radius = ik_scene(
        robot, frame_map, obj.mesh_vertices if with_object else None, terrain
    )
    lifted = dataclasses.replace(
        lifted, terrain=terrain, human_hand_terrain_dist_m=hand_terrain_dist_m
    )
    if hand_terrain_dist_m is not None:
        from retarget.terrain_human import hands_on_terrain

        lifted = hands_on_terrain(lifted, terrain, hand_terrain_dist_m, cfg, clip.fps, hand_radius)
    return scene_t, lifted
