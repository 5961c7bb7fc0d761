"""Tables of results in the paper's layout: one row per method, SR and the ten metrics with
their ±std, the best per column marked (highest SR, lowest error), as Markdown, LaTeX (the
paper's tabular: Root / Object State Metrics groups) or HTML. `grid` layout: the box-carry
comparison (tab:box_carry_comparison), successes/episodes per category.
"""

from __future__ import annotations

import html as _html
from collections.abc import Sequence

from eval.aggregate import format_pm, format_sr
from eval.metrics import METRIC_KEYS, OBJECT_METRICS, ROOT_METRICS
from hoidata.errors import ConfigError

FORMATS = ("md", "latex", "html")
LAYOUTS = ("metrics", "grid")
_TEX_NAMES = {k: k.replace("E_", "") for k in METRIC_KEYS}


def _rows(docs: Sequence[dict], category: str) -> list[tuple[str, dict | None]]:
    rows = []
    for doc in docs:
        agg = doc.get("aggregates", {}).get(category)
        rows.append((str(doc["method"]), agg))
    return rows


def _best(rows: list[tuple[str, dict | None]]) -> dict[str, set[int]]:
    """Per column the indices of the best rows (SR: highest; metrics: lowest mean), at the
    precision printed (ties share the mark)."""
    best: dict[str, set[int]] = {}
    srs = [
        (i, round(a["SR"] * 100, 1)) for i, (_, a) in enumerate(rows) if a and a["SR"] is not None
    ]
    if srs:
        top = max(v for _, v in srs)
        best["SR"] = {i for i, v in srs if v == top}
    for k in METRIC_KEYS:
        vals = [
            (i, round(a["metrics"][k]["mean"], 2))
            for i, (_, a) in enumerate(rows)
            if a and a["metrics"][k]["mean"] is not None
        ]
        if vals:
            low = min(v for _, v in vals)
            best[k] = {i for i, v in vals if v == low}
    return best


def _cells(agg: dict | None, style: str) -> list[str]:
    if agg is None:
        return ["-"] * (1 + len(METRIC_KEYS))
    out = [format_sr(agg["SR"]).replace("%", r"\%") if style == "latex" else format_sr(agg["SR"])]
    for k in METRIC_KEYS:
        m = agg["metrics"][k]
        if style == "latex":
            out.append("-" if m["mean"] is None else f"{m['mean']:.2f}$^{{\\pm {m['std']:.2f}}}$")
        else:
            out.append(format_pm(m["mean"], m["std"]))
    return out


