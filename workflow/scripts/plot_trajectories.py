"""Rule plot_trajectories: 3-D frame-centre trajectories, ground truth vs each method, test scans."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.reporting.jobs import plot_trajectories

p = snakemake.params
try:
    plot_trajectories(
        snakemake.input.cache,
        dict(zip(p.variants, snakemake.input.predictions)),
        [snakemake.output.png, snakemake.output.pdf],
        n_scans=p.n_scans,
        scans=p.scans,
        equal_axes=p.equal_axes,
        display=p.display,
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
