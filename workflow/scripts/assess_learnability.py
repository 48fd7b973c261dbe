"""Rule assess_learnability: label audit, ceilings, linear probe, decorrelation -> table + figure."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.learnability.stage import run_learnability

    i, o = smk.input, smk.output
    compare = smk.params.learnability.get("compare_split")
    table = run_learnability(
        i.fit_cache,
        i.fit_flow,
        i.eval_cache,
        i.eval_flow,
        o.csv,
        o.md,
        o.png,
        smk.params.learnability,
        compare_cache=i.compare_cache if compare else None,
        compare_flow=i.compare_flow if compare else None,
    )
    print(table[table.section == "criterion"].to_string(index=False), file=sys.stderr)
