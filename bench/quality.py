"""Cost of the quality report's physical-plausibility metrics, on one CPU core.

    python bench/quality.py [CLIP ...] [--repeat N]

Each clip is retargeted once (not timed); then, in interleaved rounds, the report is
computed without (`physics=False`, the baseline: MuJoCo replay, distances, contacts) and
with the torque and ZMP metrics (`retarget.physics`: pinocchio RNEA per frame, the
vectorized contact split and support-polygon test). The best of `--repeat` rounds is
reported, in ms per clip and per frame; the first physics call in the process (importing
pinocchio and building its model from the MJCF) is shown separately.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    sys.path.insert(0, str(_HERE))
    import _env  # noqa: E402

    _env.setup(one_core=True)

import dataclasses  # noqa: E402
import time  # noqa: E402

import tyro  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

DEFAULT_CLIP = _HERE.parent.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"


@dataclasses.dataclass(frozen=True)
class Args:
    """Time the quality report with and without the physics metrics."""

    clips: tuple[Path, ...] = (DEFAULT_CLIP,)
    """Clip files (default: the shared OMOMO clip)."""
    repeat: int = 5
    """Timed rounds after the first call."""


def main(args: Args) -> None:
    from hoidata.readers import load_clip
    from retarget.pipeline import retarget_clip
    from retarget.quality import compute_quality, human_hand_object_distance

    console = Console()
    table = Table(title="Quality report cost (one core; best of the rounds)")
    for col in (
        "clip",
        "frames",
        "report ms",
        "with physics ms",
        "physics ms/frame",
        "first call s",
    ):
        table.add_column(col, justify="right")
    for path in args.clips:
        clip = load_clip(path)
        result = retarget_clip(clip)
        hand = human_hand_object_distance(clip) if clip.object is not None else None

        def run(physics: bool, result=result, hand=hand) -> float:
            tick = time.perf_counter()
            compute_quality(result.scene, result.motion, human_hand_dist_m=hand, physics=physics)
            return time.perf_counter() - tick

        first = run(True)
        base, phys = [], []
        for _ in range(args.repeat):
            base.append(run(False))
            phys.append(run(True))
        frames = result.motion.num_frames
        b, p = min(base), min(phys)
        table.add_row(
            path.stem,
            str(frames),
            f"{1e3 * b:.1f}",
            f"{1e3 * p:.1f}",
            f"{1e3 * (p - b) / frames:.3f}",
            f"{first:.2f}",
        )
    console.print(table)


if __name__ == "__main__":
    main(tyro.cli(Args))
