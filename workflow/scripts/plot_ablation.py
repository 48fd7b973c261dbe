"""Rule plot_ablation: per-variant bars of the chosen metrics, every seed a dot."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.reporting.collect import run_paths
from ultrasodm.reporting.jobs import plot_ablation

try:
    plot_ablation(
        run_paths(snakemake.input.per_scan, snakemake.params.runs),
        snakemake.params.metrics,
        [snakemake.output.png, snakemake.output.pdf],
        snakemake.params.display,
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
