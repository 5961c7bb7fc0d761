"""An evaluation episode's time series, for the plots and the predicted-object overlay:
computed once from its rollout and reference motion files (`eval.run` writes both at the
policy rate, the reset state first).

- the predicted object state s_obj_hat (extra `object_state_hat`, (T+1, k), NaN at the
  reset; sample k is the prediction made from sample k - 1's observation, so it is shown
  at k - 1), decoded in the layout of the task's `object_state_b` (sim.observations): position
  (3) and orientation (6D: the first two columns of the rotation matrix, 6) in the robot's
  root (pelvis) frame, then velocities; k >= 9 gives a pose, 3 <= k < 9 a position only.
  The pose is carried into the world with the rollout's root pose (the frame the student
  predicts in), and the object's template P (`hoidata.objects.template.sample_template` on
  the object's mesh) is posed with it: T(s_obj_hat, P) in the world;
- the per-step errors of eval's metrics (`eval.metrics.position_error`,
  `orientation_error`) of the root and the object against the reference, and of the
  predicted object against the simulated one;
- v_t commanded (extra `command_v`) against achieved: the rollout root's heading-frame
  velocity and yaw rate by `commands.velocity.heading_velocity`, the function the
  commands are made with; c_t (extra `contact_phase`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hoidata.motion import RobotMotion
from hoidata.rotations import mat_to_quat, quat_apply, quat_mul, quat_normalize

TEMPLATE_POINTS = 96
"""Points of the template drawn at the predicted pose."""


@dataclasses.dataclass(frozen=True)
class EpisodeSeries:
    """Everything the episode's plots and overlay draw, per sample (T+1 samples)."""

    t_s: np.ndarray
    contact_phase: np.ndarray | None
    """(T+1,) c_t of the reference, or None (not recorded)."""
    command_v: np.ndarray | None
    """(T+1, 3) v_t commanded [v_x m/s, v_y m/s, v_yaw rad/s], or None."""
    achieved_v: np.ndarray
    """(T+1, 3) the rollout root's heading-frame velocity and yaw rate."""
    root_pos_err_m: np.ndarray
    root_ori_err_rad: np.ndarray
    object_pos_err_m: np.ndarray | None
    object_ori_err_rad: np.ndarray | None
    object_pos_w: np.ndarray | None
    """(T+1, 3) the simulated object's position."""
    hat_pos_w: np.ndarray | None
    """(T+1, 3) the predicted object position in the world (NaN where none), or None."""
    hat_quat_w: np.ndarray | None
    hat_ori_err_rad: np.ndarray | None
    """(T+1,) angle between predicted and simulated object orientation."""
    hat_points_w: np.ndarray | None
    """(T+1, P, 3) float32 template points at the predicted pose (NaN where none)."""
    hat_dim: int | None
    """k of the recorded s_obj_hat, None when the run did not record one."""
    hat_note: str
    """Why no prediction is drawn (empty when one is)."""
    depth_m: np.ndarray | None = None
    """(T+1, H, W) the depth images the policy saw (extra `depth_image`, metres), or None
    (not recorded)."""


