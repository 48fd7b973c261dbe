"""Rule tabulate_apply_scores: one row per variant of the held-out TUS-REC scores."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.submission.apply import tabulate_scores

    tabulate_scores(dict(zip(smk.params.variants, smk.input.summaries)), smk.output.table)
