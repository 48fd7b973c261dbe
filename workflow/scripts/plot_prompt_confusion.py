"""Rule plot_prompt_confusion: confusion matrices over seeds and the prompt-accuracy table."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.hitl.jobs import plot_prompts_job

inp, out = snakemake.input, snakemake.output
plot_prompts_job(dict(enumerate(inp.confusions)), dict(enumerate(inp.summaries)), out.table, out.png, out.pdf)
