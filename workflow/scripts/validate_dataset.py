"""Rule validate_dataset: check every file of the dataset root, write the validation report."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.data.validate import run_validation

    run_validation(
        smk.input.root,
        smk.output.report,
        min_frames=smk.params.min_frames,
        skip_bad=smk.params.skip_bad,
        ortho_tol=smk.params.rotation_tol,
    )
