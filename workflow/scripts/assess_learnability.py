"""Rule assess_learnability: label audit, ceilings, linear probe, decorrelation -> table + figure."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads
from ultrasodm.learnability.stage import run_learnability

set_threads(snakemake.threads)
try:
    i, o = snakemake.input, snakemake.output
    table = run_learnability(
        i.fit_cache, i.fit_flow, i.eval_cache, i.eval_flow, o.csv, o.md, o.png, snakemake.params.learnability
    )
    print(table[table.section == "criterion"].to_string(index=False), file=sys.stderr)
except DataError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
