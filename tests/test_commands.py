"""Commands: heading-frame velocity, quantization, debounce and contact phase (synthetic,
fast), contact labels on a synthetic G1 pose (fast), and the whole `vaic commands` run
on the shared OMOMO clip retargeted once (slow)."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
os.environ.setdefault("MENAGERIE_ROOT", str(SHARED / "menagerie"))

from commands.contacts import ContactLabels, label_contacts, load_contacts  # noqa: E402
from commands.phase import contact_phase, debounce, min_phase_frames, runs  # noqa: E402
from commands.velocity import heading_velocity, quantize, smoothing_window  # noqa: E402
from hoidata.errors import ConfigError, MotionError  # noqa: E402
from hoidata.motion import RobotMotion  # noqa: E402
from hoidata.rotations import quat_from_axis_angle, quat_from_yaw, quat_mul  # noqa: E402

FPS = 50.0


# -- v_t -------------------------------------------------------------------------------
def _wobbly_trajectory(t_count: int = 200, fps: float = FPS, seed: int = 0):
    """A smooth, non-trivial root trajectory: curvy path, yaw crossing +-pi, some tilt."""
    rng = np.random.default_rng(seed)
    t = np.arange(t_count) / fps
    pos = np.stack(
        [
            0.6 * t + 0.2 * np.sin(1.3 * t + rng.uniform()),
            0.3 * np.sin(0.7 * t) + 0.1 * np.cos(2.1 * t),
            0.75 + 0.02 * np.sin(6.0 * t),
        ],
        axis=1,
    )
    yaw = 2.8 + 0.9 * t + 0.3 * np.sin(1.7 * t)  # crosses +pi
    tilt = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.1 * np.sin(3.0 * t))
    quat = quat_mul(quat_from_yaw(yaw), tilt)
    return pos, quat


@pytest.mark.parametrize("angle", [0.3, -2.0, np.pi])
def test_heading_velocity_is_invariant_to_rotation_about_z_and_shift(angle):
    pos, quat = _wobbly_trajectory()
    v = heading_velocity(pos, quat, FPS)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = np.array([12.0, -7.5, 0.3])
    pos2 = pos @ rot.T + shift
    quat2 = quat_mul(quat_from_yaw(np.full(len(pos), angle)), quat)
    v2 = heading_velocity(pos2, quat2, FPS)
    np.testing.assert_allclose(v2, v, atol=1e-9)
    # Sign-flipped quaternions are the same rotations.
    quat3 = quat2.copy()
    quat3[::3] *= -1.0
    np.testing.assert_allclose(heading_velocity(pos2, quat3, FPS), v, atol=1e-9)


def test_walking_forward_while_facing_plus_y():
    t = np.arange(100) / FPS
    pos = np.stack([np.full_like(t, 1.0), 2.0 + 0.5 * t, np.full_like(t, 0.8)], axis=1)
    quat = quat_from_yaw(np.full_like(t, np.pi / 2))
    v = heading_velocity(pos, quat, FPS)
    np.testing.assert_allclose(v, np.tile([0.5, 0.0, 0.0], (len(t), 1)), atol=1e-9)


def test_sidestep_left_is_positive_v_y():
    t = np.arange(60) / FPS
    pos = np.stack([np.zeros_like(t), 0.4 * t, np.full_like(t, 0.8)], axis=1)  # +y world
    v = heading_velocity(pos, quat_from_yaw(np.zeros_like(t)), FPS)  # facing +x
    np.testing.assert_allclose(v, np.tile([0.0, 0.4, 0.0], (len(t), 1)), atol=1e-9)


def test_turning_in_place_at_0_4_rad_per_s_through_the_wrap():
    t = np.arange(1000) / FPS  # 20 s: 8 rad, wraps past +-pi twice
    pos = np.tile([0.3, -0.2, 0.78], (len(t), 1))
    v = heading_velocity(pos, quat_from_yaw(0.4 * t), FPS)
    np.testing.assert_allclose(v, np.tile([0.0, 0.0, 0.4], (len(t), 1)), atol=1e-9)


def test_walking_a_circle_forward_while_turning():
    t = np.arange(300) / FPS
    speed, rate = 0.5, 0.4
    radius = speed / rate
    yaw = rate * t
    pos = np.stack(
        [radius * np.sin(yaw), -radius * np.cos(yaw), np.full_like(t, 0.8)], axis=1
    )  # velocity (speed cos yaw, speed sin yaw): straight ahead of the heading
    v = heading_velocity(pos, quat_from_yaw(yaw), FPS)
    expected = np.tile([speed, 0.0, rate], (len(t), 1))
    np.testing.assert_allclose(v[1:-1], expected[1:-1], atol=1e-3)
    # One-sided differences at the two ends: an error of about a dt / 2 (a = v^2 / r).
    np.testing.assert_allclose(v, expected, atol=speed * rate / FPS)


def test_smoothing_window_and_short_inputs():
    assert smoothing_window(0.2, 50.0, 1000) == 11
    assert smoothing_window(0.0, 50.0, 1000) == 1
    assert smoothing_window(0.2, 50.0, 8) == 7
    assert heading_velocity(np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), FPS).shape == (1, 3)
    two = heading_velocity(
        np.array([[0.0, 0, 0.8], [0.01, 0, 0.8]]), np.tile([1.0, 0, 0, 0], (2, 1)), FPS
    )
    np.testing.assert_allclose(two[:, 0], 0.5)
    with pytest.raises(ConfigError):
        smoothing_window(-1.0, 50.0, 10)
    with pytest.raises(MotionError):
        heading_velocity(np.zeros((5, 2)), np.zeros((5, 4)), FPS)


def test_quantize_maps_to_the_grid_exactly():
    rng = np.random.default_rng(1)
    v = rng.uniform(-3.0, 3.0, size=(500, 3))
    q = quantize(v, 0.2)
    k = np.round(q / 0.2)
    assert np.all(np.abs(q - k * 0.2) <= 1e-12)
    assert np.all(np.abs(q - v) <= 0.1 + 1e-12)  # the nearest grid value
    np.testing.assert_array_equal(quantize(-v, 0.2), -q)  # symmetric
    assert not np.signbit(quantize(np.array([-0.01]), 0.2)).any()  # no -0.0


def test_quantize_ties_go_to_the_even_multiple():
    # 0.25 is exact in binary, so these are exact ties.
    v = np.array([0.125, 0.375, 0.625, -0.125, -0.375])
    np.testing.assert_array_equal(quantize(v, 0.25), [0.0, 0.5, 0.5, 0.0, -0.5])
    np.testing.assert_array_equal(quantize(np.array([0.1, -0.1]), 0.2), [0.0, 0.0])
    for bad in (0.0, -0.2, np.nan):
        with pytest.raises(ConfigError):
            quantize(v, bad)


# -- c_t -------------------------------------------------------------------------------
def test_debounce_examples():
    m = np.array([1] * 20 + [0] * 3 + [1] * 20, bool)
    assert debounce(m, 15).all()
    m = np.array([0] * 20 + [1] * 4 + [0] * 2 + [1] * 30, bool)
    assert runs(debounce(m, 5)) == [(0, 0, 20), (1, 20, 56)]
    m = np.array([1, 1, 0, 0, 0, 0, 0, 0], bool)  # a short first run is cut by the clip: kept
    assert debounce(m, 3).tolist() == m.tolist()
    assert debounce(np.array([0, 1, 0], bool), 5).tolist() == [False, False, False]
    m = np.array([0] * 3 + [1] * 20 + [0] * 2 + [1] * 10 + [0] * 4, bool)
    assert runs(debounce(m, 5)) == [(0, 0, 3), (1, 3, 35), (0, 35, 39)]
    with pytest.raises(ConfigError):
        debounce(m, 0)


def test_debounce_leaves_no_short_run_and_keeps_long_runs():
    rng = np.random.default_rng(2)
    for trial in range(300):
        t = int(rng.integers(1, 200))
        min_frames = int(rng.integers(1, 20))
        # Random runs of random lengths.
        lengths = rng.integers(1, 2 * min_frames + 2, size=t)
        mask = np.repeat(np.arange(len(lengths)) % 2 == rng.integers(0, 2), lengths)[:t]
        out = debounce(mask, min_frames)
        assert out.shape == mask.shape and out.dtype == bool
        r = runs(out)
        if len(r) > 2:  # interior runs are at least min_frames long
            assert min(stop - start for _, start, stop in r[1:-1]) >= min_frames, (trial, r)
        r_in = runs(mask)  # the first and the last run keep their values where they start
        assert out[0] == bool(r_in[0][0]) and out[-1] == bool(r_in[-1][0]), trial
        for value, start, stop in runs(mask):
            if stop - start >= min_frames:
                assert np.all(out[start:stop] == bool(value)), trial
        np.testing.assert_array_equal(debounce(mask, min_frames), out)  # deterministic
        np.testing.assert_array_equal(debounce(out, min_frames), out)  # idempotent


def _labels(hands: np.ndarray, fps: float = FPS) -> ContactLabels:
    t = len(hands)
    return ContactLabels(
        fps=fps,
        body_names=("a", "b", "box"),
        body_object_contact=np.asarray(hands, bool),
        foot_floor_contact=np.ones((t, 2), bool),
        hand_object_contact=np.asarray(hands, bool),
        state_pos_w=np.zeros((t, 3, 3)),
        state_quat_w=np.tile([1.0, 0, 0, 0], (t, 3, 1)),
        state_lin_vel_w=np.zeros((t, 3, 3)),
        state_ang_vel_w=np.zeros((t, 3, 3)),
        thresholds={"body_object_m": 0.02, "foot_floor_m": 0.01, "distmax_m": 0.05},
        body_object_distance_m=np.zeros((t, 2)),
        foot_floor_distance_m=np.zeros((t, 2)),
    )


def test_contact_phase_either_or_both_hands_and_min_duration():
    left = np.zeros(100, bool)
    right = np.zeros(100, bool)
    left[20:80] = True
    right[30:70] = True
    left[50:52] = False  # a 40 ms flicker
    labels = _labels(np.stack([left, right], axis=1))
    c = contact_phase(labels, FPS, 0.3)
    assert c.dtype == np.uint8
    assert runs(c) == [(0, 0, 20), (1, 20, 80), (0, 80, 100)]
    assert runs(contact_phase(labels, FPS, 0.3, hands="both")) == [
        (0, 0, 30),
        (1, 30, 70),
        (0, 70, 100),
    ]
    assert min_phase_frames(0.3, 50.0) == 15
    with pytest.raises(ConfigError):
        contact_phase(labels, 30.0, 0.3)  # labels at 50 fps
    with pytest.raises(ConfigError):
        contact_phase(labels, FPS, 0.3, hands="one")


# -- contact labels on a synthetic G1 pose --------------------------------------------
def _cube(half: float):
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    f = np.array(
        [
            [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
            [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
        ]
    )  # fmt: skip
    return v.astype(float), f


@pytest.fixture(scope="module")
def g1_standing_motion():
    """The G1 in its default pose, standing on the floor, 20 frames at 50 fps; a 6 cm
    cube on the left wrist from frame 10, far away before."""
    import mujoco

    from hoidata.robot import RobotSource, collision_geom_ids, geom_lowest_z, load_robot

    model, info = load_robot(RobotSource())
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    qpos[2] -= geom_lowest_z(model, data, collision_geom_ids(model)).min()  # soles at z=0
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    wrist = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "left_wrist_yaw_link")
    t = 20
    obj_pos = np.tile(data.xpos[wrist], (t, 1))
    obj_pos[:10] += [0.0, 2.0, 0.0]  # 2 m to the left
    vertices, faces = _cube(0.03)
    return RobotMotion(
        fps=FPS,
        qpos=np.tile(qpos, (t, 1)),
        joint_names=info.joint_names,
        body_names=info.body_names,
        body_pos_w=np.tile(data.xpos[1:], (t, 1, 1)),
        body_quat_w=np.tile(data.xquat[1:], (t, 1, 1)),
        object_name="cube",
        object_pos_w=obj_pos,
        object_quat_w=np.tile([1.0, 0.0, 0.0, 0.0], (t, 1)),
        object_mesh_vertices=vertices,
        object_mesh_faces=faces,
    )


def test_label_contacts_on_a_synthetic_pose(g1_standing_motion):
    m = g1_standing_motion
    labels = label_contacts(m)
    t, n = m.num_frames, len(m.body_names)
    assert labels.body_names == (*m.body_names, "cube")
    assert labels.body_object_contact.shape == (t, n)
    assert labels.state_pos_w.shape == (t, n + 1, 3)
    assert labels.state_quat_w.shape == (t, n + 1, 4)
    assert labels.state_lin_vel_w.shape == labels.state_ang_vel_w.shape == (t, n + 1, 3)
    assert labels.foot_floor_contact.all()
    assert not labels.hand_object_contact[:10].any()
    assert labels.hand_object_contact[10:, 0].all()
    assert not labels.hand_object_contact[:, 1].any()
    assert labels.hand_bodies[0] and all("wrist" in b for b in labels.hand_bodies[0])
    # The object jumps 2 m between frames 9 and 10: one-sided/central differences.
    np.testing.assert_allclose(labels.state_lin_vel_w[9:11, -1, 1], -2.0 * FPS / 2)
    np.testing.assert_allclose(labels.state_lin_vel_w[:, :-1], 0.0, atol=1e-9)
    with pytest.raises(ConfigError):
        label_contacts(m, body_object_threshold_m=-0.1)


def test_label_contacts_without_an_object_names_the_file(g1_standing_motion):
    bare = dataclasses.replace(
        g1_standing_motion,
        object_name=None,
        object_pos_w=None,
        object_quat_w=None,
        object_mesh_vertices=None,
        object_mesh_faces=None,
    )
    with pytest.raises(MotionError, match="no object") as info:
        label_contacts(bare, path="some/clip.npz")
    assert info.value.path == "some/clip.npz" and info.value.field == "object_name"


def test_two_motions_of_one_clip_name_do_not_overwrite_each_other(g1_standing_motion, tmp_path):
    """`vaic commands out/gt out/pred`: both hold <clip>.npz; the second must not silently
    replace the first one's outputs (it is reported and the exit code is 1)."""
    from vaic.commands_cli import CommandsCommand, run_commands

    first = g1_standing_motion.save(tmp_path / "gt" / "clip.npz")
    second = g1_standing_motion.save(tmp_path / "pred" / "clip.npz")
    out = tmp_path / "out"
    cmd = CommandsCommand(
        paths=(str(tmp_path / "gt"), str(tmp_path / "pred")),
        out=out,
        no_plot=True,
        no_mcap=True,
        no_progress=True,
    )
    assert run_commands(cmd) == 1
    with np.load(out / "clip.commands.npz", allow_pickle=False) as z:
        assert str(z["source"]) == str(first)
    assert str(second) != str(first)


