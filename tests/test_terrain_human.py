"""A clip recorded on terrain (`--terrain FILE --config.terrain-frame human`,
`retarget.terrain_human`): the shared clip put onto a platform and up a ramp in the
human's own world (every joint and the object raised by the terrain under it, a clip
"recorded" there), retargeted with that terrain: every quality target of the report, the
soles on the scaled terrain, the box set down on it. On the platform the robot moves as on
flat ground, raised by the scaled height; the same ramp clip read as a flat-ground clip
has both feet in the air half the time (the issue's climbing clip)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hoidata.errors import ConfigError
from hoidata.terrain import load_terrain
from retarget.config import RetargetConfig
from tests.test_terrain_retarget import check_on_terrain

pytestmark = pytest.mark.slow

PLATFORM_M = 0.15
#: The ramp along the walk (-y, after the box is picked up at y = 0.73): it rises from
#: y = RAMP_Y0_M over RAMP_LEN_M to RAMP_TOP_M (8 degrees), a platform continues at its top.
#: Its two kinks lie between the recorded footsteps (a sole across a kink cannot lie flat
#: on both faces; the report's foot_edge_share flags such a stance).
RAMP_Y0_M, RAMP_LEN_M = 0.3, 1.05
RAMP_TOP_M = RAMP_LEN_M * float(np.tan(np.radians(8.0)))


def _platform_mjcf() -> str:
    h = PLATFORM_M / 2
    return f"""<mujoco><worldbody>
  <geom name="platform" type="box" pos="1 0 {h}" size="3 3 {h}"/>
</worldbody></mujoco>
"""


def _ramp_mjcf() -> str:
    y0, y1, top = RAMP_Y0_M, RAMP_Y0_M - RAMP_LEN_M, RAMP_TOP_M
    verts = []
    for x in (-0.5, 2.5):
        verts += [(x, y0, 0.0), (x, y1, 0.0), (x, y1, top)]
    v = " ".join(f"{c:.9g}" for p in verts for c in p)
    return f"""<mujoco>
  <asset><mesh name="wedge" vertex="{v}"/></asset>
  <worldbody>
    <geom name="ramp" type="mesh" mesh="wedge"/>
    <geom name="top" type="box" pos="1 {y1 - 1.0} {top / 2}" size="1.5 1.0 {top / 2}"/>
  </worldbody>
