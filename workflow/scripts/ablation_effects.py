"""Rule ablation_effects: each buildup step against its parent, paired per scan, with its CI."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.collect import run_paths
    from ultrasodm.reporting.effects import ablation_effects

    p = smk.params
    ablation_effects(
        run_paths(smk.input.per_scan, p.runs),
        dict(p.parents),
        dict(p.changes),
        dict(p.ablation),
        dict(smk.output.items()),
        p.display,
    )
