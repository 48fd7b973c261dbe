"""Metric tables of the report: mean (SD) over seeds per variant, best value bold, units in headers.

Every number is a mean over seeds of a per-seed value; for the metric tables the per-seed value is
the mean over the test scans of that run (``ultrasodm.reporting.collect.per_seed_means``), and the
SD is the sample SD over seeds (ddof = 1; not shown with a single seed). Each table is written as

- CSV (machine-readable: ``variant, method, n_seeds, <col>_mean, <col>_sd``, full precision),
- Markdown and LaTeX (booktabs; ``mean (SD)`` at the column's precision, the best bold),
- HTML (the same, for the Snakemake report).

"Best" is the lowest mean for errors and the highest for scores / accuracies (``Column.better``);
every row whose displayed mean equals the best displayed mean is bold (ties are all bold).
"""

from __future__ import annotations

import html
import math
import os
import re
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from ultrasodm.core.utils import atomic_path
from ultrasodm.reporting.variants import Display, ordered_variants, variant_label

DASH = "\u2013"  # shown where a value is undefined (e.g. GLE without landmarks)


@dataclass(frozen=True)
class Column:
    """One column of a table.

    ``key``: name of the column in the per-seed frame and the CSV; ``source``: the per-scan metric it
    comes from (default ``key``), multiplied by ``scale`` (Table 1's DR = FDR / 100).
    """

    key: str
    header: str
    unit: str | None = None  # "mm", "%", "deg" or None (unitless)
    better: str = "lower"  # "lower" | "higher"
    decimals: int = 2
    source: str | None = None
    scale: float = 1.0

    def __post_init__(self):
        if self.better not in ("lower", "higher"):
            raise ValueError(f"Column {self.key}: better must be 'lower' or 'higher', got {self.better!r}")

    @property
    def metric(self) -> str:
        return self.source or self.key


@dataclass(frozen=True)
class TableSpec:
    name: str  # file stem under reports/tables/
    label: str  # "Table 1"
    title: str  # what it shows (LaTeX numbers the table itself, so the label is not in the caption)
    columns: tuple[Column, ...]
    per_seed: str = "the mean over the test scans of that seed's run"  # what one seed contributes
    # what one row of the per-seed frame is: a training seed, or a (fold, seed) run of cross-validation
    run_unit: str = "training seed"
    run_short: str = "seed"

    @property
    def heading(self) -> str:
        return f"{self.label}: {self.title}"


# The paper's Table 1 ("DR", DE, HD). Its "DR" is not defined in the paper and its numbers do not
# match its own Table 2, so the project fills it with FDR / 100 (metrics.md) and says so.
TABLE1 = TableSpec(
    "table1",
    "Table 1",
    "Drift rate (DR = FDR / 100), distance error and Hausdorff distance",
    (
        Column("DR", "DR", None, decimals=3, source="FDR", scale=0.01),
        Column("DE", "DE", "mm"),
        Column("HD", "HD", "mm"),
    ),
)

TABLE2 = TableSpec(
    "table2",
    "Table 2",
    "Trajectory drift metrics",
    (
        Column("DE", "DE", "mm"),
        Column("FD", "FD", "mm"),
        Column("FDR", "FDR", "%"),
        Column("ADR", "ADR", "%"),
        Column("MD", "MD", "mm"),
        Column("SD", "SD", "mm", decimals=1),
        Column("HD", "HD", "mm"),
        Column("MEA", "MEA", "deg"),
    ),
)

TUSREC_TABLE = TableSpec(
    "tusrec",
    "TUS-REC",
    "Challenge metrics and their TUS-REC2025 normalised scores",
    (
        Column("GPE", "GPE", "mm"),
        Column("LPE", "LPE", "mm", decimals=3),
        Column("GLE", "GLE", "mm"),
        Column("LLE", "LLE", "mm", decimals=3),
        Column("GPE_score", "GPE*", None, better="higher", decimals=3),
        Column("LPE_score", "LPE*", None, better="higher", decimals=3),
        Column("GLE_score", "GLE*", None, better="higher", decimals=3),
        Column("LLE_score", "LLE*", None, better="higher", decimals=3),
        Column("final_score", "Score", None, better="higher", decimals=3),
    ),
)

METRIC_TABLES = (TABLE1, TABLE2, TUSREC_TABLE)

HITL_TABLE = TableSpec(
    "hitl",
    "HITL",
    "Uncertainty, operator prompts and closed-loop reacquisition (test split)",
    (
        Column("auroc", "AUROC", None, better="higher", decimals=3),
        Column("auroc_worst", "AUROC worst 10 %", None, better="higher", decimals=3),
        Column("spearman_rho", "Spearman", None, better="higher", decimals=3),
        Column("prompt_accuracy", "Prompt accuracy", "%", better="higher", decimals=1),
        Column("false_prompt_rate", "False prompts", "%", decimals=1),
        Column("FD_before", "FD before", "mm"),
        Column("FD_after", "FD after reacq.", "mm"),
        Column("FD_control", "FD random reacq.", "mm"),
    ),
    per_seed="that seed's value over the test frames or, for FD, the mean over the test scans",
)