def rot6d_to_mat(r6: np.ndarray) -> np.ndarray:
    """(..., 6) first two rotation-matrix columns -> (..., 3, 3), by Gram-Schmidt."""
    a, b = r6[..., :3], r6[..., 3:6]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b - (x * b).sum(-1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def decode_object_state(
    hat: np.ndarray, root_pos_w: np.ndarray, root_quat_w: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """World position (T, 3) and orientation (T, 4) wxyz of a predicted object state in the
    root frame (`object_state_b` layout); (None, None) for k < 3, no orientation for k < 9."""
    k = hat.shape[-1]
    if k < 3:
        return None, None
    pos_w = root_pos_w + quat_apply(root_quat_w, hat[:, :3])
    if k < 9:
        return pos_w, None
    ok = np.isfinite(hat[:, 3:9]).all(-1)
    q_b = np.full((len(hat), 4), np.nan)
    if ok.any():
        q_b[ok] = mat_to_quat(rot6d_to_mat(hat[ok, 3:9]))
    return pos_w, quat_normalize(quat_mul(root_quat_w, q_b))


def _fill(x: np.ndarray) -> np.ndarray:
    """NaN rows replaced by the nearest finite row (for plotting: the reset has none)."""
    x = np.array(x, dtype=np.float64)
    bad = ~np.isfinite(x).reshape(len(x), -1).all(-1)
    if not bad.any() or bad.all():
        return x
    good = np.flatnonzero(~bad)
    idx = good[np.clip(np.searchsorted(good, np.arange(len(x))), 0, len(good) - 1)]
    prev = good[np.clip(np.searchsorted(good, np.arange(len(x))) - 1, 0, len(good) - 1)]
    near = np.where(np.abs(prev - np.arange(len(x))) <= np.abs(idx - np.arange(len(x))), prev, idx)
    x[bad] = x[near[bad]]
    return x


def episode_series(rollout: RobotMotion, reference: RobotMotion) -> EpisodeSeries:
    """The series of an episode from its two motion files."""
    from commands.velocity import heading_velocity
    from eval.metrics import orientation_error, position_error

    n = min(rollout.num_frames, reference.num_frames)
    fps = float(rollout.fps)
    t = np.arange(n) / fps
    ex = rollout.extras
    root_p, root_q = rollout.qpos[:n, :3], rollout.qpos[:n, 3:7]
    ref_p, ref_q = reference.qpos[:n, :3], reference.qpos[:n, 3:7]
    phase = ex.get("contact_phase")
    cmd = ex.get("command_v")
    achieved = heading_velocity(root_p, root_q, fps)
    obj_pe = obj_oe = obj_p = None
    if rollout.has_object and reference.has_object:
        obj_p = rollout.object_pos_w[:n].astype(np.float64)
        obj_q = rollout.object_quat_w[:n].astype(np.float64)
        obj_pe = position_error(obj_p, reference.object_pos_w[:n])
        obj_oe = orientation_error(obj_q, reference.object_quat_w[:n])
    hat = ex.get("object_state_hat")
    hat_p = hat_q = hat_oe = pts = None
    hat_dim = None if hat is None else int(hat.shape[-1])
    note = ""
    if hat is None:
        note = (
            "s_obj_hat not recorded in this run (the policy has no `object_state` output; "
            "a student ONNX policy's is recorded as `object_state_hat`)"
        )
    elif not rollout.has_object:
        note = "s_obj_hat recorded, but the episode has no object to compare it with"
    else:
        # sample k holds the prediction the policy made from the observation of sample
        # k - 1 (before its step): it estimates the object at k - 1, in that root frame
        aligned = np.full((n, hat.shape[-1]), np.nan)
        aligned[: n - 1] = np.asarray(hat[1:n], np.float64)
        hat_p, hat_q = decode_object_state(aligned, root_p, root_q)
        if hat_p is None:
            note = f"s_obj_hat has {hat_dim} values: too few for a position (layout unknown)"
        if hat_q is not None:
            hat_oe = orientation_error(_fill(hat_q), obj_q)
            if rollout.object_mesh_vertices is not None and len(rollout.object_mesh_faces):
                from hoidata.objects.template import sample_template, template_in_frame

                tpl = sample_template(
                    rollout.object_mesh_vertices, rollout.object_mesh_faces, TEMPLATE_POINTS
                )
                ok = np.isfinite(hat_q).all(-1) & np.isfinite(hat_p).all(-1)
                pts = np.full((n, len(tpl), 3), np.nan, dtype=np.float32)
                if ok.any():
                    pts[ok] = template_in_frame(
                        np.zeros(3), np.array([1.0, 0, 0, 0]), hat_p[ok], hat_q[ok], tpl
                    ).astype(np.float32)
            else:
                note = "no object mesh in the rollout: s_obj_hat drawn as a marker"
        elif hat_p is not None:
            note = f"s_obj_hat has {hat_dim} values: position only (no 6D orientation)"
    return EpisodeSeries(
        t_s=t,
        contact_phase=None if phase is None else np.asarray(phase[:n], np.float64),
        command_v=None if cmd is None else np.asarray(cmd[:n], np.float64),
        achieved_v=achieved,
        root_pos_err_m=position_error(root_p, ref_p),
        root_ori_err_rad=orientation_error(root_q, ref_q),
        object_pos_err_m=obj_pe,
        object_ori_err_rad=obj_oe,
        object_pos_w=obj_p,
        hat_pos_w=hat_p,
        hat_quat_w=hat_q,
        hat_ori_err_rad=hat_oe,
        hat_points_w=pts,
        hat_dim=hat_dim,
        hat_note=note,
        depth_m=_depth(ex.get("depth_image"), n),
    )


def _depth(d, n: int) -> np.ndarray | None:
    """(n, H, W) from a recorded (T+1, [1,] H, W) depth array, or None."""
    if d is None:
        return None
    d = np.asarray(d, np.float32)
    if d.ndim == 4 and d.shape[1] == 1:
        d = d[:, 0]
    return d[:n] if d.ndim == 3 else None


def depth_rgb(depth_m: np.ndarray, max_m: float | None = None) -> np.ndarray:
    """A depth image as uint8 RGB (near bright, far dark; 0 / invalid black), 4x upscaled."""
    d = np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0, posinf=0.0)
    top = max_m or (float(d.max()) if d.max() > 0 else 1.0)
    v = np.where(d > 0, 1.0 - np.clip(d / top, 0, 1) * 0.85, 0.0)
    img = (v * 255).astype(np.uint8)
    img = np.repeat(np.repeat(img, 4, axis=0), 4, axis=1)
    return np.stack([img] * 3, axis=-1)


def fill_for_plot(x: np.ndarray) -> np.ndarray:
    """`x` with NaN samples replaced by the nearest finite one (uPlot draws no NaN)."""
    return _fill(x)
