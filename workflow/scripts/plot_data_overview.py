"""Rule plot_data_overview: a few frames of the dataset beside their 3-D trajectories."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.simulate.overview import plot_data_overview

    plot_data_overview(smk.input.root, smk.output.png, smk.output.pdf)
