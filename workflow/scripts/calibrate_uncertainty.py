"""Rule calibrate_uncertainty: tau1, tau2 on validation; AUROC, Spearman, reliability on test."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.hitl.jobs import calibrate_uncertainty_job

inp, out, wc = snakemake.input, snakemake.output, snakemake.wildcards
try:
    calibrate_uncertainty_job(
        snakemake.config,
        wc.variant,
        int(wc.seed),
        inp.val_pred,
        inp.val_cache,
        inp.test_pred,
        inp.test_cache,
        out.thresholds,
        out.report,
        out.frames,
        threads=snakemake.threads,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
