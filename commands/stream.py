"""The command stream of a motion (v_t, c_t at the policy rate) and its files.

`extract_commands(motion_path)` loads a motion, resamples it to the policy rate (50 fps,
`resample_motion`), labels its contacts on the resampled frames, and derives
v_t (`commands.velocity`) and c_t (`commands.phase`). Writers, each atomic (temporary
file beside the target, then rename):

- `OUT/<clip>.commands.npz`: fps, v, c, t_s, v_raw, ...
- `OUT/<clip>.commands.mcap`: JSON messages on /vaic/commands (and /vaic/contacts) that
  Foxglove opens.
- `OUT/<clip>.commands.png`: v_x, v_y, v_yaw (raw and quantized) and c over time.
- `OUT/<clip>.contacts.npz`: the contact labels and body state (`commands.contacts`).

See docs/commands.md for the keys and the schema.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from commands.contacts import (
    BODY_OBJECT_THRESHOLD_M,
    EFFECTORS,
    FOOT_FLOOR_THRESHOLD_M,
    ContactLabels,
    contacts_path,
    label_contacts,
    save_contacts,
)
from commands.phase import (
    MIN_PHASE_S,
    contact_phase,
    min_phase_frames,
    raw_contact,
    resolve_effectors,
)
from commands.velocity import RESOLUTION, SMOOTH_S, heading_velocity, quantize, smoothing_window
from hoidata.atomic import atomic_path
from hoidata.errors import InputError
from hoidata.motion import RobotMotion
from hoidata.resample import resample_motion
from hoidata.robot import RobotSource

COMMANDS_FORMAT = "vaic.commands"
COMMANDS_FORMAT_VERSION = 1
POLICY_FPS = 50.0
NPZ_SUFFIX = ".commands.npz"
MCAP_SUFFIX = ".commands.mcap"
PNG_SUFFIX = ".commands.png"
COMMANDS_TOPIC = "/vaic/commands"
CONTACTS_TOPIC = "/vaic/contacts"
V_NAMES = ("v_x_mps", "v_y_mps", "v_yaw_radps")


@dataclasses.dataclass(frozen=True)
class CommandStream:
    """The commands of one clip at `fps`: v_t (quantized), c_t, and what they came from."""

    clip: str
    """Clip name (the motion file's stem), names the outputs."""
    fps: float
    """Command rate, frames per second (50: the policy rate)."""
    v: np.ndarray
    """(T, 3) quantized [v_x m/s, v_y m/s, v_yaw rad/s] in the heading frame."""
    c: np.ndarray
    """(T,) uint8 debounced contact phase (1: hand-object contact)."""
    times_s: np.ndarray
    """(T,) time of each frame, k / fps, seconds."""
    v_raw: np.ndarray
    """(T, 3) v before quantization."""
    contact_raw: np.ndarray
    """(T,) bool hand-object contact before debouncing."""
    labels: ContactLabels | None = None
    """The contact labels at `fps` the phase came from."""
    source: str = ""
    """The motion file."""
    settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    """resolution, min_phase_s, smooth_s, hands, thresholds, ..."""

    @property
    def num_frames(self) -> int:
        return int(self.v.shape[0])


def commands_from_motion(
    motion: RobotMotion,
    *,
    clip: str,
    fps: float = POLICY_FPS,
    resolution: float = RESOLUTION,
    min_phase_s: float = MIN_PHASE_S,
    smooth_s: float = SMOOTH_S,
    hands: str = "either",
    effectors: str = "auto",
    body_object_threshold_m: float = BODY_OBJECT_THRESHOLD_M,
    foot_floor_threshold_m: float = FOOT_FLOOR_THRESHOLD_M,
    robot: RobotSource = RobotSource(),
    path: str | Path | None = None,
) -> CommandStream:
    """The command stream of an in-memory motion (see `extract_commands`)."""
    quantize(np.zeros(1), resolution)  # validates the settings before the slow part
    min_frames = min_phase_frames(min_phase_s, fps)
    motion_f = resample_motion(motion, fps)
    labels = label_contacts(
        motion_f,
        robot=robot,
        body_object_threshold_m=body_object_threshold_m,
        foot_floor_threshold_m=foot_floor_threshold_m,
        path=path,
    )
    v_raw = heading_velocity(motion_f.root_pos_w, motion_f.root_quat_wxyz, fps, smooth_s)
    c = contact_phase(labels, fps, min_phase_s, hands=hands, effectors=effectors)
    t = motion_f.num_frames
    settings = {
        "fps": float(fps),
        "source_fps": float(motion.fps),
        "resolution": float(resolution),
        "min_phase_s": float(min_phase_s),
        "min_phase_frames": int(min_frames),
        "smooth_s": float(smooth_s),
        "smooth_window_frames": smoothing_window(smooth_s, fps, t),
        "hands": hands,
        "effectors": resolve_effectors(effectors, labels.object_name),
        **{f"threshold_{k}": v for k, v in labels.thresholds.items()},
    }
    return CommandStream(
        clip=clip,
        fps=float(fps),
        v=quantize(v_raw, resolution),
        c=c,
        times_s=np.arange(t, dtype=np.float64) / float(fps),
        v_raw=v_raw,
        contact_raw=raw_contact(labels, hands, effectors),
        labels=labels,
        source="" if path is None else str(path),
        settings=settings,
    )


def extract_commands(motion_path: str | Path, **settings) -> CommandStream:
    """Load a motion file and extract its commands (docs/commands.md); `settings` are the
    keyword arguments of `commands_from_motion` (fps, resolution, min_phase_s, ...)."""
    motion_path = Path(motion_path)
    motion = RobotMotion.load(motion_path)
    return commands_from_motion(
        motion, clip=motion_path.name.removesuffix(".npz"), path=motion_path, **settings
    )


# -- writers -----------------------------------------------------------------------------
def write_commands_npz(stream: CommandStream, path: str | Path) -> Path:
    """OUT/<clip>.commands.npz (keys in docs/commands.md), atomically."""
    path = Path(path)
    arrays = {
        "format": np.array(COMMANDS_FORMAT),
        "format_version": np.array(COMMANDS_FORMAT_VERSION),
        "clip": np.array(stream.clip),
        "source": np.array(stream.source),
        "fps": np.array(float(stream.fps)),
        "v": stream.v.astype(np.float64),
        "c": stream.c.astype(np.uint8),
        "t_s": stream.times_s.astype(np.float64),
        "v_raw": stream.v_raw.astype(np.float64),
        "contact_raw": stream.contact_raw.astype(bool),
        "v_names": np.array(V_NAMES, dtype=np.str_),
        "settings_json": np.array(json.dumps(stream.settings, sort_keys=True)),
    }
    if stream.labels is not None:
        arrays["hand_object_contact"] = stream.labels.hand_object_contact.astype(bool)
        arrays["foot_floor_contact"] = stream.labels.foot_floor_contact.astype(bool)
        arrays["effector_object_contact"] = stream.labels.effector_object_contact
        arrays["effector_names"] = np.array(EFFECTORS, dtype=np.str_)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return path


def read_commands(path: str | Path) -> dict[str, np.ndarray]:
    """fps, v (T, 3) [v_x, v_y, v_yaw], c (T,), t_s (T,) from `<clip>.commands.npz`, and,
    when the file has them, foot_floor_contact (T, 2) and effector_object_contact (T, 4)."""
    extra: dict[str, np.ndarray] = {}
    try:
        with np.load(path, allow_pickle=False) as z:
            for key, width in (("foot_floor_contact", 2), ("effector_object_contact", 4)):
                if key in z.files:
                    extra[key] = np.asarray(z[key], dtype=bool).reshape(-1, width)
            fps = float(z["fps"])
            v = np.asarray(z["v"], dtype=np.float64).reshape(-1, 3)
            c = np.asarray(z["c"], dtype=np.float64).reshape(-1)
            t_s = (
                np.asarray(z["t_s"], dtype=np.float64).reshape(-1)
                if "t_s" in z.files
                else np.arange(len(v)) / fps
            )
    except Exception as exc:
        raise InputError(
            f"unreadable commands file: {type(exc).__name__}: {exc}", path=path
        ) from None
    if not (len(v) == len(c) == len(t_s)) or fps <= 0:
        raise InputError(
            "commands v, c and t_s differ in length, or fps is not positive", path=path
        )
    if any(len(a) != len(v) for a in extra.values()):
        raise InputError("commands contact labels differ in length from v", path=path)
    return {"fps": np.array(fps), "v": v, "c": c, "t_s": t_s, **extra}


def _time_schema() -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "required": ["sec", "nsec"],
    }