# -- the shared OMOMO clip -------------------------------------------------------------
OMOMO_CLIP = SHARED / "data" / "omomo" / "sub3_largebox_003.pt"
#: The human "is in contact" when a wrist joint is within this of the box's surface: the
#: threshold of the quality report (retarget.quality.HUMAN_CONTACT_M); the wrist joint
#: sits a hand's length from the palm.
HUMAN_WRIST_CONTACT_M = 0.10
PHASE_TOLERANCE_S = 0.3


@pytest.fixture(scope="module")
def omomo_run(tmp_path_factory, omomo_retarget):
    """`run_commands` on the retargeted clip, a corrupted file and a motion without an
    object: (exit code, out dir, motion path, no-object path, motion)."""
    from vaic.commands_cli import CommandsCommand, run_commands

    root = tmp_path_factory.mktemp("commands")
    motion = omomo_retarget.motion
    good = motion.save(root / "in" / "sub3_largebox_003.npz")
    bad = root / "in" / "broken.npz"
    bad.write_bytes(b"not an npz")
    bare = dataclasses.replace(
        motion,
        object_name=None,
        object_pos_w=None,
        object_quat_w=None,
        object_mesh_vertices=None,
        object_mesh_faces=None,
    ).save(root / "in" / "no_object.npz")
    out = root / "out"
    cmd = CommandsCommand(
        paths=(str(bad), str(good), str(bare)), out=out, summary=True, no_progress=True
    )
    rc = run_commands(cmd)
    return rc, out, good, bare, motion


