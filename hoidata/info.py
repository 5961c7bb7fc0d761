"""Summaries of clip and motion files for `vaic info`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hoidata.motion import RobotMotion, is_motion_file
from hoidata.readers import ClipOptions, load_clip


def describe_file(path: str | Path, spec: Path | None = None) -> dict:
    """A JSON-safe summary of a motion or clip file."""
    path = Path(path)
    if is_motion_file(path):
        return describe_motion(RobotMotion.load(path), path)
    clip = load_clip(path, ClipOptions(spec=spec, require_mesh=False))
    root = clip.role_pos_w("pelvis")
    out = {
        "kind": "clip",
        "format": clip.source_format,
        "name": clip.name,
        "frames": clip.num_frames,
        "fps": clip.fps,
        "duration_s": round(clip.duration_s, 3),
        "joints": len(clip.joint_names),
        "joint_names": list(clip.joint_names),
        "subject": clip.subject,
        "subject_height_m": clip.subject_height_m,
        "estimated_height_m": round(clip.estimated_height_m(), 3),
        "pelvis_travel_m": round(float(np.linalg.norm(root[-1, :2] - root[0, :2])), 3),
        "objects": [
            {
                "name": o.name,
                "mesh": o.mesh_path,
                "first_pos_w": np.round(o.pos_w[0], 4).tolist(),
                "first_quat_wxyz": np.round(o.quat_wxyz[0], 4).tolist(),
            }
            for o in clip.objects
        ],
    }
    return out


def describe_motion(motion: RobotMotion, path: Path) -> dict:
    out = {
        "kind": "motion",
        "name": path.stem,
        "robot": motion.robot,
        "frames": motion.num_frames,
        "fps": motion.fps,
        "duration_s": round((motion.num_frames - 1) / motion.fps, 3),
        "joints": len(motion.joint_names),
        "joint_names": list(motion.joint_names),
        "bodies": len(motion.body_names),
        "object": motion.object_name,
        "source": motion.source,
        "extras": sorted(motion.extras),
    }
    quality = path.with_name(f"{path.stem}.quality.json")
    if quality.is_file():
        try:
            out["quality"] = json.loads(quality.read_text())
        except json.JSONDecodeError:
            out["quality"] = f"unreadable: {quality}"
    return out
