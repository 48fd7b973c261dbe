"""Rule preprocess: cache one split's valid scans at model resolution with labels."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.data.preprocess import preprocess_split

    n = preprocess_split(
        smk.input.report,
        smk.input.split,
        smk.wildcards.split,
        smk.output.cache,
        smk.params.image_size,
        dataset=smk.params.dataset,
    )
    print(f"{smk.output.cache}: {n} scans", file=sys.stderr)
