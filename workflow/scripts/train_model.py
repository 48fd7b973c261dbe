"""Rule train_model: train one variant with one seed (resumes from its checkpoint if killed)."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.training.jobs import train_model_job

    inputs = {k: v for k, v in smk.input.items() if k != "tracking"}
    train_model_job(
        job_config(smk),
        smk.wildcards.variant,
        int(smk.wildcards.seed),
        inputs,
        smk.output.model,
        smk.output.stats,
        threads=smk.threads,
    )
