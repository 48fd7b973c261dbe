"""Rule train_model: train one variant with one seed (resumes from its checkpoint if killed)."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.training.jobs import train_model_job

inputs = {k: v for k, v in snakemake.input.items() if k != "tracking"}
try:
    train_model_job(
        snakemake.config,
        snakemake.wildcards.variant,
        int(snakemake.wildcards.seed),
        inputs,
        snakemake.output.model,
        snakemake.output.stats,
        threads=snakemake.threads,
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
