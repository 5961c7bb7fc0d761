"""Roll a policy out in the tracking task and write what happened as motion files.

`run_rollout(env, policy)` steps every env of a `TrackingEnv` from its reset until its first
episode ends (a fall, the object lost, or the clip's end) and records the robot and object
states; `write_rollout` writes, into one folder the viewer opens (`vaic view OUT`):

- `<clip>.npz`: the reference at the policy rate (the main track),
- `<clip>.commands.npz`: its command stream,
- `<clip>.rollout.npz` (env 0) and `<clip>.rollout_<k>.npz` (env k > 0): what the
  simulated robot did (ghost tracks, compared against the reference),
- `<clip>.rollout.json`: per env the episode length, why it ended, the reward sums per term
  and tracking errors.

Policies (`make_policy`): `zero` (hold the current pose), `random` (uniform residuals),
`track` (PD towards the next reference joint positions: open-loop replay), `stand` (the
standing controller of `sim.standing`). Policy files (ONNX only) are loaded above sim/, by
`policy.files.load_policy_file`; `run_rollout` takes any callable `policy(obs) -> actions`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from commands.stream import CommandStream, write_commands_npz
from hoidata.atomic import atomic_path
from hoidata.errors import ConfigError
from hoidata.motion import RobotMotion
from sim.reference import ReferenceMotion
from sim.task import TrackingEnv

Policy = Callable[[dict[str, torch.Tensor]], torch.Tensor]
POLICIES = ("zero", "random", "track", "stand")


def make_policy(
    name: str,
    env: TrackingEnv,
    *,
    random_scale: float = 0.1,
    seed: int = 0,
) -> Policy:
    """The built-in policy `name` (one of `POLICIES`) for `env`: a function of the observation
    dict returning (N, 23) actions."""
    n, a = env.num_envs, env.num_actions
    if name == "zero":
        return lambda obs: torch.zeros((n, a), device=env.device)
    if name == "random":
        gen = torch.Generator().manual_seed(seed)
        return lambda obs: ((2 * torch.rand((n, a), generator=gen) - 1) * random_scale).to(
            env.device
        )
    if name == "track":
        act = torch.as_tensor(env.backend.scene.action_joint_ids, device=env.device)

        def track(obs):
            ref = env.reference(env.frame + 1)
            dq = (ref["joint_pos"] - env.state.joint_pos.to(env.device))[:, act]
            return dq / env.action_scale  # (the env scales actions into residuals)

        return track
    if name == "stand":
        from sim.standing import StandingController

        controller = StandingController.for_backend(env.backend)
        return lambda obs: controller.actions(env.state).to(env.device) / env.action_scale
    raise ConfigError(
        f"unknown policy '{name}': expected one of {', '.join(POLICIES)} (a policy file, "
        "ONNX only, is loaded by policy.files.load_policy_file: vaic sim rollout --policy "
        "FILE.onnx)"
    )


@dataclasses.dataclass
class Rollout:
    """What each env did from its reset to the end of its first episode (E envs)."""

    motion_index: np.ndarray
    """(E,) the reference each env tracked."""
    start_frame: np.ndarray
    """(E,) its first reference frame."""
    qpos: list[np.ndarray]
    """Per env (T_e, nq) MuJoCo qpos, the reset state first."""
    body_pos_w: list[np.ndarray]
    """Per env (T_e, B, 3)."""
    body_quat_w: list[np.ndarray]
    """Per env (T_e, B, 4)."""
    ended_by: list[str]
    """Per env 'fell', 'object lost', 'clip end' or 'step limit'."""
    reward_sums: list[dict[str, float]]
    """Per env the sum of each weighted reward term."""


def run_rollout(env: TrackingEnv, policy: Policy, max_steps: int | None = None) -> Rollout:
    """Reset all envs and step until each has ended its first episode (or `max_steps`)."""
    obs = env.reset()
    n = env.num_envs
    s = env.state
    rec = [[_snapshot(s, i)] for i in range(n)]
    motion_index = env.motion.cpu().numpy().copy()
    start = env.frame.cpu().numpy().copy()
    active = np.ones(n, dtype=bool)
    ended = ["step limit"] * n
    sums: list[dict[str, float]] = [dict() for _ in range(n)]
    limit = int(env.lib.lengths.max()) if max_steps is None else int(max_steps)
    for _ in range(limit):
        if not active.any():
            break
        # the state of the step, before a done env is reset inside `step`
        obs, _, done, extras = env.step(policy(obs))
        pre = env.step_state
        for i in np.flatnonzero(active):
            rec[i].append(_snapshot(pre, i))
            for k, v in extras["reward_terms"].items():
                sums[i][k] = sums[i].get(k, 0.0) + float(v[i])
        d = done.cpu().numpy()
        for i in np.flatnonzero(active & d):
            if bool(extras["time_outs"][i]):
                ended[i] = "clip end"
            else:
                ended[i] = "fell" if bool(extras["terminations"]["fell"][i]) else "object lost"
        active &= ~d
    return Rollout(
        motion_index=motion_index,
        start_frame=start,
        qpos=[np.stack([r[0] for r in e]) for e in rec],
        body_pos_w=[np.stack([r[1] for r in e]) for e in rec],
        body_quat_w=[np.stack([r[2] for r in e]) for e in rec],
        ended_by=ended,
        reward_sums=sums,
    )


def _snapshot(s, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env `i`'s (qpos, body_pos_w, body_quat_w) of a `SimState`, as numpy copies (the
    state may live on a GPU)."""
    return tuple(x[i].detach().cpu().numpy().copy() for x in (s.qpos, s.body_pos_w, s.body_quat_w))


