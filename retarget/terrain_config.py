"""Settings of retargeting onto terrain: `--terrain FILE` and `--onto stairs|slope`.
Typed dataclasses, one docstring per field (the CLI's --help). See docs/retargeting.md,
"Terrain"."""

from __future__ import annotations

import dataclasses
import math

from hoidata.errors import ConfigError

ONTO_KINDS: tuple[str, ...] = ("stairs", "slope")


@dataclasses.dataclass(frozen=True)
class OntoConfig:
    """A generated terrain to lift a flat-ground clip onto. The geometry is the
    simulator's (`sim.terrain.TerrainConfig`, method 'boxes', scale 1): the clip is turned
    so that it travels along +x from the origin, and the terrain rises along +x."""

    kind: str | None = None
    """'stairs' or 'slope'; None: no generated terrain."""
    step_height_m: float = 0.1
    """Stairs: rise of each step (the simulator's default)."""
    tread_m: float = 0.3
    """Stairs: depth of each tread along the direction of travel."""
    num_steps: int | None = None
    """Stairs: steps up to the top platform (the platform counts as the last, as in the
    simulator); None: as many as fit between the feet's first and last stances, so that
    the clip starts on the floor and ends on the platform (where it picks up and sets
    down its object, on the level it stands on)."""
    grade_deg: float = 10.0
    """Slope: the ramp's angle (the simulator's default)."""
    slope_length_m: float | None = None
    """Slope: horizontal length of the ramp; a platform continues at its top. None: from
    just beyond the feet's first stances to just before their last ones."""
    start_x_m: float | None = None
    """Where the terrain starts along the travel direction; None: chosen per clip, just
    beyond the feet's first stance and (stairs) where the fewest stance feet straddle a
    step edge."""
    width_m: float = 4.0
    """Width of the terrain across the direction of travel."""
    platform_length_m: float = 2.0
    """Length of the platform at the top."""
    foot_margin_m: float = 0.02
    """Stairs: least distance kept between a stance foot's sole and a step edge; stance
    feet that would straddle an edge are moved along the travel direction onto a tread."""

    def __post_init__(self) -> None:
        if self.kind is not None and self.kind not in ONTO_KINDS:
            raise ConfigError(f"unknown --onto '{self.kind}'; valid: {', '.join(ONTO_KINDS)}")
        for name in ("tread_m", "slope_length_m", "width_m", "platform_length_m"):
            v = getattr(self, name)
            if v is None and name == "slope_length_m":
                continue
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"onto.{name} must be positive, got {v}")
        if not (math.isfinite(self.step_height_m) and 0 <= self.step_height_m <= 0.5):
            raise ConfigError(f"onto.step_height_m must lie in [0, 0.5], got {self.step_height_m}")
        if not (math.isfinite(self.grade_deg) and 0 <= self.grade_deg < 45):
            raise ConfigError(f"onto.grade_deg must lie in [0, 45), got {self.grade_deg}")
        if self.num_steps is not None and self.num_steps < 1:
            raise ConfigError(f"onto.num_steps must be >= 1, got {self.num_steps}")
        if not (math.isfinite(self.foot_margin_m) and 0 <= self.foot_margin_m < 0.2):
            raise ConfigError(f"onto.foot_margin_m must lie in [0, 0.2), got {self.foot_margin_m}")
        if self.start_x_m is not None and not math.isfinite(self.start_x_m):
            raise ConfigError(f"onto.start_x_m must be finite, got {self.start_x_m}")
