"""Rule plot_data_overview: a few frames of the dataset beside their 3-D trajectories."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.simulate.overview import plot_data_overview

try:
    plot_data_overview(snakemake.input.root, snakemake.output.png, snakemake.output.pdf)
except DataError as exc:  # one line, no traceback
    print(exc, file=sys.stderr)
    sys.exit(1)