@pytest.mark.slow
def test_run_commands_writes_the_good_file_and_returns_1(omomo_run):
    rc, out, *_ = omomo_run
    assert rc == 1
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "sub3_largebox_003.commands.mcap",
        "sub3_largebox_003.commands.npz",
        "sub3_largebox_003.commands.png",
        "sub3_largebox_003.contacts.npz",
    ]  # nothing of the bad ones, and no temporary files left


@pytest.mark.slow
def test_commands_npz_on_the_clip(omomo_run):
    _, out, _, _, motion = omomo_run
    with np.load(out / "sub3_largebox_003.commands.npz", allow_pickle=False) as z:
        assert float(z["fps"]) == 50.0
        v, c, t_s, v_raw = z["v"], z["c"], z["t_s"], z["v_raw"]
        settings = json.loads(str(z["settings_json"]))
    duration = (motion.num_frames - 1) / motion.fps
    t = int(np.floor(duration * 50.0 + 1e-9)) + 1
    assert v.shape == (t, 3) and c.shape == (t,) and v_raw.shape == (t, 3)
    assert c.dtype == np.uint8 and set(np.unique(c)) <= {0, 1}
    np.testing.assert_allclose(t_s, np.arange(t) / 50.0)
    assert np.all(np.abs(v - np.round(v / 0.2) * 0.2) <= 1e-12)
    np.testing.assert_allclose(v, quantize(v_raw, 0.2))
    assert np.all(np.abs(v_raw[:, :2]) < 2.0)  # carrying a box: a walk, not a sprint
    assert settings["resolution"] == 0.2 and settings["min_phase_frames"] == 15


