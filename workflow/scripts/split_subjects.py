"""Rule split_subjects: subject-level folds (TUS-REC baseline shuffle) -> split.json."""

import json

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.data.split import run_split

    with open(smk.input.report) as f:
        run_split(json.load(f), smk.output.split, smk.params.split)
