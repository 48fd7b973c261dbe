"""Rule plot_ablation: per-variant bars of the chosen metrics, every seed a dot."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.jobs import plot_ablation

    plot_ablation(
        run_paths(smk.input.per_scan, smk.params.runs),
        smk.params.metrics,
        [smk.output.png, smk.output.pdf],
        smk.params.display,
    )
