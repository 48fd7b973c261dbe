"""Rule calibrate_uncertainty: the uncertainty estimators of one variant compared on every seed's
frames (the best on validation writes the gate files), then per seed tau1, tau2 calibrated on
validation; AUROC, Spearman and reliability on test."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.uncertainty_jobs import uncertainty_job

    inp, out, seeds = smk.input, smk.output, smk.params.seeds

    def by_seed(paths):
        return dict(zip(seeds, paths))

    uncertainty_job(
        job_config(smk),
        smk.wildcards.variant,
        {"val": by_seed(inp.val_preds), "test": by_seed(inp.test_preds)},
        {"val": inp.val_cache, "test": inp.test_cache},
        out.estimators,
        {"val": by_seed(out.val_gates), "test": by_seed(out.test_gates)},
        {
            name: by_seed(out[name])
            for name in (
                "thresholds",
                "mc_thresholds",
                "prompt_thresholds",
                "intervals",
                "scan_intervals",
                "reports",
                "frames",
            )
        },
        threads=smk.threads,
        # the acquisition estimator's and the error model's inputs, present when they are
        # candidates (ultrasodm.hitl.plan)
        train_cache=inp.get("train_cache"),
        flows={split: inp[f"{split}_flow"] for split in ("train", "val", "test") if inp.get(f"{split}_flow")} or None,
        classifier_out=out.get("acquisition"),
        error_model_out=out.get("error_model"),
    )
