"""Rule pretrain_contrastive: train the frame encoder f_phi with the triplet loss on the train split."""

from ultrasodm.core.rulekit import job_config, rule_job

with rule_job(snakemake) as smk:
    cfg = job_config(smk)
    from ultrasodm.priors.contrastive import pretrain_contrastive

    pretrain_contrastive(
        smk.input.train,
        smk.output.encoder,
        smk.output.curve,
        cfg["contrastive"],
        val_cache=smk.input.val,
        threads=smk.threads,
        tracking_cfg=cfg["tracking"],
        run_config=cfg,
        dataset=cfg["data"]["name"],
        device=cfg["device"],
    )
