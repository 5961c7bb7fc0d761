"""Retargeting the shared OMOMO clip onto terrain: `vaic retarget --onto stairs`, onto a
slope, and `--terrain FILE`; every quality target of the report (the terrain's included),
the stance feet on the treads, the box lifted with them and never inside the terrain."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hoidata.motion import RobotMotion
from hoidata.rotations import quat_to_mat
from hoidata.scene import build_scene
from hoidata.terrain import Terrain, load_terrain
from retarget.quality import QualityReport, check_targets
from tests.cli_run import run_vaic

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"
PLATFORM_TOP_M = 0.08
#: A platform the clip's path steps up onto halfway (the motion's world frame).
PLATFORM_MJCF = f"""<mujoco>
  <worldbody>
    <geom name="platform" type="box" pos="0.8 -1.5 {PLATFORM_TOP_M / 2}" size="1.5 2.0 {PLATFORM_TOP_M / 2}"/>
    <geom name="marker" type="sphere" size="0.05" pos="3 3 1" contype="0" conaffinity="0"/>
  </worldbody>
</mujoco>
"""


def _report(quality: dict) -> QualityReport:
    names = {f.name for f in dataclasses.fields(QualityReport)}
    return QualityReport.from_dict({k: v for k, v in quality.items() if k in names})


def _stance_frames(motion: RobotMotion, side: int, trim: int = 3) -> np.ndarray:
    """Frames inside the human's stances of a foot (their first and last `trim` left out:
    the lock blends there)."""
    stance = np.asarray(motion.extras["human_stance"])[:, side].astype(bool)
    out = np.zeros_like(stance)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out[a + trim : b - trim] = True
    return np.flatnonzero(out)


def check_on_terrain(motion: RobotMotion, terrain: Terrain, quality: dict) -> dict:
    """The assertions every clip on terrain meets; returns measured figures."""
    report = _report(quality)
    checks = check_targets(report)
    assert all(checks.values()), {k: getattr(report, k) for k, ok in checks.items() if not ok}
    assert {"terrain_penetration_max_m", "foot_edge_share"} <= set(checks)
    scene = build_scene(terrain=terrain)
    model, data = scene.model, scene.new_data()
    sites = [model.site(n).id for n in ("left_foot", "right_foot")]
    feet = [model.body(n).id for n in ("left_ankle_roll_link", "right_ankle_roll_link")]
    site_w = np.empty((motion.num_frames, 2, 3))
    foot_up = np.empty((motion.num_frames, 2, 3))
    for t in range(motion.num_frames):
        data.qpos[:] = motion.qpos[t]
        mujoco.mj_kinematics(model, data)
        site_w[t] = data.site_xpos[sites]
        foot_up[t] = data.xmat[feet].reshape(2, 3, 3)[:, :, 2]
    heights, tilt = [], []
    for k in range(2):
        frames = _stance_frames(motion, k)
        h, n = terrain.surface_at(site_w[frames, k, :2])
        # The sole (2 mm under the site) on the surface under it: on a tread, not above
        # or inside it.
        gap = site_w[frames, k, 2] - h
        assert gap.min() > -0.008 and gap.max() < 0.02, (k, gap.min(), gap.max())
        tilt.append(np.degrees(np.arccos(np.clip(np.sum(foot_up[frames, k] * n, -1), -1, 1))))
        heights.append(h)
    # The object: lifted with the robot, never inside the terrain (its hull's corners).
    verts = np.asarray(motion.object_mesh_vertices)
    corners_w = motion.object_pos_w[:, None] + np.einsum(
        "tij,vj->tvi", quat_to_mat(motion.object_quat_w), verts
    )
    below = terrain.height_at(corners_w[..., :2]) - corners_w[..., 2]
    assert below.max() < 0.005, below.max()
    return {
        "stance_heights": np.concatenate(heights),
        "foot_tilt_deg": np.concatenate(tilt),
        "object_low_end": float(corners_w[-1, :, 2].min()),
        "report": report,
    }


@pytest.fixture(scope="module")
def stairs_out(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("onto_stairs")
    proc = run_vaic(
        "retarget", CLIP, "--out", out, "--onto", "stairs",
        "--config.onto.step-height-m", "0.12", "--no-progress",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def test_onto_stairs_end_to_end(stairs_out):
    from sim.terrain import TerrainConfig, terrain_config_from_file

    stem = CLIP.stem
    terrain_path = stairs_out / f"{stem}.terrain.xml"
    motion = RobotMotion.load(stairs_out / f"{stem}.npz")
    quality = json.loads((stairs_out / f"{stem}.quality.json").read_text())
    manifest = json.loads((stairs_out / f"{stem}.manifest.json").read_text())
    assert terrain_path.name in manifest["files"]  # one committed unit with the motion
    terrain = load_terrain(terrain_path)
    cfg = terrain_config_from_file(terrain_path)
    assert isinstance(cfg, TerrainConfig) and cfg.kind == "stairs"
    assert cfg.step_height_m == 0.12 and cfg.step_width_m == 0.3
    assert motion.settings["terrain"]["sim"]["num_steps"] == cfg.num_steps >= 2
    found = check_on_terrain(motion, terrain, quality)
    # Stance feet stand on treads: on the floor first, on the top platform last, and on
    # whole steps in between (heights are multiples of the rise).
    h = found["stance_heights"]
    top = cfg.num_steps * cfg.step_height_m
    assert h.min() == pytest.approx(0.0, abs=1e-9)
    assert h.max() == pytest.approx(top, abs=1e-9)
    np.testing.assert_allclose(h / 0.12, np.round(h / 0.12), atol=1e-6)
    assert found["report"].foot_edge_share <= 0.02
    # Frames with the feet on two treads are checked by the contact-force LP, not a
    # single-plane ZMP (retarget.physics.wrench_supported).
    assert 0.0 < quality["support_multiplane_share"] < 1.0
    assert 0.0 <= quality["zmp_outside_support_share"] <= 1.0
    # The box is set down on the platform, on it.
    assert found["object_low_end"] == pytest.approx(top, abs=0.01)
    # The terrain file is vouched for by the manifest: a changed one is not skipped.
    from hoidata.readers import ClipOptions
    from hoidata.robot import RobotSource
    from retarget.batch import BatchJob, verify_unit
    from retarget.config import RetargetConfig
    from retarget.terrain_config import OntoConfig

    job = BatchJob(
        CLIP,
        stairs_out,
        ClipOptions(),
        RetargetConfig(onto=OntoConfig(kind="stairs", step_height_m=0.12)),
        RobotSource(),
    )
    assert verify_unit(job) is not None
    terrain_path.write_text(terrain_path.read_text() + "\n")
    assert verify_unit(job) is None


def test_onto_slope_and_terrain_file(omomo_clip, tmp_path):
    from retarget.batch import TERRAIN_SUFFIX  # noqa: F401  (the unit's terrain file)
    from retarget.config import RetargetConfig
    from retarget.pipeline import retarget_clip
    from retarget.quality import compute_quality, human_hand_object_distance
    from retarget.terrain_config import OntoConfig

    hand = human_hand_object_distance(omomo_clip)

    def run(cfg):
        result = retarget_clip(omomo_clip, cfg)
        report = compute_quality(
            result.scene,
            result.motion,
            human_hand_dist_m=hand,
            keypoint_error_m=result.keypoint_error_m,
            terrain=result.targets.terrain,
        )
        return result, report.to_dict()

    # A slope of 8 degrees: feet flat on the ramp, the clip ends on the top platform.
    result, quality = run(RetargetConfig(onto=OntoConfig(kind="slope", grade_deg=8.0)))
    terrain = result.targets.terrain
    found = check_on_terrain(result.motion, terrain, quality)
    rise = terrain.sim_config["slope_length_m"] * np.tan(np.radians(8.0))
    on_ramp = (found["stance_heights"] > 0.01) & (found["stance_heights"] < rise - 0.01)
    assert on_ramp.sum() > 10
    assert found["foot_tilt_deg"][on_ramp].max() < 3.0  # soles along the ramp
    assert found["stance_heights"].max() == pytest.approx(rise, abs=1e-6)

    # --terrain FILE: an MJCF platform the walk steps up onto (visual geoms ignored).
    path = tmp_path / "platform.xml"
    path.write_text(PLATFORM_MJCF)
    result, quality = run(RetargetConfig(terrain=str(path)))
    terrain = result.targets.terrain
    assert len(terrain.pieces) == 1
    found = check_on_terrain(result.motion, terrain, quality)
    h = found["stance_heights"]
    assert h.min() == pytest.approx(0.0, abs=1e-9)  # the walk starts on the floor ...
    assert h.max() == pytest.approx(PLATFORM_TOP_M, abs=1e-9)  # ... and ends on the platform
    assert found["object_low_end"] == pytest.approx(PLATFORM_TOP_M, abs=0.01)


def test_onto_stairs_holds_on_variants(omomo_clip):
    """One configuration on the variants with the thinnest margins (docs/retargeting.md,
    the terrain table): mirrored, the taller and shorter subject, the 1.2x box."""
    from retarget.config import RetargetConfig
    from retarget.pipeline import retarget_clip
    from retarget.quality import compute_quality, human_hand_object_distance
    from retarget.terrain_config import OntoConfig
    from retarget.variants import mirrored, rescaled_subject

    cases = [
        (mirrored(omomo_clip), 1.0),
        (rescaled_subject(omomo_clip, 1.15), 1.0),
        (rescaled_subject(omomo_clip, 0.85), 1.0),
        (omomo_clip, 1.2),
    ]
    for clip, scale in cases:
        cfg = RetargetConfig(object_scale=scale, onto=OntoConfig(kind="stairs"))
        result = retarget_clip(clip, cfg)
        report = compute_quality(
            result.scene,
            result.motion,
            human_hand_dist_m=human_hand_object_distance(clip),
            terrain=result.targets.terrain,
        )
        checks = check_targets(report)
        assert all(checks.values()), (clip.name, scale, checks)
        assert report.stance_slip_mps <= 0.02, (clip.name, scale, report.stance_slip_mps)
        assert report.contact_kept_left >= 0.98 and report.contact_kept_right >= 0.98


def test_the_task_simulates_the_terrain_written_beside_the_motion(stairs_out, tmp_path):
    """A motion retargeted --onto stairs is tracked on those stairs without being told."""
    import shutil

    from hoidata.errors import ConfigError
    from sim.task import TaskConfig, TrackingEnv, terrain_beside_motions
    from sim.terrain import terrain_config_from_file, terrain_height

    stem = CLIP.stem
    motion_path = stairs_out / f"{stem}.npz"
    expected = terrain_config_from_file(stairs_out / f"{stem}.terrain.xml")
    assert terrain_beside_motions([motion_path]) == expected
    env = TrackingEnv(
        TaskConfig(motions=(motion_path,), cache_dir=tmp_path / "cache", random_start=False), 1
    )
    try:
        assert env.terrain == expected
        # the scene has the steps: the platform's height under the reference's last root
        top = expected.num_steps * expected.step_height_m
        x_top = float(env.reference(env.lib.lengths - 1)["root_pos_w"][0, 0])
        assert float(terrain_height(expected, np.array([x_top]))[0]) == pytest.approx(top)
    finally:
        env.close()
    # a flat motion beside it: one task cannot simulate both
    flat = tmp_path / "flat"
    flat.mkdir()
    shutil.copy(motion_path, flat / "other.npz")
    with pytest.raises(ConfigError, match="different terrains"):
        terrain_beside_motions([motion_path, flat / "other.npz"])
    # a terrain file the simulator cannot build is an error, not a flat floor
    (flat / "other.terrain.xml").write_text("<mujoco><worldbody/></mujoco>")
    with pytest.raises(ConfigError, match="other.terrain.xml"):
        terrain_beside_motions([flat / "other.npz"])