def metrics_table(
    docs: Sequence[dict], fmt: str = "md", category: str = "all", title: str = ""
) -> str:
    """The SR + ten-metric table of `docs` (results.json documents) for `category`."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    rows = _rows(docs, category)
    if all(a is None for _, a in rows):
        cats = sorted({c for d in docs for c in d.get("aggregates", {})})
        raise ConfigError(
            f"no results for category '{category}'; categories: {', '.join(cats) or 'none'}"
        )
    best = _best(rows)
    cols = ["SR", *METRIC_KEYS]
    if fmt == "md":
        lines = []
        if title:
            lines += [f"**{title}**", ""]
        lines.append(
            "Root State Metrics (↓): "
            + ", ".join(ROOT_METRICS)
            + "; Object State Metrics (↓): "
            + ", ".join(OBJECT_METRICS)
        )
        lines.append("")
        lines.append("| Method | SR ↑ | " + " | ".join(METRIC_KEYS) + " |")
        lines.append("|---|" + "---:|" * len(cols))
        for i, (name, agg) in enumerate(rows):
            cells = _cells(agg, "md")
            cells = [
                f"**{c}**" if i in best.get(col, ()) else c
                for col, c in zip(cols, cells, strict=True)
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        head = " & ".join(r"\textbf{$E_\mathrm{" + _TEX_NAMES[k] + "}$}" for k in METRIC_KEYS)
        lines = [
            r"\begin{tabular}{lc ccccc ccccc}",
            r"\toprule",
            r"& & \multicolumn{5}{c}{\textbf{Root State Metrics ($\downarrow$)}} & \multicolumn{5}{c}{\textbf{Object State Metrics ($\downarrow$)}} \\",
            r"\cmidrule(lr){3-7} \cmidrule(lr){8-12}",
            r"\textbf{Method} & \textbf{SR} $\uparrow$ & " + head + r" \\",
            r"\midrule",
        ]
        for i, (name, agg) in enumerate(rows):
            cells = _cells(agg, "latex")
            cells = [
                r"\textbf{" + c + "}" if i in best.get(col, ()) else c
                for col, c in zip(cols, cells, strict=True)
            ]
            lines.append(_tex_escape(name) + " & " + " & ".join(cells) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}"]
        if title:
            lines.insert(0, f"% {title}")
        return "\n".join(lines) + "\n"
    # html
    h = ['<table class="vaic-results">']
    if title:
        h.append(f"<caption>{_html.escape(title)}</caption>")
    h.append(
        '<thead><tr><th></th><th></th><th colspan="5">Root State Metrics (↓)</th><th colspan="5">Object State Metrics (↓)</th></tr>'
    )
    h.append(
        "<tr><th>Method</th><th>SR ↑</th>"
        + "".join(f"<th>{k}</th>" for k in METRIC_KEYS)
        + "</tr></thead><tbody>"
    )
    for i, (name, agg) in enumerate(rows):
        cells = []
        for col, c in zip(cols, _cells(agg, "html"), strict=True):
            c = _html.escape(c)
            if "^{" in c:
                m, s = c.split("^{", 1)
                c = f"{m}<sup>{s.rstrip('}')}</sup>"
            cells.append(
                f'<td class="best"><strong>{c}</strong></td>'
                if i in best.get(col, ())
                else f"<td>{c}</td>"
            )
        h.append(f"<tr><th>{_html.escape(name)}</th>" + "".join(cells) + "</tr>")
    h.append("</tbody></table>")
    return "\n".join(h) + "\n"


def grid_table(docs: Sequence[dict], categories: Sequence[str], fmt: str = "md") -> str:
    """successes/episodes per category (the paper's box-carry comparison), the best SR per
    column marked; "-" where a method has no result for the category."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    rows = [(str(d["method"]), [d.get("aggregates", {}).get(c) for c in categories]) for d in docs]
    best = {}
    for j in range(len(categories)):
        vals = [(i, a[j]["SR"]) for i, (_, a) in enumerate(rows) if a[j] and a[j]["SR"] is not None]
        if vals:
            top = max(v for _, v in vals)
            best[j] = {i for i, v in vals if v == top}

    def cell(a):
        return "-" if a is None else f"{a['successes']}/{a['episodes']}"

    if fmt == "md":
        lines = ["| Method | " + " | ".join(categories) + " |", "|---|" + "---:|" * len(categories)]
        for i, (name, aggs) in enumerate(rows):
            cs = [f"**{cell(a)}**" if i in best.get(j, ()) else cell(a) for j, a in enumerate(aggs)]
            lines.append(f"| {name} | " + " | ".join(cs) + " |")
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        lines = [
            r"\begin{tabular}{l" + "c" * len(categories) + "}",
            r"\toprule",
            "Method & " + " & ".join(map(_tex_escape, categories)) + r" \\",
            r"\midrule",
        ]
        for i, (name, aggs) in enumerate(rows):
            cs = [
                r"\textbf{" + cell(a) + "}" if i in best.get(j, ()) else cell(a)
                for j, a in enumerate(aggs)
            ]
            lines.append(_tex_escape(name) + " & " + " & ".join(cs) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}"]
        return "\n".join(lines) + "\n"
    h = [
        '<table class="vaic-results"><thead><tr><th>Method</th>'
        + "".join(f"<th>{_html.escape(c)}</th>" for c in categories)
        + "</tr></thead><tbody>"
    ]
    for i, (name, aggs) in enumerate(rows):
        cs = [
            f'<td class="best"><strong>{cell(a)}</strong></td>'
            if i in best.get(j, ())
            else f"<td>{cell(a)}</td>"
            for j, a in enumerate(aggs)
        ]
        h.append(f"<tr><th>{_html.escape(name)}</th>" + "".join(cs) + "</tr>")
    h.append("</tbody></table>")
    return "\n".join(h) + "\n"


def _tex_escape(s: str) -> str:
    for a, b in (
        ("\\", r"\textbackslash{}"),
        ("&", r"\&"),
        ("%", r"\%"),
        ("_", r"\_"),
        ("#", r"\#"),
        ("$", r"\$"),
    ):
        s = s.replace(a, b)
    return s
