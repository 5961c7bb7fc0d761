"""`vaic sim play|rollout MOTION...`: the tracking task in MuJoCo (see docs/task.md)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated, Literal

import tyro

from hoidata.errors import ConfigError, OutputError


@dataclasses.dataclass(frozen=True)
class SimCommand:
    """The simulated tracking task. `play` replays the references kinematically in the
    simulation scene (robot, object, terrain as the task builds them) and opens the viewer
    on them; `rollout` runs a policy in the task from each reference's first frame (or a
    random one) until its episode ends, writes the rollouts as motion files beside their
    references (OUT/<clip>.npz and OUT/<clip>.rollout*.npz, which `vaic view OUT` compares)
    with OUT/<clip>.rollout.json, and prints a summary table."""

    action: Annotated[Literal["play", "rollout"], tyro.conf.Positional]
    """play: replay references in the viewer; rollout: run a policy and write the rollout."""
    motions: Annotated[tuple[Path, ...], tyro.conf.Positional]
    """Retargeted motion files (`vaic retarget` outputs; `<clip>.commands.npz` beside them
    is used when present). They must share one object."""
    out: Path = Path("out/sim")
    """Folder of the written motion files."""
    policy: str = "track"
    """rollout: zero, random, track (PD towards the next reference pose), stand (the
    standing controller), or a policy file: ONNX (vaic-policy/1, docs/security.md), taking
    the observation groups its inputs name; .pt2/.pt/TorchScript/pickle are refused."""
    num_envs: int = 1
    """rollout: parallel envs (each writes OUT/<clip>.rollout_<k>.npz)."""
    random_start: bool = False
    """rollout: start at a random reference frame instead of the first."""
    max_steps: int | None = None
    """rollout: step limit (default: the longest clip)."""
    randomize: bool = False
    """rollout: domain randomization (docs/randomization.md)."""
    depth: bool = False
    """rollout: render the student's depth camera (otherwise zero-filled)."""
    seed: int = 0
    """Seed of resets, noise and randomization."""
    object_folder: Path | None = None
    """The object's asset folder (`vaic objects build`); default: built from the motion's
    mesh with --object-mass-kg."""
    object_mass_kg: float = 2.0
    """Mass of an object built from a motion's mesh, kg."""
    serve: bool = True
    """play: serve the viewer on the written files (Ctrl-C stops); --no-serve only writes."""
    host: str = "127.0.0.1"
    """play: viewer address."""
    port: int = 8080
    """play: viewer port."""


def _task_cfg(cmd: SimCommand):
    from sim.depth import DepthCameraConfig
    from sim.randomization import RandomizationConfig
    from sim.task import TaskConfig

    return TaskConfig(
        motions=tuple(cmd.motions),
        object_folder=cmd.object_folder,
        object_mass_kg=cmd.object_mass_kg,
        random_start=cmd.random_start,
        depth=DepthCameraConfig(zero_fill=not cmd.depth),
        randomization=RandomizationConfig() if cmd.randomize else None,
    )


def _check(cmd: SimCommand) -> None:
    if not cmd.motions:
        raise ConfigError("give at least one motion file (see vaic sim --help)")
    for p in cmd.motions:
        if not p.is_file():
            raise ConfigError(f"{p}: no such motion file")
        # OUT/<clip>.npz is written (the reference at 50 fps, or the replay): never over an input
        written = cmd.out / f"{p.name.split('.')[0]}.npz"
        if written.resolve() == p.resolve():
            raise ConfigError(
                f"{p}: --out {cmd.out} would overwrite this motion with the "
                f"{cmd.action}'s {written.name}; choose another --out folder"
            )
    if cmd.out.exists() and not cmd.out.is_dir():
        raise OutputError("--out must be a folder, this is a file", path=cmd.out)
    if cmd.num_envs < 1:
        raise ConfigError(f"--num-envs must be >= 1, got {cmd.num_envs}")
    if cmd.max_steps is not None and cmd.max_steps < 1:
        raise ConfigError(f"--max-steps must be >= 1, got {cmd.max_steps}")
    if not (math.isfinite(cmd.object_mass_kg) and cmd.object_mass_kg > 0):
        raise ConfigError(f"--object-mass-kg must be > 0, got {cmd.object_mass_kg}")


def run_sim(cmd: SimCommand) -> int:
    """Run `vaic sim`; returns the exit code."""
    _check(cmd)
    if cmd.action == "play":
        return _play(cmd)
    return _rollout(cmd)


def _policy(cmd: SimCommand, env):
    """A built-in policy by name, else a policy file through `policy.files` (checked against
    the env's observation shapes before onnxruntime loads it)."""
    from sim.rollout import POLICIES, make_policy

    if cmd.policy in POLICIES:
        return make_policy(cmd.policy, env, seed=cmd.seed)
    path = Path(cmd.policy)
    if not path.is_file():
        raise ConfigError(
            f"unknown policy '{cmd.policy}': expected one of {', '.join(POLICIES)} or a "
            "policy file (.onnx, docs/security.md)"
        )
    from policy.files import load_policy_file

    obs = env.get_observations()
    shapes = {k: tuple(obs[k].shape[1:]) for k in obs.keys()}
    return load_policy_file(path, shapes, env.num_actions, env.device)


def _rollout(cmd: SimCommand) -> int:
    from rich.console import Console
    from rich.table import Table

    from sim.rollout import run_rollout, write_rollout
    from sim.task import TrackingEnv

    cfg = _task_cfg(cmd)
    env = TrackingEnv(cfg, cmd.num_envs, seed=cmd.seed)
    try:
        policy = _policy(cmd, env)
        rollout = run_rollout(env, policy, cmd.max_steps)
        settings = {
            "policy": cmd.policy,
            "seed": cmd.seed,
            "randomize": cmd.randomize,
            "depth": cmd.depth,
            "random_start": cmd.random_start,
        }
        summary = write_rollout(env, rollout, cmd.out, settings)
    finally:
        env.close()
    clips = ", ".join(sorted({e["clip"] for e in summary["envs"]}))
    table = Table(title=f"vaic sim rollout --policy {cmd.policy}: {clips} (mean errors)")
    for col in (
        "env",
        "start",
        "steps",
        "s",
        "ended",
        "reward",
        "root m",
        "joints rad",
        "object m",
    ):
        table.add_column(col, justify="left" if col == "ended" else "right")
    for e in summary["envs"]:
        table.add_row(
            str(e["env"]),
            str(e["start_frame"]),
            str(e["steps"]),
            f"{e['duration_s']:.2f}",
            e["ended_by"],
            f"{sum(e['reward_sums'].values()):.1f}",
            f"{e['root_pos_error_m']:.3f}",
            f"{e['joint_error_rad']:.3f}",
            f"{e.get('object_pos_error_m', float('nan')):.3f}",
        )
    console = Console()
    console.print(table)
    print(f"wrote {cmd.out}/ ({', '.join(summary['paths'])})")
    print(f"compare with: vaic view {cmd.out}")
    return 0


def _play(cmd: SimCommand) -> int:
    from sim.play import play_references

    written = play_references(_task_cfg(cmd), cmd.out)
    for path in written:
        print(f"wrote {path}")
    if not cmd.serve:
        return 0
    from vaic.view_cli import ViewCommand, run_view

    return run_view(ViewCommand(paths=(str(cmd.out),), host=cmd.host, port=cmd.port))
