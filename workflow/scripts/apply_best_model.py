"""Rule apply_best_model: best seed -> raw held-out scans -> TUS-REC export -> scores, one variant."""

from pathlib import Path

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.submission.jobs import apply_variant_job

    inp, out, seeds = smk.input, smk.output, smk.params.seeds
    apply_variant_job(
        job_config(smk),
        smk.wildcards.variant,
        smk.params.split,
        dict(zip(seeds, inp.summaries)),
        dict(zip(seeds, inp.models)),
        inp.root,
        inp.split,
        out.best,
        Path(out.predictions).parent,
        out.table,
        out.scores,
        report_path=inp.report,
        encoder=inp.get("encoder"),
        calibrations=dict(zip(seeds, inp.calibrations)) if "calibrations" in inp.keys() else None,
        mc_calibrations=dict(zip(seeds, inp.mc_calibrations)) if "mc_calibrations" in inp.keys() else None,
        acquisition=inp.get("acquisition"),
        error_model=inp.get("error_model"),
        intervals=dict(zip(seeds, inp.intervals)) if "intervals" in inp.keys() else None,
        threads=smk.threads,
    )
