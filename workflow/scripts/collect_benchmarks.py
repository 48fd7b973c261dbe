"""Rule collect_benchmarks: every benchmarks/**/*.tsv of this workflow in one table and figure,
with the machine-speed reference of the same run and the share of training in the job time."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.bench.runtime import collect_runtime

    out, p = smk.output, smk.params
    totals = collect_runtime(
        "benchmarks",
        p.patterns,
        p.constraints,
        csv_path=out.csv,
        md_path=out.md,
        png_path=out.png,
        pdf_path=out.pdf,
        json_path=out.json,
        budget_s=p.budget_s,
        training_rules=p.training_rules,
        machine_speed_path=smk.input.speed,
        disk_root=p.disk_root,
    )
    print(
        f"{totals['jobs']} jobs, {totals['sum_s']:.0f} s of job time, {totals['span_s']:.0f} s elapsed, "
        f"training {totals['training_share']:.0%} of the job time",
        file=sys.stderr,
    )
