"""Rule explain_saliency: pose saliency and uncertainty heatmaps of example flagged test frames."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.prompt_jobs import explain_saliency_job
    from ultrasodm.training.data import SplitFiles

    inp, out = smk.input, smk.output
    variant, seed = smk.params.run
    explain_saliency_job(
        job_config(smk),
        variant,
        int(seed),
        inp.model,
        SplitFiles.from_inputs(inp, "test"),
        inp.frames,
        out.png,
        out.pdf,
        threads=smk.threads,
    )
