"""`vaic commands`: motion files -> the command streams a policy is conditioned on.

Per motion: label contacts, extract v_t and c_t at the policy rate, and write
OUT/<clip>.commands.npz, .commands.mcap, .commands.png and OUT/<clip>.contacts.npz
(docs/commands.md). A bad file is reported (and in the summary table) and the exit code
is 1, the others are still written.
"""

from __future__ import annotations

import dataclasses
import glob
from pathlib import Path
from typing import Literal

from commands.contacts import BODY_OBJECT_THRESHOLD_M, FOOT_FLOOR_THRESHOLD_M
from commands.phase import MIN_PHASE_S
from commands.stream import POLICY_FPS
from commands.velocity import RESOLUTION, SMOOTH_S
from hoidata.errors import VaicError
from hoidata.robot import DEFAULT_ENTRY, DEFAULT_ROBOT, RobotSource
from vaic.cli import Inputs


@dataclasses.dataclass(frozen=True)
class CommandsCommand:
    """Extract the policy commands of motion files: v_t (heading-frame velocity and yaw
    rate, quantized) and c_t (hand-object contact phase) at 50 fps. Writes
    OUT/<clip>.commands.npz, OUT/<clip>.commands.mcap (Foxglove), OUT/<clip>.commands.png
    and OUT/<clip>.contacts.npz; exits 1 if any file failed, the others are written."""

    paths: Inputs
    """Motion files written by `vaic retarget`, folders of them (searched recursively),
    or glob patterns."""
    out: Path = Path("out/commands")
    """Output folder."""
    fps: float = POLICY_FPS
    """Command rate, frames per second (the motion is resampled to it)."""
    resolution: float = RESOLUTION
    """Quantization step of v (m/s and rad/s): values are rounded to multiples of it."""
    min_phase_s: float = MIN_PHASE_S
    """Shortest contact phase (run of c = 0 or 1), seconds; shorter runs are merged."""
    smooth_s: float = SMOOTH_S
    """Savitzky-Golay window of the root trajectory before differentiation, seconds."""
    hands: Literal["either", "both"] = "either"
    """Contact phase from 'either' hand or 'both' hands touching the object."""
    contact_threshold_m: float = BODY_OBJECT_THRESHOLD_M
    """A robot body touches the object within this distance, metres."""
    foot_threshold_m: float = FOOT_FLOOR_THRESHOLD_M
    """A foot touches the floor within this distance, metres."""
    summary: bool = False
    """Print the summary table: per clip, its phases and the ranges of v."""
    no_plot: bool = False
    """Do not write the PNG plot."""
    no_mcap: bool = False
    """Do not write the MCAP file."""
    no_contacts: bool = False
    """Do not write the contact labels (<clip>.contacts.npz)."""
    no_progress: bool = False
    """Hide the progress bar."""
    robot_xml: Path | None = None
    """The MJCF robot the motions were retargeted to (default: the menagerie's G1)."""
    robot: str = DEFAULT_ROBOT
    """mujoco-menagerie robot name."""
    robot_entry: str = DEFAULT_ENTRY
    """Entry point of the menagerie robot."""


def expand_motion_paths(paths: tuple[str, ...] | list[str]) -> list[Path]:
    """Files, folders (motion files in them, recursively) and globs -> motion paths,
    sorted within each argument and de-duplicated. Explicit files are kept as given (a
    bad one fails and is reported)."""
    from hoidata.motion import is_motion_file

    files: list[Path] = []
    for raw in paths:
        text = str(raw)
        if any(ch in text for ch in "*?["):
            matches = [Path(p) for p in sorted(glob.glob(text, recursive=True))]
            if not matches:
                raise VaicError(f"the pattern '{text}' matches no file")
        else:
            matches = [Path(text)]
        for m in matches:
            if m.is_dir():
                files += sorted(
                    p for p in m.rglob("*.npz") if not p.name.startswith(".") and is_motion_file(p)
                )
            else:
                files.append(m)
    return list(dict.fromkeys(files))


