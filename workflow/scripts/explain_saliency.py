"""Rule explain_saliency: pose saliency and uncertainty heatmaps of example flagged test frames."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.hitl.jobs import explain_saliency_job
from ultrasodm.training.data import SplitFiles

inp, out, par = snakemake.input, snakemake.output, snakemake.params
files = SplitFiles(inp.test_cache, inp.get("test_flow"), inp.get("test_embedding"), inp.get("test_group"))
try:
    explain_saliency_job(
        snakemake.config,
        par.variant,
        int(par.seed),
        inp.model,
        files,
        inp.frames,
        out.png,
        out.pdf,
        threads=snakemake.threads,
    )
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
