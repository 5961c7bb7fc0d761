"""The pieces that make a batch fast, checked for doing the same thing as the slow path:
the torch-free `.pt` reader, the NumPy OBJ reader, the compiled hull distances, the
per-process caches and the scaled object. No timings here (bench/retarget.py)."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from hoidata.errors import ClipError
from hoidata.torchfile import RefusedTorchFile, UnsupportedTorchFile, read_torch_file

OMOMO_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "omomo"
OMOMO_CLIP = OMOMO_DIR / "sub3_largebox_003.pt"
OMOMO_MESH = OMOMO_DIR / "largebox.obj"


def test_torch_free_reader_matches_torch_load():
    ours = read_torch_file(OMOMO_CLIP)
    theirs = torch.load(OMOMO_CLIP, map_location="cpu", weights_only=True).detach().numpy()
    assert ours.dtype == theirs.dtype and ours.shape == theirs.shape
    np.testing.assert_array_equal(ours, theirs)


def test_torch_free_reader_handles_views_dicts_and_dtypes(tmp_path):
    base = torch.arange(60, dtype=torch.float64).reshape(6, 10)
    view = base[1:5, ::2]  # offset and strides into a shared storage
    path = tmp_path / "t.pt"
    torch.save({"a": view, "b": torch.ones(3, dtype=torch.int32)}, path)
    data = read_torch_file(path)  # a dict is a pickle opcode, not a global: admitted
    np.testing.assert_array_equal(data["a"], view.numpy())
    assert data["b"].dtype == np.int32 and data["b"].tolist() == [1, 1, 1]
    torch.save(view, path)
    np.testing.assert_array_equal(read_torch_file(path), view.numpy())


def test_torch_free_reader_refuses_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pt"
    torch.save(Evil(), path)
    with pytest.raises(RefusedTorchFile, match="print"):
        read_torch_file(path)
    # Through the OMOMO reader: a clear ClipError naming the file, nothing run.
    from hoidata.omomo import read_omomo

    with pytest.raises(ClipError, match="refused"):
        read_omomo(tmp_path / "evil.pt", object_name="box")


def test_torch_free_reader_leaves_other_files_to_torch(tmp_path):
    legacy = tmp_path / "legacy.pt"
    table = torch.load(OMOMO_CLIP, map_location="cpu", weights_only=True).detach()
    torch.save(table, legacy, _use_new_zipfile_serialization=False)
    with pytest.raises(UnsupportedTorchFile):
        read_torch_file(legacy)
    from hoidata.omomo import read_omomo

    clip = read_omomo(legacy, object_name="box")  # read by torch instead
    np.testing.assert_array_equal(clip.joint_pos_w, read_omomo(OMOMO_CLIP).joint_pos_w)
    broken = tmp_path / "broken.pt"
    with zipfile.ZipFile(broken, "w") as z:
        z.writestr("x/data.pkl", pickle.dumps(1))
    assert read_torch_file(broken) == 1  # a plain int: no tensor, but nothing refused


def test_obj_reader_matches_trimesh():
    from hoidata import mesh

    fast = mesh._read_simple_obj(OMOMO_MESH)
    slow = mesh._read_with_trimesh(OMOMO_MESH)
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])
    a = mesh.load_mesh(OMOMO_MESH)
    assert mesh.load_mesh(OMOMO_MESH)[0] is a[0]  # parsed once per process
    assert not a[0].flags.writeable


def test_obj_reader_triangulates_polygons_and_declines_the_rest(tmp_path):
    from hoidata import mesh

    quad = tmp_path / "quad.obj"
    quad.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    v, f = mesh._read_simple_obj(quad)
    assert v.shape == (4, 3) and f.tolist() == [[0, 1, 2], [0, 2, 3]]
    relative = tmp_path / "rel.obj"
    relative.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf -3 -2 -1\n")
    assert mesh._read_simple_obj(relative) is None  # trimesh reads it instead
    grouped = tmp_path / "g.obj"
    grouped.write_text("g part\nv 0 0 0\n")
    assert mesh._read_simple_obj(grouped) is None


def test_compiled_hull_distances_match_numpy(omomo_clip):
    from retarget.cache import convex_shape

    shape = convex_shape(omomo_clip.object.mesh_vertices)
    assert convex_shape(omomo_clip.object.mesh_vertices) is shape  # one hull per mesh
    rng = np.random.default_rng(3)
    points = rng.normal(size=(3000, 3)) * 0.3
    for ours, ref in zip(
        shape.closest_points(points), shape.closest_points_numpy(points), strict=True
    ):
        np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_compiled_hull_distances_near_the_surface(omomo_clip):
    """Points on and just off the hull's faces (where the capsules are), inside and out:
    the compiled kernel's early exit (a face's projection at the largest plane distance
    is the closest point) agrees with the exhaustive NumPy search."""
    from retarget.cache import convex_shape

    shape = convex_shape(omomo_clip.object.mesh_vertices)
    rng = np.random.default_rng(5)
    face = rng.integers(0, len(shape.triangles), 4000)
    bary = rng.dirichlet([1.0, 1.0, 1.0], 4000)
    on = np.einsum("nk,nkj->nj", bary, shape.triangles[face])
    points = on + shape.plane_normals[face] * rng.uniform(-0.02, 0.08, (4000, 1))
    for ours, ref in zip(
        shape.closest_points(points), shape.closest_points_numpy(points), strict=True
    ):
        np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_compiled_hull_distances_along_paths(omomo_clip):
    """Points in sequence, each near the one before, on paths over the hull's faces,
    edges and corners, inside and out: the kernel's start from the face of the point
    before (`hoidata._kernels._on_face`) and its bounding-sphere pruning agree with the
    exhaustive NumPy search; a path's points in shuffled order give the same result."""
    from retarget.cache import convex_shape

    shape = convex_shape(omomo_clip.object.mesh_vertices)
    rng = np.random.default_rng(11)
    verts = shape.triangles.reshape(-1, 3)
    centre = 0.5 * (verts.min(0) + verts.max(0))
    radius = np.linalg.norm(verts - centre, axis=1).max()
    paths = []
    for _ in range(12):  # great circles around the centre, at the surface and off it
        u, v = np.linalg.qr(rng.normal(size=(3, 2)))[0].T
        angle = np.linspace(0.0, 2.0 * np.pi, 400)
        ray = np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * v
        far = centre + ray * 2.0 * radius
        on = shape.closest_points_numpy(far)[0]  # the surface point under each ray
        lift = rng.uniform(-0.02, 0.06) + 0.01 * np.sin(5.0 * angle)
        paths.append(on + ray * lift[:, None])
    points = np.concatenate(paths)
    ref = shape.closest_points_numpy(points)
    for ours, want in zip(shape.closest_points(points), ref, strict=True):
        np.testing.assert_allclose(ours, want, atol=1e-9)
    order = rng.permutation(len(points))
    for ours, want in zip(shape.closest_points(points[order]), ref, strict=True):
        np.testing.assert_allclose(ours, want[order], atol=1e-9)


