"""The `vaic` command: one subcommand per stage, each configured by a typed dataclass.

vaic retarget PATH... --out DIR     HOI clips -> G1 motions + quality reports
vaic info FILE [--json]             summarize a clip or motion file
"""

from __future__ import annotations

import dataclasses
import glob
import json
import sys
from pathlib import Path
from typing import Annotated

import tyro

from hoidata.atomic import ensure_writable_dir
from hoidata.errors import VaicError
from hoidata.readers import ClipOptions
from hoidata.robot import DEFAULT_ENTRY, DEFAULT_ROBOT, RobotSource
from retarget.config import RetargetConfig


@dataclasses.dataclass(frozen=True)
class RetargetCommand:
    """Retarget human-object clips to the robot: writes OUT/<clip>.npz (the motion) and
    OUT/<clip>.quality.json (its quality report) per clip, then prints a summary table.
    Exits 1 if any clip failed; the others are still written."""

    paths: Annotated[tuple[str, ...], tyro.conf.Positional]
    """Clip files (.pt OMOMO, .npz/.npy with a skeleton spec, .bvh), folders (searched
    recursively) or glob patterns."""
    out: Path = Path("out")
    """Output folder."""
    object_mesh: Path | None = None
    """Mesh of the object (OBJ/STL/PLY), used for every clip."""
    objects: Path | None = None
    """Folder of object meshes found by object name (`largebox.obj` for sub3_largebox_003);
    default: the clip's own folder."""
    workers: int = 1
    """Clips retargeted in parallel processes."""
    skip_existing: bool = False
    """Skip clips whose motion and quality report already exist (resume a batch)."""
    spec: Path | None = None
    """Skeleton spec (YAML/JSON) for generic or BVH input; see docs/skeleton_spec.md."""
    units: str | None = None
    """Length unit of BVH/generic input: m, cm, mm, in (BVH default: guessed)."""
    up_axis: str | None = None
    """Up axis of BVH/generic input: z or y."""
    fps: float | None = None
    """Frame rate of the input, where the file carries none (OMOMO: 30)."""
    human_height: float | None = None
    """Subject height in metres; default: height_dict.pkl beside or above the clip, else
    estimated from the skeleton."""
    robot_xml: Path | None = None
    """An MJCF robot to use instead of the menagerie's model."""
    robot: str = DEFAULT_ROBOT
    """mujoco-menagerie robot name."""
    robot_entry: str = DEFAULT_ENTRY
    """Entry point of the menagerie robot."""
    no_progress: bool = False
    """Hide the progress bars."""
    object_scale: tuple[float, ...] = ()
    """Object scales to retarget each clip for (e.g. 0.5 0.8 1.2): one motion per scale,
    OUT/<clip>_scale<k>.npz, with the hands on the scaled object's surface."""
    config: RetargetConfig = dataclasses.field(default_factory=RetargetConfig)
    """Retargeting settings."""


@dataclasses.dataclass(frozen=True)
class ExportCommand:
    """Export motion files for training and viewing tools: mjlab / BeyondMimic npz (50 fps
    with velocities), GMR pickle, or USD (Isaac Sim, usdview). Writes
    OUT/<clip>.mjlab.npz, OUT/<clip>.gmr.pkl or OUT/<clip>.usd; exits 1 if any failed."""

    paths: Annotated[tuple[str, ...], tyro.conf.Positional]
    """Motion files written by `vaic retarget`, folders of them, or globs."""
    format: str = "mjlab"
    """mjlab, gmr or usd."""
    out: Path = Path("out/export")
    """Output folder."""
    fps: float = 50.0
    """Frame rate of the mjlab export (GMR and USD keep the motion's)."""
    robot_xml: Path | None = None
    """MJCF whose visual meshes go into a USD stage (default: the menagerie G1)."""


@dataclasses.dataclass(frozen=True)
class InfoCommand:
    """Summarize a clip (.pt, .npz/.npy with spec, .bvh) or a vaic motion file (.npz)."""

    file: Annotated[Path, tyro.conf.Positional]
    """The file to describe."""
    json: bool = False
    """Print JSON instead of a table."""
    spec: Path | None = None
    """Skeleton spec for generic input."""


