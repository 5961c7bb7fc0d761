"""Terrain as boxes in an MjSpec: flat, a slope of a given angle, or stairs.

The robot stands at the origin facing +x; terrain features start `start_x_m` in front of
it and span `width_m` across (y). With `method='boxes'` every terrain geom is a box named
`terrain_<kind>_<k>`; with `method='heightfield'` the terrain is one heightfield geom
`terrain_<kind>_hfield` (asset of the same name) sampled every `resolution_m` from
`terrain_height`. Terrain collides with everything (contype = conaffinity = 1). `scale` multiplies the difficulty
(slope angle, step height); `randomize_scale(rng)` draws it in 0.8-1.2.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import torch

from hoidata.errors import ConfigError

TERRAIN_KINDS = ("flat", "slope", "stairs")
TERRAIN_METHODS = ("boxes", "heightfield")
HFIELD_MARGIN_M = 0.2
SCALE_RANGE = (0.8, 1.2)
TERRAIN_RGBA = (0.55, 0.5, 0.45, 1.0)


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """A terrain; lengths in metres, angles in degrees."""

    kind: str = "flat"
    """'flat', 'slope' or 'stairs'."""
    slope_deg: float = 10.0
    """Slope: the ramp's angle (before `scale`)."""
    slope_length_m: float = 3.0
    """Slope: horizontal length of the ramp; a flat platform continues at its top."""
    step_height_m: float = 0.1
    """Stairs: rise of each step (before `scale`)."""
    step_width_m: float = 0.3
    """Stairs: tread depth of each step along x."""
    num_steps: int = 6
    start_x_m: float = 1.0
    width_m: float = 4.0
    platform_length_m: float = 2.0
    scale: float = 1.0
    """Multiplies the slope angle and the step height."""
    method: str = "boxes"
    """'boxes' or 'heightfield'."""
    resolution_m: float = 0.02
    """Heightfield: grid spacing."""

    def __post_init__(self) -> None:
        if self.method not in TERRAIN_METHODS:
            raise ConfigError(
                f"unknown terrain method '{self.method}'; methods: {', '.join(TERRAIN_METHODS)}"
            )
        if self.kind not in TERRAIN_KINDS:
            raise ConfigError(f"unknown terrain '{self.kind}'; kinds: {', '.join(TERRAIN_KINDS)}")
        for field in (
            "slope_length_m",
            "step_width_m",
            "width_m",
            "platform_length_m",
            "scale",
            "resolution_m",
        ):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"terrain {field} must be positive, got {value}")
        if not (0 <= self.slope_deg * self.scale < 60):
            raise ConfigError(
                f"slope angle must be in [0, 60) deg, got {self.slope_deg * self.scale}"
            )
        if self.step_height_m < 0 or self.num_steps < 1:
            raise ConfigError("stairs need step_height_m >= 0 and num_steps >= 1")

    @property
    def slope_rad(self) -> float:
        """The slope angle after `scale`, radians."""
        return math.radians(self.slope_deg * self.scale)

    @property
    def step_height(self) -> float:
        """The step rise after `scale`, metres."""
        return self.step_height_m * self.scale

    def randomize_scale(self, rng: np.random.Generator) -> TerrainConfig:
        """A copy with `scale` drawn uniformly in 0.8-1.2."""
        return dataclasses.replace(self, scale=float(rng.uniform(*SCALE_RANGE)))


def _box(spec: mujoco.MjSpec, name: str, center, half, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[float(c) for c in center],
        size=[float(h) for h in half],
        quat=[float(q) for q in quat],
        rgba=list(TERRAIN_RGBA),
        contype=1,
        conaffinity=1,
    )


def add_terrain(spec: mujoco.MjSpec, cfg: TerrainConfig) -> list[str]:
    """Add the terrain's geoms to `spec`'s world body; returns their names."""
    names: list[str] = []
    half_w = cfg.width_m / 2
    if cfg.kind == "flat":
        return names
    if cfg.method == "heightfield":
        return _add_heightfield(spec, cfg)
    if cfg.kind == "slope":
        theta = cfg.slope_rad
        length = cfg.slope_length_m / math.cos(theta)  # along the incline
        thick = 0.05
        rise = cfg.slope_length_m * math.tan(theta)
        # A box rotated by -theta about y (rising along +x): its top face passes through
        # (start_x, 0) and (start_x + slope_length, rise).
        mid = np.array([cfg.start_x_m + cfg.slope_length_m / 2, 0.0, rise / 2])
        normal = np.array([-math.sin(theta), 0.0, math.cos(theta)])
        quat = (math.cos(-theta / 2), 0.0, math.sin(-theta / 2), 0.0)
        name = "terrain_slope_0"
        _box(spec, name, mid - normal * thick, (length / 2, half_w, thick), quat)
        names.append(name)
        top_x = cfg.start_x_m + cfg.slope_length_m
        if rise > 0:
            name = "terrain_slope_platform"
            _box(
                spec,
                name,
                (top_x + cfg.platform_length_m / 2, 0.0, rise / 2),
                (cfg.platform_length_m / 2, half_w, rise / 2),
            )
            names.append(name)
        return names
    # stairs: step k spans x in [start + k w, start + (k+1) w], top at (k+1) h.
    h, w = cfg.step_height, cfg.step_width_m
    for k in range(cfg.num_steps):
        top = (k + 1) * h
        depth = w if k < cfg.num_steps - 1 else cfg.platform_length_m
        if top <= 0:
            continue
        name = f"terrain_stairs_{k}"
        x0 = cfg.start_x_m + k * w
        _box(spec, name, (x0 + depth / 2, 0.0, top / 2), (depth / 2, half_w, top / 2))
        names.append(name)
    return names