def test_ik_scene_compiled_once_from_the_hull(omomo_clip):
    import mujoco

    from hoidata.robot import RobotSource
    from retarget.pipeline import ik_scene
    from retarget.robot_map import RobotFrameMap

    verts = omomo_clip.object.mesh_vertices
    scene, _ = ik_scene(RobotSource(), RobotFrameMap(), verts)
    again, _ = ik_scene(RobotSource(), RobotFrameMap(), verts)
    assert again is scene
    # The same collision shape as the full mesh: MuJoCo's hull of either agrees.
    from hoidata.scene import build_scene

    full = build_scene(RobotSource(), verts, omomo_clip.object.mesh_faces)
    boxes = []
    for s in (scene, full):
        data = mujoco.MjData(s.model)
        s.set_object_pose(data, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]))
        mujoco.mj_kinematics(s.model, data)
        g = s.object_geom_id
        mesh = s.model.geom_dataid[g]
        start, count = s.model.mesh_vertadr[mesh], s.model.mesh_vertnum[mesh]
        local = s.model.mesh_vert[start : start + count]
        world = data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T
        boxes.append((world.min(axis=0), world.max(axis=0)))
    np.testing.assert_allclose(boxes[0][0], boxes[1][0], atol=1e-5)
    np.testing.assert_allclose(boxes[0][1], boxes[1][1], atol=1e-5)
    np.testing.assert_allclose(boxes[0][0], verts.min(axis=0) + [0, 0, 1], atol=1e-5)


def test_scaled_object_rests_where_the_original_does(omomo_clip):
    from retarget.targets import scale_object

    for k in (0.5, 1.2):
        scaled = scale_object(omomo_clip, k).object
        ratio = np.ptp(scaled.mesh_vertices, axis=0) / np.ptp(
            omomo_clip.object.mesh_vertices, axis=0
        )
        np.testing.assert_allclose(ratio, k)
        # The lowest point in the first frame (the box on the floor) stays where it was.
        from hoidata.rotations import quat_to_mat

        rot = quat_to_mat(omomo_clip.object.quat_wxyz[0])
        low0 = (omomo_clip.object.mesh_vertices @ rot.T)[:, 2].min()
        low1 = (scaled.mesh_vertices @ rot.T)[:, 2].min()
        assert low1 == pytest.approx(low0, abs=1e-9)


