"""Object point-cloud templates: sampling, files and the transform into the robot frame."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist, pdist

from hoidata.errors import ConfigError, MeshError, VaicError
from hoidata.geometry import closest_point_on_triangles
from hoidata.mesh import load_mesh
from hoidata.objects.template import (
    PoseError,
    farthest_point_sampling,
    heading_frame,
    heading_frame_torch,
    load_template,
    sample_surface,
    sample_template,
    save_template,
    template_in_frame,
    template_in_frame_torch,
    template_in_root_frame,
    template_in_root_frame_torch,
)
from hoidata.rotations import (
    quat_apply,
    quat_from_axis_angle,
    quat_from_yaw,
    quat_mul,
    quat_normalize,
    quat_to_mat,
    yaw_of_quat,
)

SETTINGS = settings(max_examples=25, deadline=None)
LARGEBOX = Path(__file__).resolve().parents[2] / "shared" / "data" / "omomo" / "largebox.obj"
REPO = Path(__file__).resolve().parents[1]


def unit_box(extents=(1.0, 1.0, 1.0)):
    box = trimesh.creation.box(extents=extents)
    return np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces)


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    return quat_normalize(rng.normal(size=(n, 4)))


def random_poses(seed: int, batch: int, n_points: int = 17):
    rng = np.random.default_rng(seed)
    return (
        rng.normal(size=(batch, 3)),
        random_quats(rng, batch),
        rng.normal(size=(batch, 3)),
        random_quats(rng, batch),
        rng.normal(size=(n_points, 3)),
    )


def homogeneous(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_to_mat(quat_wxyz)
    m[:3, 3] = pos
    return m


# ---------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), num_points=st.integers(1, 64))
def test_cube_points_lie_on_the_surface(seed, num_points):
    v, f = unit_box()
    pts = sample_template(v, f, num_points=num_points, seed=seed, oversample=8)
    assert pts.shape == (num_points, 3) and pts.dtype == np.float64
    on_face = np.abs(np.abs(pts) - 0.5) <= 1e-9
    assert on_face.any(axis=1).all(), "every point has one coordinate at +-0.5"
    assert (np.abs(pts) <= 0.5 + 1e-9).all(), "the other coordinates are inside the cube"


@pytest.mark.skipif(not LARGEBOX.is_file(), reason="shared OMOMO mesh not present")
def test_real_mesh_points_lie_on_the_surface():
    v, f = load_mesh(LARGEBOX)
    pts = sample_template(v, f, num_points=256, seed=0)
    assert pts.shape == (256, 3)
    tris = v[f]
    dist = np.empty(len(pts))
    for i in range(0, len(pts), 16):
        chunk = pts[i : i + 16]
        closest = closest_point_on_triangles(chunk, tris)  # (16, F, 3)
        dist[i : i + 16] = np.linalg.norm(closest - chunk[:, None, :], axis=-1).min(axis=1)
    assert dist.max() < 1e-6
    # The template covers the whole object: its bounding box nearly matches the mesh's.
    extent = v.max(axis=0) - v.min(axis=0)
    assert np.all(np.abs(pts.min(axis=0) - v.min(axis=0)) < 0.1 * extent)
    assert np.all(np.abs(pts.max(axis=0) - v.max(axis=0)) < 0.1 * extent)


def test_surface_samples_are_area_weighted():
    # Box faces of areas 2 (x faces), 1 (y faces) and 0.5 (z faces) m^2 per side.
    v, f = unit_box(extents=(0.5, 1.0, 2.0))
    pts, face_idx = sample_surface(v, f, 40_000, seed=3)
    assert face_idx.shape == (40_000,)
    normal_axis = np.argmax(np.abs(np.abs(pts) / np.array([0.25, 0.5, 1.0]) - 1.0) < 1e-9, axis=1)
    frac = np.bincount(normal_axis, minlength=3) / len(pts)
    areas = np.array([1.0 * 2.0, 0.5 * 2.0, 0.5 * 1.0])
    np.testing.assert_allclose(frac, areas / areas.sum(), atol=0.01)


def test_zero_area_faces_are_never_sampled():
    v, f = unit_box()
    v = np.vstack([v, [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0], [7.0, 7.0, 7.0]]])  # collinear
    f = np.vstack([[[8, 9, 10]], f])
    pts, face_idx = sample_surface(v, f, 5000, seed=0)
    assert (face_idx != 0).all()
    assert (np.abs(pts) <= 0.5 + 1e-9).all()


def test_reproducible_for_a_seed_and_different_for_another():
    v, f = unit_box()
    a = sample_template(v, f, num_points=64, seed=7)
    b = sample_template(v, f, num_points=64, seed=7)
    c = sample_template(v, f, num_points=64, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_fps_points_are_spread_out():
    v, f = unit_box()
    fps = sample_template(v, f, num_points=256, seed=0)
    rand, _ = sample_surface(v, f, 256, seed=0)
    assert pdist(fps).min() > 5.0 * pdist(rand).min()
    # Covering: no candidate is farther from the template than the template's spacing.
    candidates, _ = sample_surface(v, f, 256 * 32, seed=0)
    np.testing.assert_array_equal(candidates[farthest_point_sampling(candidates, 256)], fps)
    assert cdist(candidates, fps).min(axis=1).max() <= pdist(fps).min() + 1e-12


@SETTINGS
@given(seed=st.integers(0, 10_000), m=st.integers(2, 200), data=st.data())
def test_farthest_point_sampling_is_greedy(seed, m, data):
    k = data.draw(st.integers(1, m))
    pts = np.random.default_rng(seed).normal(size=(m, 3))
    idx = farthest_point_sampling(pts, k)
    assert len(np.unique(idx)) == k
    from_centroid = np.linalg.norm(pts - pts.mean(axis=0), axis=1)
    assert from_centroid[idx[0]] == pytest.approx(from_centroid.max())
    for i in range(1, k):
        d = cdist(pts, pts[idx[:i]]).min(axis=1)
        assert d[idx[i]] == pytest.approx(d.max())


def test_first_point_is_farthest_from_centroid_and_prefixes_are_templates():
    v, f = unit_box()
    pts = sample_template(v, f, num_points=8, seed=0, oversample=64)
    candidates, _ = sample_surface(v, f, 8 * 64, seed=0)
    far = np.linalg.norm(candidates - candidates.mean(axis=0), axis=1)
    np.testing.assert_array_equal(pts[0], candidates[np.argmax(far)])
    assert np.linalg.norm(pts[0]) > 0.8  # near a corner of the cube
    # Same candidates (16 * 32 == 8 * 64): the shorter template is a prefix of the longer.
    longer = sample_template(v, f, num_points=16, seed=0, oversample=32)
    np.testing.assert_array_equal(longer[:8], pts)


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------


def test_save_load_roundtrip(tmp_path):
    v, f = unit_box()
    pts = sample_template(v, f, num_points=32)
    out = save_template(tmp_path / "sub" / "box.npy", pts)
    assert out == tmp_path / "sub" / "box.npy"
    loaded = load_template(out)
    assert loaded.dtype == np.float64
    np.testing.assert_array_equal(loaded, pts)
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["box.npy"]


def test_save_refuses_bad_points_and_leaves_nothing(tmp_path):
    with pytest.raises(MeshError, match="points.*shape \\(N, 3\\)"):
        save_template(tmp_path / "bad.npy", np.zeros((4, 2)))
    with pytest.raises(MeshError, match="NaN"):
        save_template(tmp_path / "bad.npy", np.full((4, 3), np.nan))
    assert not any(tmp_path.iterdir())


def test_load_errors(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        load_template(tmp_path / "missing.npy")
    np.save(tmp_path / "flat.npy", np.zeros((5, 2)))
    with pytest.raises(MeshError, match=r"flat\.npy.*points.*\(5, 2\)"):
        load_template(tmp_path / "flat.npy")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(MeshError, match="pickle"):
        load_template(tmp_path / "obj.npy")
    (tmp_path / "junk.npy").write_bytes(b"not numpy at all")
    with pytest.raises(MeshError, match="junk.npy"):
        load_template(tmp_path / "junk.npy")
    np.savez(tmp_path / "arch.npz", a=np.zeros((3, 3)))
    with pytest.raises(MeshError, match="npz"):
        load_template(tmp_path / "arch.npz")
    np.save(tmp_path / "str.npy", np.array([["a", "b", "c"]]))
    with pytest.raises(MeshError, match="dtype"):
        load_template(tmp_path / "str.npy")


# ---------------------------------------------------------------------------
# Bad inputs to the sampler
# ---------------------------------------------------------------------------


def test_sampler_input_errors():
    v, f = unit_box()
    with pytest.raises(MeshError, match="'vertices'.*\\(V, 3\\)"):
        sample_template(v[:, :2], f)
    with pytest.raises(MeshError, match="'faces'.*\\(F, 3\\)"):
        sample_template(v, f[:, :2])
    with pytest.raises(MeshError, match="'faces'.*\\[0, 7\\]"):
        sample_template(v, f + 1)
    with pytest.raises(MeshError, match="'faces'.*integer"):
        sample_template(v, f + 0.5)
    with pytest.raises(MeshError, match="'vertices'.*NaN"):
        sample_template(np.where(v > 0, np.nan, v), f)
    with pytest.raises(MeshError, match="zero surface area"):
        sample_template(np.zeros_like(v), f)
    line = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(MeshError, match="zero surface area"):
        sample_template(line, [[0, 1, 2]])
    with pytest.raises(MeshError, match="'num_points'.*>= 1"):
        sample_template(v, f, num_points=0)
    with pytest.raises(MeshError, match="'num_points'"):
        sample_template(v, f, num_points=2.5)
    with pytest.raises(MeshError, match="'oversample'"):
        sample_template(v, f, oversample=0)
    with pytest.raises(MeshError, match="'seed'"):
        sample_template(v, f, seed=-1)
    with pytest.raises(MeshError, match="'k'"):
        farthest_point_sampling(np.zeros((3, 3)), 4)
    # Float faces holding whole numbers are fine.
    assert sample_template(v, f.astype(np.float64), num_points=4).shape == (4, 3)


# ---------------------------------------------------------------------------
# Heading frame
# ---------------------------------------------------------------------------


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_heading_frame_keeps_only_yaw(seed):
    rng = np.random.default_rng(seed)
    root_pos = rng.normal(size=(8, 3))
    root_quat = random_quats(rng, 8)
    pos, quat = heading_frame(root_pos, root_quat)
    np.testing.assert_array_equal(pos, root_pos)  # origin = root position, z kept
    np.testing.assert_allclose(quat[:, 1:3], 0.0, atol=1e-15)  # a pure z rotation
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)
    dyaw = yaw_of_quat(quat) - yaw_of_quat(root_quat)
    np.testing.assert_allclose(np.angle(np.exp(1j * dyaw)), 0.0, atol=1e-12)
    # Its z axis is world z and its x axis is the root's x axis on the floor plane.
    np.testing.assert_allclose(
        quat_apply(quat, [0.0, 0.0, 1.0]), np.tile([0, 0, 1.0], (8, 1)), atol=1e-12
    )
    x_root = quat_apply(root_quat, [1.0, 0.0, 0.0])
    x_floor = x_root * [1.0, 1.0, 0.0]
    x_floor /= np.linalg.norm(x_floor, axis=1, keepdims=True)
    np.testing.assert_allclose(quat_apply(quat, [1.0, 0.0, 0.0]), x_floor, atol=1e-12)


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_heading_output_ignores_root_roll_and_pitch(seed):
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(seed, 6)
    rng = np.random.default_rng(seed + 1)
    # A local roll (about x) then pitch (about y, below 90 deg) keep the heading.
    roll = quat_from_axis_angle(np.tile([1.0, 0.0, 0.0], (6, 1)), rng.uniform(-np.pi, np.pi, 6))
    pitch = quat_from_axis_angle(np.tile([0.0, 1.0, 0.0], (6, 1)), rng.uniform(-1.4, 1.4, 6))
    yaw_only = quat_from_yaw(yaw_of_quat(root_quat))
    tilted = quat_mul(yaw_only, quat_mul(pitch, roll))
    a = template_in_root_frame(root_pos, yaw_only, obj_pos, obj_quat, tmpl)
    b = template_in_root_frame(root_pos, tilted, obj_pos, obj_quat, tmpl)
    np.testing.assert_allclose(a, b, atol=1e-9)
    c = template_in_root_frame(root_pos, tilted, obj_pos, obj_quat, tmpl, frame="pelvis")
    assert not np.allclose(a, c, atol=1e-6)


# ---------------------------------------------------------------------------
# Transform
# ---------------------------------------------------------------------------


@SETTINGS
@given(seed=st.integers(0, 10_000), frame=st.sampled_from(["heading", "pelvis"]))
def test_transform_matches_homogeneous_matrices(seed, frame):
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(seed, 5)
    got = template_in_root_frame(root_pos, root_quat, obj_pos, obj_quat, tmpl, frame=frame)
    assert got.shape == (5, len(tmpl), 3)
    if frame == "heading":
        frame_quat = quat_from_yaw(yaw_of_quat(root_quat))
    else:
        frame_quat = root_quat
    for b in range(5):
        t_frame = homogeneous(root_pos[b], frame_quat[b])
        t_obj = homogeneous(obj_pos[b], obj_quat[b])
        rel = np.linalg.inv(t_frame) @ t_obj
        for n, p in enumerate(tmpl):
            expected = rel @ np.append(p, 1.0)
            np.testing.assert_allclose(got[b, n], expected[:3], atol=1e-10)


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_heading_frame_is_invariant_to_common_yaw_and_translation(seed):
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(seed, 4)
    rng = np.random.default_rng(seed + 7)
    q_g = quat_from_yaw(rng.uniform(-np.pi, np.pi))
    t_g = rng.normal(size=3) * 3.0
    moved = (
        quat_apply(q_g, root_pos) + t_g,
        quat_mul(q_g, root_quat),
        quat_apply(q_g, obj_pos) + t_g,
        quat_mul(q_g, obj_quat),
    )
    a = template_in_root_frame(root_pos, root_quat, obj_pos, obj_quat, tmpl, frame="heading")
    b = template_in_root_frame(*moved, tmpl, frame="heading")
    np.testing.assert_allclose(a, b, atol=1e-9)


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_pelvis_frame_is_invariant_to_any_common_rigid_motion(seed):
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(seed, 4)
    rng = np.random.default_rng(seed + 11)
    q_g = random_quats(rng, 1)[0]
    t_g = rng.normal(size=3) * 3.0
    moved = (
        quat_apply(q_g, root_pos) + t_g,
        quat_mul(q_g, root_quat),
        quat_apply(q_g, obj_pos) + t_g,
        quat_mul(q_g, obj_quat),
    )
    a = template_in_root_frame(root_pos, root_quat, obj_pos, obj_quat, tmpl, frame="pelvis")
    b = template_in_root_frame(*moved, tmpl, frame="pelvis")
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_identity_poses_and_pure_translation():
    tmpl = np.random.default_rng(0).normal(size=(10, 3))
    ident = np.array([[1.0, 0.0, 0.0, 0.0]])
    out = template_in_frame(np.zeros((1, 3)), ident, np.zeros((1, 3)), ident, tmpl)
    np.testing.assert_allclose(out[0], tmpl)
    out = template_in_frame([[1.0, 2.0, 3.0]], ident, [[2.0, 2.0, 2.0]], ident, tmpl)
    np.testing.assert_allclose(out[0], tmpl + [1.0, 0.0, -1.0])


def test_per_batch_templates_unbatched_poses_and_unnormalized_quats():
    root_pos, root_quat, obj_pos, obj_quat, _ = random_poses(0, 3)
    per_batch = np.random.default_rng(1).normal(size=(3, 9, 3))
    out = template_in_root_frame(root_pos, root_quat, obj_pos, obj_quat, per_batch)
    for b in range(3):
        single = template_in_root_frame(
            root_pos[b], root_quat[b], obj_pos[b], obj_quat[b], per_batch[b]
        )
        assert single.shape == (9, 3)
        np.testing.assert_allclose(out[b], single, atol=1e-12)
    scaled = template_in_root_frame(root_pos, 3.0 * root_quat, obj_pos, -0.5 * obj_quat, per_batch)
    np.testing.assert_allclose(scaled, out, atol=1e-12)


def test_transform_input_errors():
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(0, 3)
    with pytest.raises(PoseError, match="'root_quat_wxyz'.*\\(\\.\\.\\., 4\\)") as info:
        template_in_root_frame(root_pos, root_quat[:, :3], obj_pos, obj_quat, tmpl)
    assert isinstance(info.value, ValueError) and isinstance(info.value, VaicError)
    with pytest.raises(PoseError, match="'obj_pos_w'"):
        template_in_frame(root_pos, root_quat, obj_pos[:, :2], obj_quat, tmpl)
    with pytest.raises(PoseError, match="zero quaternion"):
        template_in_frame(root_pos, root_quat, obj_pos, np.zeros((3, 4)), tmpl)
    with pytest.raises(PoseError, match="NaN"):
        template_in_frame(np.full((3, 3), np.nan), root_quat, obj_pos, obj_quat, tmpl)
    with pytest.raises(PoseError, match="batch shapes do not match"):
        template_in_frame(root_pos, root_quat, obj_pos[:2], obj_quat[:2], tmpl)
    with pytest.raises(PoseError, match="batch shapes.*template \\(4,\\)"):
        template_in_frame(root_pos, root_quat, obj_pos, obj_quat, np.zeros((4, 5, 3)))
    with pytest.raises(MeshError, match="'template'"):
        template_in_frame(root_pos, root_quat, obj_pos, obj_quat, np.zeros((5, 2)))
    with pytest.raises(MeshError, match="'template'"):
        template_in_frame(root_pos, root_quat, obj_pos, obj_quat, np.zeros(3))
    with pytest.raises(ConfigError, match="unknown frame 'world'.*heading, pelvis"):
        template_in_root_frame(root_pos, root_quat, obj_pos, obj_quat, tmpl, frame="world")
    with pytest.raises(ConfigError, match="unknown frame"):
        template_in_root_frame_torch(root_pos, root_quat, obj_pos, obj_quat, tmpl, frame="world")
    t = torch.as_tensor
    with pytest.raises(PoseError, match="'frame_quat_wxyz'"):
        template_in_frame_torch(t(root_pos), t(root_quat[:, :3]), t(obj_pos), t(obj_quat), t(tmpl))
    with pytest.raises(MeshError, match="'template'"):
        template_in_frame_torch(t(root_pos), t(root_quat), t(obj_pos), t(obj_quat), t(tmpl[:, :2]))
    with pytest.raises(PoseError, match="batch shapes"):
        template_in_frame_torch(t(root_pos), t(root_quat), t(obj_pos[:2]), t(obj_quat[:2]), t(tmpl))


# ---------------------------------------------------------------------------
# Torch
# ---------------------------------------------------------------------------


@SETTINGS
@given(seed=st.integers(0, 10_000), frame=st.sampled_from(["heading", "pelvis"]))
def test_torch_matches_numpy(seed, frame):
    args = random_poses(seed, 6)
    expected = template_in_root_frame(*args, frame=frame)
    got = template_in_root_frame_torch(*(torch.as_tensor(a) for a in args), frame=frame)
    assert got.dtype == torch.float64 and got.shape == expected.shape
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)
    pos, quat = heading_frame(args[0], args[1])
    pos_t, quat_t = heading_frame_torch(torch.as_tensor(args[0]), torch.as_tensor(args[1]))
    np.testing.assert_allclose(pos_t.numpy(), pos)
    np.testing.assert_allclose(quat_t.numpy(), quat, atol=1e-12)


def test_torch_float32_numpy_template_and_per_batch():
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(3, 4)
    expected = template_in_root_frame(root_pos, root_quat, obj_pos, obj_quat, tmpl)
    f32 = [
        torch.as_tensor(a, dtype=torch.float32) for a in (root_pos, root_quat, obj_pos, obj_quat)
    ]
    got = template_in_root_frame_torch(*f32, tmpl)  # numpy template follows the poses' dtype
    assert got.dtype == torch.float32
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-5)
    per_batch = np.broadcast_to(tmpl, (4, *tmpl.shape)).copy()
    got_b = template_in_root_frame_torch(*f32, torch.as_tensor(per_batch, dtype=torch.float32))
    np.testing.assert_allclose(got_b.numpy(), expected, atol=1e-5)


def test_torch_gradients_flow():
    args = [torch.as_tensor(a).requires_grad_(True) for a in random_poses(5, 3, n_points=6)]
    for frame in ("heading", "pelvis"):
        for a in args:
            a.grad = None
        out = template_in_root_frame_torch(*args, frame=frame)
        out.sum().backward()
        for a in args:
            assert a.grad is not None and torch.isfinite(a.grad).all()
        # The object's position moves every point by the same rotated offset.
        assert args[2].grad.abs().sum() > 0 and args[4].grad.abs().sum() > 0


def test_torch_gradcheck():
    root_pos, root_quat, obj_pos, obj_quat, tmpl = random_poses(9, 2, n_points=4)
    inputs = tuple(
        torch.as_tensor(a).requires_grad_(True)
        for a in (root_pos, root_quat, obj_pos, obj_quat, tmpl)
    )
    for frame in ("heading", "pelvis"):
        assert torch.autograd.gradcheck(
            lambda *xs, frame=frame: template_in_root_frame_torch(*xs, frame=frame), inputs
        )


def test_importing_the_module_does_not_import_torch():
    code = (
        "import sys, hoidata.objects.template; assert 'torch' not in sys.modules, 'torch imported'"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr


@SETTINGS
@given(
    yaw=st.floats(-3.1, 3.1),
    pitch=st.floats(-1.5, 1.5),
    roll=st.floats(-3.1, 3.1),
)
def test_heading_torch_yaw_matches_numpy_for_euler_angles(yaw, pitch, roll):
    assume(abs(abs(pitch) - np.pi / 2) > 1e-3)
    q = quat_mul(
        quat_from_yaw(yaw),
        quat_mul(
            quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch),
            quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), roll),
        ),
    )
    _, qh = heading_frame(np.zeros(3), q)
    _, qh_t = heading_frame_torch(torch.zeros(3, dtype=torch.float64), torch.as_tensor(q))
    np.testing.assert_allclose(qh_t.numpy(), qh, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw_of_quat(qh) - yaw))), 0.0, atol=1e-9)
