"""Rule benchmark_estimators: streaming cost per frame of each uncertainty estimator of a variant."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.bench.estimators import benchmark_estimators

    inp = smk.input
    benchmark_estimators(
        list(inp.models),
        {name: inp.get(name) for name in ("cache", "flow", "embedding", "group")},
        smk.output.json,
        variant=smk.wildcards.variant,
        threads=smk.threads,
        **smk.params.settings,
    )
