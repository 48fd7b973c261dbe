"""Rule score_motion_phases: agreement (ARI) of the DBSCAN groups with ground-truth motion phases."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.priors.grouping import score_motion_phases

try:
    score_motion_phases(
        dict(zip(snakemake.params.splits, snakemake.input.caches)),
        dict(zip(snakemake.params.splits, snakemake.input.groups)),
        snakemake.output.table,
        snakemake.output.summary,
        snakemake.params.grouping,
        embedding_paths=dict(zip(snakemake.params.splits, snakemake.input.embeddings)),
        tracking_cfg=snakemake.config["tracking"],
        run_config=snakemake.config,
        dataset=snakemake.config["data"]["name"],
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
