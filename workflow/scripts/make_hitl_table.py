"""Rule make_hitl_table: AUROC, prompt accuracy and drift before / after reacquisition per variant."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.reporting.collect import run_paths
from ultrasodm.reporting.jobs import make_hitl_table

inp, runs = snakemake.input, snakemake.params.runs
try:
    make_hitl_table(
        run_paths(inp.reports, runs),
        dict(snakemake.output.items()),
        prompts=run_paths(inp.prompts, runs) if "prompts" in inp.keys() else None,
        reacquisition=run_paths(inp.reacquisition, runs) if "reacquisition" in inp.keys() else None,
        display=snakemake.params.display,
    )
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
