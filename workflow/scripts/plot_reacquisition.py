"""Rule plot_reacquisition: drift before / after reacquisition over seeds, table and figure."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.reacquire_jobs import plot_reacquisition_job

    out = smk.output
    plot_reacquisition_job(dict(enumerate(smk.input.tables)), out.table, out.png, out.pdf)
