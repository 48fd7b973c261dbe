"""Rule score_exports: TUS-REC errors and scores from the exported arrays (ultrasodm score's path)."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.submission.apply import score_apply_job

inp, out, w = snakemake.input, snakemake.output, snakemake.wildcards
try:
    score_apply_job(
        snakemake.config,
        w.variant,
        w.split,
        inp.best,
        inp.predictions,
        inp.export,
        inp.root,
        out.table,
        out.summary,
        threads=snakemake.threads,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
