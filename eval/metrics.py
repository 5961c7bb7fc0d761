"""The paper's tracking metrics as pure functions (appendix "Evaluation Metrics").

Every function takes numpy arrays or torch tensors (the result has the type of the first
argument) with time on axis -2 (..., T, 3) or (..., T, 4), world frame, and returns the
per-step error (..., T); `episode_metrics` averages them over an episode's steps.

- position error: ||p - p_ref||_2 (m)
- orientation error: 2 arccos(|<q, q_ref>|) (rad), quaternions wxyz, sign-invariant;
  computed as 2 atan2(||vec(q_ref^-1 q)||, |w(q_ref^-1 q)|), the same angle without
  arccos' loss of precision near zero (tests check it against the arccos form)
- linear / angular velocity error: ||v - v_ref||_2 (m/s, rad/s)
- linear acceleration error: ||a - a_ref||_2 (m/s^2) where a = D(v), D the same finite
  difference operator on the simulated and the reference velocity at the policy rate:
  central differences inside, one-sided at the two ends (`numpy.gradient`, edge order 1)
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch

#: The ten metric keys of results.json, in the paper's column order.
ROOT_METRICS = ("E_rpe", "E_roe", "E_rve", "E_rave", "E_rae")
OBJECT_METRICS = ("E_ope", "E_ooe", "E_ove", "E_oave", "E_oae")
METRIC_KEYS = ROOT_METRICS + OBJECT_METRICS
#: Unit of each metric.
METRIC_UNITS = {
    "E_rpe": "m",
    "E_roe": "rad",
    "E_rve": "m/s",
    "E_rave": "rad/s",
    "E_rae": "m/s^2",
    "E_ope": "m",
    "E_ooe": "rad",
    "E_ove": "m/s",
    "E_oave": "rad/s",
    "E_oae": "m/s^2",
}
#: The policy rate of the protocol, Hz (paper: policy at 50 Hz, references at 50 fps).
POLICY_RATE_HZ = 50.0


def _as_torch(*xs):
    """(tensors as float64, was_numpy) for numpy or torch inputs."""
    was_numpy = isinstance(xs[0], np.ndarray)
    out = tuple(
        torch.from_numpy(np.asarray(x, dtype=np.float64))
        if not isinstance(x, torch.Tensor)
        else x.to(torch.float64)
        for x in xs
    )
    return out, was_numpy


def _ret(x: torch.Tensor, was_numpy: bool):
    return x.numpy() if was_numpy else x


def position_error(p, p_ref):
    """||p - p_ref||_2 per step. (..., T, 3) -> (..., T)."""
    (p, p_ref), np_in = _as_torch(p, p_ref)
    return _ret(torch.linalg.vector_norm(p - p_ref, dim=-1), np_in)


velocity_error = position_error
"""||v - v_ref||_2 per step (linear or angular velocity, world frame). (..., T, 3) -> (..., T)."""


def orientation_error(q, q_ref):
    """2 arccos(|<q, q_ref>|) per step, rad, in [0, pi]. Quaternions wxyz, (..., T, 4), need
    not be normalized (they are normalized here); q and -q give the same error."""
    (q, q_ref), np_in = _as_torch(q, q_ref)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    q_ref = q_ref / torch.linalg.vector_norm(q_ref, dim=-1, keepdim=True)
    # r = conj(q_ref) * q: w = <q_ref, q>, vec = w_r v - w v_r - v_r x v
    w = (q * q_ref).sum(-1)
    vec = q_ref[..., :1] * q[..., 1:] - q[..., :1] * q_ref[..., 1:]
    vec = vec - torch.linalg.cross(q_ref[..., 1:], q[..., 1:], dim=-1)
    angle = 2.0 * torch.atan2(torch.linalg.vector_norm(vec, dim=-1), w.abs())
    return _ret(angle, np_in)


def finite_difference(v, dt_s: float):
    """D(v): the time derivative of a sampled signal, (..., T, 3) -> (..., T, 3), sampled every
    `dt_s` seconds: central differences inside, one-sided at both ends (numpy.gradient with
    edge_order=1). T >= 2."""
    (v,), np_in = _as_torch(v)
    t = v.shape[-2]
    if t < 2:
        raise ValueError(f"a finite difference needs at least 2 samples, got {t}")
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive number, got {dt_s}")
    a = torch.empty_like(v)
    a[..., 0, :] = (v[..., 1, :] - v[..., 0, :]) / dt_s
    a[..., -1, :] = (v[..., -1, :] - v[..., -2, :]) / dt_s
    if t > 2:
        a[..., 1:-1, :] = (v[..., 2:, :] - v[..., :-2, :]) / (2.0 * dt_s)
    return _ret(a, np_in)


def acceleration_error(v, v_ref, dt_s: float = 1.0 / POLICY_RATE_HZ):
    """||D(v) - D(v_ref)||_2 per step: the linear acceleration error with one finite
    difference operator (`finite_difference`) on both velocity signals. (..., T, 3) -> (..., T)."""
    return position_error(finite_difference(v, dt_s), finite_difference(v_ref, dt_s))


def episode_metrics(
    sim: Mapping[str, object],
    ref: Mapping[str, object],
    dt_s: float = 1.0 / POLICY_RATE_HZ,
) -> dict[str, float | None]:
    """The ten metrics of one episode: per-step errors averaged over its T steps.

    `sim` and `ref` hold, over the same T steps (the simulated state after each policy step
    and the reference frame it was commanded toward), `root_pos_w` (T, 3),
    `root_quat_w` (T, 4) wxyz, `root_lin_vel_w` (T, 3), `root_ang_vel_w` (T, 3), and for an
    object `object_pos_w`, `object_quat_w`, `object_lin_vel_w`, `object_ang_vel_w`.
    Object metrics are None without an object; acceleration errors are None for T < 2.
    """
    out: dict[str, float | None] = {}
    for prefix, keys in (("root", ROOT_METRICS), ("object", OBJECT_METRICS)):
        if sim.get(f"{prefix}_pos_w") is None or ref.get(f"{prefix}_pos_w") is None:
            out.update(dict.fromkeys(keys))
            continue
        p, q, v, w = (sim[f"{prefix}_{k}"] for k in ("pos_w", "quat_w", "lin_vel_w", "ang_vel_w"))
        pr, qr, vr, wr = (
            ref[f"{prefix}_{k}"] for k in ("pos_w", "quat_w", "lin_vel_w", "ang_vel_w")
        )
        t = np.shape(p)[-2]
        if t < 1:
            raise ValueError("an episode needs at least one step")
        errors = [
            position_error(p, pr),
            orientation_error(q, qr),
            velocity_error(v, vr),
            velocity_error(w, wr),
            acceleration_error(v, vr, dt_s) if t >= 2 else None,
        ]
        for key, e in zip(keys, errors, strict=True):
            out[key] = None if e is None else float(e.mean())
    return out
