"""``reports/summary.md``: one page of the run's results, assembled from tables the run already wrote.

Nothing here computes a result: the page strings together Table 2 and Table 1 (``reports/tables/
table2.md``, ``table1.md``), the ablation effects (``ablation_effects.md``), the uncertainty targets
(``uncertainty_targets.csv``, met / missed and by how much) and the totals of the runtime table
(``runtime.md``), under a header naming the commit the run ran on and the machine-speed reference
of the same run (``benchmarks/performance/machine_speed.json``), so that the page can be pasted
into the README (between its ``results:begin`` / ``results:end`` markers) or compared across runs.

``build_summary`` is pure (texts and records in, markdown out); ``write_summary`` reads the files
and writes the page atomically; ``source_commit`` is what the rule's params call at plan time.
``readme_block`` keeps the header and the sections the README shows, and
``python -m ultrasodm.reporting.summary reports/summary.md README.md`` pastes them between the
README's markers, so the README's figures are a run's own.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import subprocess
from pathlib import Path
from typing import Mapping, Sequence

from ultrasodm.core.utils import atomic_path

# No top-level heading: the page pastes as it is under the README's "## Results" (sections are ###).
TITLE = "**Results of this run** (`reports/summary.md`, rule `write_summary`)"

# (key of the inputs, section heading) in the page's order
SECTIONS = (
    ("table2", "Accuracy: Table 2"),
    ("table1", "Accuracy: Table 1"),
    ("ablation", "Ablation effects"),
    ("targets", "Uncertainty targets"),
    ("runtime", "Runtime"),
)

# the sections of the page the README shows (the rest: reports/summary.md)
README_SECTIONS = ("ablation", "runtime")
README_BEGIN, README_END = "<!-- results:begin -->", "<!-- results:end -->"

TARGET_COLUMNS = ("variant", "target", "estimator", "value", "direction", "threshold", "status", "shortfall")


class SummaryPlan:
    """The inputs of rule ``write_summary``: those of ``tables`` (``{key: path}``) that the workflow
    makes, i.e. that are among ``final_targets()`` (read when the DAG is built, after every rule file
    registered its products), so a config without a HITL variant still gets its page."""

    def __init__(self, tables: Mapping[str, str], final_targets):
        self.tables = dict(tables)
        self.final_targets = final_targets

    def inputs(self, wildcards) -> dict[str, str]:
        finals = set(self.final_targets())
        return {key: path for key, path in self.tables.items() if path in finals}


def source_commit(root: str | Path = ".") -> str:
    """``git rev-parse --short HEAD`` of ``root``, with ``-dirty`` when tracked or untracked (not
    ignored) files differ from it; ``unknown`` outside a git checkout or without git."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=30
        )
        if head.returncode != 0 or not head.stdout.strip():
            return "unknown"
        status = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    dirty = status.returncode != 0 or bool(status.stdout.strip())
    return head.stdout.strip() + ("-dirty" if dirty else "")


def speed_reference(record: Mapping | None) -> str:
    """The machine-speed reference of the run in one line (``ultrasodm.bench.machine``'s record)."""
    if not record:
        return "not measured in this run"
    cpu = (record.get("machine") or {}).get("cpu", "unknown CPU")

    def s(key: str, digits: int) -> str:
        v = record.get(key)
        return "n/a" if v is None else f"{float(v):.{digits}f} s"

    return (
        f"Python loop {s('python_loop_s', 3)}, numpy matmul {s('numpy_matmul_s', 3)}, "
        f"torch conv fwd+bwd {s('torch_conv_s', 3)}, `import torch` {s('import_torch_s', 2)} "
        f"(one thread, {cpu}; a machine twice as fast shows half of each)"
    )


