"""Rule write_summary: reports/summary.md, the run's results on one page (commit, machine speed,
Table 2, Table 1, ablation effects, uncertainty targets, runtime totals)."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.summary import write_summary

    # the tables this workflow and config make (named inputs; a missing name is not in this run)
    write_summary(smk.output.md, smk.params.commit, **dict(smk.input.items()))
