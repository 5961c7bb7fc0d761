"""The object library's objects in the simulation scene, next to the standing G1: they rest
on the floor, a shove makes a box slide and stop, a cart roll farther, a skateboard glide."""

from __future__ import annotations

import numpy as np
import pytest

from hoidata.objects.library import build_object
from sim.cpu_backend import CpuBackend
from sim.scene import SceneConfig
from sim.standing import StandingController, standing_qpos


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim_objects")
    return {
        k: build_object(k, out, seed=2, template_points=16) for k in ("box", "cart", "skateboard")
    }


def _shove(asset, speed_mps: float, seconds: float = 2.0):
    """Object 1 m ahead of a standing robot, shoved forward at `speed_mps`; returns the
    object's start and end positions, its lowest height and the robot's pelvis height."""
    b = CpuBackend(1, SceneConfig(object_folder=asset.folder))
    try:
        scene, m = b.scene, b.model
        q = standing_qpos(m, scene.joint_qpos_adr, np.zeros(29))
        qvel = np.zeros(m.nv)
        dof = int(m.jnt_dofadr[m.body_jntadr[scene.object_body_id]])
        qvel[dof] = speed_mps
        b.reset(qpos=q, qvel=qvel)
        c = StandingController.for_backend(b)
        o = b.body_index(asset.name)
        start = b.body_pos_w[0, o]
        lowest = np.inf
        for _ in range(int(seconds / b.step_dt_s)):
            b.step(c.actions(b.state()).numpy())
            lowest = min(lowest, b.body_pos_w[0, o, 2])
        return start, b.body_pos_w[0, o], b.body_lin_vel_w[0, o], lowest, b.qpos[0, 2], q[2]
    finally:
        b.close()


@pytest.mark.parametrize("kind", ["box", "cart", "skateboard"])
def test_objects_rest_on_the_floor_beside_the_standing_robot(assets, kind):
    start, end, vel, lowest, pelvis_z, pelvis_z0 = _shove(assets[kind], 0.0, seconds=1.0)
    assert np.linalg.norm(end - start) < 0.01  # at rest where it was put
    assert np.linalg.norm(vel) < 0.02
    assert lowest > start[2] - 0.01  # not sinking into the floor
    assert abs(pelvis_z - pelvis_z0) < 0.03  # the robot stands beside it


def test_a_shove_slides_a_box_rolls_a_cart_and_glides_a_skateboard(assets):
    travelled = {}
    for kind in ("box", "cart", "skateboard"):
        start, end, vel, lowest, _, _ = _shove(assets[kind], 1.0)
        travelled[kind] = end[0] - start[0]
        assert travelled[kind] > 0.0
        assert lowest > start[2] - 0.01
        if kind == "box":
            assert np.linalg.norm(vel) < 0.05  # friction stopped it
    # a 1 m/s shove: the box stops within a few cm (mu ~ 1: v^2 / (2 mu g) ~ 5 cm), the
    # wheeled objects roll on for far longer
    assert travelled["box"] < 0.15
    assert travelled["cart"] > 3 * travelled["box"]
    assert travelled["skateboard"] > 3 * travelled["box"]
