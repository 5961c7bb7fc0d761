"""The evaluation job's settings: one typed spec shared by `vaic eval run`, the suites and the
results service (whose pydantic model mirrors these fields)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from eval.success import SuccessConfig
from hoidata.errors import ConfigError

BUILTIN_POLICIES = ("zero", "random", "track", "stand")
BACKENDS = ("cpu", "warp")


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """One evaluation: a policy on motions, N episodes each."""

    policy: str = "track"
    """zero, random, track, stand (sim.rollout.make_policy) or an ONNX policy file (contract
    C2, loaded by policy.files.load_policy_file)."""
    motions: tuple[str, ...] = ()
    """Motion files or folders of them (`vaic retarget` outputs)."""
    episodes: int = 1
    """Episodes per motion (one env each, run side by side in one task)."""
    seed: int = 0
    """Seed of the whole evaluation; each motion's task gets a seed derived from it and the
    clip's name, so results do not depend on --workers."""
    backend: str = "cpu"
    """Simulation backend: cpu or warp."""
    randomize: bool = False
    """Domain randomization (docs/randomization.md) in the evaluated task."""
    random_start: bool = False
    """Start each episode at a random reference frame (default: the clip's first frame, the
    paper's protocol of whole sequences)."""
    max_steps: int | None = None
    """Policy steps per episode at most (default: the clip's length)."""
    category: str | None = None
    """Task category of the episodes (the aggregates' key); default: the object's name."""
    method: str | None = None
    """The method's name in tables; default: the policy (a file's stem)."""
    object_folder: str | None = None
    """The object's asset folder; default: built from the motion's mesh."""
    object_mass_kg: float = 2.0
    """Mass of an object built from a motion's mesh, kg."""
    terrain: str = "flat"
    """flat, slope or stairs (sim.terrain.TerrainConfig.kind)."""
    workers: int = 1
    """Motions evaluated in parallel processes."""
    success: SuccessConfig = SuccessConfig()
    """The success thresholds (eval.success)."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.terrain not in ("flat", "slope", "stairs"):
            raise ConfigError(f"terrain must be flat, slope or stairs, got {self.terrain!r}")
        if not (math.isfinite(self.object_mass_kg) and self.object_mass_kg > 0):
            raise ConfigError(f"object_mass_kg must be > 0, got {self.object_mass_kg}")

    @property
    def method_name(self) -> str:
        if self.method:
            return self.method
        return self.policy if self.policy in BUILTIN_POLICIES else Path(self.policy).stem

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["motions"] = list(self.motions)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> EvalSpec:
        d = dict(d)
        d.pop("out", None)
        if "success" in d and isinstance(d["success"], dict):
            d["success"] = SuccessConfig(**d["success"])
        d["motions"] = tuple(str(m) for m in d.get("motions", ()))
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown eval spec fields: {', '.join(unknown)}")
        return cls(**d)