COMMANDS_SCHEMA: dict[str, Any] = {
    "title": "vaic.Commands",
    "description": "Commands at the policy rate: heading-frame velocity v_t and contact phase c_t",
    "type": "object",
    "properties": {
        "timestamp": _time_schema(),
        "frame": {"type": "integer", "minimum": 0},
        "v_x": {
            "type": "number",
            "description": "forward velocity, heading frame, m/s (quantized)",
        },
        "v_y": {
            "type": "number",
            "description": "leftward velocity, heading frame, m/s (quantized)",
        },
        "v_yaw": {"type": "number", "description": "yaw rate, rad/s (quantized)"},
        "c": {"type": "integer", "enum": [0, 1], "description": "contact phase"},
        "v_x_raw": {"type": "number"},
        "v_y_raw": {"type": "number"},
        "v_yaw_raw": {"type": "number"},
    },
    "required": ["timestamp", "v_x", "v_y", "v_yaw", "c"],
}

CONTACTS_SCHEMA: dict[str, Any] = {
    "title": "vaic.Contacts",
    "description": "Per-frame contact labels (1: in contact)",
    "type": "object",
    "properties": {
        "timestamp": _time_schema(),
        "frame": {"type": "integer", "minimum": 0},
        "hand_left": {"type": "integer", "enum": [0, 1]},
        "hand_right": {"type": "integer", "enum": [0, 1]},
        "foot_left": {"type": "integer", "enum": [0, 1]},
        "foot_right": {"type": "integer", "enum": [0, 1]},
        "contact_raw": {"type": "integer", "enum": [0, 1]},
    },
    "required": ["timestamp"],
}


