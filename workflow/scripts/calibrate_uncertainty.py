"""Rule calibrate_uncertainty: MC-dropout prediction of the validation and test scans, tau1, tau2
calibrated on validation; AUROC, Spearman and reliability on test."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.hitl.jobs import uncertainty_job
    from ultrasodm.training.data import SplitFiles

    inp, out, wc = smk.input, smk.output, smk.wildcards
    uncertainty_job(
        smk.config,
        wc.variant,
        int(wc.seed),
        inp.model,
        {split: SplitFiles.from_inputs(inp, split) for split in smk.params.splits},
        {split: out[f"{split}_pred"] for split in smk.params.splits},
        out.thresholds,
        out.report,
        out.frames,
        threads=smk.threads,
    )
