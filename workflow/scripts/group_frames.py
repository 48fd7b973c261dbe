"""Rule group_frames: DBSCAN motion groups of every scan of one split."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.priors.grouping import group_file

try:
    group_file(
        snakemake.input.embeddings,
        snakemake.output.groups,
        {"eps": snakemake.params.eps, "min_samples": snakemake.params.min_samples},
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
