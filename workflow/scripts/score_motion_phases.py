"""Rule score_motion_phases: agreement (ARI) of the DBSCAN groups with ground-truth motion phases."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    cfg = job_config(smk)
    from ultrasodm.priors.grouping import score_motion_phases

    score_motion_phases(
        dict(zip(smk.params.splits, smk.input.caches)),
        dict(zip(smk.params.splits, smk.input.groups)),
        smk.output.table,
        smk.output.summary,
        cfg["grouping"],
        embedding_paths=dict(zip(smk.params.splits, smk.input.embeddings)),
        tracking_cfg=cfg["tracking"],
        run_config=cfg,
        dataset=cfg["data"]["name"],
    )
