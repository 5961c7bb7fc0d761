"""Exports: resampling and velocities, the mjlab npz, the GMR pickle and the USD stage.

The math is checked on small synthetic motions with known velocities; the formats on a
synthetic G1 motion (fast) and on the shared OMOMO clip retargeted once (slow)."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)

from hoidata.errors import ConfigError, MotionError  # noqa: E402
from hoidata.motion import RobotMotion  # noqa: E402
from hoidata.resample import quat_continuous, resample_times  # noqa: E402
from hoidata.rotations import (  # noqa: E402
    quat_angle_between,
    quat_from_axis_angle,
    quat_mul,
    quat_normalize,
    quat_to_mat,
    xyzw_to_wxyz,
)
from retarget.export import (  # noqa: E402
    EXPORT_FORMATS,
    angular_velocity_w,
    default_suffix,
    export_motion,
    joint_velocity,
    linear_velocity,
    resample_motion,
    write_gmr_pickle,
    write_mjlab_npz,
)

REPO = Path(__file__).resolve().parents[1]
OMOMO_CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"


# -- synthetic motions -------------------------------------------------------------------


def _rotvec_quat(rotvec: np.ndarray) -> np.ndarray:
    """exp of rotation vectors (..., 3) as wxyz quaternions."""
    angle = np.linalg.norm(rotvec, axis=-1)
    axis = rotvec / np.maximum(angle, 1e-300)[..., None]
    axis = np.where(angle[..., None] > 0, axis, [1.0, 0.0, 0.0])
    return quat_from_axis_angle(axis, angle)


# Constant world-frame velocities of two bodies and the object, and two joints.
V_BODY = np.array([[0.3, -0.2, 0.1], [-0.5, 0.4, 0.05]])
W_BODY = np.array([[0.0, 0.0, 1.5], [0.7, -1.1, 0.4]])
Q0_BODY = quat_normalize(np.array([[0.9, 0.1, -0.3, 0.2], [0.2, 0.5, 0.1, -0.8]]))
V_OBJ = np.array([0.1, 0.2, -0.05])
W_OBJ = np.array([-0.6, 0.3, 0.9])
Q0_OBJ = quat_normalize(np.array([0.5, -0.5, 0.5, 0.5]))
W_JOINT = np.array([0.8, -1.3])


def _analytic(times: np.ndarray) -> dict[str, np.ndarray]:
    t = times[:, None, None]
    body_pos = np.array([[0.0, 0.0, 0.8], [0.1, 0.2, 0.5]]) + V_BODY * t
    body_quat = quat_mul(_rotvec_quat(W_BODY * t), Q0_BODY)
    obj_pos = np.array([0.5, 0.0, 0.3]) + V_OBJ * times[:, None]
    obj_quat = quat_mul(_rotvec_quat(W_OBJ * times[:, None]), Q0_OBJ)
    joints = np.array([0.1, -0.2]) + W_JOINT * times[:, None]
    return {
        "body_pos": body_pos,
        "body_quat": body_quat,
        "obj_pos": obj_pos,
        "obj_quat": obj_quat,
        "joints": joints,
    }


def synthetic_motion(num_frames: int = 31, fps: float = 30.0, flip_signs: bool = False):
    times = np.arange(num_frames) / fps
    a = _analytic(times)
    body_quat, obj_quat = a["body_quat"].copy(), a["obj_quat"].copy()
    if flip_signs:  # same rotations, alternating quaternion signs
        body_quat[1::2] *= -1.0
        obj_quat[::3] *= -1.0
    qpos = np.concatenate([a["body_pos"][:, 0], body_quat[:, 0], a["joints"]], axis=1)
    return RobotMotion(
        fps=fps,
        qpos=qpos,
        joint_names=("joint_a", "joint_b"),
        body_names=("base", "arm"),
        body_pos_w=a["body_pos"],
        body_quat_w=body_quat,
        object_name="box",
        object_pos_w=a["obj_pos"],
        object_quat_w=obj_quat,
        object_mesh_vertices=np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], float),
        object_mesh_faces=np.array([[0, 1, 2]]),
        human_joint_names=("pelvis",),
        human_joint_pos_w=a["body_pos"][:, :1] + 0.01,
        extras={
            "stance": np.arange(num_frames) % 4 == 0,
            "frame_id": np.arange(num_frames),
            "constant": np.array([1.0, 2.0, 3.0]),
        },
    )


def _same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> None:
    assert np.abs(np.abs(np.sum(a * b, axis=-1)) - 1.0).max() < tol


# -- resampling ------------------------------------------------------------------------


def test_resample_grid_includes_end_on_grid():
    assert len(resample_times(31, 30.0, 50.0)) == 51  # 1 s: 0 .. 1 s inclusive
    assert len(resample_times(30, 30.0, 50.0)) == 49  # 29/30 s: the end is off the grid
    s = resample_times(196, 30.0, 50.0)
    assert len(s) == 326 and s[0] == 0.0 and s[-1] == 195.0
    np.testing.assert_allclose(np.diff(s), 0.6)


@pytest.mark.parametrize("flip", [False, True])
def test_resample_constant_velocities(flip):
    motion = synthetic_motion(31, 30.0, flip_signs=flip)
    out = resample_motion(motion, 50.0)
    assert out.fps == 50.0 and out.num_frames == 51
    times = np.arange(51) / 50.0
    a = _analytic(times)
    # Linear motion and constant angular velocity are reproduced exactly by lerp / slerp.
    np.testing.assert_allclose(out.body_pos_w, a["body_pos"], atol=1e-12)
    np.testing.assert_allclose(out.joint_pos, a["joints"], atol=1e-12)
    np.testing.assert_allclose(out.object_pos_w, a["obj_pos"], atol=1e-12)
    np.testing.assert_allclose(out.root_pos_w, a["body_pos"][:, 0], atol=1e-12)
    _same_rotation(out.body_quat_w, a["body_quat"])
    _same_rotation(out.object_quat_w, a["obj_quat"])
    _same_rotation(out.root_quat_wxyz, a["body_quat"][:, 0])
    # Signs are continuous after resampling.
    for q in (out.body_quat_w, out.object_quat_w, out.root_quat_wxyz):
        assert (np.sum(q[1:] * q[:-1], axis=-1) > 0).all()
    # Matching times (every 3 source frames = 5 target frames) keep the source values.
    np.testing.assert_array_equal(out.body_pos_w[::5], motion.body_pos_w[::3])
    np.testing.assert_array_equal(out.joint_pos[::5], motion.joint_pos[::3])
    np.testing.assert_allclose(
        out.body_quat_w[::5], quat_continuous(motion.body_quat_w)[::3], atol=1e-15
    )
    # Names, mesh and non-per-frame data are kept.
    assert out.body_names == motion.body_names and out.joint_names == motion.joint_names
    np.testing.assert_array_equal(out.object_mesh_vertices, motion.object_mesh_vertices)
    assert out.human_joint_pos_w.shape == (51, 1, 3)
    assert out.settings["resampled_from_fps"] == 30.0


def test_resample_extras_nearest_frame():
    motion = synthetic_motion(31, 30.0)
    out = resample_motion(motion, 50.0)
    nearest = np.floor(np.arange(51) * 0.6 + 0.5).astype(int)
    np.testing.assert_array_equal(out.extras["frame_id"], nearest)
    np.testing.assert_array_equal(out.extras["stance"], motion.extras["stance"][nearest])
    assert out.extras["stance"].dtype == bool
    np.testing.assert_array_equal(out.extras["constant"], [1.0, 2.0, 3.0])


def test_resample_down_and_same_rate():
    motion = synthetic_motion(31, 30.0)
    same = resample_motion(motion, 30.0)
    np.testing.assert_array_equal(same.body_pos_w, motion.body_pos_w)
    np.testing.assert_array_equal(same.qpos[:, 7:], motion.qpos[:, 7:])
    down = resample_motion(motion, 10.0)
    assert down.num_frames == 11
    np.testing.assert_array_equal(down.body_pos_w, motion.body_pos_w[::3])


def test_resample_rejects_bad_fps():
    motion = synthetic_motion(5)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError):
            resample_motion(motion, bad)


# -- velocities --------------------------------------------------------------------------


def test_linear_and_joint_velocity():
    motion = synthetic_motion(31, 30.0)
    v = linear_velocity(motion.body_pos_w, 30.0)
    np.testing.assert_allclose(v, np.broadcast_to(V_BODY, v.shape), atol=1e-10)
    w = joint_velocity(motion.joint_pos, 30.0)
    np.testing.assert_allclose(w, np.broadcast_to(W_JOINT, w.shape), atol=1e-10)
    assert np.all(linear_velocity(motion.body_pos_w[:1], 30.0) == 0)


@pytest.mark.parametrize("flip", [False, True])
def test_angular_velocity_world_frame(flip):
    motion = synthetic_motion(31, 30.0, flip_signs=flip)
    w = angular_velocity_w(motion.body_quat_w, 30.0)
    assert w.shape == (31, 2, 3)
    np.testing.assert_allclose(w, np.broadcast_to(W_BODY, w.shape), atol=1e-9)
    w_obj = angular_velocity_w(motion.object_quat_w, 30.0)
    np.testing.assert_allclose(w_obj, np.broadcast_to(W_OBJ, w_obj.shape), atol=1e-9)


def test_angular_velocity_is_world_not_body_frame():
    # A rotation about the body's x axis while the body is yawed by 90 deg about z:
    # in the world that is a rotation about world y.
    fps = 50.0
    times = np.arange(20) / fps
    yaw = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    spin = quat_from_axis_angle(np.broadcast_to([1.0, 0.0, 0.0], (20, 3)), 2.0 * times)
    q = quat_mul(yaw, spin)  # body-frame angular velocity (2, 0, 0)
    w = angular_velocity_w(q, fps)
    np.testing.assert_allclose(w, np.broadcast_to([0.0, 2.0, 0.0], w.shape), atol=1e-9)


# -- mjlab -------------------------------------------------------------------------------


def _integrate_positions(x0: np.ndarray, vel: np.ndarray, fps: float) -> np.ndarray:
    steps = 0.5 * (vel[1:] + vel[:-1]) / fps
    return np.concatenate([x0[None], x0[None] + np.cumsum(steps, axis=0)], axis=0)


def _integrate_quats(q0: np.ndarray, omega_w: np.ndarray, fps: float) -> np.ndarray:
    out = [quat_normalize(q0)]
    for t in range(len(omega_w) - 1):
        step = _rotvec_quat(0.5 * (omega_w[t] + omega_w[t + 1]) / fps)
        out.append(quat_normalize(quat_mul(step, out[-1])))
    return np.stack(out)


def _check_velocity_identities(data: dict, fps: float) -> None:
    """The velocities are exactly the finite differences of the stored trajectory, so
    trapezoids of them miss each position by a quarter of its local second difference
    (no drift), and one step of the angular velocity turns q[t-1] into q[t+1]."""
    pairs = [("body_pos_w", "body_lin_vel_w"), ("joint_pos", "joint_vel")]
    if "object_pos_w" in data:
        pairs.append(("object_pos_w", "object_lin_vel_w"))
    for pos_key, vel_key in pairs:
        x = data[pos_key].astype(np.float64)
        integrated = _integrate_positions(x[0], data[vel_key].astype(np.float64), fps)
        second = np.zeros_like(x)
        second[1:-1] = (x[2:] - 2 * x[1:-1] + x[:-2]) / 4
        np.testing.assert_allclose(integrated - x, second, atol=2e-4, err_msg=vel_key)
    quats = [("body_quat_w", "body_ang_vel_w")]
    if "object_quat_w" in data:
        quats.append(("object_quat_w", "object_ang_vel_w"))
    for quat_key, vel_key in quats:
        q = quat_normalize(data[quat_key].astype(np.float64))
        w = data[vel_key].astype(np.float64)
        inner = quat_mul(_rotvec_quat(w[1:-1] * (2.0 / fps)), q[:-2])
        assert np.degrees(quat_angle_between(inner, q[2:])).max() < 0.05, vel_key
        first = quat_mul(_rotvec_quat(w[0] / fps), q[0])
        last = quat_mul(_rotvec_quat(w[-1] / fps), q[-2])
        assert np.degrees(quat_angle_between(first, q[1])).max() < 0.05, vel_key
        assert np.degrees(quat_angle_between(last, q[-1])).max() < 0.05, vel_key


def _smooth_motion(num_frames: int = 91, fps: float = 30.0) -> RobotMotion:
    """Sinusoidal positions and joints, rotations about changing axes (up to ~4 rad/s)."""
    t = np.arange(num_frames)[:, None] / fps
    freq = np.array([[1.0, 1.7, 0.6], [2.1, 0.8, 1.3], [0.9, 1.1, 1.9]])
    phase = np.array([[0.0, 0.5, 1.0], [0.3, 0.9, 0.2], [1.4, 0.1, 0.7]])

    def wave(k: int, amp: float) -> np.ndarray:  # (T, 3)
        return amp * np.sin(2 * np.pi * freq[k] * t + phase[k])

    body_pos = np.stack([[0, 0, 0.8] + wave(0, 0.3), [0.2, 0.1, 1.0] + wave(1, 0.2)], axis=1)
    body_rot = np.stack([wave(1, 0.5) + [0, 0, 1], wave(2, 0.4)], axis=1)
    body_rot[:, 0, 2] += 1.5 * t[:, 0]
    body_quat = quat_mul(_rotvec_quat(body_rot), Q0_BODY)
    joints = 0.6 * np.sin(2 * np.pi * np.array([0.7, 1.2]) * t + [0.2, 1.0])
    obj_quat = quat_mul(_rotvec_quat(wave(0, 0.6) + [0, 0, 0.8 * 1.0]), Q0_OBJ)
    qpos = np.concatenate([body_pos[:, 0], body_quat[:, 0], joints], axis=1)
    return RobotMotion(
        fps=fps,
        qpos=qpos,
        joint_names=("joint_a", "joint_b"),
        body_names=("base", "arm"),
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        object_name="box",
        object_pos_w=[0.5, 0.0, 0.4] + wave(2, 0.25),
        object_quat_w=obj_quat,
    )


def test_mjlab_velocities_integrate_back(tmp_path):
    motion = _smooth_motion()
    data = _check_mjlab_file(write_mjlab_npz(motion, tmp_path / "m.npz"), motion)
    fps = 50.0
    _check_velocity_identities(data, fps)
    for pos_key, vel_key in (
        ("body_pos_w", "body_lin_vel_w"),
        ("object_pos_w", "object_lin_vel_w"),
    ):
        x = _integrate_positions(data[pos_key][0], data[vel_key], fps)
        assert np.abs(x - data[pos_key]).max() < 0.01, pos_key  # 1 cm over 3 s
    joints = _integrate_positions(data["joint_pos"][0], data["joint_vel"], fps)
    assert np.abs(joints - data["joint_pos"]).max() < 0.01
    for b in range(2):
        q = _integrate_quats(data["body_quat_w"][0, b], data["body_ang_vel_w"][:, b], fps)
        assert np.degrees(quat_angle_between(q, data["body_quat_w"][:, b])).max() < 2.0
    q = _integrate_quats(data["object_quat_w"][0], data["object_ang_vel_w"], fps)
    assert np.degrees(quat_angle_between(q, data["object_quat_w"])).max() < 2.0


def _check_mjlab_file(path: Path, motion: RobotMotion, fps: float = 50.0) -> dict:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    t = int(np.floor((motion.num_frames - 1) / motion.fps * fps + 1e-9)) + 1
    b, j = len(motion.body_names), len(motion.joint_names)
    shapes = {
        "fps": (1,),
        "joint_pos": (t, j),
        "joint_vel": (t, j),
        "joint_names": (j,),
        "body_pos_w": (t, b, 3),
        "body_quat_w": (t, b, 4),
        "body_lin_vel_w": (t, b, 3),
        "body_ang_vel_w": (t, b, 3),
        "body_names": (b,),
    }
    if motion.has_object:
        shapes |= {
            "object_pos_w": (t, 3),
            "object_quat_w": (t, 4),
            "object_lin_vel_w": (t, 3),
            "object_ang_vel_w": (t, 3),
        }
    for key, shape in shapes.items():
        assert key in data, key
        assert data[key].shape == shape, (key, data[key].shape)
        assert data[key].dtype != object
    assert data["fps"][0] == fps
    assert tuple(data["joint_names"]) == motion.joint_names
    assert tuple(data["body_names"]) == motion.body_names
    for key in ("joint_vel", "body_lin_vel_w", "body_ang_vel_w"):
        assert np.abs(data[key]).max() > 0, f"{key} is all zeros"
    return data


def test_mjlab_npz_synthetic(tmp_path):
    motion = synthetic_motion(31, 30.0, flip_signs=True)
    path = write_mjlab_npz(motion, tmp_path / "m.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]  # no temp files left
    data = _check_mjlab_file(path, motion)
    assert data["fps"].dtype.kind == "i"
    np.testing.assert_allclose(
        data["body_lin_vel_w"], np.broadcast_to(V_BODY, data["body_lin_vel_w"].shape), atol=1e-5
    )
    np.testing.assert_allclose(
        data["body_ang_vel_w"], np.broadcast_to(W_BODY, data["body_ang_vel_w"].shape), atol=1e-5
    )
    np.testing.assert_allclose(data["object_lin_vel_w"][0], V_OBJ, atol=1e-5)
    np.testing.assert_allclose(data["object_ang_vel_w"][-1], W_OBJ, atol=1e-5)
    np.testing.assert_allclose(
        data["joint_vel"], np.broadcast_to(W_JOINT, data["joint_vel"].shape), atol=1e-5
    )


def test_mjlab_npz_other_fps_and_no_object(tmp_path):
    import dataclasses

    motion = synthetic_motion(31, 30.0)
    bare = dataclasses.replace(motion, object_name=None, object_pos_w=None, object_quat_w=None)
    path = write_mjlab_npz(bare, tmp_path / "m.npz", fps=60.0)
    data = _check_mjlab_file(path, bare, fps=60.0)
    assert not any(k.startswith("object_") for k in data)


def test_mjlab_needs_two_frames(tmp_path):
    with pytest.raises(MotionError):
        write_mjlab_npz(synthetic_motion(1), tmp_path / "m.npz")
    assert not list(tmp_path.iterdir())


# -- GMR ---------------------------------------------------------------------------------


def test_gmr_pickle(tmp_path):
    motion = synthetic_motion(12, 30.0)
    path = write_gmr_pickle(motion, tmp_path / "m.pkl")
    raw = path.read_bytes()
    assert raw[:2] == b"\x80\x04"  # protocol 4
    data = pickle.loads(raw)  # the file this test just wrote
    assert set(data) == {
        "fps",
        "root_pos",
        "root_rot",
        "dof_pos",
        "local_body_pos",
        "link_body_list",
    }
    assert isinstance(data["fps"], float) and data["fps"] == 30.0
    assert data["root_pos"].shape == (12, 3) and data["dof_pos"].shape == (12, 2)
    np.testing.assert_allclose(data["root_pos"], motion.root_pos_w)
    np.testing.assert_allclose(data["dof_pos"], motion.joint_pos)
    # xyzw: the scalar is last.
    np.testing.assert_allclose(data["root_rot"][:, 3], motion.root_quat_wxyz[:, 0])
    np.testing.assert_allclose(data["root_rot"][:, :3], motion.root_quat_wxyz[:, 1:])
    np.testing.assert_allclose(xyzw_to_wxyz(data["root_rot"]), motion.root_quat_wxyz)
    assert data["local_body_pos"] is None
    assert data["link_body_list"] == list(motion.body_names)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pkl"]


def test_no_unpickling_in_export_code():
    for path in (REPO / "retarget" / "export").glob("*.py"):
        text = path.read_text()
        assert "pickle.load" not in text and "Unpickler" not in text, path


# -- dispatch ----------------------------------------------------------------------------


def test_export_formats_and_errors(tmp_path):
    assert EXPORT_FORMATS == ("mjlab", "gmr", "usd")
    assert [default_suffix(f) for f in EXPORT_FORMATS] == ["npz", "pkl", "usd"]
    motion = synthetic_motion(8)
    with pytest.raises(ConfigError, match="mjlab, gmr, usd"):
        export_motion(motion, "fbx", tmp_path / "m.fbx")
    with pytest.raises(ConfigError, match="mjlab, gmr, usd"):
        default_suffix("bvh")
    with pytest.raises(ConfigError):
        export_motion(motion, "usd", tmp_path / "m.txt")
    with pytest.raises(ConfigError):
        export_motion(motion, "mjlab", tmp_path / "m.npz", fps=0.0)
    assert not list(tmp_path.iterdir())
    export_motion(motion, "mjlab", tmp_path / "a.npz", fps=25.0)
    export_motion(motion, "gmr", tmp_path / "a.pkl")
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
        assert z["fps"][0] == 25


def test_pxr_imported_lazily():
    code = "import sys, retarget.export; assert 'pxr' not in sys.modules, 'pxr imported'"
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)


# -- USD ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def g1():
    from hoidata.robot import load_robot

    return load_robot()


def g1_motion(g1, num_frames: int = 6, fps: float = 30.0) -> RobotMotion:
    """The G1's bodies at made-up poses (the USD writer does not check kinematics)."""
    model, info = g1
    rng = np.random.default_rng(0)
    b, j = len(info.body_names), len(info.joint_names)
    body_pos = rng.normal(size=(num_frames, b, 3))
    body_quat = quat_normalize(rng.normal(size=(num_frames, b, 4)))
    qpos = np.concatenate(
        [body_pos[:, 0], body_quat[:, 0], rng.normal(size=(num_frames, j))], axis=1
    )
    verts = np.array([[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0, 0, 0.2]], float)
    return RobotMotion(
        fps=fps,
        qpos=qpos,
        joint_names=info.joint_names,
        body_names=info.body_names,
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        object_name="box",
        object_pos_w=rng.normal(size=(num_frames, 3)),
        object_quat_w=quat_normalize(rng.normal(size=(num_frames, 4))),
        object_mesh_vertices=verts,
        object_mesh_faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]),
    )