</mujoco>
"""


def _ramp_height(xy: np.ndarray) -> np.ndarray:
    return RAMP_TOP_M * np.clip((RAMP_Y0_M - xy[..., 1]) / RAMP_LEN_M, 0.0, 1.0)


def recorded_on(clip, height):
    """The clip as if recorded on a terrain of height `height(xy)`: each joint and the
    object raised by the terrain under it."""
    pos = clip.joint_pos_w.copy()
    pos[..., 2] += height(pos[..., :2])
    obj = clip.object
    opos = obj.pos_w.copy()
    opos[:, 2] += height(opos[:, :2])
    return clip.replace(
        name=f"{clip.name}_on_terrain",
        joint_pos_w=pos,
        objects=(dataclasses.replace(obj, pos_w=opos), *clip.objects[1:]),
    )


def _run(clip, cfg):
    from retarget.pipeline import retarget_clip
    from retarget.quality import compute_quality, human_hand_object_distance

    result = retarget_clip(clip, cfg)
    on_terrain = None
    if cfg.terrain_frame == "human":
        from retarget.terrain_human import human_hand_terrain_distance

        on_terrain = human_hand_terrain_distance(clip, load_terrain(cfg.terrain))
    report = compute_quality(
        result.scene,
        result.motion,
        human_hand_dist_m=human_hand_object_distance(clip),
        human_hand_terrain_dist_m=on_terrain,
        keypoint_error_m=result.keypoint_error_m,
        terrain=result.targets.terrain,
    )
    return result, report.to_dict()


def test_clip_recorded_on_a_platform_moves_as_on_the_floor(omomo_clip, omomo_retarget, tmp_path):
    path = tmp_path / "platform.xml"
    path.write_text(_platform_mjcf())
    clip = recorded_on(omomo_clip, lambda xy: np.full(xy.shape[:-1], PLATFORM_M))
    result, quality = _run(clip, RetargetConfig(terrain=str(path), terrain_frame="human"))
    s = result.targets.scale
    terrain = result.targets.terrain
    assert terrain.height_at(np.array([[1.0, 0.0]]))[0] == pytest.approx(s * PLATFORM_M)
    found = check_on_terrain(result.motion, terrain, quality)
    assert found["stance_heights"] == pytest.approx(s * PLATFORM_M, abs=1e-9)
    assert quality["terrain_contact_frames"] == 0  # (no hand on the platform)
    flat, motion = omomo_retarget.motion, result.motion
    # The same targets raised by the scaled platform (the box a few mm more: its recorded
    # corners dip under the floor, and nothing may be inside the terrain) ...
    up = np.array([0.0, 0.0, s * PLATFORM_M])
    for name, want in omomo_retarget.targets.positions.items():
        got = result.targets.positions[name]
        assert np.abs(got - want - up).max() < 0.006, name
    # ... and so the same motion: legs and waist joint for joint, the root and every body
    # where it was (the arms' elbows swivel a little: the 6 mm move the box's target). The
    # root moves by no more than the targets do: 4.2 mm with LAPACK's banded solve, 5.3 mm
    # with the compiled one (hoidata.cband), which rounds differently.
    assert np.abs(motion.qpos[:, 7:22] - flat.qpos[:, 7:22]).max() < 0.03
    assert np.abs(motion.qpos[:, :3] - flat.qpos[:, :3] - up).max() < 0.006
    err = np.linalg.norm(motion.body_pos_w - flat.body_pos_w - up, axis=-1)
    # The elbows swivel about the shoulder-wrist line, the batched solver's slow direction,
    # which rounding moves (docs/retargeting.md, session 8): the left elbow 3.0 cm with
    # LAPACK's banded solve, 5.1 cm with the compiled one (hoidata.cband); 7 cm allowed.
    # The other bodies stay within 5 cm, the wrists within 1.5 cm.
    swivel = [
        k
        for k, n in enumerate(motion.body_names)
        if n.endswith(("elbow_link", "shoulder_yaw_link"))
    ]
    assert len(swivel) == 4 and err[:, swivel].max() < 0.07
    assert np.delete(err, swivel, axis=1).max() < 0.05
    wrists = [motion.body_names.index(f"{side}_wrist_yaw_link") for side in ("left", "right")]
    assert err[:, wrists].max() < 0.015


def test_clip_recorded_on_a_ramp(omomo_clip, tmp_path):
    path = tmp_path / "ramp.xml"
    path.write_text(_ramp_mjcf())
    human_terrain = load_terrain(path)
    xy = np.stack(np.meshgrid(np.linspace(0.5, 1.5, 5), np.linspace(-1.5, 1.0, 26)), -1)
    assert np.abs(human_terrain.height_at(xy) - _ramp_height(xy)).max() < 1e-6
    clip = recorded_on(omomo_clip, _ramp_height)
    result, quality = _run(clip, RetargetConfig(terrain=str(path), terrain_frame="human"))
    s = result.targets.scale
    terrain = result.targets.terrain
    found = check_on_terrain(result.motion, terrain, quality)
    h = found["stance_heights"]
    assert h.min() == pytest.approx(0.0, abs=1e-6)  # from the floor ...
    assert h.max() == pytest.approx(s * RAMP_TOP_M, abs=1e-6)  # ... to the scaled top
    on_ramp = (h > 0.01) & (h < s * RAMP_TOP_M - 0.01)
    assert on_ramp.sum() > 5
    assert found["foot_tilt_deg"][on_ramp].max() < 3.0  # soles along the ramp
    assert found["object_low_end"] == pytest.approx(s * RAMP_TOP_M, abs=0.01)  # set down on top
    report = found["report"]
    assert report.stance_slip_mps <= 0.02
    assert report.contact_kept_left >= 0.98 and report.contact_kept_right >= 0.98
    motion = result.motion
    assert np.array_equal(motion.human_joint_pos_w, clip.joint_pos_w)  # as recorded
    # Read as a flat-ground clip (no terrain), the same recording has the robot in the air
    # half the time: the feet on the ramp and the platform are never in stance.
    _, flat_quality = _run(clip, RetargetConfig())
    assert flat_quality["both_feet_airborne_share"] > 0.3, flat_quality
    assert report.both_feet_airborne_share < 0.05


def test_terrain_frame_is_checked(omomo_clip, tmp_path):
    from retarget.pipeline import retarget_clip
    from tests.cli_run import run_vaic

    with pytest.raises(ConfigError, match="valid frames: robot, human"):
        RetargetConfig(terrain="x.xml", terrain_frame="world")
    with pytest.raises(ConfigError, match="needs a terrain file"):
        retarget_clip(omomo_clip, RetargetConfig(terrain_frame="human"))
    clip = (
        Path(__file__).resolve().parents[2] / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"
    )
    for args, message in (
        (["--config.terrain-frame", "human"], "needs --terrain FILE"),
        (["--config.terrain-frame", "world"], "valid frames: robot, human"),
    ):
        proc = run_vaic("retarget", clip, "--out", tmp_path, *args)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_terrain_contact_kept_measures_the_robot_hand_on_the_terrain(omomo_retarget):
    """terrain_contact_kept: in the frames the human's left hand is on the terrain, whether
    the robot's left hand geoms are within 1 cm of it. A post put under the robot's left
    hand where it moves least (10 frames) is touched; the same post 5 cm lower is not; no
    human contact, nothing measured."""
    import mujoco

    from hoidata.scene import build_scene
    from hoidata.terrain import Terrain, box_piece
    from retarget.quality import compute_quality, hand_collision_geoms

    motion = omomo_retarget.motion
    probe = build_scene(
        object_vertices=motion.object_mesh_vertices, object_faces=motion.object_mesh_faces
    )
    model, data = probe.model, probe.new_data()
    geoms = hand_collision_geoms(probe, "left")
    t_count, win = motion.num_frames, 10
    xy, height = np.zeros((t_count, 2)), np.zeros(t_count)  # the hand's lowest geom
    for t in range(t_count):
        data.qpos[:] = motion.qpos[t]
        mujoco.mj_kinematics(model, data)
        above = [
            mujoco.mj_geomDistance(model, data, int(g), probe.floor_geom_id, 2.0, None)
            for g in geoms
        ]
        height[t] = min(above)
        xy[t] = data.geom_xpos[geoms[int(np.argmin(above))], :2]
    # the 10 frames in which that height varies least: a post under the hand there
    spans = [
        np.ptp(height[a : a + win]) + np.ptp(xy[a : a + win], axis=0).max()
        for a in range(t_count - win)
    ]
    a = int(np.argmin(spans))
    frames = slice(a, a + win)
    centre = xy[frames].mean(axis=0)
    top = float(height[frames].min() - 0.003)
    human = np.full((t_count, 2), 1.0)
    human[frames, 0] = 0.0  # the human's left hand on the post in those frames
    kept = {}
    for drop in (0.0, 0.05):
        h = top - drop
        post = Terrain((box_piece("post", [*centre, h / 2], [0.05, 0.05, h / 2]),), "test")
        scene = build_scene(
            object_vertices=motion.object_mesh_vertices,
            object_faces=motion.object_mesh_faces,
            terrain=post,
        )
        report = compute_quality(
            scene, motion, human_hand_terrain_dist_m=human, physics=False, terrain=post
        )
        assert report.terrain_contact_frames == win
        kept[drop] = report.terrain_contact_kept
    assert kept[0.0] >= 0.9, kept
    assert kept[0.05] == 0.0, kept
    report = compute_quality(
        scene, motion, human_hand_terrain_dist_m=np.ones((motion.num_frames, 2)), physics=False
    )
    assert report.terrain_contact_frames == 0 and np.isnan(report.terrain_contact_kept)
    assert compute_quality(scene, motion, physics=False).terrain_contact_kept is None


def _box_as_terrain(clip, frame: int, path: Path) -> Path:
    """The clip's box, where it rests at `frame`, as a static terrain piece (its hull, in
    the human's world, its lowest corner on the floor)."""
    from hoidata.rotations import quat_apply
    from retarget.cache import convex_shape

    obj = clip.object
    v = np.unique(convex_shape(obj.mesh_vertices).triangles.reshape(-1, 3), axis=0)
    v_w = quat_apply(obj.quat_wxyz[frame][None], v) + obj.pos_w[frame]
    v_w[:, 2] -= v_w[:, 2].min()
    verts = " ".join(f"{c:.9g}" for p in v_w for c in p)
    path.write_text(
        f'<mujoco><asset><mesh name="box" vertex="{verts}"/></asset>'
        '<worldbody><geom name="box" type="mesh" mesh="box"/></worldbody></mujoco>'
    )
    return path


