# UltrasODM reproduction: trackerless 3-D freehand ultrasound reconstruction.
# `snakemake --cores 2` runs the whole default reproduction on the built-in synthetic dataset.
from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "rules/common.smk"
include: "rules/simulate.smk"
include: "rules/data.smk"
include: "rules/metrics.smk"
include: "rules/tracking.smk"
include: "rules/flow.smk"
include: "rules/learnability.smk"
include: "rules/contrastive.smk"
include: "rules/models.smk"
include: "rules/hitl.smk"
include: "rules/performance.smk"
include: "rules/apply.smk"
include: "rules/summary.smk"
include: "rules/report.smk"
include: "rules/ablation.smk"
include: "rules/crossval.smk"


rule all:
    default_target: True
    input:
        final_targets(),
