"""Convex shapes: signed distances, closest points and normals against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import nnls
from scipy.spatial import ConvexHull, Delaunay, cKDTree

from hoidata.errors import MeshError
from hoidata.geometry import ConvexShape, closest_point_on_triangles

SETTINGS = settings(max_examples=50, deadline=None)
seeds = st.integers(0, 2**32 - 1)

HALF = 0.5
CUBE = np.array(list(itertools.product([-HALF, HALF], repeat=3)), dtype=np.float64)


def cube_sdf(p: np.ndarray, half: float = HALF) -> np.ndarray:
    """Exact signed distance to the axis-aligned cube [-half, half]^3."""
    d = np.abs(p) - half
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)


def sample_triangles(tris: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """Points on a barycentric grid of every triangle, and the grid's resolution: every point
    of a triangle lies within that distance of one of its samples."""
    ij = np.array([(i, j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=np.float64) / n
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    pts = a[:, None] + ij[None, :, :1] * (b - a)[:, None] + ij[None, :, 1:] * (c - a)[:, None]
    edges = np.linalg.norm(tris - np.roll(tris, 1, axis=1), axis=-1)
    return pts.reshape(-1, 3), float(edges.max()) / n


def hull_distance_nnls(vertices: np.ndarray, p: np.ndarray) -> float:
    """Exact distance from p to the convex hull of vertices: min |V^T lam - p|, lam >= 0,
    sum lam = 1 (the equality as a heavily weighted row of a non-negative least squares)."""
    weight = 1e4
    a = np.vstack([vertices.T, weight * np.ones(len(vertices))])
    rhs = np.concatenate([p, [weight]])
    lam, _ = nnls(a, rhs, maxiter=2000)
    return float(np.linalg.norm(vertices.T @ lam - p))


def random_cloud(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 30))
    scale = rng.uniform(0.2, 2.0, size=3)
    pts = rng.uniform(-1.0, 1.0, size=(n, 3)) * scale + rng.uniform(-1.0, 1.0, size=3)
    return pts


def check_closest_identities(shape: ConvexShape, q: np.ndarray) -> None:
    """Closest points lie on the surface, normals are unit and q = closest + sd * normal."""
    closest, sd, normal = shape.closest_points(q)
    assert closest.shape == q.shape and normal.shape == q.shape and sd.shape == q.shape[:-1]
    np.testing.assert_allclose(np.linalg.norm(normal, axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(shape.signed_distance(closest), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(q - closest, axis=-1), np.abs(sd), atol=1e-9)
    np.testing.assert_allclose(closest + sd[..., None] * normal, q, atol=1e-9)
    np.testing.assert_allclose(shape.signed_distance(q), sd)


# -- cube ---------------------------------------------------------------------------------


def test_cube_hull_is_outward_wound():
    shape = ConvexShape.from_vertices(CUBE)
    assert shape.triangles.shape == (12, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(shape.plane_normals, axis=1), 1.0, atol=1e-12)
    cross = np.cross(
        shape.triangles[:, 1] - shape.triangles[:, 0], shape.triangles[:, 2] - shape.triangles[:, 0]
    )
    assert (np.einsum("ij,ij->i", cross, shape.plane_normals) > 0).all()
    # Outward: the plane value at the centre is negative, the normal points away from it.
    np.testing.assert_allclose(shape.plane_offsets, -HALF, atol=1e-12)
    centroids = shape.triangles.mean(axis=1)
    assert (np.einsum("ij,ij->i", centroids, shape.plane_normals) > 0).all()


def test_cube_known_values():
    shape = ConvexShape.from_vertices(CUBE)
    q = np.array(
        [
            [0.0, 0.0, 0.0],  # centre: depth 0.5
            [0.4, 0.0, 0.0],  # near the +x face
            [1.5, 0.0, 0.0],  # 1 out of +x
            [1.5, 1.5, 0.0],  # beyond an edge
            [1.5, 1.5, 1.5],  # beyond a corner
            [0.5, 0.2, -0.1],  # on a face
        ]
    )
    expected = [-0.5, -0.1, 1.0, np.sqrt(2.0), np.sqrt(3.0), 0.0]
    np.testing.assert_allclose(shape.signed_distance(q), expected, atol=1e-12)
    closest, _, normal = shape.closest_points(q)
    np.testing.assert_allclose(closest[2], [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(closest[3], [0.5, 0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(closest[4], [0.5, 0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(closest[1], [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(normal[1], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(normal[2], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(normal[4], np.ones(3) / np.sqrt(3.0), atol=1e-12)
    np.testing.assert_allclose(normal[5], [1.0, 0.0, 0.0], atol=1e-12)


@SETTINGS
@given(seeds)
def test_cube_signed_distance_is_analytic(seed):
    rng = np.random.default_rng(seed)
    # Interior points of the cloud are not on the hull and must not change it.
    verts = np.vstack([CUBE, rng.uniform(-0.49, 0.49, size=(10, 3))])
    shape = ConvexShape.from_vertices(verts)
    q = rng.uniform(-1.5, 1.5, size=(64, 3))
    np.testing.assert_allclose(shape.signed_distance(q), cube_sdf(q), atol=1e-12)
    check_closest_identities(shape, q)
    closest = shape.closest_points(q)[0]
    np.testing.assert_allclose(np.abs(closest).max(axis=-1), HALF, atol=1e-12)
    outside = cube_sdf(q) > 0
    np.testing.assert_allclose(closest[outside], np.clip(q[outside], -HALF, HALF), atol=1e-12)


def test_signed_distance_keeps_batch_shape():
    shape = ConvexShape.from_vertices(CUBE)
    q = np.random.default_rng(1).uniform(-1, 1, size=(2, 5, 7, 3))
    closest, sd, normal = shape.closest_points(q)
    assert closest.shape == (2, 5, 7, 3) and sd.shape == (2, 5, 7) and normal.shape == q.shape
    np.testing.assert_allclose(sd, cube_sdf(q), atol=1e-12)
    assert shape.signed_distance(np.zeros(3)).shape == ()


def test_many_points_are_chunked_consistently():
    # More points than one chunk (200_000 // 12 faces) must give the same per-point answers.
    shape = ConvexShape.from_vertices(CUBE)
    q = np.random.default_rng(2).uniform(-1, 1, size=(20_000, 3))
    np.testing.assert_allclose(shape.signed_distance(q), cube_sdf(q), atol=1e-12)


# -- random clouds ------------------------------------------------------------------------


@SETTINGS
@given(seeds)
def test_random_hull_signed_distance_matches_brute_force(seed):
    verts = random_cloud(seed)
    hull = ConvexHull(verts)
    assume(hull.volume > 1e-2)
    shape = ConvexShape.from_vertices(verts)
    rng = np.random.default_rng(seed + 1)
    q = verts.mean(axis=0) + rng.uniform(-2.5, 2.5, size=(24, 3))
    sd = shape.signed_distance(q)

    samples, res = sample_triangles(verts[hull.simplices], 30)
    sampled = cKDTree(samples).query(q)[0]
    # The sampled distance is an upper bound on the true one, within the grid resolution.
    assert (np.abs(sd) <= sampled + 1e-9).all()
    assert (np.abs(sd) >= sampled - res - 1e-9).all()

    inside = Delaunay(verts).find_simplex(q) >= 0
    clear = sampled > res + 1e-6
    assert ((sd < 0) == inside)[clear].all()

    for point, d, is_in in zip(q, sd, inside, strict=True):
        if not is_in:
            np.testing.assert_allclose(d, hull_distance_nnls(verts, point), atol=1e-6)

    check_closest_identities(shape, q)


@SETTINGS
@given(seeds)
def test_random_hull_surface_points_have_zero_distance(seed):
    verts = random_cloud(seed)
    assume(ConvexHull(verts).volume > 1e-2)
    shape = ConvexShape.from_vertices(verts)
    rng = np.random.default_rng(seed + 2)
    bary = rng.dirichlet(np.ones(3), size=len(shape.triangles))
    on_surface = np.einsum("fk,fkd->fd", bary, shape.triangles)
    np.testing.assert_allclose(shape.signed_distance(on_surface), 0.0, atol=1e-9)
    np.testing.assert_allclose(
        shape.signed_distance(shape.triangles.reshape(-1, 3)), 0.0, atol=1e-9
    )
    # Pushed out along the face normal by eps, a face point is eps away.
    eps = 1e-3
    pushed = on_surface + eps * shape.plane_normals
    sd = shape.signed_distance(pushed)
    assert (sd > 0).all() and (sd <= eps + 1e-12).all()


# -- triangles ----------------------------------------------------------------------------


def barycentric(point: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, float]:
    """Barycentric coordinates of the point's projection and its distance off the plane."""
    a, b, c = tri
    m = np.stack([b - a, c - a], axis=1)
    (v, w), *_ = np.linalg.lstsq(m, point - a, rcond=None)
    off = float(np.linalg.norm(a + m @ [v, w] - point))
    return np.array([1.0 - v - w, v, w]), off


