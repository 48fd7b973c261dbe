"""Rule plot_drift_curves: drift against the frame index for the long-context row and its parent."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.effects import drift_curves_job

    p = smk.params
    drift_curves_job(
        run_paths(smk.input.predictions, p.runs), smk.input.cache, dict(smk.output.items()), p.display, p.drift_points
    )
