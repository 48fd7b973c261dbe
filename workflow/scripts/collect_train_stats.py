"""Rule collect_train_stats: one table of parameters, samples/s and peak memory per (variant, seed)."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.training.stats import collect_train_stats

    collect_train_stats(smk.input.stats, smk.input.benchmarks, smk.output.table)
