"""`visual=False` robots (`hoidata.robot.strip_visual_geoms`): the retargeter's scenes
leave out the geoms that only draw, and must keep everything else of the model."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hoidata.robot import RobotSource, load_robot, robot_spec, strip_visual_geoms
from hoidata.scene import build_scene


def _collision(model: mujoco.MjModel) -> list[int]:
    return [g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]]


def test_the_g1_without_visuals_has_the_same_bodies_masses_and_collision_geoms():
    full, info = load_robot(RobotSource())
    bare, bare_info = load_robot(RobotSource(), visual=False)
    assert bare.ngeom < full.ngeom and bare.nmesh == 0 < full.nmesh
    assert (bare_info.joint_names, bare_info.body_names) == (info.joint_names, info.body_names)
    assert bare_info.standing_height_m == info.standing_height_m
    np.testing.assert_array_equal(bare_info.joint_range, info.joint_range)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos",
                  "body_quat", "jnt_range", "jnt_axis", "dof_armature", "dof_damping"):  # fmt: skip
        np.testing.assert_array_equal(getattr(bare, field), getattr(full, field), err_msg=field)
    fg, bg = _collision(full), _collision(bare)
    assert [full.geom(g).name for g in fg] == [bare.geom(g).name for g in bg]
    for field in ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_bodyid"):
        np.testing.assert_array_equal(getattr(bare, field)[bg], getattr(full, field)[fg])
    # the same kinematics and mass matrix in a random pose
    rng = np.random.default_rng(0)
    q = full.qpos0.copy()
    q[7:] = np.clip(q[7:] + rng.uniform(-0.5, 0.5, full.nq - 7), *full.jnt_range[1:].T)
    df, db = mujoco.MjData(full), mujoco.MjData(bare)
    df.qpos[:] = db.qpos[:] = q
    mujoco.mj_forward(full, df)
    mujoco.mj_forward(bare, db)
    np.testing.assert_array_equal(db.xpos, df.xpos)
    mass_f, mass_b = np.zeros((full.nv, full.nv)), np.zeros((full.nv, full.nv))
    mujoco.mj_fullM(full, df, mass_f)
    mujoco.mj_fullM(bare, db, mass_b)
    np.testing.assert_array_equal(mass_b, mass_f)
    np.testing.assert_array_equal(db.site_xpos, df.site_xpos)


def test_the_retarget_scene_is_built_without_visual_geoms():
    from retarget.pipeline import ik_scene
    from retarget.robot_map import RobotFrameMap

    scene, _ = ik_scene(RobotSource(), RobotFrameMap(), None)
    drawn_only = [
        g
        for g in range(scene.model.ngeom)
        if not (scene.model.geom_contype[g] or scene.model.geom_conaffinity[g])
        and scene.model.geom_bodyid[g] != 0
    ]
    assert drawn_only == [] and scene.model.nmesh == 0
    assert len(scene.robot_geom_ids) == len(_collision(load_robot(RobotSource())[0]))


_MJCF = """
<mujoco>
  <asset><mesh name="m" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>
  <worldbody>
    <body name="explicit">
      <freejoint/>
      <inertial pos="0 0 0" mass="2" diaginertia="0.1 0.1 0.1"/>
      <geom name="drawn" type="mesh" mesh="m" contype="0" conaffinity="0"/>
      <geom name="hits" type="sphere" size="0.1" mass="0"/>
      <body name="from_geoms" pos="0 0 1">
        <joint type="hinge"/>
        <geom name="heavy_drawn" type="box" size="0.1 0.1 0.1" contype="0" conaffinity="0"/>
        <geom name="light_drawn" type="box" size="0.1 0.1 0.1" density="0"
              contype="0" conaffinity="0"/>
        <geom name="paired" type="sphere" size="0.05" contype="0" conaffinity="0" density="0"/>
        <geom name="wrapped" type="cylinder" size="0.05 0.1" pos="0.3 0 0" contype="0"
              conaffinity="0" density="0"/>
        <site name="s1" pos="0.2 0 0.2"/>
      </body>
      <site name="s2" pos="0.4 0 0"/>
    </body>
  </worldbody>
  <contact><pair geom1="paired" geom2="hits"/></contact>
  <tendon><spatial><site site="s1"/><geom geom="wrapped"/><site site="s2"/></spatial></tendon>
</mujoco>
"""


@pytest.mark.parametrize("inertia_from_geom", ["auto", "true"])
def test_only_geoms_that_change_nothing_are_stripped(inertia_from_geom):
    xml = _MJCF.replace("<mujoco>", f'<mujoco><compiler inertiafromgeom="{inertia_from_geom}"/>')
    full = mujoco.MjModel.from_xml_string(xml)
    spec = mujoco.MjSpec.from_string(xml)
    removed = strip_visual_geoms(spec)
    bare = spec.compile()
    names = {bare.geom(g).name for g in range(bare.ngeom)}
    # a mass-less drawn geom goes; one that gives its body mass (no explicit inertial)
    # stays; one a contact pair names or a tendon wraps stays; the mesh goes with its
    # last geom
    assert "light_drawn" not in names and {"heavy_drawn", "paired", "wrapped", "hits"} <= names
    if inertia_from_geom == "auto":
        assert "drawn" not in names and bare.nmesh == 0 and removed == 2
    else:  # the compiler takes the mesh's volume for the body's mass: it stays
        assert "drawn" in names and bare.nmesh == 1 and removed == 1
    np.testing.assert_allclose(bare.body_mass, full.body_mass)
    np.testing.assert_allclose(bare.body_inertia, full.body_inertia)
    assert bare.ntendon == 1 and bare.wrap_objid.tolist() == [
        bare.site("s1").id,
        bare.geom("wrapped").id,
        bare.site("s2").id,
    ]


def test_robot_spec_keeps_the_visuals_by_default():
    assert len(robot_spec(RobotSource()).meshes) > 0
    assert build_scene(RobotSource()).model.nmesh == load_robot(RobotSource())[0].nmesh