def log_times_ns(times_s: np.ndarray) -> np.ndarray:
    """(T,) int64 nanoseconds of frame times (rounded)."""
    return np.round(np.asarray(times_s, dtype=np.float64) * 1e9).astype(np.int64)


def write_commands_mcap(stream: CommandStream, path: str | Path) -> Path:
    """OUT/<clip>.commands.mcap: JSON messages (JSON-schema channels) on /vaic/commands
    and, with labels, /vaic/contacts; log times in ns from 0 at the first frame."""
    from mcap.writer import Writer

    path = Path(path)
    times_ns = log_times_ns(stream.times_s)
    with atomic_path(path, suffix=".mcap") as tmp, open(tmp, "wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="vaic")
        schema_id = writer.register_schema(
            name="vaic.Commands",
            encoding="jsonschema",
            data=json.dumps(COMMANDS_SCHEMA).encode(),
        )
        channel_id = writer.register_channel(
            topic=COMMANDS_TOPIC, message_encoding="json", schema_id=schema_id
        )
        contacts_id = None
        if stream.labels is not None:
            contacts_schema = writer.register_schema(
                name="vaic.Contacts",
                encoding="jsonschema",
                data=json.dumps(CONTACTS_SCHEMA).encode(),
            )
            contacts_id = writer.register_channel(
                topic=CONTACTS_TOPIC, message_encoding="json", schema_id=contacts_schema
            )
        writer.add_metadata(
            "vaic.commands",
            {
                "clip": stream.clip,
                "source": stream.source,
                "settings_json": json.dumps(stream.settings, sort_keys=True),
            },
        )
        for k, t_ns in enumerate(times_ns):
            t_ns = int(t_ns)
            stamp = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}
            msg = {
                "timestamp": stamp,
                "frame": k,
                "v_x": float(stream.v[k, 0]),
                "v_y": float(stream.v[k, 1]),
                "v_yaw": float(stream.v[k, 2]),
                "c": int(stream.c[k]),
                "v_x_raw": float(stream.v_raw[k, 0]),
                "v_y_raw": float(stream.v_raw[k, 1]),
                "v_yaw_raw": float(stream.v_raw[k, 2]),
            }
            writer.add_message(
                channel_id,
                log_time=t_ns,
                data=json.dumps(msg).encode(),
                publish_time=t_ns,
                sequence=k,
            )
            if contacts_id is not None:
                hand = stream.labels.hand_object_contact[k]
                foot = stream.labels.foot_floor_contact[k]
                cmsg = {
                    "timestamp": stamp,
                    "frame": k,
                    "hand_left": int(hand[0]),
                    "hand_right": int(hand[1]),
                    "foot_left": int(foot[0]),
                    "foot_right": int(foot[1]),
                    "contact_raw": int(stream.contact_raw[k]),
                }
                writer.add_message(
                    contacts_id,
                    log_time=t_ns,
                    data=json.dumps(cmsg).encode(),
                    publish_time=t_ns,
                    sequence=k,
                )
        writer.finish()
    return path


