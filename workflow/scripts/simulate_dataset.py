"""Rule simulate_dataset: write the built-in synthetic TUS-REC dataset into the data root."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.simulate import simulate_dataset

# One subject per thread, each with single-threaded torch operations (see simulate_dataset).
simulate_dataset(
    snakemake.output.root, snakemake.params.simulate, seed=snakemake.params.simulate["seed"], workers=snakemake.threads
)
