"""Rule select_best_model: the seed of a variant with the best validation metric."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import write_json
from ultrasodm.submission.apply import select_best_seed

try:
    best = select_best_seed(dict(zip(snakemake.params.seeds, snakemake.input.summaries)), snakemake.params.metric)
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
write_json(snakemake.output.best, {"variant": snakemake.wildcards.variant, **best})
