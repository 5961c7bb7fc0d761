"""Closest points between line segments, batched (capsule and sphere distances)."""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def _clamp01(x: np.ndarray) -> np.ndarray:
    return np.clip(x, 0.0, 1.0)


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    return num / np.where(np.abs(den) > _EPS, den, 1.0)


def closest_points_segments(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (c1 on [p1, q1], c2 on [p2, q2]) for batches of segments (..., 3).

    Degenerate segments (points, as for spheres) are handled. Ericson, Real-Time
    Collision Detection 5.1.9, with its branches as masks."""
    d1, d2 = q1 - p1, q2 - p2
    r = p1 - p2
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    point1, point2 = a <= _EPS, e <= _EPS
    # General case: both are segments.
    denom = a * e - b * b
    s = np.where(denom > _EPS, _clamp01(_safe_div(b * f - c * e, denom)), 0.0)
    t = _safe_div(b * s + f, e)
    s = np.where(
        t < 0.0, _clamp01(_safe_div(-c, a)), np.where(t > 1.0, _clamp01(_safe_div(b - c, a)), s)
    )
    t = _clamp01(t)
    # The second is a point.
    s = np.where(point2, _clamp01(_safe_div(-c, a)), s)
    t = np.where(point2, 0.0, t)
    # The first is a point (or both are).
    s = np.where(point1, 0.0, s)
    t = np.where(point1, np.where(point2, 0.0, _clamp01(_safe_div(f, e))), t)
    return p1 + d1 * s[..., None], p2 + d2 * t[..., None]