# --------------------------------------------------------------------------- aggregation
def summarise_over_seeds(
    per_seed: pd.DataFrame, columns: Sequence[Column], display: Display | None = None
) -> pd.DataFrame:
    """Mean and SD over seeds per variant.

    ``per_seed``: one row per (variant, seed) with columns ``variant``, ``seed`` and the columns'
    ``key`` values (NaN where undefined). Returns a frame indexed by variant (in the row order of
    ``display``, ``ordered_variants``) with ``n_seeds`` and ``<key>_mean``, ``<key>_sd``, ``<key>_n`` per column: the mean and the
    sample SD (ddof = 1, NaN for fewer than two seeds) over the seeds where the value is finite.
    """
    if per_seed.empty:
        raise ValueError("no runs to summarise")
    duplicated = per_seed.duplicated(["variant", "seed"])
    if duplicated.any():
        pairs = per_seed.loc[duplicated, ["variant", "seed"]].astype(str).agg(" seed ".join, axis=1)
        raise ValueError(f"runs appear more than once: {', '.join(pairs)}")
    rows = {}
    for variant in ordered_variants(per_seed["variant"], display):
        runs = per_seed[per_seed["variant"] == variant]
        row: dict[str, float] = {"n_seeds": len(runs)}
        for col in columns:
            values = runs[col.key].to_numpy(dtype=np.float64) if col.key in runs else np.array([])
            values = values[np.isfinite(values)]
            row[f"{col.key}_mean"] = float(values.mean()) if values.size else math.nan
            row[f"{col.key}_sd"] = float(values.std(ddof=1)) if values.size > 1 else math.nan
            row[f"{col.key}_n"] = int(values.size)
        rows[variant] = row
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = "variant"
    return out


def best_variants(summary: pd.DataFrame, col: Column) -> set[str]:
    """Variants whose mean, rounded to the column's precision, is the best rounded mean (none
    when fewer than two variants have a value: there is nothing to compare)."""
    means = summary[f"{col.key}_mean"].to_numpy(dtype=np.float64)
    finite = np.isfinite(means)
    if finite.sum() < 2:
        return set()
    shown = np.round(means, col.decimals)
    best = shown[finite].min() if col.better == "lower" else shown[finite].max()
    return {v for v, s, ok in zip(summary.index, shown, finite) if ok and s == best}


# --------------------------------------------------------------------------- formatting
def format_value(mean: float, sd: float, decimals: int) -> str:
    """``"7.12 (0.31)"``; just the mean when the SD is undefined; a dash when the mean is."""
    if not math.isfinite(mean):
        return DASH
    text = f"{mean:.{decimals}f}"
    if math.isfinite(sd):
        text += f" ({sd:.{decimals}f})"
    return text


_UNIT_TEXT = {"mm": "mm", "%": "%", "deg": "\u00b0"}
_UNIT_LATEX = {"mm": "mm", "%": r"\%", "deg": r"$^\circ$"}


def header_text(col: Column, direction: bool = True) -> str:
    """``"DE (mm) ↓"``: the unit in brackets, an arrow for the better direction."""
    text = col.header + (f" ({_UNIT_TEXT[col.unit]})" if col.unit else "")
    if direction:
        text += " \u2193" if col.better == "lower" else " \u2191"
    return text


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "_": r"\_",
    "#": r"\#",
    "$": r"\$",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\^{}",
}


def _latex_escape(text: str) -> str:
    # One pass, so the braces of an inserted \textbackslash{} are not escaped again.
    return re.sub(r"[\\&%_#${}~^]", lambda m: _LATEX_SPECIAL[m.group(0)], text)


def _latex_header(col: Column) -> str:
    unit = f" ({_UNIT_LATEX[col.unit]})" if col.unit else ""
    arrow = r" $\downarrow$" if col.better == "lower" else r" $\uparrow$"
    return _latex_escape(col.header) + unit + arrow


def _cells(summary: pd.DataFrame, spec: TableSpec) -> dict[str, list[tuple[str, bool]]]:
    """variant -> [(formatted value, is best)] in column order."""
    best = {col.key: best_variants(summary, col) for col in spec.columns}
    return {
        variant: [
            (format_value(row[f"{c.key}_mean"], row[f"{c.key}_sd"], c.decimals), variant in best[c.key])
            for c in spec.columns
        ]
        for variant, row in summary.iterrows()
    }


def to_markdown(summary: pd.DataFrame, spec: TableSpec, display: Display | None = None) -> str:
    headers = ["Method"] + [header_text(c) for c in spec.columns]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + [":-:"] * len(spec.columns)) + "|"]
    for variant, cells in _cells(summary, spec).items():
        shown = [f"**{t}**" if bold else t for t, bold in cells]
        lines.append("| " + " | ".join([variant_label(variant, display)] + shown) + " |")
    return "\n".join(lines) + "\n"


