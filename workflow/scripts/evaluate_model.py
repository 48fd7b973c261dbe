"""Rule evaluate_model: predict every split of every seed of one variant with the sliding window, score it."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.metrics.jobs import SplitOutputs, evaluate_variant_job
    from ultrasodm.training.data import SplitFiles
    from ultrasodm.training.plan import evaluate_key

    out, p, cfg = smk.output, smk.params, job_config(smk)

    def outputs(seed):
        return {
            s: SplitOutputs(*(out[evaluate_key(seed, s, w)] for w in ("predictions", "table", "summary")))
            for s in p.splits
        }

    evaluate_variant_job(
        cfg,
        smk.wildcards.variant,
        {seed: smk.input[evaluate_key(seed, "", "model")] for seed in p.seeds},
        {split: SplitFiles.from_inputs(smk.input, split) for split in p.splits},
        {seed: outputs(seed) for seed in p.seeds},
        window=p.window,
        stride=cfg["training"]["predict"]["stride"],
        batch_size=cfg["training"]["predict"]["batch_size"],
        device=cfg["device"],
        threads=smk.threads,
    )
