"""Rule plot_embeddings: one test scan's embeddings in 2-D, coloured by group and by true phase."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.priors.grouping import plot_embeddings

    key = plot_embeddings(
        smk.input.cache,
        smk.input.embeddings,
        smk.input.groups,
        smk.output.png,
        smk.output.pdf,
        smk.params.grouping,
    )
    print(f"plot_embeddings: drew {key}", file=sys.stderr)
