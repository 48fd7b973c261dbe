"""Rule evaluate_prompts: operator prompts of the test frames against the injected events."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.hitl.jobs import evaluate_prompts_job

inp, out, wc = snakemake.input, snakemake.output, snakemake.wildcards
try:
    evaluate_prompts_job(
        snakemake.config,
        wc.variant,
        int(wc.seed),
        inp.test_pred,
        inp.test_cache,
        inp.test_flow,
        inp.thresholds,
        out.confusion,
        out.summary,
        out.frames,
        threads=snakemake.threads,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
