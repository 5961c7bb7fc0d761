"""Plausible ranges of the numbers vaic reads from files and arguments, checked at the edge.

A value outside them is a mistake (a unit, a typo, a crafted file), never a motion to
process: frame rates from 1 to 1000 fps (mocap records at 30-480, the policy runs at 50),
human heights of 0.5-2.6 m, BVH hierarchies at most 256 joints deep (a human is ~10), and
clip tensors of at most `MAX_CLIP_TENSOR_BYTES` (an hour at 120 fps of OMOMO's 591 columns
is 1 GB in float32) checked before anything is allocated.
"""

from __future__ import annotations

import math

from hoidata.errors import ConfigError

FPS_RANGE = (1.0, 1000.0)
"""Frame rates accepted, frames per second."""
HEIGHT_RANGE_M = (0.5, 2.6)
"""Human heights accepted, metres."""
MAX_BVH_DEPTH = 256
"""Deepest BVH joint nesting read."""
MAX_CLIP_TENSOR_BYTES = 2 * 2**30
"""Largest tensor a clip file may declare."""


def fps_ok(fps: float) -> bool:
    lo, hi = FPS_RANGE
    return isinstance(fps, int | float) and math.isfinite(fps) and lo <= fps <= hi


def check_fps(fps: float, name: str = "fps") -> float:
    """`fps`, or a ConfigError naming the argument where it lies outside `FPS_RANGE`."""
    if not fps_ok(fps):
        lo, hi = FPS_RANGE
        raise ConfigError(f"{name}: expected a frame rate in [{lo:g}, {hi:g}] fps, got {fps}")
    return float(fps)


def check_height(height_m: float, name: str = "human height") -> float:
    lo, hi = HEIGHT_RANGE_M
    if not (math.isfinite(height_m) and lo <= height_m <= hi):
        raise ConfigError(f"{name}: expected a human height in [{lo:g}, {hi:g}] m, got {height_m}")
    return float(height_m)
