"""Rule reacquire_critical: re-render critical test frames at their true pose, estimate again."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.hitl.jobs import reacquire_job

inp, out, wc = snakemake.input, snakemake.output, snakemake.wildcards
try:
    reacquire_job(
        snakemake.config,
        wc.variant,
        int(wc.seed),
        inp.model,
        inp.thresholds,
        inp.test_cache,
        inp.get("encoder"),
        out.table,
        out.summary,
        threads=snakemake.threads,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
