"""Rule split_subjects: subject-level folds (TUS-REC baseline shuffle) -> split.json."""

import json

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.data.split import run_split

    held_out = None
    if "root" in smk.input.keys():  # split.test_subjects: held_out, the simulator's held-out subjects
        from ultrasodm.simulate import read_sim_params

        held_out = read_sim_params(smk.input.root).get("held_out_subjects")
    with open(smk.input.report) as f:
        run_split(json.load(f), smk.output.split, smk.params.split, held_out_subjects=held_out)