def to_latex(summary: pd.DataFrame, spec: TableSpec, display: Display | None = None, caption: str = "") -> str:
    def bold_mean(text: str) -> str:  # bold the mean only, as papers do: \textbf{7.12} (0.31)
        mean, _, rest = text.partition(" ")
        return rf"\textbf{{{mean}}}" + (f" {rest}" if rest else "")

    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{_latex_escape(caption or spec.title)}}}",
        rf"\label{{tab:{spec.name}}}",
        r"\begin{tabular}{l" + "c" * len(spec.columns) + "}",
        r"\toprule",
        " & ".join(["Method"] + [_latex_header(c) for c in spec.columns]) + r" \\",
        r"\midrule",
    ]
    for variant, cells in _cells(summary, spec).items():
        shown = [bold_mean(t) if bold else t for t, bold in cells]
        shown = [s.replace(DASH, "--") for s in shown]
        lines.append(" & ".join([_latex_escape(variant_label(variant, display))] + shown) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


_HTML_STYLE = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; font-size: 14px; }
caption { caption-side: top; text-align: left; font-weight: 600; margin-bottom: 0.6em; }
th, td { padding: 4px 10px; text-align: center; border-bottom: 1px solid #ddd; white-space: nowrap; }
th { border-bottom: 2px solid #444; }
td:first-child, th:first-child { text-align: left; }
p.note { font-size: 12px; color: #555; max-width: 60em; }
"""


def to_html(summary: pd.DataFrame, spec: TableSpec, display: Display | None = None, note: str = "") -> str:
    head = "".join(f"<th>{html.escape(header_text(c))}</th>" for c in spec.columns)
    body = []
    for variant, cells in _cells(summary, spec).items():
        tds = "".join(
            f"<td><b>{html.escape(t)}</b></td>" if bold else f"<td>{html.escape(t)}</td>" for t, bold in cells
        )
        body.append(f"<tr><td>{html.escape(variant_label(variant, display))}</td>{tds}</tr>")
    note_html = f'<p class="note">{html.escape(note)}</p>' if note else ""
    return (
        '<!doctype html>\n<html><head><meta charset="utf-8">'
        f"<title>{html.escape(spec.heading)}</title><style>{_HTML_STYLE}</style></head><body>\n"
        f"<table><caption>{html.escape(spec.heading)}</caption>\n<thead><tr><th>Method</th>{head}</tr></thead>\n"
        f"<tbody>\n" + "\n".join(body) + "\n</tbody></table>\n" + note_html + "\n</body></html>\n"
    )


def to_csv_frame(summary: pd.DataFrame, spec: TableSpec, display: Display | None = None) -> pd.DataFrame:
    out = pd.DataFrame(
        {
            "variant": summary.index,
            "method": [variant_label(v, display) for v in summary.index],
            "n_seeds": summary["n_seeds"].to_numpy(),
        }
    )
    for c in spec.columns:
        out[f"{c.key}_mean"] = summary[f"{c.key}_mean"].to_numpy()
        out[f"{c.key}_sd"] = summary[f"{c.key}_sd"].to_numpy()
    return out


def seeds_note(summary: pd.DataFrame, spec: TableSpec) -> str:
    """The sentence under every table: what the numbers are."""
    counts = sorted(set(int(v) for v in summary["n_seeds"]))
    n = " or ".join(str(v) for v in counts)
    plural = "s" if counts != [1] else ""
    short = spec.run_short
    sd = f"; SD over {short}s (ddof = 1) in brackets" if max(counts) > 1 else f"; one {short}, so no SD"
    return f"Mean over {n} {spec.run_unit}{plural} of the per-{short} value ({spec.per_seed}){sd}. Best value in bold."


def table_paths(out_dir: str | os.PathLike, name: str) -> dict[str, str]:
    """``{"csv": .../name.csv, "md": ..., "tex": ..., "html": ...}``."""
    return {ext: os.path.join(str(out_dir), f"{name}.{ext}") for ext in ("csv", "md", "tex", "html")}


def write_table(
    summary: pd.DataFrame,
    spec: TableSpec,
    paths: Mapping[str, str | os.PathLike],
    display: Display | None = None,
) -> dict[str, str]:
    """Write the table in every format named in ``paths`` (keys csv, md, tex, html), atomically."""
    note = seeds_note(summary, spec)
    writers = {
        "csv": lambda p: to_csv_frame(summary, spec, display).to_csv(p, index=False),
        "md": lambda p: p.write_text(f"**{spec.heading}**\n\n" + to_markdown(summary, spec, display) + f"\n{note}\n"),
        "tex": lambda p: p.write_text(to_latex(summary, spec, display, caption=f"{spec.title}. {note}")),
        "html": lambda p: p.write_text(to_html(summary, spec, display, note=note)),
    }
    unknown = set(paths) - set(writers)
    if unknown:
        raise ValueError(f"unknown table formats: {sorted(unknown)}")
    for fmt, path in paths.items():
        with atomic_path(path) as tmp:
            writers[fmt](tmp)
    return {k: str(v) for k, v in paths.items()}


def metric_columns(specs: Iterable[TableSpec]) -> list[Column]:
    """Every distinct column of the given tables (by key), in first-seen order."""
    seen: dict[str, Column] = {}
    for spec in specs:
        for col in spec.columns:
            seen.setdefault(col.key, col)
    return list(seen.values())
