"""Rule pretrain_contrastive: train the frame encoder f_phi with the triplet loss on the train split."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.priors.contrastive import pretrain_contrastive

    pretrain_contrastive(
        smk.input.train,
        smk.output.encoder,
        smk.output.curve,
        smk.params.contrastive,
        val_cache=smk.input.val,
        threads=smk.threads,
        tracking_cfg=smk.config["tracking"],
        run_config=smk.config,
        dataset=smk.config["data"]["name"],
        device=smk.config["device"],
    )
