"""`vaic train stage1|stage2|export`: the two-stage VAIC policy (see docs/training.md)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Literal

import tyro


@dataclasses.dataclass(frozen=True)
class TrainCommand:
    """Train the VAIC policy or export it. `stage1`: teacher PPO with the student distilled
    concurrently; `stage2`: the student with PPO and depth, starting from the last stage-1
    checkpoint of the run (or --init). Each writes OUT/stage<k>/ (model_<K>.pt checkpoints,
    metrics.jsonl, TensorBoard events, curves.png). `export RUN --out policy.onnx`: the
    run's student (or --kind teacher) as an ONNX policy file with its recurrent state,
    checked with onnxruntime against the eager model on a recorded rollout."""

    action: Annotated[Literal["stage1", "stage2", "export"], tyro.conf.Positional]
    """stage1, stage2 or export."""
    run: Annotated[Path | None, tyro.conf.Positional] = None
    """export: the run folder (the --out of the training)."""
    motions: tuple[Path, ...] = ()
    """stage1/stage2: retargeted motion files or folders of them (`vaic retarget` outputs)."""
    out: Path | None = None
    """stage1/stage2: the run folder; export: the policy file (.onnx)."""
    preset: Literal["paper", "smoke"] = "paper"
    """paper: the paper's scale (4096 envs in stage 1, 512 in stage 2, Warp backend, CUDA);
    smoke: a few envs on the CPU, short horizon (a laptop check)."""
    envs: int | None = None
    """Parallel envs (default: the preset's)."""
    backend: Literal["cpu", "warp"] | None = None
    """Simulation backend (default: the preset's)."""
    device: str | None = None
    """torch device (default: the preset's; cpu with --backend cpu)."""
    iterations: int | None = None
    """Learning iterations of this run (default: the preset's)."""
    save_interval: int | None = None
    """Checkpoint every this many iterations (default: the preset's)."""
    seed: int | None = None
    """Seed (default 0)."""
    randomize: bool | None = None
    """Domain randomization (default on; --no-randomize turns it off)."""
    object_kind: str | None = None
    """box, cart, skateboard or mesh: the randomization ranges of the object (default box)."""
    resume: bool = False
    """Continue the run's last checkpoint of this stage (iterations, optimizer, normalizers)."""
    init: Path | None = None
    """stage2: the stage-1 checkpoint to start from (default: OUT/stage1's last)."""
    object_folder: Path | None = None
    """The object's asset folder (`vaic objects build`); default: built from the motion's mesh."""
    kind: Literal["student", "teacher"] = "student"
    """export: which policy."""
    checkpoint: Path | None = None
    """export: the checkpoint (default: the last of stage 2, else of stage 1)."""
    check_steps: int = 50
    """export: steps of the recorded CPU rollout the file is checked on."""


def _config(cmd: TrainCommand):
    from policy.config import preset

    stage = 1 if cmd.action == "stage1" else 2
    cfg = preset(stage, cmd.preset)
    over = {
        "num_envs": cmd.envs,
        "backend": cmd.backend,
        "iterations": cmd.iterations,
        "save_interval": cmd.save_interval,
        "seed": cmd.seed,
        "randomize": cmd.randomize,
        "object_kind": cmd.object_kind,
        "device": cmd.device,
    }
    if cmd.backend == "cpu" and cmd.device is None:
        over["device"] = "cpu"
    return dataclasses.replace(cfg, **{k: v for k, v in over.items() if v is not None})


def run_train(cmd: TrainCommand) -> int:
    from rich.console import Console

    from hoidata.errors import ConfigError

    console = Console()
    if cmd.action == "export":
        from policy.export import export_run

        if cmd.run is None or cmd.out is None:
            raise ConfigError("usage: vaic train export RUN --out policy.onnx")
        r = export_run(
            cmd.run, cmd.out, kind=cmd.kind, checkpoint=cmd.checkpoint, steps=cmd.check_steps
        )
        console.print(
            f"{r.kind} of {r.checkpoint} -> {r.path}\nonnxruntime vs eager on {r.steps_checked} "
            f"recorded steps: max abs difference {r.max_abs_diff:.3g}"
        )
        return 0
    from policy.train import motion_files, train

    if cmd.out is None:
        raise ConfigError(f"vaic train {cmd.action}: give --out RUN (the run folder)")
    if cmd.run is not None:
        raise ConfigError(f"vaic train {cmd.action} takes no positional RUN; use --out RUN")
    if cmd.init is not None and cmd.action == "stage1":
        raise ConfigError("--init is for stage2 (the stage-1 checkpoint it starts from)")
    cfg = _config(cmd)
    if cfg.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"device {cfg.device!r} but no CUDA device here; use --preset smoke or "
                "--backend cpu --device cpu"
            )
    motions = motion_files(cmd.motions)
    console.print(
        f"stage {cfg.stage}: {cfg.num_envs} envs on {cfg.backend}/{cfg.device}, "
        f"{cfg.iterations} iterations -> {cmd.out}/stage{cfg.stage}"
    )
    result = train(
        cfg,
        motions,
        cmd.out,
        resume=cmd.resume,
        init=cmd.init,
        console=console,
        object_folder=cmd.object_folder,
    )
    last = result.metrics[-1] if result.metrics else {}
    console.print(
        f"{'interrupted' if result.interrupted else 'done'}: iteration {result.last_iteration}, "
        f"{last.get('env_steps', 0)} env steps; checkpoint {result.checkpoint}; "
        f"curves {result.curves_png}"
    )
    return 130 if result.interrupted else 0
