"""The `vaic` command: one subcommand per stage, each configured by a typed dataclass.

vaic retarget PATH... --out DIR     HOI clips -> G1 motions + quality reports
vaic info FILE [--json]             summarize a clip or motion file

The registry `COMMANDS` is lazy: `vaic --help` lists the commands from their summaries and
`vaic NAME ...` imports only NAME's module, so that no command pays for the imports of
another (torch, scipy.signal, MuJoCo are imported by the commands that use them).
"""

from __future__ import annotations

import dataclasses
import glob
import importlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import tyro

from hoidata.errors import VaicError
from hoidata.robot_defaults import DEFAULT_ENTRY, DEFAULT_ROBOT

if TYPE_CHECKING:
    from retarget.config import RetargetConfig

#: Positional inputs: shown as `PATH...` and `(required)` in --help.
Inputs = Annotated[
    tuple[str, ...],
    tyro.conf.Positional,
    tyro.conf.arg(metavar="PATH...", help_behavior_hint="(required)"),
]


def _retarget_config() -> RetargetConfig:
    from retarget.config import RetargetConfig

    return RetargetConfig()


@dataclasses.dataclass(frozen=True)
class RetargetCommand:
    """Retarget human-object clips to the robot: writes OUT/<clip>.npz (the motion) and
    OUT/<clip>.quality.json (its quality report) per clip, then prints a summary table.
    Exits 1 if any clip failed; the others are still written."""

    paths: Inputs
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
    """Skip clips whose committed outputs (OUT/<clip>.manifest.json) match the clip file and
    these settings (resume a batch)."""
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
    object_scale: tuple[float, ...] | None = None
    """Object scales to retarget each clip for (e.g. 0.5 0.8 1.2): one motion per scale,
    OUT/<clip>_scale<k>.npz, with the hands on the scaled object's surface."""
    solver: str | None = None
    """batch (default), mink or placo: the solver, shorthand for --config.method (placo runs in
    an interpreter of its own: --config.placo-python, docs/retargeting.md)."""
    terrain: Path | None = None
    """Terrain in the motions' world frame (with --config.terrain-frame human: in the clips'
    own world, for clips recorded on it): an MJCF of static box/mesh geoms, or a mesh
    (.obj/.stl/.ply) whose connected components are convex. Support for the feet, contact
    surface for the hands, measured by the report; written as OUT/<clip>.terrain.xml."""
    onto: str | None = None
    """Lift each flat-ground clip onto a generated 'stairs' or 'slope' (the simulator's;
    step height, tread, grade: --config.onto.*), written as OUT/<clip>.terrain.xml."""
    config: RetargetConfig = dataclasses.field(default_factory=_retarget_config)
    """Retargeting settings."""


@dataclasses.dataclass(frozen=True)
class ExportCommand:
    """Export motion files for training and viewing tools: mjlab / BeyondMimic npz (50 fps
    with velocities), GMR pickle, or USD (Isaac Sim, usdview). Writes
    OUT/<clip>.mjlab.npz, OUT/<clip>.gmr.pkl or OUT/<clip>.usd; exits 1 if any failed."""

    paths: Inputs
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

    file: Annotated[
        Path, tyro.conf.Positional, tyro.conf.arg(metavar="FILE", help_behavior_hint="(required)")
    ]
    """The file to describe."""
    json: bool = False
    """Print JSON instead of a table."""
    spec: Path | None = None
    """Skeleton spec for generic input."""


