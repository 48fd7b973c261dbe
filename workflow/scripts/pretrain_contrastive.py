"""Rule pretrain_contrastive: train the frame encoder f_phi with the triplet loss on the train split."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.priors.contrastive import pretrain_contrastive

try:
    pretrain_contrastive(
        snakemake.input.train,
        snakemake.output.encoder,
        snakemake.output.curve,
        snakemake.params.contrastive,
        val_cache=snakemake.input.val,
        threads=snakemake.threads,
        tracking_cfg=snakemake.config["tracking"],
        run_config=snakemake.config,
        dataset=snakemake.config["data"]["name"],
        device=snakemake.config["device"],
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
