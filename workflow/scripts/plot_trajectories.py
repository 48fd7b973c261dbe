"""Rule plot_trajectories: 3-D frame-centre trajectories, ground truth vs each method, test scans."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.jobs import plot_trajectories

    p = smk.params
    plot_trajectories(
        smk.input.cache,
        dict(zip(p.variants, smk.input.predictions)),
        [smk.output.png, smk.output.pdf],
        n_scans=p.n_scans,
        scans=p.scans,
        equal_axes=p.equal_axes,
        display=p.display,
    )