def run_retarget(cmd: RetargetCommand) -> int:
    # Retargeting renders nothing: with MUJOCO_GL=disable MuJoCo's import skips its OpenGL
    # context (GLFW's library, about 0.05 s a process). A value the user set is kept.
    os.environ.setdefault("MUJOCO_GL", "disable")
    from rich.console import Console

    from hoidata.atomic import ensure_writable_dir
    from hoidata.readers import ClipOptions
    from hoidata.robot import RobotSource
    from retarget.batch import BatchJob, expand_inputs, run_batch
    from retarget.quality import QualityReport, quality_table

    console = Console(width=max(Console().width, 150))
    from hoidata.limits import check_fps, check_height

    if cmd.workers < 1:
        raise VaicError(f"--workers must be >= 1, got {cmd.workers}")
    if cmd.fps is not None:
        check_fps(cmd.fps, "--fps")
    if cmd.human_height is not None:
        check_height(cmd.human_height, "--human-height")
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
    if cmd.solver is not None:
        from retarget.config import METHODS

        if cmd.solver not in METHODS:
            raise VaicError(f"--solver: expected one of {', '.join(METHODS)}, got '{cmd.solver}'")
        config = dataclasses.replace(config, method=cmd.solver)
    if cmd.human_height is not None:
        config = dataclasses.replace(config, human_height_m=cmd.human_height)
    if cmd.terrain is not None or cmd.onto is not None:
        from retarget.terrain_cli import with_terrain

        config = with_terrain(config, cmd.terrain, cmd.onto)
    if config.terrain_frame == "human" and config.terrain is None:
        raise VaicError(
            "--config.terrain-frame human needs --terrain FILE (the terrain the clips were recorded on)"
        )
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
    for k in cmd.object_scale or ():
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
        if o.status in ("failed", "interrupted"):
            rows.append((o.name, o.error or o.status))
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
    stopped = [o for o in outcomes if o.status == "interrupted"]
    ok = sum(o.status == "ok" for o in outcomes)
    skipped = sum(o.status == "skipped" for o in outcomes)
    console.print(
        f"{ok} retargeted, {skipped} skipped, {len(failed)} failed"
        + (f", {len(stopped)} not finished (interrupted)" if stopped else "")
        + f" -> {cmd.out}/"
        + (
            ""
            if not failed
            else "\nfailed:\n" + "\n".join(f"  {o.name}: {o.error}" for o in failed)
        )
    )
    if stopped:
        import signal

        name = stopped[0].error.rsplit(" ", 1)[-1]
        console.print(
            f"interrupted by {name}: the finished clips are committed; run again with "
            f"--skip-existing to do the {len(stopped)} others"
        )
        return 128 + getattr(signal, name, signal.SIGINT).value
    return 1 if failed else 0


def run_export(cmd: ExportCommand) -> int:
    from rich.console import Console
    from rich.markup import escape

    from hoidata.atomic import ensure_writable_dir
    from hoidata.limits import check_fps
    from hoidata.motion import RobotMotion, is_motion_file
    from hoidata.robot import RobotSource
    from retarget.export import default_suffix, export_motion

    console = Console(width=max(Console().width, 120))
    default_suffix(cmd.format)  # unknown formats fail here, listing the valid ones
    check_fps(cmd.fps, "--fps")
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
        except Exception as exc:  # noqa: BLE001 - one bad motion never ends the run
            from vaic.commands_cli import _failure_message

            failed.append(path)
            console.print(f"[red]failed[/red] {escape(_failure_message(path, exc))}")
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


def _retarget_entry():
    from retarget.config import RetargetConfig

    globals()["RetargetConfig"] = RetargetConfig  # the annotation tyro resolves
    return RetargetCommand, run_retarget


@dataclasses.dataclass(frozen=True)
class Lazy:
    """A registry entry imported when its command runs: `module:attribute` of the command
    dataclass and of its runner (or of an entry function returning both)."""

    command: str
    runner: str | None = None
    summary: str = ""
    """One line for `vaic --help`."""

    def load(self) -> tuple[type, Callable[[object], int]]:
        def attr(spec: str):
            module, _, name = spec.partition(":")
            return getattr(importlib.import_module(module), name)

        if self.runner is None:
            return attr(self.command)()
        return attr(self.command), attr(self.runner)


COMMANDS = {
    "retarget": Lazy("vaic.cli:_retarget_entry", summary="HOI clips -> G1 motions and quality reports"),
    "export": Lazy("vaic.cli:ExportCommand", "vaic.cli:run_export", "motions -> mjlab npz, GMR pickle or USD"),
    "objects": Lazy("vaic.objects_cli:ObjectsCommand", "vaic.objects_cli:run_objects", "object meshes -> simulation-ready assets; list, show"),
    "commands": Lazy("vaic.commands_cli:CommandsCommand", "vaic.commands_cli:run_commands", "motions -> command streams v_t, c_t at 50 fps"),
    "view": Lazy("vaic.view_cli:ViewCommand", "vaic.view_cli:run_view", "browser viewer of motions, rollouts and evaluations (127.0.0.1)"),
    "sim": Lazy("vaic.sim_cli:SimCommand", "vaic.sim_cli:run_sim", "the MuJoCo tracking task: play references, roll policies out"),
    "train": Lazy("vaic.train_cli:TrainCommand", "vaic.train_cli:run_train", "train the VAIC teacher and student; export policies"),
    "eval": Lazy("vaic.eval_cli:EvalCommand", "vaic.eval_cli:run_eval_command", "evaluate policies: run, table, worker"),
    "serve": Lazy("vaic.serve_cli:ServeCommand", "vaic.serve_cli:run_serve", "the results service (127.0.0.1)"),
    "info": Lazy("vaic.cli:InfoCommand", "vaic.cli:run_info", "summarize a clip or motion file"),
}  # fmt: skip
"""name -> `Lazy(...)` (or an eager `(CommandClass, run_function)` pair)."""

