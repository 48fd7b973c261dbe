"""Rule reacquire_critical: re-render critical test frames at their true pose, estimate again."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.reacquire_jobs import reacquire_job

    inp, out, wc = smk.input, smk.output, smk.wildcards
    reacquire_job(
        job_config(smk),
        wc.variant,
        int(wc.seed),
        inp.model,
        inp.thresholds,
        inp.test_cache,
        inp.get("encoder"),
        out.table,
        out.summary,
        threads=smk.threads,
        frames_csv=inp.get("frames"),
        classifier_path=inp.get("classifier"),
        error_model_path=inp.get("error_model"),
    )
