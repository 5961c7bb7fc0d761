"""The one module of eval/ that touches the task env (contract C1): roll a policy out and
record, per env, its first episode with everything the metrics, the success test and the
motion files need.

Through the C1 surface: `env.reset()` / `env.get_observations()`, `env.step(actions)`
(`extras["time_outs"]`, `extras["terminations"]`), `env.step_state` (the `SimState` of the
step, before done envs were reset), `env.frame`, `env.motion`, `env.references`,
`env.backend.body_names` and `env.backend.scene.object_body_id`. A policy is a callable
`policy(obs) -> actions (N, 23)`, optionally with `reset(env_ids)` and `last_object_state`
(the student's predicted s_obj_hat, (N, k)).

Recorded arrays of an env's episode of T steps hold T + 1 samples: the reset state first,
then the state after each policy step; sample k is compared against reference frame
start + k (the frame that step was commanded toward; references and policy at 50 Hz).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from sim.scene import HAND_BODIES


@dataclasses.dataclass
class Episode:
    """One env's first episode (T steps, T + 1 samples with the reset state first)."""

    env: int
    motion_index: int
    clip: str
    start_frame: int
    steps: int
    ended_by: str
    """'fell', 'object lost', 'clip end', 'step limit', or 'terminated' (a termination the
    env's extras["terminations"] does not name)."""
    sim: dict[str, np.ndarray | None]
    """qpos (T+1, nq_robot), body_pos_w / body_quat_w (T+1, B, .), root_pos_w, root_quat_w,
    root_lin_vel_w, root_ang_vel_w, hands_pos_w (T+1, 2, 3), object_* or None,
    object_state_hat (T+1, k) or None (a student policy's prediction; NaN at the reset),
    object_state (T+1, k) or None (the true s_obj of the env's `object_state` group, the
    Object Adapter's target, in its frame), depth_image (T+1, H, W) or None (the depth the
    policy was given at each sample, in metres, 0 = no reading; None when depth is
    zero-filled). Both obs-derived arrays are NaN at a last sample that the env reset."""
    ref: dict[str, np.ndarray | None]
    """The reference over frames start .. start + T (clamped to the clip): the same keys
    (no object_state_hat) plus command_v (T+1, 3), contact_phase (T+1,), frames (T+1,)."""


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().to("cpu", torch.float64).numpy().copy()


def _observations(env):
    reset = getattr(env, "reset", None)
    out = reset() if reset is not None else None
    get = getattr(env, "get_observations", None)
    return get() if get is not None else out


def _depth_metres(env, depth: torch.Tensor) -> np.ndarray:
    """(N, 1, H, W) depth observations -> (N, H, W) metres (0 stays 0: no reading)."""
    cfg = env.cfg.depth
    d = depth.detach().to("cpu", torch.float32).numpy()[:, 0].copy()
    if cfg.noise.normalize:
        d = np.where(d > 0, cfg.near_m + d * (cfg.far_m - cfg.near_m), 0.0).astype(np.float32)
    return d


def _obs_records(env, obs) -> dict[str, np.ndarray]:
    """What the evaluation keeps of an observation: the true object state and the depth
    image (when the env renders depth)."""
    out = {}
    keys = set(obs.keys())
    if "object_state" in keys:
        out["object_state"] = _np(obs["object_state"])
    if "depth" in keys and not env.cfg.depth.zero_fill:
        out["depth_image"] = _depth_metres(env, obs["depth"])
    return out


