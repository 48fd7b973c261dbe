"""Rule collect_benchmarks: every benchmarks/**/*.tsv of this workflow in one table and figure."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.bench.runtime import collect_runtime

out = snakemake.output
totals = collect_runtime(
    "benchmarks",
    snakemake.params.patterns,
    snakemake.params.constraints,
    csv_path=out.csv,
    md_path=out.md,
    png_path=out.png,
    pdf_path=out.pdf,
    json_path=out.json,
    budget_s=snakemake.params.budget_s,
)
print(f"{totals['jobs']} jobs, {totals['sum_s']:.0f} s of job time, {totals['span_s']:.0f} s elapsed", file=sys.stderr)