def run_retarget(cmd: RetargetCommand) -> int:
    from rich.console import Console

    from retarget.batch import BatchJob, expand_inputs, run_batch
    from retarget.quality import QualityReport, quality_table

    console = Console(width=max(Console().width, 150))
    if cmd.workers < 1:
        raise VaicError(f"--workers must be >= 1, got {cmd.workers}")
    if cmd.object_mesh is not None and not cmd.object_mesh.is_file():
        raise VaicError(f"{cmd.object_mesh}: --object-mesh: file not found")
    if cmd.objects is not None and not cmd.objects.is_dir():
        raise VaicError(f"{cmd.objects}: --objects: folder not found")
    if not cmd.paths:
        raise VaicError("give at least one clip file, folder or glob (see vaic retarget --help)")
    ensure_writable_dir(cmd.out)  # before any clip is retargeted
    clips = expand_inputs(list(cmd.paths))
    if not clips:
        raise VaicError(f"no clip files found in {', '.join(cmd.paths)}")
    config = cmd.config
    if cmd.human_height is not None:
        config = dataclasses.replace(config, human_height_m=cmd.human_height)
    options = ClipOptions(
        spec=cmd.spec,
        units=cmd.units,
        up_axis=cmd.up_axis,
        fps=cmd.fps,
        human_height_m=cmd.human_height,
        object_mesh=cmd.object_mesh,
        objects_dir=cmd.objects,
    )
    robot = RobotSource(
        menagerie_name=cmd.robot, menagerie_entry=cmd.robot_entry, xml=cmd.robot_xml
    )
    for k in cmd.object_scale:
        if not 0.05 <= k <= 20:
            raise VaicError(f"--object-scale: each scale must lie in [0.05, 20], got {k:g}")
    if cmd.object_scale:
        jobs = [
            BatchJob(
                p,
                cmd.out,
                options,
                dataclasses.replace(config, object_scale=k),
                robot,
                tag=f"_scale{k:g}",
            )  # fmt: skip
            for p in clips
            for k in cmd.object_scale
        ]
    else:
        jobs = [BatchJob(p, cmd.out, options, config, robot) for p in clips]
    outcomes = run_batch(
        jobs,
        workers=cmd.workers,
        skip_existing=cmd.skip_existing,
        show_progress=not cmd.no_progress,
    )
    rows = []
    for o in outcomes:
        if o.status == "failed":
            rows.append((o.name, o.error or "failed"))
        else:
            fields = {f.name for f in dataclasses.fields(QualityReport)}
            rows.append(
                (
                    o.name,
                    QualityReport.from_dict({k: v for k, v in o.quality.items() if k in fields}),
                )
            )
    console.print(quality_table(rows))
    failed = [o for o in outcomes if o.status == "failed"]
    ok = sum(o.status == "ok" for o in outcomes)
    skipped = sum(o.status == "skipped" for o in outcomes)
    console.print(
        f"{ok} retargeted, {skipped} skipped, {len(failed)} failed -> {cmd.out}/"
        + (
            ""
            if not failed
            else "\nfailed:\n" + "\n".join(f"  {o.name}: {o.error}" for o in failed)
        )
    )
    return 1 if failed else 0


def run_export(cmd: ExportCommand) -> int:
    from rich.console import Console
    from rich.markup import escape

    from hoidata.motion import RobotMotion, is_motion_file
    from retarget.export import default_suffix, export_motion

    console = Console(width=max(Console().width, 120))
    default_suffix(cmd.format)  # unknown formats fail here, listing the valid ones
    files: list[Path] = []
    for raw in cmd.paths:
        matches = [Path(p) for p in sorted(glob.glob(raw, recursive=True))] or [Path(raw)]
        for m in matches:
            files += sorted(p for p in m.rglob("*.npz") if is_motion_file(p)) if m.is_dir() else [m]
    if not files:
        raise VaicError(f"no motion files found in {', '.join(cmd.paths)}")
    ensure_writable_dir(cmd.out)
    robot = RobotSource(xml=cmd.robot_xml)
    failed = []
    for path in files:
        target = cmd.out / f"{path.stem}.{cmd.format}.{default_suffix(cmd.format)}"
        if cmd.format == "usd":
            target = cmd.out / f"{path.stem}.usd"
        try:
            export_motion(RobotMotion.load(path), cmd.format, target, fps=cmd.fps, robot=robot)
            console.print(f"[green]ok[/green] {path} -> {target}")
        except VaicError as exc:
            failed.append(path)
            message = str(exc)
            if str(path) not in message:  # e.g. a motion too short to export: say which file
                message = f"{path}: {message}"
            console.print(f"[red]failed[/red] {escape(message)}")
    console.print(f"{len(files) - len(failed)} exported, {len(failed)} failed -> {cmd.out}/")
    return 1 if failed else 0


def run_info(cmd: InfoCommand) -> int:
    from hoidata.info import describe_file

    summary = describe_file(cmd.file, spec=cmd.spec)
    if cmd.json:
        print(json.dumps(summary, indent=2, sort_keys=False))
    else:
        from rich.console import Console
        from rich.table import Table

        table = Table(title=str(cmd.file), show_header=False)
        for key, value in summary.items():
            table.add_row(key, value if isinstance(value, str) else json.dumps(value))
        Console().print(table)
    return 0


def _commands_entry():
    from vaic.commands_cli import CommandsCommand, run_commands

    return CommandsCommand, run_commands


def _objects_entry():
    from vaic.objects_cli import ObjectsCommand, run_objects

    return ObjectsCommand, run_objects


def _sim_entry():
    from vaic.sim_cli import SimCommand, run_sim

    return SimCommand, run_sim


def _view_entry():
    from vaic.view_cli import ViewCommand, run_view

    return ViewCommand, run_view


COMMANDS = {
    "retarget": (RetargetCommand, run_retarget),
    "export": (ExportCommand, run_export),
    "objects": _objects_entry(),
    "commands": _commands_entry(),
    "view": _view_entry(),
    "sim": _sim_entry(),
    "info": (InfoCommand, run_info),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of `vaic`; returns the exit code."""
    args = sys.argv[1:] if argv is None else argv
    cmd = tyro.extras.subcommand_cli_from_dict(
        {name: cls for name, (cls, _) in COMMANDS.items()},
        prog="vaic",
        description="vaic: human-object interaction mocap to humanoid robot motions.",
        args=args,
    )
    runner = next(run for cls, run in COMMANDS.values() if isinstance(cmd, cls))
    try:
        return runner(cmd)
    except VaicError as exc:
        print(f"vaic: error: {exc}", file=sys.stderr)
        return 2
