"""Rule assess_learnability: label audit, ceilings, linear probe, decorrelation -> table + figure."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.learnability.stage import run_learnability

    i, o = smk.input, smk.output
    table = run_learnability(
        i.fit_cache, i.fit_flow, i.eval_cache, i.eval_flow, o.csv, o.md, o.png, smk.params.learnability
    )
    print(table[table.section == "criterion"].to_string(index=False), file=sys.stderr)
