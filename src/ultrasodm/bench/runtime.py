"""Where the reproduction spends its time: the ``benchmark:`` files Snakemake writes for every costly
job (``benchmarks/**/*.tsv``) gathered into one table and one figure, against the 30-minute budget
of the default run.

Each TSV is matched to the rule whose ``benchmark:`` pattern produced it (rule name and wildcard
values); files that match no rule of the workflow, or whose wildcard values the current config does
not allow (e.g. a variant removed since an earlier run), are left out and listed.

Two totals are reported, because ``--cores 2`` runs jobs side by side:

- ``sum_s``: the sum of the jobs' wall times (the work, one core after the other);
- ``span_s``: from the earliest job start to the latest job end, where a job ends when Snakemake
  wrote its TSV (file time) and started ``s`` seconds before: the elapsed time of the benchmarked
  part of the run. Every rule but ``collect_benchmarks`` (which runs last and writes this table)
  has a ``benchmark:`` directive, so the span is the whole run but Snakemake's own start-up (DAG
  building, ~5-10 s) and the collection itself.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib.pyplot as plt  # Agg: set by ultrasodm.reporting.figures before any figure
import numpy as np
import pandas as pd

from ultrasodm.bench.machine import speed_line
from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import atomic_path, write_json
from ultrasodm.reporting.figures import save_figure

BUDGET_S = 30 * 60  # the default reproduction's budget on a 2-core machine
# The learning the budget is for: the pose networks (train_model) and the contrastive frame
# encoder f_phi that their priors come from (pretrain_contrastive, the paper's triplet stage).
TRAINING_RULES = ("train_model", "pretrain_contrastive")


def pattern_regex(pattern: str, constraints: Mapping[str, Sequence[str]] | None = None) -> re.Pattern:
    """Regex of a Snakemake path pattern ``a/{x}/b{y}.tsv``: one named group per wildcard
    (``{x,regex}`` keeps its regex); a wildcard listed in ``constraints`` only takes those values."""
    constraints = constraints or {}
    out, pos, seen = [], 0, set()
    for m in re.finditer(r"\{([A-Za-z_]\w*)(?:,([^{}]*(?:\{[^{}]*\}[^{}]*)*))?\}", pattern):
        out.append(re.escape(pattern[pos : m.start()]))
        name, own = m.group(1), m.group(2)
        if name in seen:
            out.append(f"(?P={name})")
        else:
            seen.add(name)
            if name in constraints:
                body = "|".join(re.escape(str(v)) for v in constraints[name]) or "(?!)"
            else:
                body = own or "[^/]+"
            out.append(f"(?P<{name}>{body})")
        pos = m.end()
    out.append(re.escape(pattern[pos:]))
    return re.compile("".join(out) + r"\Z")


def match_benchmark(path: str, patterns: Mapping[str, str], constraints=None) -> tuple[str, dict] | None:
    """(rule, wildcards) of the first rule whose benchmark pattern matches ``path``, else None."""
    for rule, pattern in patterns.items():
        m = pattern_regex(pattern, constraints).match(path)
        if m:
            return rule, m.groupdict()
    return None


def read_benchmark(path: str | os.PathLike) -> dict:
    """One Snakemake benchmark TSV -> {s, max_rss_mb, cpu_time_s, repeats}; repeated measurements
    (``repeat("...", n)``) give the mean time and the largest memory."""
    try:
        table = pd.read_csv(path, sep="\t", na_values=["NA", "-"])
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise DataError(f"{path}: not a Snakemake benchmark file ({type(exc).__name__})") from None
    if "s" not in table.columns or table.empty:
        raise DataError(f"{path}: not a Snakemake benchmark file (no 's' column or no rows)")

    def col(name, how):
        if name not in table.columns:
            return math.nan
        v = pd.to_numeric(table[name], errors="coerce").dropna()
        return float(getattr(v, how)()) if len(v) else math.nan

    return {
        "s": col("s", "mean"),
        "max_rss_mb": col("max_rss", "max"),
        "cpu_time_s": col("cpu_time", "mean"),
        "repeats": int(len(table)),
    }


def collect_benchmarks(
    root: str | os.PathLike,
    patterns: Mapping[str, str],
    constraints: Mapping[str, Sequence[str]] | None = None,
    base: str | os.PathLike = ".",
) -> tuple[pd.DataFrame, list[str]]:
    """Every ``root/**/*.tsv`` matched to its rule: one row per job (rule, wildcards, s, max_rss_mb,
    cpu_time_s, end_time), and the paths left out. Patterns are relative to ``base`` (the
    workflow's working directory)."""
    root, base = Path(root), Path(base)
    rows, skipped = [], []
    for path in sorted(root.rglob("*.tsv")):
        rel = path.relative_to(base).as_posix()
        hit = match_benchmark(rel, patterns, constraints)
        if hit is None:
            skipped.append(rel)
            continue
        rule, wildcards = hit
        rows.append(
            {
                "rule": rule,
                "wildcards": ", ".join(f"{k}={v}" for k, v in wildcards.items()),
                **read_benchmark(path),
                "end_time": path.stat().st_mtime,
                "path": rel,
            }
        )
    table = pd.DataFrame(
        rows, columns=["rule", "wildcards", "s", "max_rss_mb", "cpu_time_s", "repeats", "end_time", "path"]
    )
    return table.sort_values(["rule", "wildcards"], ignore_index=True), skipped


def runtime_totals(
    table: pd.DataFrame, budget_s: float = BUDGET_S, training_rules: Sequence[str] = TRAINING_RULES
) -> dict:
    """Sum of job times, elapsed span, both against the budget, and the share of the summed job
    time spent in the ``training_rules`` (the learning the budget is for, rather than start-up)."""
    if table.empty:
        return {
            "jobs": 0,
            "sum_s": 0.0,
            "span_s": 0.0,
            "budget_s": budget_s,
            "within_budget": True,
            "training_rules": list(training_rules),
            "training_s": 0.0,
            "training_by_rule": {},
            "training_share": math.nan,
        }
    start = (table["end_time"] - table["s"]).min()
    span = float(table["end_time"].max() - start)
    total = float(table["s"].sum())
    by_rule = {r: float(table.loc[table["rule"] == r, "s"].sum()) for r in training_rules}
    training = sum(by_rule.values())
    return {
        "jobs": int(len(table)),
        "sum_s": total,
        "span_s": span,
        "budget_s": float(budget_s),
        "sum_share_of_budget": total / budget_s,
        "span_share_of_budget": span / budget_s,
        "within_budget": bool(span <= budget_s),
        "training_rules": list(training_rules),
        "training_s": training,
        "training_by_rule": by_rule,
        "training_share": training / total if total > 0 else math.nan,
    }


def per_rule(table: pd.DataFrame) -> pd.DataFrame:
    """Per rule: jobs, total / max seconds, max RSS, share of the summed job time."""
    g = table.groupby("rule")
    out = pd.DataFrame(
        {"jobs": g.size(), "total_s": g["s"].sum(), "max_job_s": g["s"].max(), "max_rss_mb": g["max_rss_mb"].max()}
    )
    out["share"] = out["total_s"] / max(out["total_s"].sum(), 1e-12)
    return out.sort_values("total_s", ascending=False).reset_index()


def _markdown(df: pd.DataFrame, floats: str = "{:.1f}") -> str:
    # Written by hand: pandas' to_markdown needs the optional 'tabulate' package.
    def fmt(v):
        if isinstance(v, float):
            return "" if math.isnan(v) else floats.format(v)
        return str(v)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def folder_bytes(root: str | os.PathLike) -> dict[str, int]:
    """Bytes of the files under each folder of ``root`` (``results/``: its stages), largest first;
    the files directly in ``root`` count under ``"."``. Apparent sizes (``st_size``); a missing root
    gives {}. What a stage leaves on disk, not its peak (a deleted export does not count)."""
    root = Path(root)
    if not root.is_dir():
        return {}
    sizes: dict[str, int] = {}
    for path in root.rglob("*"):
        if path.is_file() and not path.is_symlink():
            rel = path.relative_to(root).parts
            top = rel[0] if len(rel) > 1 else "."
            sizes[top] = sizes.get(top, 0) + path.stat().st_size
    return dict(sorted(sizes.items(), key=lambda kv: (-kv[1], kv[0])))


def _disk_markdown(sizes: Mapping[str, int], root: str) -> list[str]:
    rows = [f"| `{root}/{name}` | {size / 1e6:.1f} |" for name, size in sizes.items()]
    total = sum(sizes.values())
    return [
        "",
        f"## Bytes on disk of `{root}/`",
        "",
        "| folder | MB |",
        "|---|---|",
        *rows,
        f"| total | {total / 1e6:.1f} |",
    ]


def write_runtime_tables(
    table: pd.DataFrame,
    totals: dict,
    csv_path,
    md_path,
    json_path=None,
    skipped: Sequence[str] = (),
    machine_speed: dict | None = None,
    disk: tuple[str, Mapping[str, int]] | None = None,
) -> None:
    """reports/tables/runtime.csv (one row per job) and runtime.md (per rule, then the totals, then
    with ``disk`` = (root, ``folder_bytes(root)``) the bytes on disk per folder)."""
    jobs = table[["rule", "wildcards", "s", "max_rss_mb", "cpu_time_s"]]
    with atomic_path(csv_path) as tmp:
        jobs.to_csv(tmp, index=False, float_format="%.3f")
    rules = per_rule(table) if not table.empty else pd.DataFrame(columns=["rule", "jobs", "total_s", "share"])
    rules = rules.assign(share=100 * rules["share"].astype(float))
    text = [
        "# Wall time of the benchmarked jobs",
        "",
        _markdown(
            rules.rename(
                columns={
                    "total_s": "total s",
                    "max_job_s": "longest job s",
                    "max_rss_mb": "max RSS MB",
                    "share": "% of sum",
                }
            )
        ),
        "",
        f"- jobs: {totals['jobs']}",
        f"- sum of job wall times: {totals['sum_s']:.0f} s ({totals['sum_s'] / 60:.1f} min)",
        f"- elapsed, first job start to last job end: {totals['span_s']:.0f} s ({totals['span_s'] / 60:.1f} min)"
        f" against the {totals['budget_s'] / 60:.0f}-minute budget: "
        + ("within budget" if totals["within_budget"] else "OVER budget"),
    ]
    share = totals.get("training_share", math.nan)
    parts = totals.get("training_by_rule") or {r: math.nan for r in totals.get("training_rules", TRAINING_RULES)}
    text.append(
        f"- training ({', '.join(f'{r} {s:.0f} s' for r, s in parts.items())}): {totals.get('training_s', 0.0):.0f} s, "
        + ("n/a" if math.isnan(share) else f"{100 * share:.0f} %")
        + " of the summed job time"
    )
    if machine_speed is not None:
        text.append(f"- {speed_line(machine_speed)}")
    if skipped:
        text.append(f"- left out (no rule of this workflow and config): {len(skipped)} file(s)")
    if disk is not None:
        text += _disk_markdown(disk[1], disk[0])
    with atomic_path(md_path) as tmp:
        tmp.write_text("\n".join(text) + "\n")
    if json_path is not None:
        write_json(
            json_path,
            {
                "totals": totals,
                "per_rule": per_rule(table).to_dict(orient="records") if not table.empty else [],
                "skipped": list(skipped),
                "machine_speed": machine_speed,
                "disk_bytes": None if disk is None else {"root": disk[0], "folders": dict(disk[1])},
            },
        )


def plot_runtime(table: pd.DataFrame, totals: dict, png_path, pdf_path) -> None:
    """Per rule: summed wall time (left) and peak RSS (right), longest first."""
    rules = (
        per_rule(table) if not table.empty else pd.DataFrame({"rule": [], "total_s": [], "max_rss_mb": [], "jobs": []})
    )
    n = max(len(rules), 1)
    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(11, 0.35 * n + 1.8), sharey=True)
    y = np.arange(len(rules))
    ax_t.barh(y, rules["total_s"] / 60, color="tab:blue")
    for yi, (s, jobs) in enumerate(zip(rules["total_s"], rules["jobs"])):
        ax_t.text(s / 60, yi, f" {s / 60:.1f} min ({jobs} job{'s' if jobs != 1 else ''})", va="center", fontsize=7)
    if len(rules):
        ax_t.set_xlim(0, 1.35 * float(rules["total_s"].max()) / 60)  # room for the labels
    ax_t.set_yticks(y, rules["rule"], fontsize=8)
    ax_t.invert_yaxis()
    ax_t.set_xlabel("summed wall time of the rule's jobs (min)")
    ax_m.barh(y, rules["max_rss_mb"], color="tab:green")
    ax_m.set_xlabel("peak resident memory of one job (MB)")
    for ax in (ax_t, ax_m):
        ax.grid(True, axis="x", alpha=0.3)
    verdict = "within" if totals["within_budget"] else "over"
    share = totals.get("training_share", math.nan)
    fig.suptitle(
        f"{totals['jobs']} benchmarked jobs: {totals['sum_s'] / 60:.1f} min of job time, "
        f"{totals['span_s'] / 60:.1f} min elapsed ({verdict} the {totals['budget_s'] / 60:.0f}-minute budget)"
        + ("" if math.isnan(share) else f"; training {100 * share:.0f} % of the job time"),
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, [png_path, pdf_path])


