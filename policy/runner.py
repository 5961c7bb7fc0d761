"""rsl_rl's stock OnPolicyRunner with safe checkpoint files, and the VAIC training log.

- `VaicRunner` is `rsl_rl.runners.OnPolicyRunner` with only `save` and `load` replaced:
  checkpoints are written to a temporary file and renamed (never half-written), and read
  with `torch.load(weights_only=True)` only (the stock `load` unpickles arbitrary objects).
  A checkpoint holds tensors, numbers, strings, lists and dicts only.
- `VaicLogger` replaces the runner's console print with one rich progress line per
  iteration, appends one JSON object per iteration to `metrics.jsonl` and writes the
  TensorBoard scalars through the stock writer.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.logger import Logger

from hoidata.atomic import atomic_path
from hoidata.errors import InputError


def save_checkpoint(path: str | Path, data: dict) -> Path:
    """torch.save `data` to `path` atomically."""
    path = Path(path)
    with atomic_path(path, suffix=".pt") as tmp:
        torch.save(data, tmp)
    return path


def load_checkpoint(path: str | Path, map_location=None) -> dict:
    """A checkpoint written by `save_checkpoint`, read with weights_only=True (nothing but
    tensors and plain containers is unpickled)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("checkpoint not found", path=path)
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # an unsafe or damaged file: never a traceback
        raise InputError(
            f"not a vaic checkpoint readable with weights_only=True ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0][:200]})",
            path=path,
        ) from None
    if not isinstance(data, dict) or "actor_state_dict" not in data or "iter" not in data:
        raise InputError("not a vaic training checkpoint (no actor_state_dict / iter)", path=path)
    return data


def checkpoints(folder: Path) -> list[Path]:
    """model_<K>.pt files in folder, by K."""
    found = []
    for p in Path(folder).glob("model_*.pt"):
        try:
            found.append((int(p.stem.split("_", 1)[1]), p))
        except ValueError:
            continue
    return [p for _, p in sorted(found)]


class VaicRunner(OnPolicyRunner):
    """The stock runner; checkpoints written atomically and read with weights_only=True."""

    infos: dict = {}

    def save(self, path: str, infos: dict | None = None) -> None:
        data = self.alg.save()
        data["iter"] = self.current_learning_iteration
        info = dict(self.infos)
        info["env_steps"] = int(self.logger.tot_timesteps)
        info["wall_s"] = float(self.logger.tot_time)
        info.update(infos or {})
        data["infos"] = info
        save_checkpoint(path, data)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(
        self,
        path: str,
        load_cfg: dict | None = None,
        strict: bool = True,
        map_location: str | None = None,
    ) -> dict:
        data = load_checkpoint(path, map_location=map_location or self.device)
        if self.alg.load(data, load_cfg, strict):
            # the checkpoint's iteration is done: continue with the next one
            self.current_learning_iteration = int(data["iter"]) + 1
            info = data.get("infos") or {}
            self.logger.tot_timesteps = int(info.get("env_steps", 0))
            self.logger.tot_time = float(info.get("wall_s", 0.0))
        return data.get("infos") or {}


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


class VaicLogger(Logger):
    """The stock logger's buffers and TensorBoard writer; a rich line and metrics.jsonl."""

    def __init__(self, base: Logger, metrics_path: Path, console=None, step_timer=None) -> None:
        self.__dict__.update(base.__dict__)
        self.metrics_path = Path(metrics_path)
        self.console = console
        self.step_timer = step_timer
        self.last: dict = {}

    def log(
        self,
        it,
        start_it,
        total_it,
        collect_time,
        learn_time,
        loss_dict,
        learning_rate,
        action_std,
        rnd_weight,
        print_minimal=False,
        width=80,
        pad=40,
    ) -> None:
        if self.writer is None:
            return
        size = self.cfg["num_steps_per_env"] * self.num_envs
        self.tot_timesteps += size
        self.tot_time += collect_time + learn_time
        sim_s = self.step_timer.pop() if self.step_timer is not None else None
        rec: dict = {
            "iteration": it,
            "env_steps": self.tot_timesteps,
            "env_steps_per_s": size / max(collect_time + learn_time, 1e-9),
            "collect_s": collect_time,
            "learn_s": learn_time,
            "sim_s": sim_s,
            "wall_s": self.tot_time,
            "time": time.time(),
            "mean_reward": _num(statistics.mean(self.rewbuffer)) if self.rewbuffer else None,
            "mean_episode_length": _num(statistics.mean(self.lenbuffer))
            if self.lenbuffer
            else None,
            "learning_rate": float(learning_rate),
            "action_std": float(action_std.mean().item()),
        }
        for k, v in loss_dict.items():
            rec[f"loss_{k}"] = _num(v)
        episode: dict[str, list[float]] = {}
        for ep in self.ep_extras:
            for k, v in ep.items():
                t = v if isinstance(v, torch.Tensor) else torch.tensor(float(v))
                episode.setdefault(k, []).append(float(t.float().mean()))
        for k, vals in episode.items():
            rec[f"episode/{k.lstrip('/')}"] = _num(sum(vals) / len(vals))
        self.ep_extras.clear()
        w = self.writer
        for k, v in rec.items():
            if v is None or k in ("iteration", "time"):
                continue
            tag = k if "/" in k else ("Loss/" + k[5:] if k.startswith("loss_") else "Train/" + k)
            w.add_scalar(tag, v, it)
        with open(self.metrics_path, "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")
        self.last = rec
        if self.console is not None:
            losses = " ".join(f"{k}={v:.3g}" for k, v in loss_dict.items())
            rew = "-" if rec["mean_reward"] is None else f"{rec['mean_reward']:.2f}"
            length = (
                "-" if rec["mean_episode_length"] is None else f"{rec['mean_episode_length']:.1f}"
            )
            sim = (
                ""
                if sim_s is None
                else f" sim {100 * sim_s / max(collect_time + learn_time, 1e-9):.0f}%"
            )
            self.console.print(
                f"[bold]it {it + 1}/{total_it}[/bold] {rec['env_steps_per_s']:.0f} steps/s{sim} "
                f"reward {rew} len {length} std {rec['action_std']:.2f} lr {learning_rate:.1e} "
                f"[dim]{losses}[/dim]",
                highlight=False,
            )
