"""Rule tabulate_apply_scores: one row per variant of the held-out TUS-REC scores."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.submission.apply import tabulate_scores

tabulate_scores(dict(zip(snakemake.params.variants, snakemake.input.summaries)), snakemake.output.table)
