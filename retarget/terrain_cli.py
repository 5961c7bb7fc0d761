"""`vaic retarget --terrain FILE` and `--onto stairs|slope`: the options into the config,
the terrain file checked before any clip is retargeted."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from retarget.config import RetargetConfig
from retarget.terrain_config import OntoConfig


def with_terrain(config: RetargetConfig, terrain: Path | None, onto: str | None) -> RetargetConfig:
    """`config` with `terrain` (read once here, so that a bad file fails before the batch
    with a TerrainError naming it) and `onto` set."""
    changes: dict = {}
    if terrain is not None:
        from hoidata.terrain import load_terrain

        load_terrain(terrain)
        changes["terrain"] = str(Path(terrain).resolve())
    if onto is not None:
        changes["onto"] = dataclasses.replace(config.onto or OntoConfig(), kind=onto)
    return dataclasses.replace(config, **changes)
