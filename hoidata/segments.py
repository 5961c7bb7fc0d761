"""Closest points between line segments, batched (capsule and sphere distances)."""

from __future__ import annotations

import numpy as np


def closest_points_segments(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (c1 on [p1, q1], c2 on [p2, q2]) for batches of segments (..., 3).

    Degenerate segments (points) are handled. Ericson, Real-Time Collision Detection 5.1.9.
    """
    d1, d2 = q1 - p1, q2 - p2
    r = p1 - p2
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    eps = 1e-12
    denom = a * e - b * b
    s = np.where(
        denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0
    )
    s = np.where(a <= eps, 0.0, s)
    t = np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0)
    # Clamp t and recompute s where needed.
    t_low, t_high = t < 0.0, t > 1.0
    t = np.clip(t, 0.0, 1.0)
    s_low = np.where(a > eps, np.clip(-c / np.where(a > eps, a, 1.0), 0.0, 1.0), 0.0)
    s_high = np.where(a > eps, np.clip((b - c) / np.where(a > eps, a, 1.0), 0.0, 1.0), 0.0)
    s = np.where(t_low, s_low, np.where(t_high, s_high, s))
    s = np.where(a <= eps, 0.0, s)
    return p1 + d1 * s[..., None], p2 + d2 * t[..., None]
