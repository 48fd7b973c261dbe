"""Rule evaluate_prompts: operator prompts of the test frames against the injected events."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.prompt_jobs import evaluate_prompts_job

    inp, out, wc = smk.input, smk.output, smk.wildcards
    evaluate_prompts_job(
        job_config(smk),
        wc.variant,
        int(wc.seed),
        inp.test_pred,
        inp.test_cache,
        inp.test_flow,
        inp.thresholds,
        out.confusion,
        out.summary,
        out.frames,
        threads=smk.threads,
        classifier=inp.get("classifier"),  # the acquisition file: the learned prompts' cause stage
    )
