"""Per clip: its contact phases (value, frames, times) and the ranges of v, as a table.

A phase is a run of equal c values, frames [start_frame, stop_frame) (stop exclusive),
times [start_s, stop_s) = [start_frame / fps, stop_frame / fps); so the phases tile the
clip and a phase lasts (stop_frame - start_frame) / fps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from rich.table import Table
from rich.text import Text

from commands.phase import runs
from commands.stream import CommandStream


@dataclasses.dataclass(frozen=True)
class Phase:
    value: int
    start_frame: int
    stop_frame: int
    """Exclusive."""
    start_s: float
    stop_s: float
    v_min: tuple[float, float, float]
    """Smallest quantized v_x, v_y, v_yaw within the phase."""
    v_max: tuple[float, float, float]

    @property
    def num_frames(self) -> int:
        return self.stop_frame - self.start_frame

    @property
    def duration_s(self) -> float:
        return self.stop_s - self.start_s


@dataclasses.dataclass(frozen=True)
class ClipSummary:
    clip: str
    fps: float
    num_frames: int
    phases: tuple[Phase, ...]
    v_min: tuple[float, float, float]
    """Smallest quantized v over the clip."""
    v_max: tuple[float, float, float]
    v_raw_min: tuple[float, float, float]
    v_raw_max: tuple[float, float, float]

    @property
    def contact_phases(self) -> tuple[Phase, ...]:
        return tuple(p for p in self.phases if p.value == 1)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["phases"] = [dataclasses.asdict(p) for p in self.phases]
        return d


def _triple(x: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(a) for a in x)  # type: ignore[return-value]


def phases_of(c: np.ndarray, fps: float, v: np.ndarray | None = None) -> tuple[Phase, ...]:
    """The phases of c (T,) at fps, with the range of v (T, 3) within each."""
    out = []
    for value, start, stop in runs(c):
        seg = None if v is None else np.asarray(v)[start:stop]
        out.append(
            Phase(
                value=value,
                start_frame=start,
                stop_frame=stop,
                start_s=start / fps,
                stop_s=stop / fps,
                v_min=(np.nan,) * 3 if seg is None else _triple(seg.min(axis=0)),
                v_max=(np.nan,) * 3 if seg is None else _triple(seg.max(axis=0)),
            )
        )
    return tuple(out)


def summarize(stream: CommandStream) -> ClipSummary:
    return ClipSummary(
        clip=stream.clip,
        fps=stream.fps,
        num_frames=stream.num_frames,
        phases=phases_of(stream.c, stream.fps, stream.v),
        v_min=_triple(stream.v.min(axis=0)),
        v_max=_triple(stream.v.max(axis=0)),
        v_raw_min=_triple(stream.v_raw.min(axis=0)),
        v_raw_max=_triple(stream.v_raw.max(axis=0)),
    )


def _range(lo: float, hi: float) -> str:
    return f"{lo:+.1f} .. {hi:+.1f}"


def summary_table(rows: Sequence[tuple[str, ClipSummary | str]]) -> Table:
    """A rich table: per clip, one row per phase and an 'all' row; a failed clip (its
    error as a string) gets a 'failed' row, and its error is listed under the table."""
    table = Table(title="commands", show_lines=False)
    table.add_column("clip", no_wrap=True)
    table.add_column("phase", justify="right")
    table.add_column("c", justify="center")
    table.add_column("frames", justify="right")
    table.add_column("time s", justify="right")
    table.add_column("dur s", justify="right")
    table.add_column("v_x m/s", justify="right")
    table.add_column("v_y m/s", justify="right")
    table.add_column("v_yaw rad/s", justify="right")
    failures: list[str] = []
    for k, (name, item) in enumerate(rows):
        if k:
            table.add_section()
        if isinstance(item, str):
            table.add_row(name, "", Text("failed", style="bold red"), *([""] * 6))
            failures.append(f"{name}: {item}")
            continue
        for i, p in enumerate(item.phases):
            table.add_row(
                name if i == 0 else "",
                str(i),
                Text(str(p.value), style="bold green" if p.value else "dim"),
                f"{p.start_frame}-{p.stop_frame}",
                f"{p.start_s:.2f}-{p.stop_s:.2f}",
                f"{p.duration_s:.2f}",
                *(_range(p.v_min[j], p.v_max[j]) for j in range(3)),
            )
        table.add_row(
            "" if item.phases else name,
            "all",
            f"{len(item.contact_phases)}x1",
            f"0-{item.num_frames}",
            f"0.00-{item.num_frames / item.fps:.2f}",
            f"{item.num_frames / item.fps:.2f}",
            *(_range(item.v_min[j], item.v_max[j]) for j in range(3)),
            style="bold",
        )
    if failures:
        table.caption = Text("\n".join(failures), style="red", justify="left")
    return table
