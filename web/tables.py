"""The viewer's tables as markdown: the retarget quality report, an episode's metrics and an
evaluation run's aggregate per category.

Numbers are formatted by the functions the command-line tables use: the aggregate table
is `eval.table.metrics_table` (or `grid_table` for a grid suite), the very text
`vaic eval table` prints; episode metrics go through `eval.aggregate.format_pm` (two
decimals, the paper's precision) with each metric's name and unit
(`eval.metrics.METRIC_UNITS`); quality fields through the scale and format of the columns
of `retarget.quality.quality_table` (the table `vaic retarget` prints: cm, %, cm/s), the
others with three decimals in their unit. No raw keys, no `3.33e-16`.
"""

from __future__ import annotations

from typing import Any

from web.catalog import CatalogScan

#: Human-readable names of the paper's metrics.
METRIC_NAMES = {
    "E_rpe": "root position error",
    "E_roe": "root orientation error",
    "E_rve": "root linear velocity error",
    "E_rave": "root angular velocity error",
    "E_rae": "root linear acceleration error",
    "E_ope": "object position error",
    "E_ooe": "object orientation error",
    "E_ove": "object linear velocity error",
    "E_oave": "object angular velocity error",
    "E_oae": "object linear acceleration error",
}

#: Names of the quality report's fields (retarget.quality.QualityReport).
QUALITY_NAMES = {
    "num_frames": "frames",
    "fps": "frame rate",
    "ground_penetration_max_m": "deepest floor penetration",
    "ground_penetration_frames_over_1cm": "frames with floor penetration > 1 cm",
    "foot_drag_share": "foot drag (near-floor frames)",
    "stance_slip_mps": "stance foot slip",
    "both_feet_airborne_share": "both feet airborne",
    "hand_object_penetration_max_m": "deepest hand-object penetration",
    "hand_object_penetration_frames_over_1cm": "frames with object penetration > 1 cm",
    "self_penetration_max_m": "deepest self penetration",
    "contact_kept": "contact kept (contact frames)",
    "contact_frames": "contact frames",
    "joint_jerk_mean_radps3": "mean joint jerk",
    "joint_limit_violation_max_rad": "largest joint limit excess",
    "joint_limit_violation_frames": "frames past a joint limit",
    "keypoint_error_mean_m": "mean keypoint error",
    "keypoint_error_max_m": "largest keypoint error",
    "torque_limit_ratio_max": "peak joint torque / motor limit",
    "torque_over_limit_share": "frames with a torque over its limit",
    "zmp_outside_support_share": "ZMP outside the support polygon",
    "zmp_outside_support_max_m": "ZMP's largest distance outside the support",
    "support_multiplane_share": "frames supported on several planes (force LP)",
    "terrain_contact_kept": "hand contact kept on the terrain",
    "terrain_contact_frames": "frames with a hand on the terrain",
    "object_load_kg": "object mass at the hands",
}
# The per-joint torque tables are in the JSON; the viewer shows their summaries above.
_QUALITY_SKIP = (
    "clip",
    "source",
    "torque_limit_ratio_per_joint",
    "torque_over_limit_share_per_joint",
)
#: Unit suffixes of field names: (suffix, unit, scale, format).
_SUFFIX_UNITS = (
    ("_radps3", "rad/s³", 1.0, "{:.0f}"),
    ("_mps", "cm/s", 100.0, "{:.1f}"),
    ("_rad", "rad", 1.0, "{:.3f}"),
    ("_m", "cm", 100.0, "{:.2f}"),
    ("_share", "%", 100.0, "{:.1f}"),
    ("_over_1cm", "%", 100.0, "{:.1f}"),
    ("_frames", "", 1.0, "{:.0f}"),
    ("_kept", "%", 100.0, "{:.1f}"),
)


def md_escape(value: Any) -> str:
    return str(value).replace("|", "\\|")


def _quality_columns() -> dict[str, tuple[str, float, str]]:
    """field -> (unit, scale, format) of `vaic retarget`'s quality table's columns."""
    from retarget.quality import _COLUMNS

    out = {}
    for heading, field, scale, fmt in _COLUMNS:
        unit = heading.split("\n")[-1].split(" ")[-1]
        out[field] = ("" if unit in ("frames",) else unit, scale, fmt)
    return out


def quality_cell(field: str, value: Any) -> tuple[str, str]:
    """(name with unit, formatted value) of one quality field."""
    name = QUALITY_NAMES.get(field, field.replace("_", " "))
    cols = _quality_columns()
    if field in cols:
        unit, scale, fmt = cols[field]
    elif field == "fps":
        unit, scale, fmt = "fps", 1.0, "{:g}"
    else:
        unit, scale, fmt = "", 1.0, "{:.3f}"
        for suffix, u, s, f in _SUFFIX_UNITS:
            if field.endswith(suffix):
                unit, scale, fmt = u, s, f
                if field not in QUALITY_NAMES and suffix not in ("_frames", "_kept"):
                    name = field[: -len(suffix)].replace("_", " ")
                break
        if isinstance(value, int) and not isinstance(value, bool):
            fmt = "{:.0f}"
    label = f"{name} ({unit})" if unit else name
    if value is None or isinstance(value, str | bool):
        text = (
            "-"
            if value is None
            else ("yes" if value is True else "no" if value is False else str(value))
        )
        return label, md_escape(text)
    try:
        x = float(value) * scale
    except (TypeError, ValueError):
        return label, md_escape(value)
    text = fmt.format(x)
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]  # no "-0.00"
    return label, text