def terrain_height(cfg: TerrainConfig, x: np.ndarray) -> np.ndarray:
    """The terrain's surface height (m) at world x (along the centre line)."""
    x = np.asarray(x, dtype=np.float64)
    rel = x - cfg.start_x_m
    if cfg.kind == "flat":
        return np.zeros_like(x)
    if cfg.kind == "slope":
        return np.clip(rel, 0.0, cfg.slope_length_m) * math.tan(cfg.slope_rad)
    k = np.floor(rel / cfg.step_width_m)
    return np.where(rel < 0, 0.0, np.minimum(k + 1, cfg.num_steps) * cfg.step_height)


def terrain_length_m(cfg: TerrainConfig) -> float:
    """Length along x of the terrain's features from `start_x_m` (0 for flat)."""
    if cfg.kind == "slope":
        return cfg.slope_length_m + cfg.platform_length_m
    if cfg.kind == "stairs":
        return (cfg.num_steps - 1) * cfg.step_width_m + cfg.platform_length_m
    return 0.0


def heightfield_grid(cfg: TerrainConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x (ncol,), y (nrow,), heights (nrow, ncol)) of the heightfield: vertices every
    `resolution_m` from `start_x_m - 0.2` to the terrain's end, across `width_m`."""
    x0 = cfg.start_x_m - HFIELD_MARGIN_M
    x1 = cfg.start_x_m + terrain_length_m(cfg)
    ncol = max(2, int(round((x1 - x0) / cfg.resolution_m)) + 1)
    nrow = max(2, int(round(cfg.width_m / cfg.resolution_m)) + 1)
    x = np.linspace(x0, x1, ncol)
    y = np.linspace(-cfg.width_m / 2, cfg.width_m / 2, nrow)
    # Sample each vertex a hair inside its cell so that step edges fall on vertices cleanly.
    heights = np.broadcast_to(terrain_height(cfg, x + 1e-9), (nrow, ncol)).copy()
    return x, y, heights


def _add_heightfield(spec: mujoco.MjSpec, cfg: TerrainConfig) -> list[str]:
    x, y, heights = heightfield_grid(cfg)
    top = float(heights.max())
    if top <= 0:
        return []
    name = f"terrain_{cfg.kind}_hfield"
    spec.add_hfield(
        name=name,
        size=[(x[-1] - x[0]) / 2, (y[-1] - y[0]) / 2, top, 0.05],
        nrow=heights.shape[0],
        ncol=heights.shape[1],
        userdata=(heights / top).ravel().tolist(),
    )
    spec.worldbody.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname=name,
        pos=[float((x[0] + x[-1]) / 2), 0.0, 0.0],
        rgba=list(TERRAIN_RGBA),
        contype=1,
        conaffinity=1,
    )
    return [name]


def terrain_height_torch(cfg: TerrainConfig | None, xy_w: torch.Tensor) -> torch.Tensor:
    """The terrain's surface height (m) at world points xy_w (..., 2), torch: the floor (0)
    outside the terrain's width, `terrain_height` across it."""
    x, y = xy_w[..., 0], xy_w[..., 1]
    if cfg is None or cfg.kind == "flat":
        return torch.zeros_like(x)
    rel = x - cfg.start_x_m
    if cfg.kind == "slope":
        h = rel.clamp(0.0, cfg.slope_length_m) * math.tan(cfg.slope_rad)
    else:
        k = torch.floor(rel / cfg.step_width_m)
        h = torch.where(rel < 0, 0.0, torch.clamp(k + 1, max=cfg.num_steps) * cfg.step_height)
    return torch.where(y.abs() <= cfg.width_m / 2, h, torch.zeros_like(h))


def terrain_config_from_file(path) -> TerrainConfig:
    """The `TerrainConfig` of a terrain file that `vaic retarget --onto` wrote beside its
    motion (OUT/<clip>.terrain.xml): the same boxes as the reference was retargeted on."""
    from hoidata.terrain import read_sim_terrain_settings

    settings = read_sim_terrain_settings(path)
    if settings is None:
        raise ConfigError(
            f"{path}: no simulator terrain settings (<custom><text name='vaic_sim_terrain'>); "
            "only terrain generated by `vaic retarget --onto` has them"
        )
    names = {f.name for f in dataclasses.fields(TerrainConfig)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise ConfigError(f"{path}: unknown terrain settings {', '.join(unknown)}")
    return TerrainConfig(**settings)