#: The shared clip's frames in which the box rests on the floor while the hands reach it
#: (it starts moving at frame 24) and after it is set down (from frame 164).
REACH, RELEASE = slice(0, 26), slice(160, None)


def _hands_on_box_terrain(clip, frames: slice, rest_frame: int, tmp_path: Path):
    """The clip's frames `frames` without its object, and the box resting there as terrain
    in the clip's own world: real hands reaching for (or leaving) a real surface."""
    from retarget.terrain_human import human_hand_terrain_distance

    terrain = _box_as_terrain(clip, rest_frame, tmp_path / f"box_{rest_frame}.xml")
    free = clip.replace(joint_pos_w=clip.joint_pos_w[frames], objects=())
    touching = human_hand_terrain_distance(free, load_terrain(terrain)) <= 0.02
    return free, terrain, touching


def _report_of(result, human_terrain_dist):
    from retarget.quality import compute_quality

    return compute_quality(
        result.scene,
        result.motion,
        human_hand_terrain_dist_m=human_terrain_dist,
        keypoint_error_m=result.keypoint_error_m,
        terrain=result.targets.terrain,
        physics=False,
    )


def test_recorded_hands_on_the_terrain_stay_on_it(omomo_clip, tmp_path):
    """Where the recorded hand touches the terrain the robot's hand is laid on the scaled
    terrain (`retarget.terrain_human.hands_on_terrain`). Real contact: the shared clip's
    box, while it rests on the floor, made a static terrain; the person's hands reach for
    it (the first 26 frames) and leave it (the last 36). On the clip, its mirror image and
    a 15 % taller subject, the robot's hands touch the terrain in every frame the human's
    do, with nothing inside it. Without the hand targets (the same scaled terrain given in
    the robot's frame) the taller subject's robot misses it in some of those frames."""
    from retarget.pipeline import retarget_clip
    from retarget.terrain_human import human_hand_terrain_distance
    from retarget.variants import mirrored, rescaled_subject

    last = omomo_clip.num_frames - 1
    for name, clip in (
        ("clip", omomo_clip),
        ("mirror", mirrored(omomo_clip)),
        ("taller", rescaled_subject(omomo_clip, 1.15)),
    ):
        for frames, rest in ((REACH, 0), (RELEASE, last)):
            free, path, touching = _hands_on_box_terrain(clip, frames, rest, tmp_path)
            assert touching.any(axis=1).sum() >= 8, name  # the person touches the box
            result = retarget_clip(free, RetargetConfig(terrain=str(path), terrain_frame="human"))
            dist = result.targets.human_hand_terrain_dist_m
            np.testing.assert_allclose(dist, human_hand_terrain_distance(free, load_terrain(path)))
            w = result.targets.hand_terrain_weight
            assert (w[touching] == 1.0).all(), name
            assert np.array_equal(result.motion.extras["hand_terrain_weight"], w)
            report = _report_of(result, dist)
            assert report.terrain_contact_frames == touching.any(axis=1).sum()
            assert report.terrain_contact_kept == 1.0, (name, rest, report.terrain_contact_kept)
            assert report.terrain_penetration_max_m < 0.002, (
                name,
                report.terrain_penetration_max_m,
            )
            if name == "taller" and rest == 0:
                robot_frame = tmp_path / "box_robot.xml"
                robot_frame.write_text(result.targets.terrain.to_mjcf())
                plain = retarget_clip(free, RetargetConfig(terrain=str(robot_frame)))
                assert plain.targets.hand_terrain_weight is None
                assert _report_of(plain, dist).terrain_contact_kept < 0.9


