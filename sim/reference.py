"""Reference motions for the tracking task: a retargeted motion at the policy rate, with its
commands and the object's template, as torch tensors.

`load_reference(path)` reads a robot motion file (`hoidata.motion`, e.g. the output of
`vaic retarget`), resamples it to 50 fps (`hoidata.resample.resample_motion`: lerp for
positions, slerp for rotations), differentiates it for velocities (central differences),
and attaches the command stream u_t = (v_t, c_t): `<clip>.commands.npz` beside the motion
(from `vaic commands`) when there is one, else computed from the motion
(`commands.stream.commands_from_motion`, a MuJoCo replay of a few seconds).

Shapes: T frames at `fps`, J = 29 joints (model order), B robot bodies (MuJoCo order,
pelvis first). World frame, z up, metres, seconds, quaternions wxyz.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from commands.contacts import foot_floor_contact
from commands.stream import NPZ_SUFFIX, POLICY_FPS, commands_from_motion, read_commands
from hoidata.errors import MotionError
from hoidata.motion import RobotMotion
from hoidata.resample import angular_velocity_w, joint_velocity, linear_velocity, resample_motion


@dataclasses.dataclass(frozen=True)
class ReferenceMotion:
    """One reference clip at the policy rate."""

    name: str
    """Clip name (the motion file's stem)."""
    source: str
    """The motion file."""
    fps: float
    """Frame rate, frames per second (the policy rate, 50)."""
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    joint_pos: Tensor
    """(T, J) rad."""
    joint_vel: Tensor
    """(T, J) rad/s."""
    body_pos_w: Tensor
    """(T, B, 3) m."""
    body_quat_w: Tensor
    """(T, B, 4) wxyz."""
    body_lin_vel_w: Tensor
    """(T, B, 3) m/s."""
    body_ang_vel_w: Tensor
    """(T, B, 3) rad/s, world axes."""
    command_v: Tensor
    """(T, 3) quantized heading-frame [v_x m/s, v_y m/s, v_yaw rad/s]."""
    contact_phase: Tensor
    """(T,) c_t in {0, 1}."""
    foot_contact: Tensor
    """(T, 2) {0, 1}: the left / right foot touches the floor in the retargeted motion
    (`commands.contacts`: the foot-floor labels of the MuJoCo replay)."""
    effector_contact: Tensor
    """(T, 4) {0, 1}: left hand, right hand, left foot, right foot touch the object in the
    retargeted motion (`commands.contacts.EFFECTORS`; zeros without an object)."""
    object_name: str | None = None
    object_pos_w: Tensor | None = None
    """(T, 3) m, or None for a motion without an object."""
    object_quat_w: Tensor | None = None
    """(T, 4) wxyz."""
    object_lin_vel_w: Tensor | None = None
    """(T, 3) m/s."""
    object_ang_vel_w: Tensor | None = None
    """(T, 3) rad/s, world axes."""
    motion: RobotMotion | None = None
    """The motion at `fps` (numpy), e.g. for the object's mesh."""

    @property
    def num_frames(self) -> int:
        return int(self.joint_pos.shape[0])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) / self.fps

    @property
    def has_object(self) -> bool:
        return self.object_pos_w is not None

    def to(self, device: torch.device | str) -> ReferenceMotion:
        """A copy with every tensor on `device`."""
        changes = {
            f.name: getattr(self, f.name).to(device)
            for f in dataclasses.fields(self)
            if isinstance(getattr(self, f.name), Tensor)
        }
        return dataclasses.replace(self, **changes)


def commands_path_for(motion_path: str | Path) -> Path:
    """`<dir>/<clip>.commands.npz` for a motion `<dir>/<clip>.npz` (clip: the name up to
    the first dot, as the viewer groups files)."""
    p = Path(motion_path)
    return p.with_name(p.name.split(".")[0] + NPZ_SUFFIX)


def load_reference(
    path: str | Path,
    *,
    commands_path: str | Path | None = None,
    fps: float = POLICY_FPS,
    dtype: torch.dtype = torch.float32,
    joint_names: tuple[str, ...] | None = None,
) -> ReferenceMotion:
    """The reference of the motion file `path` at `fps` (see the module doc).

    `commands_path`: the command stream to use (default `<clip>.commands.npz` beside the
    motion if it exists, else computed). `joint_names`: the simulation's joints; a motion
    with other joints (another robot) is a `MotionError` naming the file.
    """
    path = Path(path)
    motion = RobotMotion.load(path)
    if joint_names is not None and tuple(motion.joint_names) != tuple(joint_names):
        missing = sorted(set(joint_names) - set(motion.joint_names))
        raise MotionError(
            "the motion's joints are not the simulated robot's "
            f"(expected {len(joint_names)} joints in model order; missing: {missing or 'none'})",
            path=path,
            field="joint_names",
        )
    m = resample_motion(motion, fps)
    if m.num_frames < 2:
        raise MotionError(f"expected at least 2 frames at {fps} fps", path=path, field="qpos")
    clip = path.name.split(".")[0]
    cpath = Path(commands_path) if commands_path is not None else commands_path_for(path)
    feet = effectors = None
    if commands_path is not None or cpath.is_file():
        cmd = read_commands(cpath)
        v, c = cmd["v"], cmd["c"]
        if abs(float(cmd["fps"]) - fps) > 1e-6 or len(v) != m.num_frames:
            raise MotionError(
                f"the commands have {len(v)} frames at {float(cmd['fps'])} fps, the motion "
                f"{m.num_frames} at {fps} fps: rerun `vaic commands` on this motion",
                path=cpath,
                field="v",
            )
        feet, effectors = cmd.get("foot_floor_contact"), cmd.get("effector_object_contact")
    if feet is None or (effectors is None and motion.has_object):
        if motion.has_object:
            stream = commands_from_motion(motion, clip=clip, fps=fps, path=path)
            if feet is None:  # an older commands file: v and c from it, labels recomputed
                v, c = stream.v, stream.c.astype(np.float64)
            feet = stream.labels.foot_floor_contact
            effectors = stream.labels.effector_object_contact
        else:
            feet = foot_floor_contact(m)
    if effectors is None:
        effectors = np.zeros((m.num_frames, 4), dtype=bool)

    def t(a: np.ndarray) -> Tensor:
        return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)

    obj: dict = {}
    if m.has_object:
        obj = {
            "object_name": m.object_name,
            "object_pos_w": t(m.object_pos_w),
            "object_quat_w": t(m.object_quat_w),
            "object_lin_vel_w": t(linear_velocity(m.object_pos_w, fps)),
            "object_ang_vel_w": t(angular_velocity_w(m.object_quat_w, fps)),
        }
    return ReferenceMotion(
        name=clip,
        source=str(path),
        fps=float(fps),
        joint_names=tuple(m.joint_names),
        body_names=tuple(m.body_names),
        joint_pos=t(m.joint_pos),
        joint_vel=t(joint_velocity(m.joint_pos, fps)),
        body_pos_w=t(m.body_pos_w),
        body_quat_w=t(m.body_quat_w),
        body_lin_vel_w=t(linear_velocity(m.body_pos_w, fps)),
        body_ang_vel_w=t(angular_velocity_w(m.body_quat_w, fps)),
        command_v=t(v),
        contact_phase=t(np.asarray(c, dtype=np.float64)),
        foot_contact=t(np.asarray(feet, dtype=np.float64)),
        effector_contact=t(np.asarray(effectors, dtype=np.float64)),
        motion=m,
        **obj,
    )