TYRO_CONFIG = (tyro.conf.FlagCreatePairsOff,)
"""One flag per bool (`--no-progress`, not also `--no-no-progress`)."""


def _load(entry) -> tuple[type, Callable[[object], int]]:
    return entry.load() if isinstance(entry, Lazy) else tuple(entry)


def _summary(entry) -> str:
    if isinstance(entry, Lazy) and entry.summary:
        return entry.summary
    cls, _ = _load(entry)
    return (cls.__doc__ or "").strip().split(". ")[0].splitlines()[0]


def _print_help(file=None) -> None:
    width = max(len(n) for n in COMMANDS)
    lines = [
        f"usage: vaic [-h] {{{','.join(COMMANDS)}}} ...",
        "",
        "vaic: human-object interaction mocap to humanoid robot motions.",
        "",
        "commands:",
        *(f"  {name:<{width}}  {_summary(e)}" for name, e in COMMANDS.items()),
        "",
        "Run `vaic COMMAND --help` for a command's options.",
    ]
    print("\n".join(lines), file=file or sys.stdout)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `vaic`; returns the exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        _print_help(sys.stdout if args else sys.stderr)
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        _print_help(sys.stderr)
        print(
            f"vaic: error: unknown command '{name}'; commands: {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return 2
    cls, runner = _load(COMMANDS[name])
    try:
        # (a config's own checks run while tyro builds it: --config.method foo, say)
        cmd = tyro.cli(cls, args=rest, prog=f"vaic {name}", config=TYRO_CONFIG)
        return runner(cmd)
    except VaicError as exc:
        print(f"vaic: error: {exc}", file=sys.stderr)
        return 2


def _stdout_gone() -> bool:
    """Whether stdout is a pipe whose reader has gone (`vaic ... | head`)."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return True
    except (OSError, ValueError):
        return False
    try:
        import select

        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll (Windows), no file descriptor
        return False


def _quiet_stdout() -> None:
    """Point stdout at the null device: what is left in its buffer has nowhere to go."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


def _flush_all() -> int:
    """Flush Python's and the C library's output buffers; 0, or the exit code of a failed
    write (1 for stdout's reader gone, 120 as Python's own exit gives otherwise)."""
    import ctypes

    failed = 0
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except BrokenPipeError:
            if stream is sys.stdout:
                _quiet_stdout()
            failed = failed or 1
        except (OSError, ValueError) as exc:  # a full disk, a closed stream
            try:
                print(f"vaic: error: could not write the output: {exc}", file=sys.__stderr__)
            except (OSError, ValueError):
                pass
            failed = 120
    try:
        ctypes.CDLL(None).fflush(None)  # what C code printed (libc's stdio buffers)
    except (OSError, AttributeError, TypeError):  # no C library to load (Windows)
        pass
    return failed


def entry() -> None:
    """The `vaic` executable: `main`, then the atexit handlers, flushed streams and an
    immediate exit. The interpreter's own teardown (finalizing some thousand modules and
    their objects: numba, MuJoCo, pinocchio, scipy) takes about 0.3 s after a retarget and
    does nothing a finished command needs, so it is skipped; with another thread still
    running (a server's, say) the exit is the ordinary one. A write that fails at the end
    fails the exit code, as Python's own exit does: 1 when stdout's reader has gone
    (`vaic ... | head`, without a traceback), 120 otherwise."""
    import atexit
    import os
    import threading

    try:
        code = main()
    except SystemExit as exc:  # tyro's --help and usage errors
        code = exc.code
    except BrokenPipeError:
        if not _stdout_gone():
            raise  # another pipe or socket: a real error
        _quiet_stdout()
        code = 1
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    if threading.active_count() > 1:
        sys.exit(code)
    atexit._run_exitfuncs()
    os._exit(_flush_all() or code)
