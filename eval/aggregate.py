"""Aggregation of episodes: per task category the success rate and, per metric, the mean and
standard deviation over episodes (population std, ddof = 0: the paper does not say which;
one choice, docs/eval.md), formatted the way the paper prints them: `0.59^{±0.22}`."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from eval.metrics import METRIC_KEYS


def mean_std(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """{"mean", "std", "n"} over the values that are not None / NaN (None, None, 0 if none)."""
    xs = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if xs.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(xs.mean()), "std": float(xs.std(ddof=0)), "n": int(xs.size)}


def aggregate(rows: list[Mapping]) -> dict:
    """The aggregate of episode rows (each with `success` and the metric keys): episodes,
    successes, SR (fraction in [0, 1]) and {metric: {mean, std, n}}."""
    n = len(rows)
    ok = sum(bool(r["success"]) for r in rows)
    return {
        "episodes": n,
        "successes": ok,
        "SR": ok / n if n else None,
        "metrics": {k: mean_std(r.get(k) for r in rows) for k in METRIC_KEYS},
    }


def aggregate_by_category(rows: list[Mapping]) -> dict[str, dict]:
    """{category: aggregate} for each row's `category`, plus `all` over every row."""
    cats = sorted({r["category"] for r in rows})
    out = {c: aggregate([r for r in rows if r["category"] == c]) for c in cats}
    out["all"] = aggregate(rows)
    return out


def format_pm(mean: float | None, std: float | None, digits: int = 2, style: str = "tex") -> str:
    """`0.59^{±0.22}` (style "tex", the paper's cells), `0.59 ± 0.22` ("text"); "-" for None."""
    if mean is None:
        return "-"
    m = f"{mean:.{digits}f}"
    if std is None:
        return m
    s = f"{std:.{digits}f}"
    if style == "tex":
        return f"{m}^{{±{s}}}"
    return f"{m} ± {s}"


def format_sr(sr: float | None, digits: int = 1) -> str:
    """A success rate in [0, 1] as the paper prints it: `66.7%`; "-" for None."""
    return "-" if sr is None else f"{100.0 * sr:.{digits}f}%"