def _failure_message(path: Path, exc: Exception) -> str:
    """What went wrong with one input, naming it; an unforeseen error says where it rose
    (as `vaic retarget` does) instead of ending the run with a traceback."""
    if isinstance(exc, VaicError | OSError):
        return str(exc) if str(exc).startswith(str(path)) else f"{path}: {exc}"
    import traceback

    last = traceback.extract_tb(exc.__traceback__)[-1]
    return (
        f"{path}: unexpected {type(exc).__name__}: {exc} "
        f"(at {Path(last.filename).name}:{last.lineno})"
    )


def _validate(cmd: CommandsCommand) -> None:
    """Settings errors fail the whole run (exit 2 from `vaic`), before any file."""
    import math

    import numpy as np

    from commands.phase import HANDS, min_phase_frames
    from commands.velocity import quantize, smoothing_window
    from hoidata.errors import ConfigError
    from hoidata.limits import check_fps

    check_fps(cmd.fps, "--fps")
    quantize(np.zeros(1), cmd.resolution)
    min_phase_frames(cmd.min_phase_s, cmd.fps)
    smoothing_window(cmd.smooth_s, cmd.fps, 3)
    if cmd.hands not in HANDS:
        raise ConfigError(f"--hands: expected one of {', '.join(HANDS)}, got '{cmd.hands}'")
    for name, value in (
        ("--contact-threshold-m", cmd.contact_threshold_m),
        ("--foot-threshold-m", cmd.foot_threshold_m),
    ):
        if not math.isfinite(value) or value < 0:
            raise ConfigError(f"{name}: expected a non-negative distance, got {value}")


def run_commands(cmd: CommandsCommand) -> int:
    """Run `vaic commands`; returns the exit code (1 if any file failed)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from commands.stream import extract_commands, write_outputs
    from commands.summary import ClipSummary, summarize, summary_table

    _validate(cmd)
    console = Console(width=max(Console().width, 120))
    files = expand_motion_paths(cmd.paths)
    if not files:
        raise VaicError(f"no motion files found in {', '.join(cmd.paths)}")
    robot = RobotSource(
        menagerie_name=cmd.robot, menagerie_entry=cmd.robot_entry, xml=cmd.robot_xml
    )
    rows: list[tuple[str, ClipSummary | str]] = []
    failed: list[tuple[Path, str]] = []
    written_count = 0
    with Progress(
        TextColumn("[bold]commands[/bold] {task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        console=console,
        disable=cmd.no_progress,
        transient=True,
    ) as progress:
        task = progress.add_task("", total=len(files))
        claimed: dict[str, Path] = {}
        for path in files:
            progress.update(task, description=path.name)
            try:
                clip = path.name.removesuffix(".npz")
                if clip in claimed:  # its outputs would silently replace the first one's
                    raise VaicError(
                        f"{path}: clip name '{clip}' is also {claimed[clip]}'s, whose outputs "
                        f"in {cmd.out} it would overwrite; run it with another --out"
                    )
                claimed[clip] = path
                stream = extract_commands(
                    path,
                    fps=cmd.fps,
                    resolution=cmd.resolution,
                    min_phase_s=cmd.min_phase_s,
                    smooth_s=cmd.smooth_s,
                    hands=cmd.hands,
                    body_object_threshold_m=cmd.contact_threshold_m,
                    foot_floor_threshold_m=cmd.foot_threshold_m,
                    robot=robot,
                )
                written = write_outputs(
                    stream,
                    cmd.out,
                    mcap=not cmd.no_mcap,
                    png=not cmd.no_plot,
                    contacts=not cmd.no_contacts,
                )
                written_count += 1
                rows.append((stream.clip, summarize(stream)))
                if not cmd.summary:
                    console.print(
                        f"[green]ok[/green] {path} -> "
                        + ", ".join(str(p) for p in written.values())
                    )
            except Exception as exc:  # noqa: BLE001 - one bad file never ends the run
                message = _failure_message(path, exc)
                failed.append((path, message))
                rows.append((path.name, message))
                if not cmd.summary:
                    console.print(f"[red]failed[/red] {message}", markup=True, highlight=False)
            progress.advance(task)
    if cmd.summary:
        console.print(summary_table(rows))
    console.print(
        f"{written_count} written, {len(failed)} failed -> {cmd.out}/"
        + ("" if not failed else "\nfailed:\n" + "\n".join(f"  {e}" for _, e in failed))
    )
    return 1 if failed else 0
