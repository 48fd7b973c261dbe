"""Rule precompute_flow: optical flow between consecutive frames of every scan of one split."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.priors.flow import precompute_flow

    precompute_flow(smk.input.cache, smk.output.flow, smk.params.flow, smk.output.throughput)
