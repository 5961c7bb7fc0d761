"""Resampling a robot motion to another frame rate, and finite-difference velocities.

`resample_motion` puts a motion on a uniform time grid `k / fps` from 0 to the motion's
duration `(T - 1) / motion.fps` (the end included when it falls on the grid): positions
and joint angles are interpolated linearly, every quaternion (root, bodies, object) by
slerp after its sign has been made continuous over time, and per-frame extras (contact
labels and the like) take the nearest source frame.

The velocity helpers use central differences inside the clip and one-sided differences
at its two ends, like `numpy.gradient`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hoidata.errors import ConfigError, MotionError
from hoidata.motion import RobotMotion
from hoidata.rotations import quat_conj, quat_log, quat_mul, quat_normalize, quat_slerp

_SNAP = 1e-9
"""Source frame positions this close to an integer are that frame exactly."""


def _check_fps(fps: float, field: str = "fps") -> float:
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ConfigError(f"{field}: expected a positive frame rate, got {fps}")
    return fps


def quat_continuous(quat_wxyz: np.ndarray) -> np.ndarray:
    """(T, ..., 4) quaternions with signs flipped so that consecutive frames have a
    non-negative dot product (q and -q are the same rotation)."""
    q = np.array(quat_wxyz, dtype=np.float64, copy=True)
    if q.shape[0] < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    # Each flip between t-1 and t flips every later frame too: a running product of signs.
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def resample_times(num_frames: int, src_fps: float, fps: float) -> np.ndarray:
    """Source frame positions (fractional frame indices) of the uniform grid k / fps,
    k = 0, 1, ..., covering the source duration (num_frames - 1) / src_fps."""
    src_fps = _check_fps(src_fps, "motion fps")
    fps = _check_fps(fps)
    duration = (num_frames - 1) / src_fps
    count = int(np.floor(duration * fps + _SNAP)) + 1
    s = np.arange(count, dtype=np.float64) * (src_fps / fps)
    nearest = np.round(s)
    s = np.where(np.abs(s - nearest) < _SNAP * max(1.0, num_frames), nearest, s)
    return np.clip(s, 0.0, num_frames - 1)


def _brackets(s: np.ndarray, num_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if num_frames == 1:
        zero = np.zeros(len(s), dtype=np.int64)
        return zero, zero, np.zeros(len(s))
    i0 = np.minimum(np.floor(s).astype(np.int64), num_frames - 2)
    return i0, i0 + 1, s - i0


def _lerp(x: np.ndarray, i0: np.ndarray, i1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    a = alpha.reshape((-1,) + (1,) * (x.ndim - 1))
    # (1 - a) x0 + a x1 is exact at both ends (a = 0 and a = 1).
    return (1.0 - a) * x[i0] + a * x[i1]


def _slerp(q: np.ndarray, i0: np.ndarray, i1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    q = quat_continuous(quat_normalize(q))
    a = alpha.reshape((-1,) + (1,) * (q.ndim - 2))
    out = quat_slerp(q[i0], q[i1], np.broadcast_to(a, q[i0].shape[:-1]))
    # Keep source samples bit-exact where the grid hits a source frame.
    at0, at1 = alpha == 0.0, alpha == 1.0
    out[at0] = q[i0[at0]]
    out[at1] = q[i1[at1]]
    return quat_continuous(out)


def resample_motion(motion: RobotMotion, fps: float) -> RobotMotion:
    """The motion on the uniform grid k / fps from 0 to its duration (see module doc)."""
    fps = _check_fps(fps)
    t_src = motion.num_frames
    s = resample_times(t_src, motion.fps, fps)
    i0, i1, alpha = _brackets(s, t_src)
    nearest = np.clip(np.floor(s + 0.5).astype(np.int64), 0, t_src - 1)

    qpos = np.concatenate(
        [
            _lerp(motion.qpos[:, 0:3], i0, i1, alpha),
            _slerp(motion.qpos[:, 3:7], i0, i1, alpha),
            _lerp(motion.qpos[:, 7:], i0, i1, alpha),
        ],
        axis=1,
    )
    changes: dict = {
        "fps": fps,
        "qpos": qpos,
        "body_pos_w": _lerp(motion.body_pos_w, i0, i1, alpha),
        "body_quat_w": _slerp(motion.body_quat_w, i0, i1, alpha),
    }
    if motion.object_pos_w is not None:
        changes["object_pos_w"] = _lerp(motion.object_pos_w, i0, i1, alpha)
    if motion.object_quat_w is not None:
        changes["object_quat_w"] = _slerp(motion.object_quat_w, i0, i1, alpha)
    if motion.human_joint_pos_w is not None:
        changes["human_joint_pos_w"] = _lerp(motion.human_joint_pos_w, i0, i1, alpha)
    changes["extras"] = {
        key: (
            np.asarray(value)[nearest]
            if np.ndim(value) >= 1 and np.shape(value)[0] == t_src
            else np.asarray(value)
        )
        for key, value in motion.extras.items()
    }
    settings = dict(motion.settings)
    settings["resampled_from_fps"] = float(motion.fps)
    changes["settings"] = settings
    return dataclasses.replace(motion, **changes)


# -- velocities ------------------------------------------------------------------------


def _frames(x: np.ndarray, name: str, last: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim < 2 or x.shape[-1] != last:
        raise MotionError(f"expected shape (T, ..., {last}), got {x.shape}", field=name)
    return x


def linear_velocity(pos: np.ndarray, fps: float) -> np.ndarray:
    """(T, ..., 3) velocities of positions (T, ..., 3) sampled at `fps`, in units/s.

    Central differences inside, one-sided at the ends; zeros for a single frame."""
    pos = _frames(pos, "pos", 3)
    return _gradient(pos, _check_fps(fps))


def joint_velocity(joint_pos: np.ndarray, fps: float) -> np.ndarray:
    """(T, n) joint velocities of joint angles (T, n) by `numpy.gradient` (rad/s)."""
    joint_pos = np.asarray(joint_pos, dtype=np.float64)
    if joint_pos.ndim < 1:
        raise MotionError(f"expected shape (T, n), got {joint_pos.shape}", field="joint_pos")
    return _gradient(joint_pos, _check_fps(fps))


def _gradient(x: np.ndarray, fps: float) -> np.ndarray:
    if x.shape[0] < 2:
        return np.zeros_like(x)
    return np.gradient(x, 1.0 / fps, axis=0)


def angular_velocity_w(quat_wxyz: np.ndarray, fps: float) -> np.ndarray:
    """(T, ..., 3) world-frame angular velocities (rad/s) of orientations (T, ..., 4) wxyz.

    With q_t mapping the frame to the world, q_b * conj(q_a) is the world-frame rotation
    from a to b; its rotation vector over the time between them is the angular velocity:
    log(q_{t+1} conj(q_{t-1})) / (2 dt) inside, log(q_1 conj(q_0)) / dt and
    log(q_{T-1} conj(q_{T-2})) / dt at the ends. Signs are irrelevant (the log takes the
    shorter way round). Zeros for a single frame."""
    q = quat_normalize(_frames(quat_wxyz, "quat_wxyz", 4))
    fps = _check_fps(fps)
    t = q.shape[0]
    out = np.zeros(q.shape[:-1] + (3,))
    if t < 2:
        return out
    out[0] = quat_log(quat_mul(q[1], quat_conj(q[0]))) * fps
    out[-1] = quat_log(quat_mul(q[-1], quat_conj(q[-2]))) * fps
    if t > 2:
        out[1:-1] = quat_log(quat_mul(q[2:], quat_conj(q[:-2]))) * (fps / 2.0)
    return out
