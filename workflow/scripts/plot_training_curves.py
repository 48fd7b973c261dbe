"""Rule plot_training_curves: training and validation loss per epoch of every variant and seed."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.reporting.collect import run_paths
from ultrasodm.reporting.jobs import plot_training_curves

try:
    plot_training_curves(
        run_paths(snakemake.input.stats, snakemake.params.runs),
        [snakemake.output.png, snakemake.output.pdf],
        snakemake.params.display,
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
