"""Geometry of objects: the convex hull an object collides with, and signed distances
and closest surface points of query points against it (batched, numpy).

MuJoCo collides a mesh geom through its convex hull, so distances computed here agree
with what the simulator and the quality report (mj_geomDistance) see.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hoidata.errors import MeshError


@dataclasses.dataclass(frozen=True)
class ConvexShape:
    """A convex polytope in its own (object) frame."""

    triangles: np.ndarray
    """(F, 3, 3) hull triangles, outward-wound."""
    plane_normals: np.ndarray
    """(F, 3) outward unit normals."""
    plane_offsets: np.ndarray
    """(F,) offsets b: n . x + b = 0 on the plane, > 0 outside."""

    @classmethod
    def from_vertices(cls, vertices: np.ndarray) -> ConvexShape:
        from scipy.spatial import ConvexHull, QhullError  # (0.15 s to import: here)

        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise MeshError(f"expected (V >= 4, 3) vertices for a convex hull, got shape {v.shape}")
        if not np.isfinite(v).all():
            raise MeshError("mesh vertices hold NaN or inf")
        try:
            hull = ConvexHull(v)
        except QhullError as exc:
            raise MeshError(f"the mesh has no 3D convex hull (flat or degenerate): {exc}") from None
        eq = hull.equations  # outward normals, n.x + b <= 0 inside
        tris = v[hull.simplices]
        # Orient every triangle so that its winding agrees with the outward normal.
        cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        flip = np.einsum("ij,ij->i", cross, eq[:, :3]) < 0
        tris[flip] = tris[flip][:, [0, 2, 1]]
        return cls(triangles=tris, plane_normals=eq[:, :3].copy(), plane_offsets=eq[:, 3].copy())

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (...,) of points (..., 3) to the surface: < 0 inside."""
        return self.closest_points(points)[1]

    def closest_points(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(closest surface points (..., 3), signed distances (...,), outward normals (..., 3)).

        The normal is the unit direction from the surface point to an outside query point,
        and the face normal for points inside or on the surface."""
        from hoidata.kernels import KERNELS

        p = np.asarray(points, dtype=np.float64)
        batch = p.shape[:-1]
        q = np.ascontiguousarray(p.reshape(-1, 3))
        closest, dist, normal = KERNELS.hull_closest_points(
            q, self._tris_c, self._normals_c, self._offsets_c
        )
        return closest.reshape(*batch, 3), dist.reshape(batch), normal.reshape(*batch, 3)

    @property
    def _tris_c(self) -> np.ndarray:
        return _contiguous(self, "triangles")

    @property
    def _normals_c(self) -> np.ndarray:
        return _contiguous(self, "plane_normals")

    @property
    def _offsets_c(self) -> np.ndarray:
        return _contiguous(self, "plane_offsets")

    def closest_points_numpy(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`closest_points` in NumPy (the reference the compiled kernel is tested against)."""
        p = np.asarray(points, dtype=np.float64)
        batch = p.shape[:-1]
        q = p.reshape(-1, 3)
        closest = np.empty_like(q)
        dist = np.empty(len(q))
        normal = np.empty_like(q)
        chunk = max(1, 200_000 // max(1, len(self.triangles)))
        for start in range(0, len(q), chunk):
            sl = slice(start, start + chunk)
            closest[sl], dist[sl], normal[sl] = self._closest_chunk(q[sl])
        return closest.reshape(*batch, 3), dist.reshape(batch), normal.reshape(*batch, 3)

    def _closest_chunk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        planes = q @ self.plane_normals.T + self.plane_offsets  # (N, F)
        inside = planes.max(axis=1) <= 0
        rows = np.arange(len(q))
        # The closest point of an outside point lies on a face that faces it: among the
        # faces of largest plane distance. Test those, not all of them.
        k = min(len(self.triangles), CANDIDATE_FACES)
        cand = np.argpartition(-planes, k - 1, axis=1)[:, :k] if k < len(self.triangles) else None
        if cand is None:
            cp = closest_point_on_triangles(q, self.triangles)  # (N, F, 3)
        else:
            cp = _closest_on_candidates(q, self.triangles[cand])  # (N, k, 3)
        d2 = np.sum((cp - q[:, None, :]) ** 2, axis=-1)
        best = np.argmin(d2, axis=1)
        closest = cp[rows, best]
        unsigned = np.sqrt(d2[rows, best])
        face = np.argmax(planes, axis=1)
        outward = q - closest
        norm = np.linalg.norm(outward, axis=1, keepdims=True)
        normal = np.where(
            (~inside[:, None]) & (norm > 1e-9),
            outward / np.maximum(norm, 1e-12),
            self.plane_normals[face],
        )
        # Inside, the nearest face plane gives the exact depth of a convex shape.
        inside_closest = q - planes[rows, face][:, None] * self.plane_normals[face]
        closest = np.where(inside[:, None], inside_closest, closest)
        signed = np.where(inside, planes[rows, face], unsigned)
        return closest, signed, normal


def _contiguous(shape: ConvexShape, name: str) -> np.ndarray:
    return np.ascontiguousarray(getattr(shape, name), dtype=np.float64)


#: Faces of largest plane distance searched for an outside point's closest point.
CANDIDATE_FACES = 48


def _closest_on_candidates(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Closest points (N, k, 3) of points (N, 3) on their own k triangles (N, k, 3, 3)."""
    return _closest_point_core(
        points[:, None, :], tris[..., 0, :], tris[..., 1, :], tris[..., 2, :]
    )


def closest_point_on_triangles(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Closest points (N, F, 3) on each of F triangles (F, 3, 3) to each of N points (N, 3).

    Ericson's region test (Real-Time Collision Detection, 5.1.5), vectorized."""
    return _closest_point_core(
        points[:, None, :], tris[None, :, 0], tris[None, :, 1], tris[None, :, 2]
    )


def _closest_point_core(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest points on triangles (a, b, c) to points p, all broadcast together."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.sum(ab * ap, -1)
    d2 = np.sum(ac * ap, -1)
    bp = p - b
    d3 = np.sum(ab * bp, -1)
    d4 = np.sum(ac * bp, -1)
    cpt = p - c
    d5 = np.sum(ab * cpt, -1)
    d6 = np.sum(ac * cpt, -1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    eps = 1e-18
    # Face region by default.
    denom = va + vb + vc
    v = vb / np.where(np.abs(denom) < eps, eps, denom)
    w = vc / np.where(np.abs(denom) < eps, eps, denom)
    out = a + ab * v[..., None] + ac * w[..., None]
    # Edge BC.
    t_bc = (d4 - d3) / np.where(np.abs((d4 - d3) + (d5 - d6)) < eps, eps, (d4 - d3) + (d5 - d6))
    m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out = np.where(m[..., None], b + (c - b) * t_bc[..., None], out)
    # Edge AC.
    t_ac = d2 / np.where(np.abs(d2 - d6) < eps, eps, d2 - d6)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(m[..., None], a + ac * t_ac[..., None], out)
    # Edge AB.
    t_ab = d1 / np.where(np.abs(d1 - d3) < eps, eps, d1 - d3)
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(m[..., None], a + ab * t_ab[..., None], out)
    # Vertex regions.
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    return out