def write_commands_png(stream: CommandStream, path: str | Path) -> Path:
    """OUT/<clip>.commands.png: v_x, v_y, v_yaw (raw and quantized) and c over time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    t = stream.times_s
    fig = Figure(figsize=(10, 8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    labels = (("v_x", "m/s"), ("v_y", "m/s"), ("v_yaw", "rad/s"))
    for i, (name, unit) in enumerate(labels):
        ax = axes[i]
        ax.plot(t, stream.v_raw[:, i], color="0.6", lw=1.0, label=f"{name} raw")
        ax.step(t, stream.v[:, i], where="mid", color="C0", lw=1.5, label=f"{name} quantized")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[3]
    if stream.labels is not None:
        hand = stream.labels.hand_object_contact
        ax.step(t, hand[:, 0] * 0.9, where="mid", color="C2", lw=0.8, alpha=0.7, label="left hand")
        ax.step(t, hand[:, 1] * 0.8, where="mid", color="C3", lw=0.8, alpha=0.7, label="right hand")
    ax.step(t, stream.c, where="mid", color="C1", lw=1.8, label="c (debounced)")
    ax.set_ylim(-0.1, 1.1)
    ax.set_yticks([0, 1])
    ax.set_ylabel("c")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(
        f"{stream.clip}: commands at {stream.fps:g} fps "
        f"(resolution {stream.settings.get('resolution', '?')}, "
        f"min phase {stream.settings.get('min_phase_s', '?')} s)"
    )
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def output_paths(out_dir: str | Path, clip: str) -> dict[str, Path]:
    """The files of one clip in `out_dir`."""
    out_dir = Path(out_dir)
    return {
        "npz": out_dir / f"{clip}{NPZ_SUFFIX}",
        "mcap": out_dir / f"{clip}{MCAP_SUFFIX}",
        "png": out_dir / f"{clip}{PNG_SUFFIX}",
        "contacts": contacts_path(out_dir, clip),
    }


def write_outputs(
    stream: CommandStream,
    out_dir: str | Path,
    *,
    npz: bool = True,
    mcap: bool = True,
    png: bool = True,
    contacts: bool = True,
) -> dict[str, Path]:
    """Write the chosen files of `stream` into `out_dir`; returns them by kind."""
    paths = output_paths(out_dir, stream.clip)
    written: dict[str, Path] = {}
    if npz:
        written["npz"] = write_commands_npz(stream, paths["npz"])
    if contacts and stream.labels is not None:
        written["contacts"] = save_contacts(stream.labels, paths["contacts"], source=stream.source)
    if mcap:
        written["mcap"] = write_commands_mcap(stream, paths["mcap"])
    if png:
        written["png"] = write_commands_png(stream, paths["png"])
    return written
