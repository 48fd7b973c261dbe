"""Rule evaluate_predictions: per-scan metrics (original image mm) and their summary, to MLflow."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.metrics.evaluation import evaluate_predictions_job

w = snakemake.wildcards
try:
    evaluate_predictions_job(
        snakemake.config,
        w.variant,
        int(w.seed),
        snakemake.input.predictions,
        snakemake.input.cache,
        snakemake.output.table,
        snakemake.output.summary,
        split=w.split,
        threads=snakemake.threads,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