@st.composite
def triangles(draw) -> np.ndarray:
    seed = draw(seeds)
    rng = np.random.default_rng(seed)
    tri = rng.uniform(-1.0, 1.0, size=(3, 3))
    area = 0.5 * np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0]))
    assume(area > 1e-2)
    return tri


@SETTINGS
@given(triangles(), seeds)
def test_closest_point_on_triangle_beats_every_sample(tri, seed):
    rng = np.random.default_rng(seed)
    # Points all around the triangle, including each vertex and edge region.
    p = rng.uniform(-2.0, 2.0, size=(60, 3))
    out = closest_point_on_triangles(p, tri[None])
    assert out.shape == (60, 1, 3)
    out = out[:, 0]

    samples, res = sample_triangles(tri[None], 60)
    sampled = cKDTree(samples).query(p)[0]
    got = np.linalg.norm(out - p, axis=-1)
    assert (got <= sampled + 1e-12).all()
    assert (got >= sampled - res - 1e-12).all()

    for point, c in zip(p, out, strict=True):
        lam, off = barycentric(c, tri)
        assert off < 1e-9, "the returned point is off the triangle's plane"
        assert (lam >= -1e-9).all(), f"the returned point is outside the triangle: {lam}"
        # Projection onto a convex set: (p - c) . (x - c) <= 0 for every x of it; the
        # vertices suffice as the expression is linear in x.
        assert ((tri - c) @ (point - c) <= 1e-9).all()


