"""Rule collect_train_stats: one table of parameters, samples/s and peak memory per (variant, seed)."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.training.stats import collect_train_stats

try:
    collect_train_stats(snakemake.input.stats, snakemake.input.benchmarks, snakemake.output.table)
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
