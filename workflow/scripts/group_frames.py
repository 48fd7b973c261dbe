"""Rule group_frames: DBSCAN motion groups of every scan of one split."""

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.priors.grouping import group_file

    group_file(
        smk.input.embeddings,
        smk.output.groups,
        {"eps": smk.params.eps, "min_samples": smk.params.min_samples},
    )
