"""The terrain's penalty in the batched solver and the terrain pass after it.

Every robot collision capsule is sampled at five points along its axis; a sample closer
to a terrain piece than its radius plus `TERRAIN_MARGIN_M` gets a one-sided row along the
outward normal of the piece's nearest point (exact closest points on the convex piece,
`ConvexShape.closest_points`), weighted like the floor (`SolverConfig.floor_weight`). At
edges and on risers the object penalty's zero-residual band (`penalty_band_m`,
`band_weight_fraction`) keeps the active set from chattering; on top faces, as on the
floor, there is none. The floor penalty (z = 0) stays as it is.
"""

from __future__ import annotations

import numpy as np

from hoidata.terrain import Terrain

TERRAIN_MARGIN_M = 0.001
"""Gap below which the terrain penalty acts (float32 steps stay out of the surface)."""
AXIS_SAMPLES = (0.0, 0.25, 0.5, 0.75, 1.0)
TOP_FACE_NZ = 0.99
"""Nearest-point normals with a z component above this are on a top face (up to 8 degrees
of slope): no zero-residual band there."""


def _piece_spheres(terrain: Terrain) -> tuple[np.ndarray, np.ndarray]:
    centers, radii = [], []
    for p in terrain.pieces:
        c = 0.5 * (p.vertices_w.min(0) + p.vertices_w.max(0))
        centers.append(c)
        radii.append(float(np.linalg.norm(p.vertices_w - c, axis=-1).max()))
    return np.array(centers).reshape(-1, 3), np.array(radii)


def terrain_rows(solver, a_w: np.ndarray, b_w: np.ndarray, rows, terrain: Terrain) -> float:
    """Add the terrain penalty's rows for capsules (T, G) with axis ends a_w, b_w to
    `rows` (`retarget.solver._Rows`); returns the deepest overlap of a capsule sample with
    a piece (metres, >= 0) among the geoms other than the legs' (`solver._support`), for
    the settle check."""
    cfg, g = solver.cfg, solver.geometry
    reach = TERRAIN_MARGIN_M + cfg.penalty_band_m
    centers, radii = _piece_spheres(terrain)
    half = 0.5 * np.linalg.norm(g.b_local - g.a_local, axis=-1)
    mid = 0.5 * (a_w + b_w)
    deepest = 0.0
    for piece, c, rad in zip(terrain.pieces, centers, radii, strict=True):
        near_t, near_g = np.nonzero(
            np.linalg.norm(mid - c, axis=-1) < rad + half + g.radius + reach
        )
        if len(near_t) == 0:
            continue
        for frac in AXIS_SAMPLES:
            p_w = a_w[near_t, near_g] + frac * (b_w[near_t, near_g] - a_w[near_t, near_g])
            bound = (p_w @ piece.shape.plane_normals.T + piece.shape.plane_offsets).max(axis=1)
            sel = np.nonzero(bound - g.radius[near_g] < reach)[0]
            if len(sel) == 0:
                continue
            _, sdist, n_w = piece.shape.closest_points(p_w[sel])
            frame, geom = near_t[sel], near_g[sel]
            gap = sdist - g.radius[geom]
            free = slice(None) if solver._support is None else ~solver._support[geom]
            if gap[free].size:
                deepest = max(deepest, -float(gap[free].min()))
            keep = gap < reach
            if not keep.any():
                continue
            err = np.maximum(0.0, TERRAIN_MARGIN_M - gap[keep])
            # On a top face (normal up) like the floor: no zero-residual band (there its
            # rows, one per sample of every sole capsule, outweighed the foot task and held
            # stance feet ~1 cm up); at edges and on risers the band keeps the active set
            # from chattering.
            w_all = solver._band_weights(err, cfg.floor_weight)
            act = (err > 0) | (n_w[keep][:, 2] < TOP_FACE_NZ)
            w = w_all[act]
            rows.add(
                frame[keep][act], g.body[geom[keep][act]], p_w[sel][keep][act], n_w[keep][act],
                err[act], w,
            )  # fmt: skip
    return deepest


def terrain_pass(tree, geometry, qpos: np.ndarray, terrain: Terrain) -> np.ndarray:
    """Raise the root wherever a capsule sample is still inside a terrain piece: by the
    height that lifts the sample one radius above the piece's top at its xy."""
    kin = tree.forward(qpos)
    a_w = kin.points_w(geometry.body, geometry.a_local)  # (T, G, 3)
    b_w = kin.points_w(geometry.body, geometry.b_local)
    raise_m = np.zeros(len(qpos))
    for frac in AXIS_SAMPLES:
        p = a_w + frac * (b_w - a_w)
        flat = p.reshape(-1, 3)
        dist, _ = terrain.closest(flat)
        dist = dist.reshape(p.shape[:2]) - geometry.radius
        inside = dist < 0
        if not inside.any():
            continue
        top = terrain.height_at(flat[:, :2]).reshape(p.shape[:2])
        need = np.where(inside, top + geometry.radius - p[..., 2], 0.0)
        raise_m = np.maximum(raise_m, need.max(axis=1))
    out = qpos.copy()
    out[:, 2] += np.maximum(raise_m, 0.0)
    return out
