"""Rule plot_reacquisition: drift before / after reacquisition over seeds, table and figure."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.hitl.jobs import plot_reacquisition_job

out = snakemake.output
plot_reacquisition_job(dict(enumerate(snakemake.input.tables)), out.table, out.png, out.pdf)