def quality_markdown(
    main: dict[str, Any] | None,
    ghost: dict[str, Any] | None = None,
    *,
    main_label: str = "main",
    ghost_label: str = "ghost",
) -> str:
    """The quality report(s) as a markdown table (quality | main [| ghost])."""
    if main is None and ghost is None:
        return "_No quality report (`<clip>.quality.json`) beside the motion._"
    keys = [k for k in (main or {}) if k not in _QUALITY_SKIP]
    keys += [k for k in (ghost or {}) if k not in _QUALITY_SKIP and k not in keys]
    if ghost is None:
        lines = ["| quality | value |", "|---|---:|"]
        for k in keys:
            label, text = quality_cell(k, main.get(k))
            lines.append(f"| {label} | {text} |")
    else:
        lines = [f"| quality | {main_label} | {ghost_label} |", "|---|---:|---:|"]
        for k in keys:
            label, a = quality_cell(k, (main or {}).get(k))
            _, b = quality_cell(k, ghost.get(k))
            lines.append(f"| {label} | {a} | {b} |")
    return "\n".join(lines)


def catalog_markdown(scan: CatalogScan) -> str:
    n_files = sum(len(c.tracks) for c in scan.clips.values())
    n_ghost = sum(1 for c in scan.clips.values() if c.ghosts)

    def n(count: int, word: str) -> str:
        return f"{count} {word}{'' if count == 1 else 's'}"

    lines = [
        f"{n(len(scan.clips), 'clip')} ({n(n_files, 'motion file')}, {n_ghost} with ghosts), "
        f"{n(len(scan.errors), 'error')}"
    ]
    for e in scan.errors:
        lines.append(f"- ⚠ error: `{e.label}`: {md_escape(e.message)}")
    return "\n".join(lines)


def metric_label(key: str) -> str:
    """`root position error E_rpe (m)`."""
    from eval.metrics import METRIC_UNITS

    unit = METRIC_UNITS.get(key, "").replace("^2", "²")
    return f"{METRIC_NAMES.get(key, key)} {key}" + (f" ({unit})" if unit else "")


def episode_markdown(row: dict[str, Any], others: list[tuple[str, dict[str, Any]]] = ()) -> str:
    """An episode's result and metrics (name, unit, value at the paper's two decimals);
    with `others` [(label, row)], one more column per compared episode."""
    from eval.aggregate import format_pm
    from eval.metrics import METRIC_KEYS

    rows = [("this", row), *others]
    head = "| | " + " | ".join(md_escape(lab) for lab, _ in rows) + " |"
    lines = [head, "|---|" + "---:|" * len(rows)]

    def line(name: str, cells: list[str]) -> None:
        lines.append(f"| {name} | " + " | ".join(cells) + " |")

    line("success", ["**yes**" if r.get("success") else "no" for _, r in rows])
    line("ended by", [md_escape(r.get("ended_by", "-")) for _, r in rows])
    line("steps", [str(r.get("steps", "-")) for _, r in rows])
    line("duration (s)", [format_pm(r.get("duration_s"), None) for _, r in rows])
    line(
        "failed checks",
        [md_escape(", ".join(r.get("failures") or []) or "none") for _, r in rows],
    )
    for k in METRIC_KEYS:
        line(metric_label(k), [format_pm(r.get(k), None) for _, r in rows])
    return "\n".join(lines)


def aggregate_markdown(doc: dict[str, Any], docs: list[dict[str, Any]] = ()) -> str:
    """The run's aggregate per category in the paper's layout: exactly `vaic eval table`'s
    text (eval.table), one table per category then `all`, one row per run in `docs`
    (default: this run)."""
    from eval.table import grid_table, metrics_table

    docs = list(docs) or [doc]
    suite = doc.get("suite")
    if isinstance(suite, dict) and suite.get("layout") == "grid":
        return grid_table(docs, suite.get("categories", []), "md")
    cats = sorted({c for d in docs for c in d.get("aggregates", {}) if c != "all"})
    parts = []
    for c in [*cats, "all"] if len(cats) > 1 else ["all"]:
        try:
            parts.append(metrics_table(docs, "md", c, title=c))
        except Exception as exc:  # a category no run has: say so
            parts.append(f"_{md_escape(exc)}_")
    units = ", ".join(f"{k} {u}" for k, u in _units().items())
    return "\n".join(parts) + f"\nUnits: {units}.\n"


def _units() -> dict[str, str]:
    from eval.metrics import METRIC_UNITS

    return {k: v.replace("^2", "²") for k, v in METRIC_UNITS.items()}


def episode_list_markdown(episodes, current=None) -> str:
    """The episodes of a group as a table: motion, episode, success, end reason, steps and
    the root / object position errors (two decimals); the shown one in bold."""
    from eval.aggregate import format_pm

    lines = [
        f"| motion | # | success | ended by | steps | {metric_label('E_rpe')} | {metric_label('E_ope')} |",
        "|---|---:|---|---|---:|---:|---:|",
    ]
    for e in episodes:
        mark = "**" if e is current or (current is not None and e.key == current.key) else ""
        lines.append(
            f"| {mark}{md_escape(e.clip)}{mark} | {e.episode} | {'yes' if e.success else 'no'} "
            f"| {md_escape(e.ended_by)} | {e.steps} | {format_pm(e.row.get('E_rpe'), None)} "
            f"| {format_pm(e.row.get('E_ope'), None)} |"
        )
    return "\n".join(lines)