def test_hands_on_the_terrain_through_the_cli(omomo_clip, tmp_path):
    """`vaic retarget` on a clip file recorded at a terrain: the report counts the frames
    the human's hands touch the terrain, and the robot's touch it in each."""
    import json

    from tests.cli_run import run_vaic

    free, terrain, touching = _hands_on_box_terrain(omomo_clip, REACH, 0, tmp_path)
    take = tmp_path / "reach.npz"
    np.savez(take, joint_pos=free.joint_pos_w)
    spec = {
        "joint_names": list(free.joint_names),
        "fps": free.fps,
        "up_axis": "z",
        "units": "m",
        "roles": dict(free.roles),
        "subject_height_m": float(free.subject_height_m),
    }
    (tmp_path / "reach.skeleton.json").write_text(json.dumps(spec))
    out = tmp_path / "out"
    proc = run_vaic(
        "retarget", take, "--out", out, "--terrain", terrain, "--config.terrain-frame", "human"
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    quality = json.loads((out / "reach.quality.json").read_text())
    with np.load(out / "reach.npz") as motion:
        assert motion["extra/hand_terrain_weight"][touching].min() == 1.0
    assert quality["terrain_contact_frames"] == touching.any(axis=1).sum()
    assert quality["terrain_contact_kept"] == 1.0
