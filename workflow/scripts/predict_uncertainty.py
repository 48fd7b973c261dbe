"""Rule predict_uncertainty: MC-dropout sliding-window prediction (mu, sigma^2) of the validation and
test scans of one (variant, seed)."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.uncertainty_jobs import predict_job
    from ultrasodm.training.data import SplitFiles

    inp, out = smk.input, smk.output
    predict_job(
        job_config(smk),
        inp.model,
        {split: SplitFiles.from_inputs(inp, split) for split in smk.params.splits},
        {split: out[f"{split}_pred"] for split in smk.params.splits},
        threads=smk.threads,
    )