def test_bulk_obj_reader_agrees_with_the_line_reader(monkeypatch):
    """OMOMO's meshes (`v`, `vn`, `f a//a b//b c//c`) take the bulk path, which reads
    the same arrays as the line-by-line one."""
    from hoidata import mesh

    text = OMOMO_MESH.read_text()
    bulk_read = mesh._read_triangle_obj
    bulk = bulk_read(text)
    assert bulk is not None
    monkeypatch.setattr(mesh, "_read_triangle_obj", lambda text: None)
    lines = mesh._read_simple_obj(OMOMO_MESH)
    for a, b in zip(bulk, lines, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert bulk_read("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 4\n") is None
    assert bulk_read("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n") is None
    assert bulk_read("o part\nv 0 0 0\n") is None
    # tokens the bulk parse cannot read leave the file to the line reader
    assert bulk_read("v 0 0 x\nv 1 0 0\nv 0 1 0\nf 1 2 3\n") is None
    assert bulk_read("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2.5 3\n") is None


def test_compiled_object_rows_match_numpy(omomo_clip, monkeypatch):
    """The object penalty's compiled candidate search gives the rows of the NumPy path:
    the same solution on 40 frames of the shared clip with its box, and on its mirror."""
    import dataclasses

    from retarget.pipeline import retarget_clip
    from retarget.solver import BatchSolver
    from retarget.variants import mirrored

    frames = slice(60, 100)  # the box is picked up: hands and arms on it
    objects = tuple(
        dataclasses.replace(o, pos_w=o.pos_w[frames], quat_wxyz=o.quat_wxyz[frames])
        for o in omomo_clip.objects
    )
    clip = omomo_clip.replace(joint_pos_w=omomo_clip.joint_pos_w[frames], objects=objects)
    for c in (clip, mirrored(clip)):
        compiled = retarget_clip(c).motion.qpos
        monkeypatch.setattr(BatchSolver, "compiled_object_rows", False)
        reference = retarget_clip(c).motion.qpos
        monkeypatch.setattr(BatchSolver, "compiled_object_rows", True)
        np.testing.assert_allclose(compiled, reference, atol=1e-6)


def test_hulls_are_stored_and_read_back(omomo_clip, tmp_path, monkeypatch):
    """`convex_shape` stores a mesh's hull in the user cache (hulls/<hash>.npz) and a
    later process reads it back, bit for bit, without computing it (nor importing
    scipy.spatial); a file that is not a whole hull is recomputed and replaced, one that
    others could have written is not trusted, and a cache that cannot be written only
    costs the storing."""
    from hoidata.geometry import ConvexShape
    from retarget import cache

    monkeypatch.setenv("VAIC_CACHE_DIR", str(tmp_path / "cache"))
    verts = omomo_clip.object.mesh_vertices
    cache.clear()
    computed = cache.convex_shape(verts)
    path = cache.hull_file(verts)
    assert path.parent == tmp_path / "cache" / "hulls" and path.is_file()
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left
    cache.clear()  # a new process

    def no_hull(*args):
        raise AssertionError("the hull was computed instead of read")

    with monkeypatch.context() as m:
        m.setattr(ConvexShape, "from_vertices", no_hull)
        stored = cache.convex_shape(verts)
    for field in ("triangles", "plane_normals", "plane_offsets"):
        assert np.array_equal(getattr(stored, field), getattr(computed, field))
    assert cache.hull_file(verts * 1.5) != path  # another mesh, another file
    whole = path.read_bytes()
    for broken in (b"not a hull", whole[: len(whole) // 2]):  # not a zip; truncated
        path.write_bytes(broken)
        cache.clear()
        again = cache.convex_shape(verts)
        assert np.array_equal(again.triangles, computed.triangles)
        with np.load(path, allow_pickle=False) as fixed:
            assert np.array_equal(fixed["plane_offsets"], computed.plane_offsets)
    assert not (path.stat().st_mode & 0o022)
    path.chmod(0o666)  # writable by others: not trusted, recomputed
    cache.clear()
    computed_again = []
    with monkeypatch.context() as m:
        m.setattr(ConvexShape, "from_vertices", lambda v: computed_again.append(1) or computed)
        cache.convex_shape(verts)
    assert computed_again == [1]
    monkeypatch.setenv("VAIC_CACHE_DIR", str(path))  # a file where the folder would be
    cache.clear()
    assert np.array_equal(cache.convex_shape(verts).triangles, computed.triangles)
    cache.clear()