def collect_runtime(
    root,
    patterns: Mapping[str, str],
    constraints,
    csv_path,
    md_path,
    png_path,
    pdf_path,
    json_path=None,
    budget_s: float = BUDGET_S,
    base=".",
    training_rules: Sequence[str] = TRAINING_RULES,
    machine_speed_path=None,
    disk_root: str | None = None,
) -> dict:
    """The rule ``collect_benchmarks``: table, markdown, figure; returns the totals. With
    ``machine_speed_path`` (``ultrasodm.bench.machine``'s JSON of the same run) the table prints
    that reference, so the times can be scaled to another machine; with ``disk_root`` (``results``)
    it adds the bytes on disk of each of that folder's stages (``folder_bytes``)."""
    table, skipped = collect_benchmarks(root, patterns, constraints, base)
    totals = runtime_totals(table, budget_s, training_rules)
    speed = None
    if machine_speed_path is not None:
        try:
            speed = json.loads(Path(machine_speed_path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{machine_speed_path}: cannot read the machine-speed reference ({exc})") from None
    disk = None if disk_root is None else (str(disk_root), folder_bytes(Path(base) / disk_root))
    write_runtime_tables(table, totals, csv_path, md_path, json_path, skipped, machine_speed=speed, disk=disk)
    plot_runtime(table, totals, png_path, pdf_path)
    return totals
