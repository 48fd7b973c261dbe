"""Rule plot_embeddings: one test scan's embeddings in 2-D, coloured by group and by true phase."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.priors.grouping import plot_embeddings

try:
    key = plot_embeddings(
        snakemake.input.cache,
        snakemake.input.embeddings,
        snakemake.input.groups,
        snakemake.output.png,
        snakemake.output.pdf,
        snakemake.params.grouping,
    )
    print(f"plot_embeddings: drew {key}", file=sys.stderr)
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
