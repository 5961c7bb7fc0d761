"""Random draws made in blocks: a step takes a view of a block drawn ahead of it.

A policy step needs a few small draws (the new episodes' starts, the observation noise).
Drawn one at a time right after the physics, each costs a generator call with cold caches
(10-30 us at 16 envs); drawn `steps` at a time, a step costs one indexing. The sequence
is a function of the generator's seed alone, as before: the same seed gives the same
draws, in the order the steps take them.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from hoidata.errors import ConfigError

#: Most steps per block: enough to amortize the draw (16 envs x 127 noise columns x 64
#: steps: 0.5 MB) ...
DEFAULT_BLOCK_STEPS = 64
#: ... and at most this many values per block, so that thousands of envs draw a few steps
#: at a time (4096 x 127: 2 steps, 4 MB) instead of holding a 133 MB block on the device
#: and pausing for it every 64th step.
MAX_BLOCK_VALUES = 1 << 20

_KINDS: dict[str, Callable[..., Tensor]] = {"uniform": torch.rand, "normal": torch.randn}


class DrawBlock:
    """Draws of `shape` from `generator`, `steps` per block (fewer where a block would
    exceed `MAX_BLOCK_VALUES`; at least one): `next()` is the next `shape` tensor (a view of
    the block, on `device`; contiguous)."""

    def __init__(
        self,
        kind: str,
        shape: tuple[int, ...],
        generator: torch.Generator,
        device: torch.device | str = "cpu",
        steps: int = DEFAULT_BLOCK_STEPS,
    ) -> None:
        if kind not in _KINDS:
            raise ConfigError(f"draw kind must be one of {sorted(_KINDS)}, got {kind!r}")
        if steps < 1:
            raise ConfigError(f"steps must be >= 1, got {steps}")
        self.kind, self.shape = kind, tuple(shape)
        per_step = max(1, math.prod(self.shape))
        self.steps = max(1, min(int(steps), MAX_BLOCK_VALUES // per_step))
        self._draw = _KINDS[kind]
        self._gen = generator
        self._device = torch.device(device)
        self._block: Tensor | None = None
        self._i = self.steps

    def next(self) -> Tensor:
        """The next draw, (shape)."""
        if self._i == self.steps:
            block = self._draw((self.steps, *self.shape), generator=self._gen)
            self._block = block.to(self._device)
            self._i = 0
        out = self._block[self._i]
        self._i += 1
        return out
