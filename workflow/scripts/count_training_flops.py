"""Rule count_training_flops: the FLOPs of a training step and of the whole training of every
network variant at the run's resolution."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.bench.training_cost import training_flops_job

    training_flops_job(job_config(smk), smk.output.json, windows=smk.params.windows)