def run_episodes(env, policy, max_steps: int | None = None) -> list[Episode]:
    """Reset every env of `env` and step until each has ended its first episode (or
    `max_steps` steps); returns one `Episode` per env."""
    obs = _observations(env)
    if hasattr(policy, "reset"):
        policy.reset(torch.arange(env.num_envs, device=env.device))
    n = env.num_envs
    names = list(env.backend.body_names)
    refs = env.references
    nb = len(refs[0].body_names)
    hands = [names.index(b) for b in HAND_BODIES]
    ref_hands = [refs[0].body_names.index(b) for b in HAND_BODIES]
    oid = env.backend.scene.object_body_id
    obody = None if oid is None else oid - 1
    nq_robot = 7 + len(refs[0].joint_names)

    def sample(s) -> dict[str, np.ndarray]:
        out = {
            "qpos": _np(s.qpos[:, :nq_robot]),
            "body_pos_w": _np(s.body_pos_w[:, :nb]),
            "body_quat_w": _np(s.body_quat_w[:, :nb]),
            "root_lin_vel_w": _np(s.body_lin_vel_w[:, 0]),
            "root_ang_vel_w": _np(s.body_ang_vel_w[:, 0]),
            "hands_pos_w": _np(s.body_pos_w[:, hands]),
        }
        if obody is not None:
            out["object_pos_w"] = _np(s.body_pos_w[:, obody])
            out["object_quat_w"] = _np(s.body_quat_w[:, obody])
            out["object_lin_vel_w"] = _np(s.body_lin_vel_w[:, obody])
            out["object_ang_vel_w"] = _np(s.body_ang_vel_w[:, obody])
        return out

    samples = [sample(env.state)]
    hats: list[np.ndarray | None] = [None]
    seen = [_obs_records(env, obs)]
    motion = env.motion.detach().cpu().numpy().copy()
    start = env.frame.detach().cpu().numpy().copy()
    steps = np.zeros(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    ended = ["step limit"] * n
    limit = int(env.max_episode_length) + 1 if max_steps is None else int(max_steps)
    with torch.no_grad():
        for _ in range(limit):
            if not active.any():
                break
            actions = policy(obs)
            hat = getattr(policy, "last_object_state", None)
            obs, _, done, extras = env.step(actions)
            samples.append(sample(env.step_state))
            hats.append(None if hat is None else _np(hat))
            steps[active] += 1
            d = done.detach().cpu().numpy().astype(bool)
            rec = _obs_records(env, obs)
            for v in rec.values():  # a reset env's observation is of its next episode
                v[d] = np.nan
            seen.append(rec)
            time_outs = extras["time_outs"].detach().cpu().numpy().astype(bool)
            terms = extras.get("terminations") or {}
            fell, lost = (
                np.zeros(n, bool) if terms.get(k) is None else terms[k].detach().cpu().numpy()
                for k in ("fell", "object_lost")
            )
            for i in np.flatnonzero(active & d):
                if time_outs[i]:
                    ended[i] = "clip end"
                elif bool(fell[i]):
                    ended[i] = "fell"
                else:
                    ended[i] = "object lost" if bool(lost[i]) else "terminated"
            active &= ~d
    stacked = {k: np.stack([s[k] for s in samples], 1) for k in samples[0]}
    hat_dim = next((h.shape[-1] for h in hats if h is not None), None)
    episodes = []
    for i in range(n):
        t = int(steps[i])
        sim = {k: v[i, : t + 1] for k, v in stacked.items()}
        sim["root_pos_w"] = sim["body_pos_w"][:, 0]
        sim["root_quat_w"] = sim["body_quat_w"][:, 0]
        for k in ("object_pos_w", "object_quat_w", "object_lin_vel_w", "object_ang_vel_w"):
            sim.setdefault(k, None)
        for k in seen[0]:
            sim[k] = np.stack([r[k][i] for r in seen[: t + 1]])
        sim.setdefault("object_state", None)
        sim.setdefault("depth_image", None)
        sim["object_state_hat"] = None
        if hat_dim is not None:
            sim["object_state_hat"] = np.stack(
                [np.full(hat_dim, np.nan) if h is None else h[i] for h in hats[: t + 1]]
            )
        ref = refs[int(motion[i])]
        frames = np.minimum(int(start[i]) + np.arange(t + 1), ref.num_frames - 1)
        r = {
            "frames": frames,
            "qpos": ref.motion.qpos[frames],
            "body_pos_w": ref.motion.body_pos_w[frames],
            "body_quat_w": ref.motion.body_quat_w[frames],
            "root_pos_w": _np(ref.body_pos_w[frames, 0]),
            "root_quat_w": _np(ref.body_quat_w[frames, 0]),
            "root_lin_vel_w": _np(ref.body_lin_vel_w[frames, 0]),
            "root_ang_vel_w": _np(ref.body_ang_vel_w[frames, 0]),
            "hands_pos_w": _np(ref.body_pos_w[frames][:, ref_hands]),
            "command_v": _np(ref.command_v[frames]),
            "contact_phase": _np(ref.contact_phase[frames]),
        }
        has_obj = obody is not None and ref.has_object
        for k in ("object_pos_w", "object_quat_w", "object_lin_vel_w", "object_ang_vel_w"):
            r[k] = _np(getattr(ref, k)[frames]) if has_obj else None
        if not has_obj:
            for k in ("object_pos_w", "object_quat_w", "object_lin_vel_w", "object_ang_vel_w"):
                sim[k] = None
        episodes.append(
            Episode(
                env=i,
                motion_index=int(motion[i]),
                clip=ref.name,
                start_frame=int(start[i]),
                steps=t,
                ended_by=ended[i],
                sim=sim,
                ref=r,
            )
        )
    return episodes