def demote_headings(text: str, levels: int = 3) -> str:
    """Push every Markdown heading of ``text`` down ``levels`` levels (outside code fences), so an
    included table's own heading sits under the section that includes it."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        if not fenced and re.match(r"^#{1,6} ", line):
            line = "#" * levels + line
        out.append(line)
    return "\n".join(out).strip()


def _fmt(value: str) -> str:
    """A CSV cell for the targets table: numbers to 3 significant digits, empty as a dash."""
    if value is None or value == "":
        return "\u2013"
    try:
        v = float(value)
    except ValueError:
        return value.replace("|", "\\|")
    return "\u2013" if math.isnan(v) else f"{v:.3g}"


def targets_markdown(rows: Sequence[Mapping[str, str]]) -> str:
    """The uncertainty targets (rows of ``uncertainty_targets.csv``) as a Markdown table; the long
    ``note`` column stays in the CSV."""
    if not rows:
        return "(no uncertainty targets in this run)"
    cols = [c for c in TARGET_COLUMNS if c in rows[0]]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def runtime_totals(runtime_md: str) -> str:
    """The totals of ``runtime.md`` (its bullet lines, less the machine-speed line, which the
    page's header gives)."""
    bullets = [ln for ln in runtime_md.splitlines() if ln.startswith("- ") and "machine-speed reference" not in ln]
    return "\n".join(bullets) if bullets else "(no runtime totals)"


def build_summary(
    commit: str,
    sections: Mapping[str, str],
    machine_speed: Mapping | None = None,
) -> str:
    """The page: a header (commit, machine-speed reference), then one section per entry of
    ``sections`` (``table2``, ``table1``, ``ablation``, ``targets``, ``runtime``: Markdown
    bodies, already formatted) in ``SECTIONS`` order; missing ones are left out."""
    lines = [
        TITLE,
        "",
        f"- commit: `{commit}`",
        f"- machine-speed reference of this run: {speed_reference(machine_speed)}",
        "- full tables: `reports/tables/`, figures: `reports/figures/`, "
        "report: `snakemake --report reports/report.html`",
    ]
    for key, heading in SECTIONS:
        body = sections.get(key)
        if body is None:
            continue
        lines += ["", f"### {heading}", "", demote_headings(body, levels=3).strip()]
    return "\n".join(lines) + "\n"


def write_summary(
    out_path,
    commit: str,
    table2=None,
    table1=None,
    ablation=None,
    targets=None,
    runtime=None,
    machine_speed=None,
) -> str:
    """Read the tables that exist (paths; None = not in this run), build the page, write it
    atomically to ``out_path``; returns the text."""
    sections: dict[str, str] = {}
    for key, path in (("table2", table2), ("table1", table1), ("ablation", ablation)):
        if path is not None:
            sections[key] = Path(path).read_text()
    if targets is not None:
        sections["targets"] = targets_markdown(list(csv.DictReader(io.StringIO(Path(targets).read_text()))))
    if runtime is not None:
        sections["runtime"] = runtime_totals(Path(runtime).read_text())
    speed = json.loads(Path(machine_speed).read_text()) if machine_speed is not None else None
    text = build_summary(commit, sections, speed)
    with atomic_path(out_path) as tmp:
        tmp.write_text(text)
    return text


def readme_block(page: str, sections: Sequence[str] = README_SECTIONS) -> str:
    """The header of a summary page and its ``sections`` (keys of ``SECTIONS``), in page order."""
    headings = {heading: key for key, heading in SECTIONS}
    header, *parts = re.split(r"^### ", page, flags=re.M)
    kept = [header.rstrip()]
    for part in parts:
        heading = part.splitlines()[0].strip()
        if headings.get(heading) in sections:
            kept.append("### " + part.rstrip())
    return "\n\n".join(kept) + "\n"


def paste_into_readme(summary_path, readme_path, sections: Sequence[str] = README_SECTIONS) -> None:
    """Replace what lies between the README's results markers with ``readme_block`` of the page."""
    readme = Path(readme_path).read_text()
    if readme.count(README_BEGIN) != 1 or readme.count(README_END) != 1:
        raise ValueError(f"{readme_path}: needs one {README_BEGIN} and one {README_END} line")
    before, rest = readme.split(README_BEGIN)
    _, after = rest.split(README_END)
    block = readme_block(Path(summary_path).read_text(), sections)
    with atomic_path(readme_path) as tmp:
        tmp.write_text(f"{before}{README_BEGIN}\n{block}{README_END}{after}")


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Paste a run's summary page into the README's results block.")
    parser.add_argument("summary", help="reports/summary.md of the run")
    parser.add_argument("readme", help="README.md")
    args = parser.parse_args()
    paste_into_readme(args.summary, args.readme)