def test_closest_point_on_triangles_many_faces():
    rng = np.random.default_rng(3)
    tris = rng.uniform(-1, 1, size=(7, 3, 3))
    p = rng.uniform(-2, 2, size=(11, 3))
    out = closest_point_on_triangles(p, tris)
    assert out.shape == (11, 7, 3)
    for f in range(7):
        np.testing.assert_array_equal(
            out[:, f], closest_point_on_triangles(p, tris[f : f + 1])[:, 0]
        )


def test_closest_point_on_triangle_regions():
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    p = np.array(
        [
            [0.2, 0.2, 1.0],  # face
            [-1.0, -1.0, 0.5],  # vertex a
            [2.0, -0.5, 0.0],  # vertex b
            [-0.5, 2.0, 0.0],  # vertex c
            [0.5, -1.0, 0.0],  # edge ab
            [-1.0, 0.5, 0.0],  # edge ac
            [1.0, 1.0, 3.0],  # edge bc
        ]
    )
    expected = [
        [0.2, 0.2, 0.0],
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.5, 0.0, 0.0],
        [0.0, 0.5, 0.0],
        [0.5, 0.5, 0.0],
    ]
    np.testing.assert_allclose(closest_point_on_triangles(p, tri[None])[:, 0], expected, atol=1e-15)


def test_closest_point_on_degenerate_triangles_is_finite_and_optimal():
    # A triangle squashed onto a segment [0, 2] on x, and one squashed onto a point.
    tris = np.array(
        [
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
            [[0.3, 0.3, 0.3]] * 3,
        ]
    )
    p = np.random.default_rng(4).uniform(-2, 3, size=(200, 3))
    out = closest_point_on_triangles(p, tris)
    assert np.isfinite(out).all()
    seg = np.stack([np.clip(p[:, 0], 0.0, 2.0), np.zeros(len(p)), np.zeros(len(p))], axis=1)
    for f in (0, 1):
        np.testing.assert_allclose(
            np.linalg.norm(out[:, f] - p, axis=1), np.linalg.norm(seg - p, axis=1), atol=1e-12
        )
    np.testing.assert_allclose(out[:, 2], np.broadcast_to([0.3, 0.3, 0.3], (200, 3)))


# -- errors -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "vertices",
    [
        pytest.param(
            np.c_[np.random.default_rng(5).uniform(size=(10, 2)), np.zeros(10)], id="flat"
        ),
        pytest.param(np.outer(np.arange(6.0), [1.0, 2.0, 3.0]), id="collinear"),
        pytest.param(np.ones((6, 3)), id="one-point-repeated"),
        pytest.param(np.eye(3), id="three-points"),
        pytest.param(np.eye(3)[:1], id="one-point"),
        pytest.param(np.zeros((0, 3)), id="empty"),
        pytest.param(np.vstack([CUBE, [[np.nan, 0.0, 0.0]]]), id="nan"),
        pytest.param(np.vstack([CUBE, [[np.inf, 0.0, 0.0]]]), id="inf"),
        pytest.param(np.random.default_rng(6).uniform(size=(8, 2)), id="2d"),
        pytest.param(np.random.default_rng(7).uniform(size=(2, 8, 3)), id="3d-array"),
    ],
)
def test_degenerate_or_unusable_input_raises_mesh_error(vertices):
    with pytest.raises(MeshError):
        ConvexShape.from_vertices(vertices)


def test_tetrahedron_is_accepted():
    shape = ConvexShape.from_vertices(np.vstack([np.zeros(3), np.eye(3)]))
    assert shape.triangles.shape == (4, 3, 3)
    np.testing.assert_allclose(shape.signed_distance([0.1, 0.1, 0.1]), -0.1, atol=1e-12)
    np.testing.assert_allclose(shape.signed_distance([-1.0, 0.0, 0.0]), 1.0, atol=1e-12)