@pytest.mark.slow
def test_contact_phase_matches_the_human_contact(omomo_run, omomo_clip):
    from retarget.quality import human_wrist_object_distance

    _, out, *_ = omomo_run
    with np.load(out / "sub3_largebox_003.commands.npz", allow_pickle=False) as z:
        c = z["c"]
    ones = [(start, stop) for value, start, stop in runs(c) if value == 1]
    assert len(ones) == 1, runs(c)
    start_s, end_s = ones[0][0] / 50.0, (ones[0][1] - 1) / 50.0  # first and last frame
    dist = human_wrist_object_distance(omomo_clip)  # (T, 2) at the clip's 30 fps
    human = np.flatnonzero((dist <= HUMAN_WRIST_CONTACT_M).any(axis=1))
    human_start_s, human_end_s = human[0] / omomo_clip.fps, human[-1] / omomo_clip.fps
    assert abs(start_s - human_start_s) <= PHASE_TOLERANCE_S, (start_s, human_start_s)
    assert abs(end_s - human_end_s) <= PHASE_TOLERANCE_S, (end_s, human_end_s)


@pytest.mark.slow
def test_mcap_reads_back(omomo_run):
    from mcap.reader import make_reader

    _, out, *_ = omomo_run
    with np.load(out / "sub3_largebox_003.commands.npz", allow_pickle=False) as z:
        v, c = z["v"], z["c"]
    with open(out / "sub3_largebox_003.commands.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["vaic.Commands"].encoding == "jsonschema"
        schema = json.loads(schemas["vaic.Commands"].data)
        assert {"timestamp", "v_x", "v_y", "v_yaw", "c"} <= set(schema["properties"])
        channels = {ch.topic: ch for ch in summary.channels.values()}
        assert channels["/vaic/commands"].message_encoding == "json"
        times, msgs = [], []
        for _, channel, message in reader.iter_messages(topics=["/vaic/commands"]):
            assert channel.topic == "/vaic/commands"
            times.append(message.log_time)
            msgs.append(json.loads(message.data))
    assert len(msgs) == len(v)
    assert np.all(np.diff(times) > 0)
    assert times[1] - times[0] == 20_000_000  # 50 fps in nanoseconds
    k = len(msgs) // 2
    assert msgs[k]["timestamp"]["sec"] * 10**9 + msgs[k]["timestamp"]["nsec"] == times[k]
    np.testing.assert_array_equal([m["c"] for m in msgs], c)
    np.testing.assert_allclose([[m["v_x"], m["v_y"], m["v_yaw"]] for m in msgs], v)


@pytest.mark.slow
def test_png_is_a_png(omomo_run):
    _, out, *_ = omomo_run
    png = out / "sub3_largebox_003.commands.png"
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 1024


@pytest.mark.slow
def test_contacts_file_beside_the_commands(omomo_run):
    _, out, _, _, motion = omomo_run
    labels = load_contacts(out / "sub3_largebox_003.contacts.npz")
    n = len(motion.body_names)
    assert labels.body_names[-1] == motion.object_name and len(labels.body_names) == n + 1
    assert labels.fps == 50.0
    t = labels.num_frames
    assert labels.state_pos_w.shape == (t, n + 1, 3)
    assert np.isfinite(labels.state_lin_vel_w).all() and np.isfinite(labels.state_ang_vel_w).all()
    assert labels.foot_floor_contact.any(axis=1).mean() > 0.9  # a walk: mostly a foot down
    assert labels.hand_object_contact.any()


@pytest.mark.slow
def test_a_motion_without_an_object_is_a_clear_error(omomo_run):
    from commands.stream import extract_commands

    _, _, _, bare, _ = omomo_run
    with pytest.raises(MotionError, match="no object") as info:
        extract_commands(bare)
    assert str(bare) in str(info.value)
