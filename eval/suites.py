"""The paper's evaluation protocol as named suites (docs/eval.md).

A suite is a list of cases; each case is a task category (the aggregates' key and the
row of a table) on the given motions whose object fits the case, with a terrain and a start
rule. A case without fitting motions is reported as missing (`results.json["missing"]`,
and printed) instead of inventing numbers: this checkout's data has no cart or skateboard
mocap, and OMOMO's small boxes are not in ../shared.

- `box`: tab:sim_box, box motions on flat, slope and stairs terrain (the "all" aggregate
  is the average across the three, as in the paper).
- `cart`: tab:sim_cart, cart motions (pull and push) on flat ground.
- `skateboard`: tab:sim_skateboard, skateboard motions on flat ground.
- `box-carry`: tab:box_carry_comparison, small and large boxes x near and far starts.
  Near: the motion trimmed to start `NEAR_LEAD_S` before its first contact frame (c = 1);
  far: the whole clip from its first frame (the walk up to the box). (The paper does not
  give the distances; this is our choice.)
- `ablation`: tab:ablation_model, the skateboard case; the methods (w/o depth, w/o Object
  Adapter, w/o GRU: training configs of policy/) are policy files evaluated one run each,
  combined by `vaic eval table`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from hoidata.errors import ConfigError

#: Near start of the box-carry grid: seconds before the first contact frame.
NEAR_LEAD_S = 1.0


@dataclasses.dataclass(frozen=True)
class SuiteCase:
    """One category of a suite."""

    category: str
    """Its name (the key of the aggregates and the episode folder)."""
    objects: tuple[str, ...]
    """Substrings of the object name a motion must have (any of them)."""
    terrain: str = "flat"
    """flat, slope or stairs."""
    start: str = "clip"
    """clip: the clip's first frame; near: NEAR_LEAD_S before the first contact."""
    excludes: tuple[str, ...] = ()
    """Object-name substrings that rule a motion out (e.g. smallbox for large boxes)."""


@dataclasses.dataclass(frozen=True)
class Suite:
    name: str
    table: str
    """The paper's table it reproduces."""
    cases: tuple[SuiteCase, ...]
    layout: str = "metrics"
    """How `vaic eval table` shows it: metrics (SR + ten metrics) or grid (successes)."""


_BOX = ("box",)
SUITES: dict[str, Suite] = {
    "box": Suite(
        "box",
        "tab:sim_box",
        tuple(SuiteCase(f"box-{t}", _BOX, terrain=t) for t in ("flat", "slope", "stairs")),
    ),
    "cart": Suite("cart", "tab:sim_cart", (SuiteCase("cart", ("cart",)),)),
    "skateboard": Suite(
        "skateboard", "tab:sim_skateboard", (SuiteCase("skateboard", ("skateboard",)),)
    ),
    "box-carry": Suite(
        "box-carry",
        "tab:box_carry_comparison",
        (
            SuiteCase("small-near", ("smallbox",), start="near"),
            SuiteCase("small-far", ("smallbox",), start="clip"),
            SuiteCase("large-near", ("largebox",), start="near"),
            SuiteCase("large-far", ("largebox",), start="clip"),
        ),
        layout="grid",
    ),
    "ablation": Suite(
        "ablation", "tab:ablation_model", (SuiteCase("skateboard", ("skateboard",)),)
    ),
}


def get_suite(name: str) -> Suite:
    if name not in SUITES:
        raise ConfigError(f"unknown suite '{name}'; suites: {', '.join(SUITES)}")
    return SUITES[name]


def object_name_of(path: Path) -> str | None:
    """The object name stored in a motion file (cheap: one array of the npz)."""
    with np.load(path, allow_pickle=False) as z:
        return str(z["object_name"]) if "object_name" in z.files else None


def matching(case: SuiteCase, motions: list[Path]) -> list[Path]:
    out = []
    for m in motions:
        name = (object_name_of(m) or "").lower()
        if any(o in name for o in case.objects) and not any(x in name for x in case.excludes):
            out.append(m)
    return out


def near_start_motion(motion: Path, out_dir: Path) -> tuple[Path, int]:
    """The motion trimmed to start NEAR_LEAD_S before its first contact frame (at the
    policy rate), written to `out_dir/<clip>.npz`; (path, first frame kept)."""
    import dataclasses as dc

    from sim.reference import load_reference

    ref = load_reference(motion)
    m = ref.motion
    contact = np.flatnonzero(ref.contact_phase.numpy() > 0.5)
    first = int(contact[0]) if contact.size else 0
    f0 = max(0, first - int(round(NEAR_LEAD_S * ref.fps)))
    trimmed = dc.replace(
        m,
        qpos=m.qpos[f0:],
        body_pos_w=m.body_pos_w[f0:],
        body_quat_w=m.body_quat_w[f0:],
        object_pos_w=None if m.object_pos_w is None else m.object_pos_w[f0:],
        object_quat_w=None if m.object_quat_w is None else m.object_quat_w[f0:],
        human_joint_pos_w=None if m.human_joint_pos_w is None else m.human_joint_pos_w[f0:],
        extras={},
        settings={**m.settings, "trimmed_from_frame": f0, "trimmed_fps": ref.fps},
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{ref.name}.npz"
    trimmed.save(path)
    return path, f0