def rollout_motion(env: TrackingEnv, rollout: Rollout, i: int, settings: dict) -> RobotMotion:
    """Env `i`'s rollout as a robot motion (50 fps) with its object, for the viewer."""
    ref = env.references[int(rollout.motion_index[i])]
    m = ref.motion
    nb = len(ref.body_names)
    nq_robot = 7 + len(ref.joint_names)
    obj = {}
    if env.object_body_index is not None and m is not None and m.has_object:
        o = env.object_body_index
        obj = {
            "object_name": m.object_name,
            "object_pos_w": rollout.body_pos_w[i][:, o].astype(np.float64),
            "object_quat_w": rollout.body_quat_w[i][:, o].astype(np.float64),
            "object_mesh_vertices": m.object_mesh_vertices,
            "object_mesh_faces": m.object_mesh_faces,
        }
    return RobotMotion(
        fps=ref.fps,
        qpos=rollout.qpos[i][:, :nq_robot].astype(np.float64),
        joint_names=ref.joint_names,
        body_names=ref.body_names,
        body_pos_w=rollout.body_pos_w[i][:, :nb].astype(np.float64),
        body_quat_w=rollout.body_quat_w[i][:, :nb].astype(np.float64),
        robot=m.robot if m is not None else "",
        source=ref.source,
        settings=settings,
        **obj,
    )


def tracking_errors(env: TrackingEnv, rollout: Rollout, i: int) -> dict[str, float]:
    """Mean errors of env `i` against its reference over the rollout: root position (m),
    joint positions (rad, mean absolute), object position (m)."""
    ref = env.references[int(rollout.motion_index[i])]
    t = len(rollout.qpos[i])
    frames = np.minimum(rollout.start_frame[i] + np.arange(t), ref.num_frames - 1)
    ref_root = ref.body_pos_w[frames, 0].numpy()
    out = {
        "root_pos_error_m": float(
            np.linalg.norm(rollout.body_pos_w[i][:, 0] - ref_root, axis=1).mean()
        ),
        "joint_error_rad": float(
            np.abs(
                rollout.qpos[i][:, 7 : 7 + len(ref.joint_names)] - ref.joint_pos[frames].numpy()
            ).mean()
        ),
    }
    if env.object_body_index is not None and ref.has_object:
        o = env.object_body_index
        err = rollout.body_pos_w[i][:, o] - ref.object_pos_w[frames].numpy()
        out["object_pos_error_m"] = float(np.linalg.norm(err, axis=1).mean())
    return out