def _check_usd(path: Path, motion: RobotMotion, model) -> None:
    from pxr import Usd, UsdGeom

    from retarget.export.usd import visual_meshes

    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetStartTimeCode() == 0.0
    assert stage.GetEndTimeCode() == motion.num_frames - 1
    assert stage.GetTimeCodesPerSecond() == motion.fps
    assert stage.GetFramesPerSecond() == motion.fps
    assert stage.GetDefaultPrim().GetPath() == "/World"

    for prim in stage.Traverse():
        assert not [s for s in prim.GetAppliedSchemas() if "Physics" in s], prim.GetPath()

    robot = stage.GetPrimAtPath("/World/Robot")
    bodies = [c for c in robot.GetChildren() if c.IsA(UsdGeom.Xform)]
    assert [c.GetName() for c in bodies] == list(motion.body_names)  # MuJoCo order
    assert [c.GetCustomDataByKey("vaic:body_name") for c in bodies] == list(motion.body_names)
    frames = sorted({0, motion.num_frames // 2, motion.num_frames - 1})
    with_meshes = 0
    for b, prim in enumerate(bodies):
        xf = UsdGeom.Xformable(prim)
        for t in frames:
            m = np.array(xf.ComputeLocalToWorldTransform(Usd.TimeCode(t)))
            # Gf matrices act on row vectors: rotation in the upper 3x3 transposed.
            np.testing.assert_allclose(m[3, :3], motion.body_pos_w[t, b], atol=1e-9)
            np.testing.assert_allclose(
                m[:3, :3].T, quat_to_mat(motion.body_quat_w[t, b]), atol=1e-9
            )
        meshes = [c for c in prim.GetChildren() if c.IsA(UsdGeom.Mesh)]
        expected = visual_meshes(model, motion.body_names[b])
        assert len(meshes) == len(expected)
        for mesh, vis in zip(meshes, expected, strict=True):
            points = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
            assert points.shape == vis.vertices.shape and len(points) > 0
            counts = np.array(UsdGeom.Mesh(mesh).GetFaceVertexCountsAttr().Get())
            assert len(counts) == len(vis.faces) and (counts == 3).all()
            # The mesh sits at its geom's pose in the body frame.
            local = np.array(UsdGeom.Xformable(mesh).GetLocalTransformation(Usd.TimeCode(0)))
            np.testing.assert_allclose(local[3, :3], vis.pos, atol=1e-9)
            np.testing.assert_allclose(local[:3, :3].T, quat_to_mat(vis.quat_wxyz), atol=1e-9)
        with_meshes += bool(meshes)
    assert with_meshes >= len(bodies) - 2  # every G1 body but a few carries visuals

    if motion.has_object:
        obj = stage.GetPrimAtPath("/World/Object")
        assert obj.IsA(UsdGeom.Xform)
        for t in frames:
            m = np.array(UsdGeom.Xformable(obj).ComputeLocalToWorldTransform(Usd.TimeCode(t)))
            np.testing.assert_allclose(m[3, :3], motion.object_pos_w[t], atol=1e-9)
            np.testing.assert_allclose(m[:3, :3].T, quat_to_mat(motion.object_quat_w[t]), atol=1e-9)
        points = np.array(
            UsdGeom.Mesh(stage.GetPrimAtPath("/World/Object/mesh")).GetPointsAttr().Get()
        )
        np.testing.assert_allclose(points, motion.object_mesh_vertices, atol=1e-6)


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_usd_stage_synthetic(tmp_path, g1, suffix):
    motion = g1_motion(g1)
    path = export_motion(motion, "usd", tmp_path / f"m{suffix}")
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"m{suffix}"]
    if suffix == ".usda":
        assert path.read_text().startswith("#usda")
    else:
        assert path.read_bytes()[:8] == b"PXR-USDC"
    _check_usd(path, motion, g1[0])


def test_usd_rewrite_same_path(tmp_path, g1):
    path = tmp_path / "m.usda"
    export_motion(g1_motion(g1, 4), "usd", path)
    motion = g1_motion(g1, 9)
    export_motion(motion, "usd", path)
    _check_usd(path, motion, g1[0])


def test_usd_unknown_body(tmp_path, g1):
    import dataclasses

    from hoidata.errors import RobotError

    motion = g1_motion(g1, 3)
    names = ("not_a_body",) + motion.body_names[1:]
    with pytest.raises(RobotError, match="not_a_body"):
        export_motion(dataclasses.replace(motion, body_names=names), "usd", tmp_path / "m.usd")
    assert not list(tmp_path.iterdir())


def _check_usd_meshes_match_mujoco(path: Path, motion: RobotMotion, model) -> None:
    """Each visual mesh's world transform in the stage is MuJoCo's geom pose."""
    import mujoco
    from pxr import Usd, UsdGeom

    from retarget.export.usd import visual_meshes

    stage = Usd.Stage.Open(str(path))
    data = mujoco.MjData(model)
    for t in (0, motion.num_frames // 2, motion.num_frames - 1):
        data.qpos[:] = motion.qpos[t]
        mujoco.mj_kinematics(model, data)
        for name in motion.body_names:
            body = stage.GetPrimAtPath(f"/World/Robot/{name}")
            meshes = [c for c in body.GetChildren() if c.IsA(UsdGeom.Mesh)]
            for mesh, vis in zip(meshes, visual_meshes(model, name), strict=True):
                m = np.array(UsdGeom.Xformable(mesh).ComputeLocalToWorldTransform(t))
                np.testing.assert_allclose(m[3, :3], data.geom_xpos[vis.geom_id], atol=1e-5)
                np.testing.assert_allclose(
                    m[:3, :3].T, data.geom_xmat[vis.geom_id].reshape(3, 3), atol=1e-5
                )


# -- the real clip -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_motion():
    from hoidata.readers import load_clip
    from retarget.pipeline import retarget_clip

    return retarget_clip(load_clip(OMOMO_CLIP)).motion


@pytest.mark.slow
def test_real_clip_exports(tmp_path, real_motion, g1):
    motion = real_motion
    assert motion.has_object and motion.fps == 30.0

    # mjlab: keys, shapes, names; the velocities are the finite differences of the
    # stored trajectory. (Integrating them back is checked on a smooth motion above: the
    # error is the trajectory's local second difference / 4, large wherever the
    # retargeted motion itself jumps.)
    npz = export_motion(motion, "mjlab", tmp_path / "m.npz")
    data = _check_mjlab_file(npz, motion)
    assert len(data["joint_pos"]) == 326
    _check_velocity_identities(data, 50.0)
    # The retargeted motion is smooth: its velocities integrate back to its trajectory.
    for pos_key, vel_key, tol in (
        ("body_pos_w", "body_lin_vel_w", 0.02),
        ("object_pos_w", "object_lin_vel_w", 0.02),
        ("joint_pos", "joint_vel", 0.05),
    ):
        x = data[pos_key].astype(np.float64)
        back = _integrate_positions(x[0], data[vel_key].astype(np.float64), 50.0)
        assert np.abs(back - x).max() < tol, pos_key
    for body in (0, len(motion.body_names) - 1):
        q = data["body_quat_w"][:, body].astype(np.float64)
        back = _integrate_quats(q[0], data["body_ang_vel_w"][:, body].astype(np.float64), 50.0)
        assert np.degrees(quat_angle_between(back, q)).max() < 5.0
    # The resampled trajectory passes through the source frames at matching times.
    np.testing.assert_allclose(data["body_pos_w"][::5], motion.body_pos_w[::3], atol=1e-6)
    np.testing.assert_allclose(data["joint_pos"][::5], motion.joint_pos[::3], atol=1e-6)

    # GMR.
    pkl = export_motion(motion, "gmr", tmp_path / "m.pkl")
    gmr = pickle.loads(pkl.read_bytes())
    np.testing.assert_allclose(xyzw_to_wxyz(gmr["root_rot"]), motion.root_quat_wxyz, atol=1e-12)
    assert gmr["dof_pos"].shape == (196, 29) and gmr["fps"] == 30.0

    # USD, with the robot's visual meshes and the object mesh.
    usd = export_motion(motion, "usd", tmp_path / "m.usdc")
    _check_usd(usd, motion, g1[0])
    _check_usd_meshes_match_mujoco(usd, motion, g1[0])

    # Round trip through the motion file keeps names and order in every export.
    again = RobotMotion.load(motion.save(tmp_path / "motion.npz"))
    npz2 = export_motion(again, "mjlab", tmp_path / "m2.npz")
    with np.load(npz2, allow_pickle=False) as z:
        assert tuple(z["body_names"]) == motion.body_names
        assert tuple(z["joint_names"]) == motion.joint_names
        np.testing.assert_allclose(z["body_pos_w"], data["body_pos_w"], atol=1e-5)
