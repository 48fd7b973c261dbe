"""Rule plot_training_curves: training and validation loss per epoch of every variant and seed."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.jobs import plot_training_curves

    plot_training_curves(
        run_paths(smk.input.stats, smk.params.runs),
        [smk.output.png, smk.output.pdf],
        smk.params.display,
    )