def write_reference_files(
    ref: ReferenceMotion, out_dir: Path, motion: RobotMotion | None = None
) -> list[Path]:
    """`<clip>.npz` (`motion`, default the reference at the policy rate) and
    `<clip>.commands.npz` (its command stream) in `out_dir`, atomically."""
    motion = ref.motion if motion is None else motion
    if motion is None:
        raise ConfigError(f"{ref.source}: the reference has no motion to write")
    v = ref.command_v.cpu().numpy().astype(np.float64)
    c = ref.contact_phase.cpu().numpy()
    stream = CommandStream(
        clip=ref.name,
        fps=ref.fps,
        v=v,
        c=c.astype(np.uint8),
        times_s=np.arange(ref.num_frames) / ref.fps,
        v_raw=v,
        contact_raw=c > 0.5,
        source=ref.source,
    )
    paths = [out_dir / f"{ref.name}.npz", out_dir / f"{ref.name}.commands.npz"]
    motion.save(paths[0])
    write_commands_npz(stream, paths[1])
    return paths


def _json_safe(value):
    """`value` with non-finite floats (a diverged reward sum) as None: JSON has no NaN or
    Infinity, and a reader of the summary must not meet `-Infinity`."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_rollout(env: TrackingEnv, rollout: Rollout, out_dir: str | Path, settings: dict) -> dict:
    """Write the rollout files (module doc) into `out_dir`, atomically; returns the summary
    (all envs; `paths`: the `<clip>.rollout.json` written, one per clip with its envs).
    Rollout files of these clips left from an earlier run in `out_dir` are removed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"settings": settings, "envs": []}
    written_refs: set[int] = set()
    for i in range(env.num_envs):
        mi = int(rollout.motion_index[i])
        ref = env.references[mi]
        if mi not in written_refs and ref.motion is not None:
            write_reference_files(ref, out)
            written_refs.add(mi)
        name = f"{ref.name}.rollout.npz" if i == 0 else f"{ref.name}.rollout_{i}.npz"
        rollout_motion(env, rollout, i, {**settings, "env": i}).save(out / name)
        summary["envs"].append(
            {
                "env": i,
                "file": name,
                "clip": ref.name,
                "start_frame": int(rollout.start_frame[i]),
                "steps": len(rollout.qpos[i]) - 1,
                "duration_s": (len(rollout.qpos[i]) - 1) * env.step_dt_s,
                "ended_by": rollout.ended_by[i],
                "reward_sums": rollout.reward_sums[i],
                **tracking_errors(env, rollout, i),
            }
        )
    # one summary per clip; earlier rollout files of these clips that this run did not
    # write (e.g. from a run with more envs) are removed, so the viewer shows only this run
    paths = []
    for clip in sorted({e["clip"] for e in summary["envs"]}):
        envs = [e for e in summary["envs"] if e["clip"] == clip]
        keep = {e["file"] for e in envs}
        for old in out.glob(f"{clip}.rollout*.npz"):
            if old.name not in keep and re.fullmatch(
                rf"{re.escape(clip)}\.rollout(_\d+)?\.npz", old.name
            ):
                old.unlink()
        path = out / f"{clip}.rollout.json"
        with atomic_path(path, suffix=".json") as tmp:
            Path(tmp).write_text(
                json.dumps(
                    _json_safe({"settings": settings, "envs": envs}), indent=2, allow_nan=False
                )
            )
        paths.append(str(path))
    summary["paths"] = paths
    return summary
