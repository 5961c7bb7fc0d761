"""v_t: the root's velocity in the heading frame and its yaw rate, and its quantization.

The heading frame at frame t is the world frame rotated about z by the root's yaw
psi_t (`yaw_of_quat`: the heading of the root's x axis): x forward, y left, z up.

    v_t = [v_x, v_y, v_yaw] = [R_z(-psi_t) d(p_xy)/dt, d(psi)/dt]

Smoothing: the root's horizontal position and its unwrapped yaw are smoothed with a
Savitzky-Golay filter (polynomial order 2, `mode='interp'`: a fit over the window, also
at the clip's ends) over a window of `2 * round(smooth_s * fps / 2) + 1` frames
(default smooth_s = 0.2 s: 11 frames at 50 fps), then differentiated by central
differences (one-sided at the ends; `linear_velocity`). The filter reproduces
polynomials up to order 2 exactly, so a constant velocity or a constant turn rate is
returned exactly. The velocity is turned into the heading frame of the smoothed yaw.

Quantization rounds to the nearest multiple of the resolution, k * resolution, with
ties (v / resolution exactly half-way in floating point) to the even k (`numpy.round`),
so that quantize(-v) == -quantize(v).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from hoidata.errors import ConfigError, MotionError
from hoidata.resample import linear_velocity
from hoidata.rotations import yaw_of_quat

#: Default smoothing window, seconds.
SMOOTH_S = 0.2
#: Polynomial order of the Savitzky-Golay filter.
SMOOTH_POLYORDER = 2
#: Default quantization step of v (m/s for v_x, v_y; rad/s for v_yaw).
RESOLUTION = 0.2


def smoothing_window(smooth_s: float, fps: float, num_frames: int) -> int:
    """The odd Savitzky-Golay window (frames) for `smooth_s` at `fps`, at most the clip's
    length; 1 (no smoothing) when it would not exceed the polynomial order."""
    smooth_s, fps = float(smooth_s), float(fps)
    if not np.isfinite(smooth_s) or smooth_s < 0:
        raise ConfigError(f"smooth_s: expected a non-negative duration in seconds, got {smooth_s}")
    window = 2 * int(round(smooth_s * fps / 2.0)) + 1
    if window > num_frames:
        window = num_frames if num_frames % 2 else num_frames - 1
    return window if window > SMOOTH_POLYORDER else 1


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    if window <= 1:
        return np.asarray(x, dtype=np.float64)
    return savgol_filter(x, window, SMOOTH_POLYORDER, axis=0, mode="interp")


def heading_velocity(
    root_pos_w: np.ndarray,
    root_quat_wxyz: np.ndarray,
    fps: float,
    smooth_s: float = SMOOTH_S,
) -> np.ndarray:
    """(T, 3) [v_x, v_y, v_yaw]: the root's horizontal velocity in its heading frame
    (m/s, x forward, y left) and its yaw rate (rad/s), see the module doc."""
    pos = np.asarray(root_pos_w, dtype=np.float64)
    quat = np.asarray(root_quat_wxyz, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise MotionError(f"expected shape (T, 3), got {pos.shape}", field="root_pos_w")
    if quat.shape != (pos.shape[0], 4):
        raise MotionError(
            f"expected shape ({pos.shape[0]}, 4), got {quat.shape}", field="root_quat_wxyz"
        )
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ConfigError(f"fps: expected a positive frame rate, got {fps}")
    t = pos.shape[0]
    window = smoothing_window(smooth_s, fps, t)
    yaw = _smooth(np.unwrap(yaw_of_quat(quat)), window)
    xy = _smooth(pos[:, :2], window)
    if t < 2:
        return np.zeros((t, 3))
    vel_w = linear_velocity(np.concatenate([xy, np.zeros((t, 1))], axis=1), fps)
    yaw_rate = np.gradient(yaw, 1.0 / fps)
    c, s = np.cos(yaw), np.sin(yaw)
    v_x = c * vel_w[:, 0] + s * vel_w[:, 1]
    v_y = -s * vel_w[:, 0] + c * vel_w[:, 1]
    return np.stack([v_x, v_y, yaw_rate], axis=1)


def quantize(v: np.ndarray, resolution: float = RESOLUTION) -> np.ndarray:
    """`v` rounded to the nearest multiple k * resolution (ties to even k; -0 as 0)."""
    resolution = float(resolution)
    if not np.isfinite(resolution) or resolution <= 0:
        raise ConfigError(f"resolution: expected a positive step, got {resolution}")
    k = np.round(np.asarray(v, dtype=np.float64) / resolution)
    return k * resolution + 0.0
