"""Rule summarize_uncertainty: calibration table over variants and seeds, reliability figure."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.hitl.jobs import summarize_uncertainty_job

reports = {str(i): p for i, p in enumerate(snakemake.input.reports)}
summarize_uncertainty_job(reports, snakemake.output.table, snakemake.output.png, snakemake.output.pdf)
