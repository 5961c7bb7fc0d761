"""Terrain for retargeting (`hoidata.terrain`): the simulator's stairs and slope box for
box, support heights, terrain files and their errors, and the report's terrain metrics
on hand-made motions of the real G1."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from hoidata.errors import ConfigError, TerrainError
from hoidata.motion import RobotMotion
from hoidata.scene import build_scene
from hoidata.terrain import generated_terrain, load_terrain, read_sim_terrain_settings
from retarget.config import RetargetConfig
from retarget.quality import compute_quality
from retarget.terrain_config import OntoConfig
from tests.cli_run import run_vaic

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"


def _geoms(model: mujoco.MjModel, prefix: str) -> list[tuple[np.ndarray, ...]]:
    out = []
    for g in range(model.ngeom):
        if model.geom(g).name.startswith(prefix):
            out.append((model.geom_pos[g], model.geom_quat[g], model.geom_size[g]))
    return out


@pytest.mark.parametrize(
    "kind, settings",
    [
        ("stairs", dict(step_height_m=0.12, step_width_m=0.28, num_steps=4, start_x_m=0.6)),
        ("slope", dict(slope_deg=12.0, slope_length_m=1.3, start_x_m=0.3)),
    ],
)
def test_generated_terrain_is_the_simulators(kind, settings, tmp_path):
    from sim.terrain import (
        TerrainConfig,
        add_terrain,
        terrain_config_from_file,
        terrain_height,
        terrain_length_m,
    )

    terrain = generated_terrain(kind, **settings)
    ours, theirs = mujoco.MjSpec(), mujoco.MjSpec()
    terrain.add_to_spec(ours)
    cfg = TerrainConfig(kind=kind, **settings)
    add_terrain(theirs, cfg)
    a, b = _geoms(ours.compile(), "terrain"), _geoms(theirs.compile(), "terrain")
    assert len(a) == len(b) > 0
    for (pa, qa, sa), (pb, qb, sb) in zip(a, b, strict=True):
        np.testing.assert_allclose(pa, pb, atol=1e-9)
        np.testing.assert_allclose(sa, sb, atol=1e-9)
        assert abs(abs(float(np.dot(qa, qb))) - 1.0) < 1e-9
    # The support height is the simulator's terrain_height (off the edges, across y, up
    # to the platform's end: terrain_height continues it for ever, the boxes do not).
    x = np.linspace(-0.5, cfg.start_x_m + terrain_length_m(cfg) - 0.01, 401)
    x = x[np.min(np.abs(x[:, None] - _edges(cfg)[None]), axis=1) > 1e-3]
    xy = np.stack([x, np.full_like(x, 0.7)], axis=-1)
    np.testing.assert_allclose(terrain.height_at(xy), terrain_height(cfg, x), atol=1e-9)
    # Written as MJCF, read back: the same geometry and the simulator's settings.
    path = tmp_path / "t.terrain.xml"
    path.write_text(terrain.to_mjcf())
    back = load_terrain(path)
    np.testing.assert_allclose(back.height_at(xy), terrain.height_at(xy), atol=1e-7)
    assert terrain_config_from_file(path) == cfg
    assert read_sim_terrain_settings(path)["kind"] == kind


def _edges(cfg) -> np.ndarray:
    if cfg.kind == "stairs":
        return cfg.start_x_m + cfg.step_width_m * np.arange(cfg.num_steps + 1)
    return np.array([cfg.start_x_m, cfg.start_x_m + cfg.slope_length_m])


def test_slope_normal_and_columns_outside():
    terrain = generated_terrain("slope", slope_deg=10.0, slope_length_m=2.0, start_x_m=1.0)
    h, n = terrain.surface_at(np.array([[2.0, 0.0], [2.0, 2.5], [0.5, 0.0]]))
    np.testing.assert_allclose(h, [np.tan(np.radians(10.0)), 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(n[0], [-np.sin(np.radians(10)), 0.0, np.cos(np.radians(10))])
    np.testing.assert_allclose(n[1:], [[0, 0, 1], [0, 0, 1]])


def _step_boxes(n: int = 3) -> trimesh.Trimesh:
    return trimesh.util.concatenate(
        [
            trimesh.creation.box((0.3, 1.0, 0.1 * (k + 1))).apply_translation(
                (1.15 + 0.3 * k, 0.0, 0.05 * (k + 1))
            )
            for k in range(n)
        ]
    )


def test_mesh_terrain_one_piece_per_component(tmp_path):
    path = tmp_path / "steps.obj"
    _step_boxes().export(path)
    terrain = load_terrain(path)
    assert len(terrain.pieces) == 3
    np.testing.assert_allclose(
        terrain.height_at(np.array([[1.2, 0.0], [1.5, 0.2], [1.8, -0.4], [2.5, 0.0]])),
        [0.1, 0.2, 0.3, 0.0],
        atol=1e-6,
    )
    # In a scene each piece is a mesh geom MuJoCo collides with: a sphere resting 1 cm
    # above the middle step is 1 cm from the terrain; written as MJCF it reads back.
    scene = build_scene(terrain=terrain)
    assert len(scene.terrain_geom_ids) == 3
    spec = mujoco.MjSpec()
    terrain.add_to_spec(spec)
    spec.worldbody.add_geom(name="probe", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.05, 0, 0],
                            pos=[1.45, 0.0, 0.26])  # fmt: skip
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    dist = min(
        mujoco.mj_geomDistance(model, data, model.geom("probe").id, g, 1.0, None) for g in range(3)
    )
    assert dist == pytest.approx(0.01, abs=1e-6)
    back_path = tmp_path / "back.xml"
    back_path.write_text(terrain.to_mjcf())
    back = load_terrain(back_path)
    assert len(back.pieces) == 3 and back.sim_config is None
    xy = np.random.default_rng(0).uniform([0.9, -0.6], [2.2, 0.6], size=(200, 2))
    np.testing.assert_allclose(back.height_at(xy), terrain.height_at(xy), atol=1e-6)


BAD_MJCF = {
    "sphere": '<mujoco><worldbody><geom name="ball" type="sphere" size="0.2"/></worldbody></mujoco>',
    "moving": '<mujoco><worldbody><body name="b"><freejoint/><geom name="crate" type="box" size=".1 .1 .1"/></body></worldbody></mujoco>',
    "tilted plane": '<mujoco><worldbody><geom name="wall" type="plane" size="1 1 .1" pos="0 0 0.3"/></worldbody></mujoco>',
    "empty": "<mujoco><worldbody/></mujoco>",
    "not xml": "<mujoco><worldbody>",
    "bad settings": '<mujoco><custom><text name="vaic_sim_terrain" data="{oops"/></custom><worldbody><geom name="g" type="box" size=".1 .1 .1"/></worldbody></mujoco>',
}
BAD_EXPECT = {
    "sphere": ("geom[ball]", "unsupported geom type 'sphere'"),
    "moving": ("geom[crate]", "not static"),
    "tilted plane": ("geom[wall]", "plane other than the floor"),
    "empty": (None, "no terrain geometry"),
    "not xml": (None, "not a valid MJCF"),
    "bad settings": ("custom/text[vaic_sim_terrain]", "not JSON"),
}


@pytest.mark.parametrize("case", sorted(BAD_MJCF))
def test_bad_mjcf_terrain_is_a_clear_error(case, tmp_path):
    path = tmp_path / "bad.xml"
    path.write_text(BAD_MJCF[case])
    field, text = BAD_EXPECT[case]
    with pytest.raises(TerrainError) as info:
        load_terrain(path)
    assert str(path) in str(info.value) and text in str(info.value)
    if field is not None:
        assert info.value.field == field


def test_bad_mesh_terrain_is_a_clear_error(tmp_path):
    path = tmp_path / "steps.stl"  # STL welds the touching steps into one non-convex part
    _step_boxes().export(path)
    with pytest.raises(TerrainError, match="is not convex") as info:
        load_terrain(path)
    assert info.value.field == "component 0" and str(path) in str(info.value)
    for name, content, text in (
        ("t.dae", "x", "unsupported terrain format"),
        ("missing.obj", None, "not found"),
    ):
        p = tmp_path / name
        if content is not None:
            p.write_text(content)
        with pytest.raises(TerrainError, match=text):
            load_terrain(p)


def test_terrain_settings_are_checked():
    with pytest.raises(ConfigError, match="not both"):
        RetargetConfig(terrain="x.xml", onto=OntoConfig(kind="stairs"))
    with pytest.raises(ConfigError, match="batch method"):
        RetargetConfig(method="mink", onto=OntoConfig(kind="slope"))
    with pytest.raises(ConfigError, match="unknown --onto"):
        OntoConfig(kind="ramp")
    with pytest.raises(ConfigError, match="step_height_m"):
        OntoConfig(kind="stairs", step_height_m=-0.1)


def test_cli_bad_terrain_file_fails_before_any_clip(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text(BAD_MJCF["sphere"])
    out = tmp_path / "out"
    proc = run_vaic("retarget", CLIP, "--out", out, "--terrain", bad)
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert str(bad) in text and "geom[ball]" in text and "Traceback" not in text
    assert not out.exists() or not any(out.iterdir())


# -- the report on terrain ----------------------------------------------------------------
STEP_TOP_M = 0.1


def _motion(scene, qpos) -> RobotMotion:
    model, data = scene.model, scene.new_data()
    ids = [model.body(n).id for n in scene.robot.body_names]
    pos, quat = [], []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos.append(data.xpos[ids].copy())
        quat.append(data.xquat[ids].copy())
    return RobotMotion(
        fps=30.0,
        qpos=np.asarray(qpos, dtype=float),
        joint_names=scene.robot.joint_names,
        body_names=scene.robot.body_names,
        body_pos_w=np.array(pos),
        body_quat_w=np.array(quat),
    )


@pytest.fixture(scope="module")
def on_step():
    """The G1 at qpos0 standing on a 10 cm box under both feet (x from -0.5 to 0.5)."""
    terrain = generated_terrain("stairs", step_height_m=STEP_TOP_M, num_steps=1, start_x_m=-0.5,
                                platform_length_m=1.0)  # fmt: skip
    scene = build_scene(terrain=terrain)
    model, data = scene.model, scene.new_data()
    mujoco.mj_kinematics(model, data)
    low = min(
        mujoco.mj_geomDistance(model, data, int(g), scene.floor_geom_id, 1.0, None)
        for g in scene.robot_geom_ids
    )
    qpos = np.tile(model.qpos0, (10, 1))
    qpos[:, 2] += STEP_TOP_M - low
    return terrain, scene, qpos


def test_report_measures_feet_against_the_terrain(on_step):
    terrain, scene, qpos = on_step
    report = compute_quality(scene, _motion(scene, qpos), terrain=terrain)
    assert report.both_feet_airborne_share == 0.0  # standing on the box, not floating
    assert report.terrain_penetration_max_m < 1e-6 and report.ground_penetration_max_m < 1e-6
    assert report.foot_edge_share == 0.0
    sunk = qpos.copy()
    sunk[:, 2] -= 0.02
    report = compute_quality(scene, _motion(scene, sunk), terrain=terrain)
    assert report.terrain_penetration_max_m == pytest.approx(0.02, abs=1e-4)
    assert report.ground_penetration_max_m == pytest.approx(0.02, abs=1e-4)
    # The same motion measured against the floor alone: the feet float 10 cm up.
    flat = compute_quality(build_scene(), _motion(build_scene(), qpos))
    assert flat.both_feet_airborne_share == 1.0 and flat.terrain_penetration_max_m is None


def test_report_counts_a_sole_over_an_edge(on_step):
    terrain, _, qpos = on_step
    # The box's front edge (x = 0.5) under the soles: the feet stand half over it.
    edge = generated_terrain("stairs", step_height_m=STEP_TOP_M, num_steps=1, start_x_m=-1.0,
                             platform_length_m=1.04)  # fmt: skip
    scene = build_scene(terrain=edge)
    report = compute_quality(scene, _motion(scene, qpos), terrain=edge)
    assert report.foot_edge_share == 1.0
