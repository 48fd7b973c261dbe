"""Rule evaluate_model: predict every split of one (variant, seed) with the sliding window, score it."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.metrics.jobs import SplitOutputs, evaluate_model_job
    from ultrasodm.training.data import SplitFiles

    out, p = smk.output, smk.params
    evaluate_model_job(
        smk.config,
        smk.wildcards.variant,
        int(smk.wildcards.seed),
        smk.input.model,
        {split: SplitFiles.from_inputs(smk.input, split) for split in p.splits},
        {s: SplitOutputs(out[f"{s}_predictions"], out[f"{s}_table"], out[f"{s}_summary"]) for s in p.splits},
        window=p.window,
        stride=p.predict["stride"],
        batch_size=p.predict["batch_size"],
        device=p.device,
        threads=smk.threads,
    )
